"""Each pass's clocks from one model pass over every stride-th row: the clock initialisation
(estimators.init_clocks) and the cold start's scan (coldstart.scan_chi2) share it.

At receiver position r the rows' zero-clock residuals are summed per pass; the clocks follow by
the initialisation's rule (drift = mean range-rate residual, bias = mean pseudorange residual
after the drift) and the scan's chi-square from the same sums. Residuals are taken relative to
the pass's first one, so neither the means nor the sums of squares lose digits to a clock bias of
thousands of km (the full residuals in double precision, not the rows' single-precision ones).
"""

import numba
import numpy as np

from ..workspace import HAS_DOPP, HAS_PR
from .normal import BLK_RATE, BLK_RNG, block_len, model_block, site
from .prepare import pr_variance, rr_variance

# per-pass sums in ws.normal and ws.normal_trial (free until the estimator's first pass over the
# rows), read as flat arrays: pass p's sums at p * stride + column. Flat, not by matrix row: a row
# of an N_STATE-wide matrix (5 at K_MAX 0) is narrower than the 10 sums, and pass p's would run
# into pass p + 1's (a test covers K_MAX 1 and 2). (K_MAX + 1) * 10 <= N_STATE^2 for every K_MAX.
N_PR, REF_PR, S_PR, S_DT, W_PR, WR_PR, WRR_PR, WDT, WDTT, WRDT = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
N_RR, REF_RR, S_RR, W_RR, WR_RR, WRR_RR = 0, 1, 2, 3, 4, 5
PR_STRIDE, RR_STRIDE = 10, 6


@numba.njit(cache=True, error_model="numpy")
def _add_row(ws, st, pr_sums, rr_sums, i, rng, rate):
    """Row i's zero-clock residuals into its pass's sums."""
    f = ws.meas_flags[i]
    p = ws.meas_pass[i]
    q, r = p * PR_STRIDE, p * RR_STRIDE
    if f & HAS_PR:
        res = ws.meas_pr_m[i] - rng
        if pr_sums[q + N_PR] == 0.0:
            pr_sums[q + REF_PR] = res
        res -= pr_sums[q + REF_PR]
        dt = ws.meas_t_s[i] - ws.pass_t0_s[p]
        w = 1.0 / pr_variance(ws, st, i)
        pr_sums[q + N_PR] += 1.0
        pr_sums[q + S_PR] += res
        pr_sums[q + S_DT] += dt
        pr_sums[q + W_PR] += w
        pr_sums[q + WR_PR] += w * res
        pr_sums[q + WRR_PR] += w * res * res
        pr_sums[q + WDT] += w * dt
        pr_sums[q + WDTT] += w * dt * dt
        pr_sums[q + WRDT] += w * res * dt
    if f & HAS_DOPP:
        res = ws.meas_rr_mps[i] - rate
        if rr_sums[r + N_RR] == 0.0:
            rr_sums[r + REF_RR] = res
        res -= rr_sums[r + REF_RR]
        w = 1.0 / rr_variance(ws, st, i)
        rr_sums[r + N_RR] += 1.0
        rr_sums[r + S_RR] += res
        rr_sums[r + W_RR] += w
        rr_sums[r + WR_RR] += w * res
        rr_sums[r + WRR_RR] += w * res * res


@numba.njit(cache=True, error_model="numpy")
def clock_sums(ws, st, rx, ry, rz, stride):
    """The per-pass sums at receiver position r over every stride-th row (the model without the
    ionosphere); returns (pr_sums, rr_sums, h), h the height of r."""
    pr_sums, rr_sums = ws.normal.reshape(ws.normal.size), ws.normal_trial.reshape(ws.normal_trial.size)
    for k in range(ws.n_pass * PR_STRIDE):
        pr_sums[k] = 0.0
    for k in range(ws.n_pass * RR_STRIDE):
        rr_sums[k] = 0.0
    h, zenith, dzen_dh, upx, upy, upz, inv_r = site(rx, ry, rz, st.use_tropo)
    blk = ws.block_scratch
    i0 = 0
    while i0 < ws.n_meas:
        m = block_len(ws, i0, stride)
        # i0 typed, not literal (normal.accumulate says why)
        model_block(ws, np.int64(i0), stride, m, rx, ry, rz, zenith, dzen_dh, upx, upy, upz, inv_r)
        for j in range(m):
            _add_row(ws, st, pr_sums, rr_sums, i0 + j * stride, blk[BLK_RNG + j], blk[BLK_RATE + j])
        i0 += m * stride
    return pr_sums, rr_sums, h


@numba.njit(cache=True, error_model="numpy")
def pass_clocks(ws, pr_sums, rr_sums, p):
    """Pass p's (bias, drift) from clock_sums' sums, and (b_c, d_c), the same relative to the
    pass's first residuals (scan_chi2's chi-square is written in them). A pinned drift is 0, a
    pass without sampled code rows has bias 0."""
    q, r = p * PR_STRIDE, p * RR_STRIDE
    if rr_sums[r + N_RR] > 0.0 and not ws.pass_drift_pinned[p]:
        d_c = rr_sums[r + S_RR] / rr_sums[r + N_RR]
        drift = rr_sums[r + REF_RR] + d_c
    else:
        drift = 0.0
        d_c = -rr_sums[r + REF_RR]
    n_pr = pr_sums[q + N_PR]
    b_c = (pr_sums[q + S_PR] - drift * pr_sums[q + S_DT]) / n_pr if n_pr > 0.0 else 0.0
    bias = pr_sums[q + REF_PR] + b_c if n_pr > 0.0 else 0.0
    return bias, drift, b_c, d_c
