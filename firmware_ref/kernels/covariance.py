"""Covariance, residual statistics and the integrity outputs at the estimate."""

import math

import numba
import numpy as np

from .. import status as st_codes
from ..settings import SOLVER_GN
from ..workspace import EXCL_PR, EXCL_RR, HAS_DOPP, HAS_PR
from .clockproc import process_on, test_excess
from .consider import consider_finish, consider_flags, shape_excess, shape_on
from .geometry import enu_basis, geodetic_from_ecef
from .ionosphere import iono_estimated, iono_scale_pinned
from .linalg import cholesky, cholesky_inverse, matmul
from .normal import ACC_CONSIDER, ACC_SANDWICH, ACC_WEIGHTED, accumulate

CHI2_Z = 3.0902           # one-sided normal quantile of the 1e-3 false-alarm probability
K_MD = 5.33               # horizontal error bound multiplier (missed detection 1e-7, Gaussian)
WEAK_AXIS_RATIO = 20.0    # sigma_major / sigma_minor above this: the formal sigma is unreliable
FLAG_CHI2_FAILED = 1
FLAG_WEAK_GEOMETRY = 2
FLAG_IONO_SCALE = 4       # a pass's estimated ionosphere scale outside its physical range (fails the test)
# The estimated scale is a physical quantity: the ionosphere delays code and advances carrier, so a
# scale below 0 is no ionosphere; above IONO_SCALE_MAX times the model (twenty times the zero set's
# night delay is beyond a storm's L1 delay) is none either. A fault that looks like a divergence of
# code and Doppler, or a clock's wander, drives the scale there, and the fit then sits far from any
# ionosphere while its whitened residuals look nominal (docs/solver.md, "The scale is physical").
IONO_SCALE_MIN = 0.0
IONO_SCALE_MAX = 20.0
FLAG_EXCLUSION_UNISOLATED = 8   # fault exclusion took more than EXCLUSION_SHARE_MAX (fails the test)
# Fault exclusion is for outliers, a few observations each far off. A fix that needed more than
# this share of its observations excluded has a fault the exclusion did not isolate (a step on half
# a pass's pseudoranges, whose other half then fits the fault); nominal passes exclude far less
# (docs/solver.md, "Exclusion is for outliers").
EXCLUSION_SHARE_MAX = 0.1
FLAG_WEIGHTS_LOOSE = 16   # the white chi2 far below its degrees of freedom (a report, not a failed test)
PRIOR_Z = 3.2905          # two-sided normal quantile of 1e-3: how far past its range a scale may sit, in its sigma

@numba.njit(cache=True, error_model="numpy")
def _covariance(ws, st):
    """Formal covariance at ws.x into ws.cov, residual statistics, horizontal/vertical sigma.

    LM (weighted): (J^T W J)^-1. GN (unweighted): the sandwich (J^T J)^-1 J^T Sigma J (J^T J)^-1,
    which is the true covariance of an unweighted estimate. What the models leave out
    (consider.py) joins the middle of the sandwich: N^-1 (M + J^T W Sigma_c W J) N^-1 with
    M = N (LM) or J^T Sigma J (GN). Pinned states get zero rows (N's identity rows keep the
    considered terms of a pinned state out of every other entry).
    """
    ns = ws.n_state
    gn = st.solver == SOLVER_GN
    tropo, iono, clock, eph = consider_flags(st)
    considered = tropo or iono or clock or eph
    shape = shape_on(st)
    mode = (ACC_SANDWICH if gn else ACC_WEIGHTED) | (ACC_CONSIDER if considered or shape else 0)
    # normal_trial: GN's J^T Sigma J, and what is considered (the sandwich's middle)
    chi2, cost = accumulate(ws, st, ws.x, mode, ws.normal, ws.rhs, ws.normal_trial)
    ws.chi2 = chi2
    # the shape filters' sums are in ws.cov, which the inverse below overwrites
    if shape:
        ws.chi2_test = chi2 + (test_excess(ws) if process_on(st) else shape_excess(ws))
    else:
        ws.chi2_test = chi2
    ws.cost = cost
    if considered:
        consider_finish(ws, st, ws.normal, ws.normal_trial)
        if not gn:
            for a in range(ns):
                for c in range(ns):
                    ws.normal_trial[a, c] += ws.normal[a, c]
    sandwich = considered or gn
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
    estimate = iono_estimated(st)
    for p in range(ws.n_pass):
        for k in (3 + 2 * p, 4 + 2 * p, 3 + 2 * ws.n_pass + p):
            if k == 3 + 2 * p:
                pinned = ws.pass_bias_pinned[p]
            elif k == 4 + 2 * p:
                pinned = ws.pass_drift_pinned[p]
            else:
                pinned = estimate and iono_scale_pinned(ws, p)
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
    _integrity(ws, st, e, var_e, var_n)
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def _integrity(ws, st, e, var_e, var_n):
    """Chi-square test of chi2_test (chi2 with the ionosphere's shape whitened out, consider.py;
    Wilson-Hilferty threshold at false-alarm 1e-3) and of each estimated ionosphere scale against
    its physical range (_iono_scale_plausible: one outside fails the test too; so does an exclusion
    of more than EXCLUSION_SHARE_MAX of the observations), a horizontal error bound K_MD * sigma_major
    (inflated by sqrt(chi2 / dof) when the white residuals say the sigmas are too small: the
    covariance does not carry the shape the test whitens, and without that inflation the bound
    missed 3 of 100 typical days, measured), and the weak-geometry flag (the error ellipse's axis
    ratio above WEAK_AXIS_RATIO, e.g. a near-singular cross-track direction)."""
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
        if ws.chi2_test > ws.chi2_threshold:
            flags |= FLAG_CHI2_FAILED
        if ws.chi2 < d * (1.0 - a - CHI2_Z * math.sqrt(a)) ** 3:
            # below the lower 1e-3 quantile: the sigmas are far wider than the residuals (a C/N0
            # reported far too low, or fixed sigmas far too wide), and then no test can fail
            flags |= FLAG_WEIGHTS_LOOSE
        inflate = max(1.0, math.sqrt(ws.chi2 / d))
    else:
        ws.chi2_threshold = math.inf
        inflate = 1.0
    if not _iono_scale_plausible(ws, st):
        flags |= FLAG_IONO_SCALE | FLAG_CHI2_FAILED
    if ws.n_excluded > EXCLUSION_SHARE_MAX * (ws.n_pr + ws.n_rr + ws.n_excluded):
        flags |= FLAG_EXCLUSION_UNISOLATED | FLAG_CHI2_FAILED
    if minor <= 0.0 or major > WEAK_AXIS_RATIO * minor:
        flags |= FLAG_WEAK_GEOMETRY
    ws.integrity_flags = flags
    ws.hor_error_bound_m = K_MD * major * inflate


@numba.njit(cache=True, error_model="numpy")
def _iono_scale_plausible(ws, st):
    """Every estimated, observed ionosphere scale within [IONO_SCALE_MIN, IONO_SCALE_MAX] to
    PRIOR_Z of its formal sigma (ws.cov, formed)."""
    if not iono_estimated(st):
        return True
    for p in range(ws.n_pass):
        if iono_scale_pinned(ws, p):
            continue
        k = 3 + 2 * ws.n_pass + p
        margin = PRIOR_Z * math.sqrt(max(ws.cov[k, k], 0.0))
        if ws.x[k] + margin < IONO_SCALE_MIN or ws.x[k] - margin > IONO_SCALE_MAX:
            return False
    return True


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
