"""Residuals and normal equations, accumulated row by row.

A row touches five state entries (position, its pass's bias and drift), so no Jacobian is stored
and memory is O(N_STATE^2). The satellite state of each row comes from the ephemeris inside the
model (models.predict), at the row's own transmit time.
"""

import math

import numba
import numpy as np

from ..settings import SOLVER_GN
from ..workspace import EXCL_PR, EXCL_RR, HAS_DOPP, HAS_PR
from .geometry import enu_basis, geodetic_from_ecef
from .models import predict, tropo_delay_and_rate, tropo_zenith_m

# Accumulation modes
ACC_COST = 0        # residuals and cost only
ACC_UNWEIGHTED = 1  # J^T J, J^T r (Gauss-Newton)
ACC_WEIGHTED = 2    # J^T W J, J^T W r (Levenberg-Marquardt, covariance)
ACC_SANDWICH = 3    # J^T J, J^T r and J^T Sigma J (Gauss-Newton covariance)


@numba.njit(cache=True, error_model="numpy")
def _add_row(nmat, rhs, aux, b, h0, h1, h2, h3, h4, w, res, w_aux, with_aux):
    """Upper triangle of nmat += w h h^T, rhs += w h res (and aux += w_aux h h^T) over the row's
    five entries: position (0, 1, 2) and its pass's bias and drift (b, b + 1). The lower triangle
    is filled once per accumulation by _symmetrize."""
    idx = (0, 1, 2, b, b + 1)
    h = (h0, h1, h2, h3, h4)
    for a in range(5):
        wa = w * h[a]
        if wa == 0.0:
            continue
        ia = idx[a]
        rhs[ia] += wa * res
        for c in range(a, 5):
            nmat[ia, idx[c]] += wa * h[c]
        if with_aux:
            wx = w_aux * h[a]
            for c in range(a, 5):
                aux[ia, idx[c]] += wx * h[c]


@numba.njit(cache=True, error_model="numpy")
def _symmetrize(mat, n):
    for a in range(n):
        for c in range(a + 1, n):
            mat[c, a] = mat[a, c]


