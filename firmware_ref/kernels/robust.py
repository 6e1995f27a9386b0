"""The robust stages after convergence: per-pass variance scaling and fault detection and
exclusion, on a robust residual scale."""

import math

import numba
import numpy as np

from .. import status as st_codes
from ..workspace import EXCL_PR, EXCL_RR, HAS_CN0, HAS_DOPP, HAS_PR, UNPAIRED
from .estimators import _iterate
from .normal import ACC_COST, accumulate
from .prepare import pr_variance, prepare, rr_variance

REINCLUDE_FRACTION = 0.8    # fault exclusion: an excluded observation returns below 0.8 x threshold
MEDIAN_BISECTIONS = 40      # robust scale: bisection steps of the median (2^-40 of the range)
MEDIAN_LEVELS = 4           # of them decided by one pass over the rows (_median_steps, written for four)
assert MEDIAN_LEVELS == 4 and MEDIAN_BISECTIONS % MEDIAN_LEVELS == 0, "_tree, _count_at_or_below: four"
KEEP_INPUT_FLAGS = HAS_PR | HAS_DOPP | HAS_CN0 | UNPAIRED   # what clearing the exclusions leaves of a row's flags


@numba.njit(cache=True, error_model="numpy")
def _z2(ws, st, i, use_pr):
    """(res / sigma)^2 of row i's pseudorange (use_pr) or range-rate, in double precision
    (np.float64: numba's float() keeps a float32 single, and the NUMBA_DISABLE_JIT run must
    compute alike)."""
    if use_pr:
        res = np.float64(ws.meas_res_pr_m[i])
        return res * res / pr_variance(ws, st, i)
    res = np.float64(ws.meas_res_rr_mps[i])
    return res * res / rr_variance(ws, st, i)


@numba.njit(cache=True, error_model="numpy")
def _z(ws, st, i, use_pr):
    """|res / sigma| of row i's observation of one type."""
    return math.sqrt(_z2(ws, st, i, use_pr))


@numba.njit(cache=True, error_model="numpy")
def _abs_z2(ws, st, i, use_pr, pass_idx):
    """_z2 of row i's observation of one type, or -1 when it is absent, excluded or in another
    pass (pass_idx = -1: any pass)."""
    f = ws.meas_flags[i]
    if pass_idx >= 0 and ws.meas_pass[i] != pass_idx:
        return -1.0
    if (f & HAS_PR and not f & EXCL_PR) if use_pr else (f & HAS_DOPP and not f & EXCL_RR):
        return _z2(ws, st, i, use_pr)
    return -1.0


