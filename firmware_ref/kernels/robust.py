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
    below each trial: no scratch buffer of N_MAX entries and no reordering, at MEDIAN_BISECTIONS
    passes over the rows (relative precision 2^-40 of the largest value; the statistic needs 1e-6).
    The rows are compared squared (z^2 <= mid^2), which orders them as z does without a square
    root per row and step (measured: the roots were a quarter of a robust solve on a Cortex-M7)."""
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
    for _ in range(MEDIAN_BISECTIONS):
        mid = 0.5 * (lo + hi)
        mid2 = mid * mid
        count = 0
        for i in range(ws.n_meas):
            z2 = _abs_z2(ws, st, i, use_pr, pass_idx)
            if 0.0 <= z2 <= mid2:
                count += 1
        if count >= k + 1:
            hi = mid
        else:
            lo = mid
    return max(1.0, 1.4826 * hi)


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
    a pass is measured once, against sigmas it has not yet had changed."""
    if ws.n_pass < 2:
        return s
    accumulate(ws, st, ws.x, ACC_COST, ws.normal, ws.rhs, ws.normal_trial)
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
        return s
    p_status = prepare(ws, st)
    if p_status != st_codes.CONVERGED:
        return p_status
    before = ws.iterations
    s = _iterate(ws, st)
    ws.iterations += before
    return s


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
def _fault_exclusion(ws, st, s):
    """After convergence: exclude observations whose |res / sigma| exceeds fde_k times the robust
    scale of their type (1.4826 * median, at least 1, so white noise at its stated sigma loses
    nothing), re-include excluded ones that now fit, re-solve from the estimate, and repeat while
    anything changes; at most fde_max_rounds rounds and fde_max_fraction of the observations.
    Returns the status of the last solve."""
    n_obs = 0
    for i in range(ws.n_meas):
        n_obs += (1 if ws.meas_flags[i] & HAS_PR else 0) + (1 if ws.meas_flags[i] & HAS_DOPP else 0)
    total_iter = ws.iterations
    for _round in range(st.fde_max_rounds):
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
        p = prepare(ws, st)
        if p != st_codes.CONVERGED:
            ws.iterations = total_iter
            return p
        s = _iterate(ws, st)
        total_iter += ws.iterations
        if s < 0:
            break
    ws.iterations = total_iter
    return s
