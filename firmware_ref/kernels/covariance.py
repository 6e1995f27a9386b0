"""Covariance, residual statistics and the integrity outputs at the estimate."""

import math

import numba
import numpy as np

from .. import status as st_codes
from ..settings import IONO_KLOBUCHAR, SOLVER_GN
from ..workspace import EXCL_PR, EXCL_RR, HAS_DOPP, HAS_PR
from .geometry import enu_basis, geodetic_from_ecef
from .linalg import cholesky, cholesky_inverse, matmul
from .normal import (
    ACC_SANDWICH,
    ACC_WEIGHTED,
    BLK_HX,
    BLK_HY,
    BLK_HZ,
    BLK_TROP,
    BLK_TROP_RATE,
    accumulate,
    block_len,
    iono_site,
    model_block,
    row_model,
    site,
)
from .prepare import pr_variance, rr_variance

CHI2_Z = 3.0902           # one-sided normal quantile of the 1e-3 false-alarm probability
K_MD = 5.33               # horizontal error bound multiplier (missed detection 1e-7, Gaussian)
WEAK_AXIS_RATIO = 20.0    # sigma_major / sigma_minor above this: the formal sigma is unreliable
FLAG_CHI2_FAILED = 1
FLAG_WEAK_GEOMETRY = 2