@numba.njit(cache=True, error_model="numpy")
def _robust_scale(ws, st, use_pr, pass_idx=-1):
    """1.4826 * median |res / sigma| over the included observations of one type (>= 1), of one
    pass or (pass_idx = -1) of all.

    The median (the (m // 2)-th smallest) is found by bisection on its value, counting the values
    below each trial: no scratch buffer of N_MAX entries and no reordering, MEDIAN_BISECTIONS
    steps (relative precision 2^-40 of the largest value; the statistic needs 1e-6). The rows are
    compared squared (z^2 <= mid^2), which orders them as z does without a square root per row and
    step (measured: the roots were a quarter of a robust solve on a Cortex-M7). One pass over the
    rows decides MEDIAN_LEVELS steps at once (_median_steps): 10 passes instead of 40, the same
    steps, so the same scale to the last bit."""
    m = 0
    hi2 = 0.0
    for i in range(ws.n_meas):
        z2 = _abs_z2(ws, st, i, use_pr, pass_idx)
        if z2 >= 0.0:
            m += 1
            hi2 = max(hi2, z2)
    if m == 0:
        return 1.0
    k = m // 2
    lo = 0.0
    hi = math.sqrt(hi2)
    for _ in range(MEDIAN_BISECTIONS // MEDIAN_LEVELS):
        lo, hi = _median_steps(ws, st, use_pr, pass_idx, k, lo, hi)
    return max(1.0, 1.4826 * hi)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _mid(a, b):
    return 0.5 * (a + b)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _tree(lo, hi):
    """The 15 trial values four bisection steps of [lo, hi] can meet, in heap order (node n at
    n - 1: node n halves its interval, its children 2n and 2n + 1 the halves), each 0.5 * (a + b)
    of the interval the sequential bisection would have there."""
    t1 = _mid(lo, hi)
    t2, t3 = _mid(lo, t1), _mid(t1, hi)
    t4, t5, t6, t7 = _mid(lo, t2), _mid(t2, t1), _mid(t1, t3), _mid(t3, hi)
    return (t1, t2, t3, t4, t5, t6, t7, _mid(lo, t4), _mid(t4, t2), _mid(t2, t5), _mid(t5, t1), _mid(t1, t6),
            _mid(t6, t3), _mid(t3, t7), _mid(t7, hi))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _count_at_or_below(c, q, z2):
    """Each of the 15 counts c plus 1 where z2 <= its squared trial q (no branch: a row's counts
    are 15 compares and adds, held in registers over the pass)."""
    return (c[0] + (z2 <= q[0]), c[1] + (z2 <= q[1]), c[2] + (z2 <= q[2]), c[3] + (z2 <= q[3]),
            c[4] + (z2 <= q[4]), c[5] + (z2 <= q[5]), c[6] + (z2 <= q[6]), c[7] + (z2 <= q[7]),
            c[8] + (z2 <= q[8]), c[9] + (z2 <= q[9]), c[10] + (z2 <= q[10]), c[11] + (z2 <= q[11]),
            c[12] + (z2 <= q[12]), c[13] + (z2 <= q[13]), c[14] + (z2 <= q[14]))


@numba.njit(cache=True, error_model="numpy")
def _median_steps(ws, st, use_pr, pass_idx, k, lo, hi):
    """MEDIAN_LEVELS (four) steps of _robust_scale's bisection in one pass over the rows: every
    trial value those steps can meet (_tree) counted at once, then the steps taken down the tree
    from the counts: the same trials, the same decisions, the same (lo, hi) as four passes."""
    t = _tree(lo, hi)
    q = (t[0] * t[0], t[1] * t[1], t[2] * t[2], t[3] * t[3], t[4] * t[4], t[5] * t[5], t[6] * t[6], t[7] * t[7],
         t[8] * t[8], t[9] * t[9], t[10] * t[10], t[11] * t[11], t[12] * t[12], t[13] * t[13], t[14] * t[14])
    c = (0,) * 15
    for i in range(ws.n_meas):
        z2 = _abs_z2(ws, st, i, use_pr, pass_idx)
        if z2 >= 0.0:
            c = _count_at_or_below(c, q, z2)
    node = 1
    for _ in range(MEDIAN_LEVELS):
        if c[node - 1] >= k + 1:
            hi = t[node - 1]
            node = 2 * node
        else:
            lo = t[node - 1]
            node = 2 * node + 1
    return lo, hi


@numba.njit(cache=True, error_model="numpy")
def _clear_exclusions(ws):
    """No exclusions and unit pass scales: every solve starts from the data as given."""
    for i in range(ws.n_meas):
        ws.meas_flags[i] &= KEEP_INPUT_FLAGS
    ws.n_excluded = 0
    for p in range(ws.pass_scale_pr.shape[0]):
        ws.pass_scale_pr[p] = 1.0
        ws.pass_scale_rr[p] = 1.0


@numba.njit(cache=True, error_model="numpy")
def _reweight_passes(ws, st, s):
    """Per-pass variance scaling (the paper's multi-pass caveat: one noisy pass spoils the rest):
    a pass whose robust residual scale (of one type) exceeds reweight_ratio gets its sigmas of that
    type multiplied by that scale, and the solve resumes from the estimate. One round: the scale of
    a pass is measured once, against sigmas it has not yet had changed. It reads the rows'
    residuals at ws.x as the covariance's pass left them (solve_from forms the covariance first).
    Returns (status, whether a scale changed)."""
    if ws.n_pass < 2:
        return s, False
    changed = False
    for p in range(ws.n_pass):
        k_pr = _robust_scale(ws, st, True, p)
        k_rr = _robust_scale(ws, st, False, p)
        if k_pr > st.reweight_ratio:
            ws.pass_scale_pr[p] = k_pr
            changed = True
        if k_rr > st.reweight_ratio:
            ws.pass_scale_rr[p] = k_rr
            changed = True
    if not changed:
        return s, False
    p_status = prepare(ws, st)
    if p_status != st_codes.CONVERGED:
        return p_status, True
    before = ws.iterations
    s = _iterate(ws, st)
    ws.iterations += before
    return s, True


@numba.njit(cache=True, error_model="numpy")
def _review(ws, i, bit, z, thr, limit):
    """Exclude row i's observation (flag bit EXCL_PR or EXCL_RR) above thr, re-include it below
    REINCLUDE_FRACTION of thr; returns 1 when its flag changed. Exclusions stop at limit."""
    excluded = ws.meas_flags[i] & bit
    if excluded and z < REINCLUDE_FRACTION * thr:
        ws.meas_flags[i] &= ~bit & 0xFF
        ws.n_excluded -= 1
        return 1
    if not excluded and z > thr and ws.n_excluded + 1 <= limit:
        ws.meas_flags[i] |= bit
        ws.n_excluded += 1
        return 1
    return 0


@numba.njit(cache=True, error_model="numpy")
def _fault_exclusion(ws, st, s, current):
    """After convergence: exclude observations whose |res / sigma| exceeds fde_k times the robust
    scale of their type (1.4826 * median, at least 1, so white noise at its stated sigma loses
    nothing), re-include excluded ones that now fit, re-solve from the estimate, and repeat while
    anything changes; at most fde_max_rounds rounds and fde_max_fraction of the observations.
    ``current``: the rows' residuals are at ws.x already (the first round makes no pass over the
    rows for them). Returns (the status of the last solve, whether an exclusion changed)."""
    n_obs = 0
    for i in range(ws.n_meas):
        n_obs += (1 if ws.meas_flags[i] & HAS_PR else 0) + (1 if ws.meas_flags[i] & HAS_DOPP else 0)
    total_iter = ws.iterations
    any_change = False
    for _round in range(st.fde_max_rounds):
        if _round > 0 or not current:
            accumulate(ws, st, ws.x, ACC_COST, ws.normal, ws.rhs, ws.normal_trial)
        thr_pr = st.fde_k * _robust_scale(ws, st, True)
        thr_rr = st.fde_k * _robust_scale(ws, st, False)
        # exclusions made while outliers still pulled the estimate are undone once they fit
        # (REINCLUDE_FRACTION of the threshold: a hysteresis, so the rounds settle)
        limit = st.fde_max_fraction * n_obs
        changed = 0
        for i in range(ws.n_meas):
            f = ws.meas_flags[i]
            if f & HAS_PR:
                changed += _review(ws, i, EXCL_PR, _z(ws, st, i, True), thr_pr, limit)
            if f & HAS_DOPP:
                changed += _review(ws, i, EXCL_RR, _z(ws, st, i, False), thr_rr, limit)
        if changed == 0:
            break
        any_change = True
        p = prepare(ws, st)
        if p != st_codes.CONVERGED:
            ws.iterations = total_iter
            return p, True
        s = _iterate(ws, st)
        total_iter += ws.iterations
        if s < 0:
            break
    ws.iterations = total_iter
    return s, any_change