@numba.njit(cache=True, error_model="numpy")
def accumulate(ws, st, x, mode, nmat, rhs, aux):
    """Residuals at state x into ws.meas_res_* (single precision: they are reported and feed the
    robust statistics; the cost is summed from the double-precision values), and (by mode) the
    normal equations.

    Returns (chi2, solver_cost): chi2 = sum((res / sigma)^2); solver_cost is what the estimator
    minimises: 0.5 * sum(res^2) for Gauss-Newton (unweighted), 0.5 * chi2 for LM.
    """
    ns = ws.n_state
    build = mode != ACC_COST
    with_aux = mode == ACC_SANDWICH
    if build:
        for a in range(ns):
            rhs[a] = 0.0
            for c in range(ns):
                nmat[a, c] = 0.0
                if with_aux:
                    aux[a, c] = 0.0
    rx, ry, rz = x[0], x[1], x[2]
    lat, lon, h = geodetic_from_ecef(rx, ry, rz)
    zenith = tropo_zenith_m(lat, h) if st.use_tropo else 0.0
    # d zenith / d h, for the troposphere's share of the pseudorange partials (once per pass over
    # the data; the model is smooth, so a 1 m central difference is exact to ~1e-9 m/m)
    dzen_dh = 0.5 * (tropo_zenith_m(lat, h + 1.0) - tropo_zenith_m(lat, h - 1.0)) if zenith > 0.0 else 0.0
    r_norm = _radius(x)
    b_ = enu_basis(lat, lon)
    upx, upy, upz = b_[6], b_[7], b_[8]
    chi2 = 0.0
    cost_unw = 0.0
    # the record's arrays, taken once (a view per row access would be rebuilt inside the loop)
    coef, seg_t0, seg_t1, seg_of = ws.eph_coef, ws.eph_t0_s, ws.eph_t1_s, ws.meas_seg
    t_s, t0_s, pass_of, flags = ws.meas_t_s, ws.pass_t0_s, ws.meas_pass, ws.meas_flags
    pr_m, rr_mps = ws.meas_pr_m, ws.meas_rr_mps
    sig_pr, sig_rr = ws.meas_sigma_pr_m, ws.meas_sigma_rr_mps
    res_pr, res_rr = ws.meas_res_pr_m, ws.meas_res_rr_mps
    for i in range(ws.n_meas):
        p = pass_of[i]
        bi = 3 + 2 * p
        dt = t_s[i] - t0_s[p]
        f = flags[i]
        g = seg_of[i]
        rho, rr, grx, gry, grz, hx, hy, hz, ux, uy, uz, vrx, vry, vrz = predict(
            coef, g, seg_t0[g], seg_t1[g], t_s[i], rx, ry, rz)
        trop, trop_rate = 0.0, 0.0
        if zenith > 0.0:
            trop, trop_rate, tgx, tgy, tgz, thx, thy, thz = tropo_delay_and_rate(
                zenith, dzen_dh, upx, upy, upz, ux, uy, uz, vrx, vry, vrz, rho, r_norm)
            grx, gry, grz = grx + tgx, gry + tgy, grz + tgz
            hx, hy, hz = hx + thx, hy + thy, hz + thz
        # excluded observations keep their residual (for the report) and contribute nothing
        if f & HAS_PR:
            res = pr_m[i] - (rho + trop + x[bi] + x[bi + 1] * dt)
            res_pr[i] = res
            if not f & EXCL_PR:
                sig = np.float64(sig_pr[i])
                chi2 += (res / sig) ** 2
                cost_unw += res * res
                if build:
                    w = 1.0 if mode != ACC_WEIGHTED else 1.0 / (sig * sig)
                    _add_row(nmat, rhs, aux, bi, grx, gry, grz, 1.0, dt, w, res, sig * sig, with_aux)
        if f & HAS_DOPP:
            res = rr_mps[i] - (rr + trop_rate + x[bi + 1])
            res_rr[i] = res
            if not f & EXCL_RR:
                sig = np.float64(sig_rr[i])
                chi2 += (res / sig) ** 2
                cost_unw += res * res
                if build:
                    w = 1.0 if mode != ACC_WEIGHTED else 1.0 / (sig * sig)
                    _add_row(nmat, rhs, aux, bi, hx, hy, hz, 0.0, 1.0, w, res, sig * sig, with_aux)
    if st.use_height_aid:
        # height pseudo-measurement: d h / d r is the local up vector (position entries only)
        res = st.height_aid_m - h
        sig = st.height_aid_sigma_m
        chi2 += (res / sig) ** 2
        cost_unw += res * res
        if build:
            w = 1.0 if mode != ACC_WEIGHTED else 1.0 / (sig * sig)
            _add_row(nmat, rhs, aux, 3, upx, upy, upz, 0.0, 0.0, w, res, sig * sig, with_aux)
    if build:
        _symmetrize(nmat, ns)
        if with_aux:
            _symmetrize(aux, ns)
        _pin_unobservable(ws, nmat, rhs, aux, with_aux)
    if st.solver == SOLVER_GN:
        return chi2, 0.5 * cost_unw
    return chi2, 0.5 * chi2


@numba.njit(cache=True, error_model="numpy")
def _pin_one(nmat, rhs, aux, k, ns, with_aux):
    for a in range(ns):
        nmat[k, a] = 0.0
        nmat[a, k] = 0.0
        if with_aux:
            aux[k, a] = 0.0
            aux[a, k] = 0.0
    nmat[k, k] = 1.0
    rhs[k] = 0.0


@numba.njit(cache=True, error_model="numpy")
def _pin_unobservable(ws, nmat, rhs, aux, with_aux):
    """A Doppler-only pass has no bias information, an empty pass none at all: hold those states
    (identity rows, zero right-hand side) so the factorisation stays regular and says nothing
    false about them."""
    ns = ws.n_state
    for p in range(ws.n_pass):
        if ws.pass_bias_pinned[p]:
            _pin_one(nmat, rhs, aux, 3 + 2 * p, ns, with_aux)
        if ws.pass_drift_pinned[p]:
            _pin_one(nmat, rhs, aux, 4 + 2 * p, ns, with_aux)


@numba.njit(cache=True, error_model="numpy")
def _radius(x):
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