@numba.njit(cache=True, error_model="numpy")
def _covariance(ws, st):
    """Formal covariance at ws.x into ws.cov, residual statistics, horizontal/vertical sigma.

    LM (weighted): (J^T W J)^-1. GN (unweighted): the sandwich (J^T J)^-1 J^T Sigma J (J^T J)^-1,
    which is the true covariance of an unweighted estimate. What the models leave out
    (_consider_middle) joins the middle of the sandwich: N^-1 (M + J^T W Sigma_c W J) N^-1 with
    M = N (LM) or J^T Sigma J (GN). Pinned states get zero rows (N's identity rows keep the
    considered terms of a pinned state out of every other entry).
    """
    ns = ws.n_state
    gn = st.solver == SOLVER_GN
    if gn:
        chi2, cost = accumulate(ws, st, ws.x, ACC_SANDWICH, ws.normal, ws.rhs, ws.normal_trial)
    else:
        chi2, cost = accumulate(ws, st, ws.x, ACC_WEIGHTED, ws.normal, ws.rhs, ws.normal_trial)
    ws.chi2 = chi2
    ws.cost = cost
    # the middle of the sandwich in normal_trial (LM: N itself, unless nothing is considered)
    if not gn:
        for a in range(ns):
            for c in range(ns):
                ws.normal_trial[a, c] = ws.normal[a, c]
    sandwich = _consider_middle(ws, st, ws.normal_trial) or gn
    s = cholesky(ws.normal, ws.chol, ns, st.pivot_rel_tol)
    if s != st_codes.CONVERGED:
        return s
    cholesky_inverse(ws.chol, ws.cov, ws.dx, ns)
    if sandwich:
        # normal_trial holds the middle. normal <- middle * inv ; chol <- inv * normal ; cov <- chol
        matmul(ws.normal_trial, ws.cov, ws.normal, ns)
        matmul(ws.cov, ws.normal, ws.chol, ns)
        for a in range(ns):
            for c in range(ns):
                ws.cov[a, c] = ws.chol[a, c]
    for p in range(ws.n_pass):
        for k in (3 + 2 * p, 4 + 2 * p):
            pinned = ws.pass_bias_pinned[p] if k == 3 + 2 * p else ws.pass_drift_pinned[p]
            if pinned:
                for a in range(ns):
                    ws.cov[k, a] = 0.0
                    ws.cov[a, k] = 0.0
    # residual RMS per type
    spr, srr = 0.0, 0.0
    npr, nrr = 0, 0
    for i in range(ws.n_meas):
        f = ws.meas_flags[i]
        if f & HAS_PR and not f & EXCL_PR:
            spr += np.float64(ws.meas_res_pr_m[i]) ** 2
            npr += 1
        if f & HAS_DOPP and not f & EXCL_RR:
            srr += np.float64(ws.meas_res_rr_mps[i]) ** 2
            nrr += 1
    ws.n_pr = npr
    ws.n_rr = nrr
    ws.rms_pr_m = math.sqrt(spr / npr) if npr > 0 else 0.0
    ws.rms_rr_mps = math.sqrt(srr / nrr) if nrr > 0 else 0.0
    # horizontal / vertical sigma from the ENU rotation of the position block
    lat, lon, h = geodetic_from_ecef(ws.x[0], ws.x[1], ws.x[2])
    e = enu_basis(lat, lon)
    var_e = _bilinear(ws.cov, e[0], e[1], e[2], e[0], e[1], e[2])
    var_n = _bilinear(ws.cov, e[3], e[4], e[5], e[3], e[4], e[5])
    var_u = _bilinear(ws.cov, e[6], e[7], e[8], e[6], e[7], e[8])
    ws.sigma_h_m = math.sqrt(max(var_e + var_n, 0.0))
    ws.sigma_v_m = math.sqrt(max(var_u, 0.0))
    _integrity(ws, e, var_e, var_n)
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def _consider_middle(ws, st, middle):
    """Add to middle (the sandwich's J^T W Sigma W J) what the models leave out; returns whether
    anything was added (settings consider_*; W = I for Gauss-Newton). Each is a bias over a pass
    or a correlated error, which no white weight describes: the estimate absorbs part of it, so the
    chi-square test cannot see it, and the covariance must carry it for the error bound to hold.

    - The troposphere model's relative zenith error (consider_tropo_rel), one parameter for all
      rows: g = J^T W d with d the model's slant delay on code, its rate on Doppler;
      middle += sigma^2 g g^T.
    - The broadcast ionosphere's relative error per pass (consider_iono_rel, with iono_model): d the
      model's delay on code, minus its rate on Doppler (zero on ionosphere-free rows).
    - The receiver clock's wander within each pass (consider_clock): the two-state random walk
      (clock_q_white_m2ps, clock_q_rw_m2ps3) from the pass's first row, whose constant bias and
      drift the pass's states absorb. Its covariance between rows is exact and separable in time
      (a drift W with Cov(W_s, W_t) = q2 s, the bias X its integral plus the white-FM walk, s <= t:
      Cov(X_s, W_t) = q2 s^2 / 2, Cov(W_s, X_t) = q2 (t s - s^2 / 2), Cov(X_s, X_t) = q2 (s^2 t / 2
      - s^3 / 6) + q1 s), so one pass in time order with three running sums per pass gives
      J^T W Sigma W J without the N x N matrix.
    - The ephemeris's position error per pass (consider_eph_m per axis, constant over the pass):
      an offset of the satellite moves its rows as the opposite offset of the receiver does, so
      g_k = -N_p e_k with N_p the pass's share of the normal matrix (5 x 3 entries per pass).
    Scratch: ws.cov (the g rows: 1 + n_pass <= N_STATE) and ws.chol (15 entries per pass)."""
    ns = ws.n_state
    n_pass = ws.n_pass
    iono = st.iono_model == IONO_KLOBUCHAR
    use_tropo = st.consider_tropo_rel > 0.0 and st.use_tropo == 1
    use_iono = iono and st.consider_iono_rel > 0.0
    use_clock = st.consider_clock == 1 and (st.clock_q_white_m2ps > 0.0 or st.clock_q_rw_m2ps3 > 0.0)
    use_eph = st.consider_eph_m > 0.0
    biases = use_tropo or use_iono or use_clock
    if not (biases or use_eph):
        return False
    g = ws.cov
    for j in range(1 + n_pass):
        for a in range(ns):
            g[j, a] = 0.0
    # one pass over the rows, or two when the clock's running sums take the scratch the
    # ephemeris's would use
    _consider_pass(ws, st, middle, biases, use_clock, use_eph and not use_clock)
    if use_eph and use_clock:
        _consider_pass(ws, st, middle, False, False, True)
    for j in range(1 + n_pass):
        if j == 0:
            sig = st.consider_tropo_rel if use_tropo else 0.0
        else:
            sig = st.consider_iono_rel if use_iono else 0.0
        if sig > 0.0:
            for a in range(ns):
                for c in range(ns):
                    middle[a, c] += sig * sig * g[j, a] * g[j, c]
    if use_eph:
        nb = ws.chol.reshape(ws.chol.size)
        v2 = st.consider_eph_m * st.consider_eph_m
        for p in range(n_pass):
            b = 3 + 2 * p
            for k in range(3):
                for e in range(5):
                    ia = e if e < 3 else b + e - 3
                    for f in range(5):
                        ic = f if f < 3 else b + f - 3
                        middle[ia, ic] += v2 * nb[p * 15 + e * 3 + k] * nb[p * 15 + f * 3 + k]
    return True


@numba.njit(cache=True, error_model="numpy")
def _consider_pass(ws, st, middle, biases, use_clock, eph):
    """One pass over the rows for _consider_middle: with biases, the troposphere's and
    ionosphere's g rows into ws.cov and (use_clock) the clock's wander into middle; with eph, each
    pass's N_p columns into ws.chol (not with use_clock: its running sums are there)."""
    n_pass = ws.n_pass
    x = ws.x
    rx, ry, rz = x[0], x[1], x[2]
    _h, zenith, dzen_dh, upx, upy, upz, inv_r = site(rx, ry, rz, st.use_tropo)
    iono = st.iono_model == IONO_KLOBUCHAR
    lat_sc, lon_sc, en = iono_site(rx, ry, rz) if iono else (0.0, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    gn = st.solver == SOLVER_GN
    blk = ws.block_scratch
    g = ws.cov
    sums = ws.chol.reshape(ws.chol.size)     # per pass: 3 running sums (clock) or N_p's 5 x 3 (ephemeris)
    for k in range(15 * n_pass):
        sums[k] = 0.0
    q1, q2 = st.clock_q_white_m2ps, st.clock_q_rw_m2ps3
    i0 = 0
    while i0 < ws.n_meas:
        m = block_len(ws, i0, 1)
        model_block(ws, i0, 1, m, rx, ry, rz, zenith, dzen_dh, upx, upy, upz, inv_r)
        for j in range(m):
            i = i0 + j
            f = ws.meas_flags[i]
            p = ws.meas_pass[i]
            b = 3 + 2 * p
            tau = ws.meas_t_s[i] - ws.pass_t0_s[p]
            _rng, _rate, gx, gy, gz, d, d_rate = row_model(ws, st, j, i, iono, lat_sc, lon_sc, en, upx, upy, upz)
            for obs in range(2):
                if obs == 0:
                    if not (f & HAS_PR and not f & EXCL_PR):
                        continue
                    w = 1.0 if gn else 1.0 / pr_variance(ws, st, i)
                    h = (gx, gy, gz, 1.0, tau)
                    d_tropo, d_iono = blk[BLK_TROP + j], d
                else:
                    if not (f & HAS_DOPP and not f & EXCL_RR):
                        continue
                    w = 1.0 if gn else 1.0 / rr_variance(ws, st, i)
                    h = (blk[BLK_HX + j], blk[BLK_HY + j], blk[BLK_HZ + j], 0.0, 1.0)
                    d_tropo, d_iono = blk[BLK_TROP_RATE + j], -d_rate
                if eph:
                    for e in range(5):
                        for k in range(3):
                            sums[p * 15 + e * 3 + k] -= w * h[e] * h[k]
                if not biases:
                    continue
                for e in range(5):
                    ia = e if e < 3 else b + e - 3
                    g[0, ia] += w * d_tropo * h[e]
                    g[1 + p, ia] += w * d_iono * h[e]
                if use_clock:
                    _clock_wander(middle, sums, p, b, obs == 0, tau, w, h, q1, q2)
        i0 += m


@numba.njit(cache=True, error_model="numpy", inline="always")
def _wander_earlier(sums, k, is_code, tau, q1, q2):
    """Entry k of the pass's earlier observations' weighted covariance with one at tau (code: the
    bias walk, else the drift), from the running sums C1, C2, C3 at k, k + 5, k + 10."""
    if is_code:
        return q2 * (tau * sums[k] - sums[k + 5]) + q1 * sums[k + 10]
    return q2 * sums[k]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _clock_wander(middle, sums, p, b, is_code, tau, w, h, q1, q2):
    """One observation's share of the clock wander's J^T W Sigma W J (see _consider_middle): its
    covariance with every earlier observation of its pass through the running sums C1, C2, C3
    (sums[p * 15 + 5 c + e]), with itself, then its own terms into the sums."""
    o = p * 15
    k_self = q2 * tau * tau * tau / 3.0 + q1 * tau if is_code else q2 * tau
    for e in range(5):
        a_e = w * h[e]
        v_e = _wander_earlier(sums, o + e, is_code, tau, q1, q2)
        ia = e if e < 3 else b + e - 3
        for c in range(5):
            a_c = w * h[c]
            v_c = _wander_earlier(sums, o + c, is_code, tau, q1, q2)
            ic = c if c < 3 else b + c - 3
            middle[ia, ic] += a_e * v_c + v_e * a_c + a_e * a_c * k_self
    for e in range(5):
        a_e = w * h[e]
        if is_code:
            sums[o + e] += a_e * 0.5 * tau * tau
            sums[o + 5 + e] += a_e * tau * tau * tau / 6.0
            sums[o + 10 + e] += a_e * tau
        else:
            sums[o + e] += a_e * tau
            sums[o + 5 + e] += a_e * 0.5 * tau * tau


@numba.njit(cache=True, error_model="numpy")
def _integrity(ws, e, var_e, var_n):
    """Chi-square test (Wilson-Hilferty threshold at false-alarm 1e-3), a horizontal error bound
    K_MD * sigma_major (inflated by sqrt(chi2 / dof) when the residuals say the sigmas are too
    small), and the weak-geometry flag (the error ellipse's axis ratio above WEAK_AXIS_RATIO, e.g.
    a near-singular cross-track direction)."""
    cov_en = _bilinear(ws.cov, e[0], e[1], e[2], e[3], e[4], e[5])
    half_tr = 0.5 * (var_e + var_n)
    disc = math.sqrt(max(0.25 * (var_e - var_n) ** 2 + cov_en * cov_en, 0.0))
    major = math.sqrt(max(half_tr + disc, 0.0))
    minor = math.sqrt(max(half_tr - disc, 0.0))
    flags = 0
    if ws.dof > 0:
        d = float(ws.dof)
        a = 2.0 / (9.0 * d)
        ws.chi2_threshold = d * (1.0 - a + CHI2_Z * math.sqrt(a)) ** 3
        if ws.chi2 > ws.chi2_threshold:
            flags |= FLAG_CHI2_FAILED
        inflate = max(1.0, math.sqrt(ws.chi2 / d))
    else:
        ws.chi2_threshold = math.inf
        inflate = 1.0
    if minor <= 0.0 or major > WEAK_AXIS_RATIO * minor:
        flags |= FLAG_WEAK_GEOMETRY
    ws.integrity_flags = flags
    ws.hor_error_bound_m = K_MD * major * inflate


@numba.njit(cache=True, error_model="numpy")
def _bilinear(cov, a0, a1, a2, b0, b1, b2):
    """a^T C b over the position block."""
    a = (a0, a1, a2)
    b = (b0, b1, b2)
    acc = 0.0
    for i in range(3):
        for j in range(3):
            acc += a[i] * cov[i, j] * b[j]
    return acc
