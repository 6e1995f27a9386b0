"""The SSP solver kernels: measurement buffer, normal equations, Cholesky, Gauss-Newton and
Levenberg-Marquardt, covariance and cold start.

Every function takes the workspace record ``ws`` (workspace.py) and the settings record ``st``
(settings.py), returns an integer status (status.py) and never allocates or raises (the kernels
use numba's "numpy" error model: a division by zero gives inf or nan, as in C, never an exception). State layout
(sizes.py): x[0:3] receiver ECEF position [m], then per pass p: x[3 + 2p] clock bias [m] and
x[4 + 2p] clock drift [m/s]. Only the leading ``ws.n_state`` entries are active.

Normal equations are accumulated row by row: a row touches five state entries (position, its
pass's bias and drift), so no Jacobian is stored and memory is O(N_STATE^2).
"""

import math

import numba

from . import status as st_codes
from .constants import C_MPS, WGS84_A_M, WGS84_E2
from .geometry import enu_basis, geodetic_from_ecef
from .models import (
    chip_rate_for,
    dll_sigma_m,
    fll_sigma_mps,
    predict,
    tropo_delay_and_rate,
    tropo_zenith_m,
)
from .settings import BOUNDS, SHORT_PASS_PIN_DRIFT, SOLVER_GN, WEIGHT_CN0

# Accumulation modes
ACC_COST = 0        # residuals and cost only
ACC_UNWEIGHTED = 1  # J^T J, J^T r (Gauss-Newton)
ACC_WEIGHTED = 2    # J^T W J, J^T W r (Levenberg-Marquardt, covariance)
ACC_SANDWICH = 3    # J^T J, J^T r and J^T Sigma J (Gauss-Newton covariance)

EARTH_RADIUS_M = 6371.0e3   # mean radius, for cold-start candidates only
COST_REL_EPS = 1e-12        # LM: a predicted gain below this fraction of the cost is rounding
CHI2_Z = 3.0902           # one-sided normal quantile of the 1e-3 false-alarm probability
K_MD = 5.33               # horizontal error bound multiplier (missed detection 1e-7, Gaussian)
WEAK_AXIS_RATIO = 20.0    # sigma_major / sigma_minor above this: the formal sigma is unreliable
FLAG_CHI2_FAILED = 1
FLAG_WEAK_GEOMETRY = 2
REINCLUDE_FRACTION = 0.8    # fault exclusion: an excluded observation returns below 0.8 x threshold
SCAN_LINES = 1                            # parallel scan lines along track (odd; 3 measured no better
                                          # once the scan points sit on the ellipsoid)
SCAN_LINE_RAD = 0.15 * math.pi / 180.0    # ~17 km apart on the ground (2-3 s of flight)
SCAN_HORIZON_MARGIN_RAD = 0.5 * math.pi / 180.0   # a negative mask, refraction, the ellipsoid
SCAN_STEPS = 110                          # per side, out to the satellite's horizon: steps of 0.2 deg
                                          # (~22 km) at Pulsar-0's 520 km, 0.3 deg at the FOC's 1200 km
SAT_RADIUS_MIN_M = 6.2e6    # a satellite position below this is impossible input
SAT_RADIUS_MAX_M = 1.0e8
SAT_SPEED_MAX_MPS = 2.0e4
CN0_MAX_DBHZ = 80.0
SV_MAX = 65535              # satellite ids fit the CAN SV field (16 bits)
PASS_MIN_EXTRA_OBS = 3      # a pass must carry this many observations beyond its own clock unknowns:
                            # as many as the position has, so that it says something about the position
                            # and cannot fit itself exactly (one row in a pass of its own fits exactly
                            # whatever the position, and freed the rest to move 433 km in a test); and
                            # a one-satellite pass must span settings.pass_min_span_s


# ---------------------------------------------------------------------------------------------
# measurement buffer


@numba.njit(cache=True, error_model="numpy")
def buffer_reset(ws):
    """Empty the measurement buffer and the pass table."""
    ws.n_meas = 0
    ws.n_pass = 0
    for p in range(ws.pass_t0_s.shape[0]):
        ws.pass_t0_s[p] = 0.0
        ws.pass_n_pr[p] = 0
        ws.pass_n_rr[p] = 0
        ws.pass_scale_pr[p] = 1.0
        ws.pass_scale_rr[p] = 1.0
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def _finite(v):
    return not (math.isnan(v) or math.isinf(v))


@numba.njit(cache=True, error_model="numpy")
def buffer_push(ws, st, t_s, sv, pass_idx, sx, sy, sz, vx, vy, vz,
                pr_m, has_pr, dopp_hz, has_dopp, cn0_dbhz, has_cn0, freq_hz):
    """Append one measurement row; returns 0 or an input-error status (row not stored). The
    carrier must lie in the settings' band [freq_min_hz, freq_max_hz]: a wrong frequency scales the
    range-rate (-c / f * Doppler) and would pass as a measurement of something else."""
    n = ws.n_meas
    if n >= ws.meas_t_s.shape[0]:
        return st_codes.BUFFER_FULL
    if pass_idx < 0 or pass_idx >= ws.pass_t0_s.shape[0]:
        return st_codes.PASS_OUT_OF_RANGE
    if not (has_pr or has_dopp):
        return st_codes.INVALID_INPUT
    if not (_finite(t_s) and _finite(sx) and _finite(sy) and _finite(sz)
            and _finite(vx) and _finite(vy) and _finite(vz) and _finite(freq_hz)):
        return st_codes.INVALID_INPUT
    if (has_pr and not _finite(pr_m)) or (has_dopp and not _finite(dopp_hz)):
        return st_codes.INVALID_INPUT
    if has_cn0 and not (_finite(cn0_dbhz) and 0.0 <= cn0_dbhz <= CN0_MAX_DBHZ):
        return st_codes.INVALID_INPUT
    r_sat = math.sqrt(sx * sx + sy * sy + sz * sz)
    v_sat = math.sqrt(vx * vx + vy * vy + vz * vz)
    if r_sat < SAT_RADIUS_MIN_M or r_sat > SAT_RADIUS_MAX_M or v_sat > SAT_SPEED_MAX_MPS:
        return st_codes.INVALID_INPUT
    if not (st.freq_min_hz <= freq_hz <= st.freq_max_hz) or (has_pr and pr_m <= 0.0):
        return st_codes.INVALID_INPUT
    if sv < 0 or sv > SV_MAX:
        return st_codes.INVALID_INPUT
    if n > 0 and t_s < ws.meas_t_s[n - 1]:
        return st_codes.TIME_NOT_MONOTONIC
    # rows of one epoch are adjacent (time order): one satellite measured twice at once is a
    # repeat (a re-sent stream), and would count its information twice
    j = n - 1
    while j >= 0 and ws.meas_t_s[j] == t_s:
        if ws.meas_sv[j] == sv:
            return st_codes.DUPLICATE_ROW
        j -= 1
    if ws.pass_n_pr[pass_idx] + ws.pass_n_rr[pass_idx] == 0:
        ws.pass_t0_s[pass_idx] = t_s
    ws.meas_t_s[n] = t_s
    ws.meas_sv[n] = sv
    ws.meas_pass[n] = pass_idx
    ws.meas_sat_pos_m[n, 0] = sx
    ws.meas_sat_pos_m[n, 1] = sy
    ws.meas_sat_pos_m[n, 2] = sz
    ws.meas_sat_vel_mps[n, 0] = vx
    ws.meas_sat_vel_mps[n, 1] = vy
    ws.meas_sat_vel_mps[n, 2] = vz
    ws.meas_pr_m[n] = pr_m if has_pr else 0.0
    ws.meas_dopp_hz[n] = dopp_hz if has_dopp else 0.0
    ws.meas_cn0_dbhz[n] = cn0_dbhz if has_cn0 else 0.0
    ws.meas_freq_hz[n] = freq_hz
    ws.meas_has_pr[n] = 1 if has_pr else 0
    ws.meas_has_dopp[n] = 1 if has_dopp else 0
    ws.meas_has_cn0[n] = 1 if has_cn0 else 0
    ws.meas_excl_pr[n] = 0
    ws.meas_excl_rr[n] = 0
    if has_pr:
        ws.pass_n_pr[pass_idx] += 1
    if has_dopp:
        ws.pass_n_rr[pass_idx] += 1
    if pass_idx + 1 > ws.n_pass:
        ws.n_pass = pass_idx + 1
    ws.n_meas = n + 1
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def buffer_push_rows(ws, st, t_s, sv, pass_idx, sat_pos_m, sat_vel_mps, pr_m, dopp_hz, cn0_dbhz, freq_hz):
    """Append rows in order, NaN marking a missing observable (``buffer_push`` row by row, for a
    host that holds whole arrays); returns (-1, 0) when every row was stored, else the index of the
    first refused row and its status (the rows before it stay stored)."""
    for i in range(t_s.shape[0]):
        has_pr, has_dopp, has_cn0 = not math.isnan(pr_m[i]), not math.isnan(dopp_hz[i]), not math.isnan(cn0_dbhz[i])
        code = buffer_push(ws, st, t_s[i], sv[i], pass_idx[i], sat_pos_m[i, 0], sat_pos_m[i, 1], sat_pos_m[i, 2],
                           sat_vel_mps[i, 0], sat_vel_mps[i, 1], sat_vel_mps[i, 2],
                           pr_m[i] if has_pr else 0.0, has_pr, dopp_hz[i] if has_dopp else 0.0, has_dopp,
                           cn0_dbhz[i] if has_cn0 else 0.0, has_cn0, freq_hz[i])
        if code != 0:
            return i, code
    return -1, 0


# ---------------------------------------------------------------------------------------------
# settings and preparation


@numba.njit(cache=True, error_model="numpy")
def _in(v, bounds):
    """low <= v <= high (False for NaN)."""
    return bounds[0] <= v <= bounds[1]


@numba.njit(cache=True, error_model="numpy")
def settings_check(st, max_iter_slots):
    """Every field of the settings record inside settings.RANGES (read from settings.BOUNDS, so
    the ranges are written once; a test sets each field out of range in turn), and the ordered
    pairs in order. A record built by hand or received over CAN gets the same check."""
    b = BOUNDS
    ok = (_in(st.solver, b.solver) and _in(st.max_iter, b.max_iter) and st.max_iter <= max_iter_slots
          and _in(st.use_tropo, b.use_tropo) and _in(st.weight_mode, b.weight_mode)
          and _in(st.step_tol_m, b.step_tol_m) and _in(st.sigma_pr_m, b.sigma_pr_m)
          and _in(st.sigma_rr_mps, b.sigma_rr_mps) and _in(st.lm_mu_init, b.lm_mu_init)
          and _in(st.lm_mu_max, b.lm_mu_max) and _in(st.pivot_rel_tol, b.pivot_rel_tol)
          and _in(st.max_radius_m, b.max_radius_m) and _in(st.dll_bw_hz, b.dll_bw_hz)
          and _in(st.dll_spacing_chip, b.dll_spacing_chip) and _in(st.t_coh_s, b.t_coh_s)
          and _in(st.fll_bw_hz, b.fll_bw_hz) and _in(st.ambiguity_dchi2, b.ambiguity_dchi2)
          and _in(st.ambiguity_min_sep_m, b.ambiguity_min_sep_m) and _in(st.fde, b.fde)
          and _in(st.fde_k, b.fde_k) and _in(st.fde_max_rounds, b.fde_max_rounds)
          and _in(st.fde_max_fraction, b.fde_max_fraction) and _in(st.reweight, b.reweight)
          and _in(st.reweight_ratio, b.reweight_ratio) and _in(st.use_height_aid, b.use_height_aid)
          and _in(st.height_aid_m, b.height_aid_m) and _in(st.height_aid_sigma_m, b.height_aid_sigma_m)
          and _in(st.freq_min_hz, b.freq_min_hz) and _in(st.freq_max_hz, b.freq_max_hz)
          and _in(st.pass_min_span_s, b.pass_min_span_s) and _in(st.short_pass, b.short_pass)
          and _in(st.height_min_m, b.height_min_m) and _in(st.height_max_m, b.height_max_m)
          and _in(st.init_fallback, b.init_fallback)
          and st.freq_min_hz < st.freq_max_hz and st.height_min_m < st.height_max_m)
    return st_codes.CONVERGED if ok else st_codes.INVALID_SETTINGS


@numba.njit(cache=True, error_model="numpy")
def prepare(ws, st):
    """Sigmas per row, the pass table's pinned flags, the active state size; checks counts: too
    few observations for the unknowns, and the pass rule (PASS_UNDETERMINED, or with short_pass = 1
    the pass's drift pinned; see PASS_MIN_EXTRA_OBS)."""
    s = settings_check(st, ws.iter_cost.shape[0])
    if s != st_codes.CONVERGED:
        return s
    n_obs = 0
    for i in range(ws.n_meas):
        if st.weight_mode == WEIGHT_CN0 and ws.meas_has_cn0[i]:
            f = ws.meas_freq_hz[i]
            ws.meas_sigma_pr_m[i] = dll_sigma_m(ws.meas_cn0_dbhz[i], chip_rate_for(f), st.dll_bw_hz,
                                                st.dll_spacing_chip, st.t_coh_s)
            ws.meas_sigma_rr_mps[i] = fll_sigma_mps(ws.meas_cn0_dbhz[i], f, st.fll_bw_hz, st.t_coh_s)
        else:
            ws.meas_sigma_pr_m[i] = st.sigma_pr_m
            ws.meas_sigma_rr_mps[i] = st.sigma_rr_mps
        ws.meas_sigma_pr_m[i] *= ws.pass_scale_pr[ws.meas_pass[i]]
        ws.meas_sigma_rr_mps[i] *= ws.pass_scale_rr[ws.meas_pass[i]]
        n_obs += ws.meas_has_pr[i] * (1 - ws.meas_excl_pr[i]) + ws.meas_has_dopp[i] * (1 - ws.meas_excl_rr[i])
    ws.n_state = 3 + 2 * ws.n_pass
    n_unknown = 3
    undetermined = False
    for p in range(ws.n_pass):
        n_p = ws.pass_n_pr[p] + ws.pass_n_rr[p]
        ws.pass_bias_pinned[p] = 1 if ws.pass_n_pr[p] == 0 else 0
        ws.pass_drift_pinned[p] = 1 if n_p == 0 else 0
        clock_unknowns = 2 - ws.pass_bias_pinned[p] - ws.pass_drift_pinned[p]
        if n_p > 0 and (n_p < clock_unknowns + PASS_MIN_EXTRA_OBS
                        or _single_satellite_span(ws, p) < st.pass_min_span_s):
            if st.short_pass == SHORT_PASS_PIN_DRIFT:
                ws.pass_drift_pinned[p] = 1
                clock_unknowns -= 1
            else:
                undetermined = True
        n_unknown += clock_unknowns
    n_obs += 1 if st.use_height_aid else 0
    ws.dof = n_obs - n_unknown
    if ws.n_meas == 0 or n_obs < n_unknown:
        return st_codes.TOO_FEW_MEASUREMENTS
    if undetermined:
        return st_codes.PASS_UNDETERMINED
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def _single_satellite_span(ws, p):
    """Seconds from the first to the last row of pass p when one satellite made all its rows; inf
    when several did (satellites seen at one epoch separate the clock from the position, as every
    GNSS fix does; one satellite needs time: its geometry changes only as it moves)."""
    t_last = ws.pass_t0_s[p]
    sv = -1
    for i in range(ws.n_meas):
        if ws.meas_pass[i] == p:
            if sv >= 0 and ws.meas_sv[i] != sv:
                return math.inf
            sv = ws.meas_sv[i]
            t_last = ws.meas_t_s[i]
    return t_last - ws.pass_t0_s[p]


# ---------------------------------------------------------------------------------------------
# residuals and normal equations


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
    """Residuals at state x into ws.meas_res_*, and (by mode) the normal equations.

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
    pos, vel = ws.meas_sat_pos_m, ws.meas_sat_vel_mps
    t_s, t0_s, pass_of = ws.meas_t_s, ws.pass_t0_s, ws.meas_pass
    has_pr, has_dopp = ws.meas_has_pr, ws.meas_has_dopp
    pr_m, dopp_hz, freq_hz = ws.meas_pr_m, ws.meas_dopp_hz, ws.meas_freq_hz
    sig_pr, sig_rr = ws.meas_sigma_pr_m, ws.meas_sigma_rr_mps
    res_pr, res_rr = ws.meas_res_pr_m, ws.meas_res_rr_mps
    excl_pr, excl_rr = ws.meas_excl_pr, ws.meas_excl_rr
    for i in range(ws.n_meas):
        p = pass_of[i]
        bi = 3 + 2 * p
        dt = t_s[i] - t0_s[p]
        rho, rr, grx, gry, grz, hx, hy, hz, ux, uy, uz, vrx, vry, vrz = predict(
            pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2], rx, ry, rz)
        trop, trop_rate = 0.0, 0.0
        if zenith > 0.0:
            trop, trop_rate, tgx, tgy, tgz, thx, thy, thz = tropo_delay_and_rate(
                zenith, dzen_dh, upx, upy, upz, ux, uy, uz, vrx, vry, vrz, rho, r_norm)
            grx, gry, grz = grx + tgx, gry + tgy, grz + tgz
            hx, hy, hz = hx + thx, hy + thy, hz + thz
        # excluded observations keep their residual (for the report) and contribute nothing
        if has_pr[i]:
            res = pr_m[i] - (rho + trop + x[bi] + x[bi + 1] * dt)
            res_pr[i] = res
        if has_pr[i] and not excl_pr[i]:
            sig = sig_pr[i]
            chi2 += (res / sig) ** 2
            cost_unw += res * res
            if build:
                w = 1.0 if mode != ACC_WEIGHTED else 1.0 / (sig * sig)
                _add_row(nmat, rhs, aux, bi, grx, gry, grz, 1.0, dt, w, res, sig * sig, with_aux)
        if has_dopp[i]:
            obs = -C_MPS / freq_hz[i] * dopp_hz[i]
            res = obs - (rr + trop_rate + x[bi + 1])
            res_rr[i] = res
        if has_dopp[i] and not excl_rr[i]:
            sig = sig_rr[i]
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


# ---------------------------------------------------------------------------------------------
# linear algebra (fixed size, pivot-checked)


@numba.njit(cache=True, error_model="numpy")
def cholesky(a, lower, n, pivot_rel_tol):
    """Lower Cholesky factor of the leading n x n block of a into ``lower``.

    Returns SINGULAR when a pivot falls below pivot_rel_tol times its original diagonal (or the
    diagonal is not positive), instead of dividing by ~0.
    """
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= lower[j, k] * lower[j, k]
        if not (a[j, j] > 0.0) or not (d > pivot_rel_tol * a[j, j]):
            return st_codes.SINGULAR
        ljj = math.sqrt(d)
        lower[j, j] = ljj
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= lower[i, k] * lower[j, k]
            lower[i, j] = s / ljj
        for i in range(j):
            lower[i, j] = 0.0
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def cholesky_solve(lower, b, out, n):
    """Solve L L^T out = b (leading n entries); out may alias b."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= lower[i, k] * out[k]
        out[i] = s / lower[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= lower[k, i] * out[k]
        out[i] = s / lower[i, i]


@numba.njit(cache=True, error_model="numpy")
def cholesky_inverse(lower, inv, col, n):
    """inv = (L L^T)^-1, one unit column at a time through the scratch vector col."""
    for j in range(n):
        for i in range(n):
            col[i] = 1.0 if i == j else 0.0
        cholesky_solve(lower, col, col, n)
        for i in range(n):
            inv[i, j] = col[i]


# ---------------------------------------------------------------------------------------------
# iteration


@numba.njit(cache=True, error_model="numpy")
def init_clocks(ws, st):
    """Clock states from the data at the current position: drift = mean range-rate residual,
    bias = mean pseudorange residual after the drift, per pass. Linear, so one pass over the data
    spares the estimator iterations (and LM damping) on states it could solve exactly."""
    for p in range(ws.n_pass):
        ws.x[3 + 2 * p] = 0.0
        ws.x[4 + 2 * p] = 0.0
    accumulate(ws, st, ws.x, ACC_COST, ws.normal, ws.rhs, ws.normal_aux)
    for p in range(ws.n_pass):
        s_rr = 0.0
        for i in range(ws.n_meas):
            if ws.meas_pass[i] == p and ws.meas_has_dopp[i]:
                s_rr += ws.meas_res_rr_mps[i]
        drift = s_rr / ws.pass_n_rr[p] if ws.pass_n_rr[p] > 0 and not ws.pass_drift_pinned[p] else 0.0
        s_pr = 0.0
        for i in range(ws.n_meas):
            if ws.meas_pass[i] == p and ws.meas_has_pr[i]:
                s_pr += ws.meas_res_pr_m[i] - drift * (ws.meas_t_s[i] - ws.pass_t0_s[p])
        ws.x[3 + 2 * p] = s_pr / ws.pass_n_pr[p] if ws.pass_n_pr[p] > 0 else 0.0
        ws.x[4 + 2 * p] = drift


@numba.njit(cache=True, error_model="numpy")
def _step_size(ws, dx):
    """Largest step component, position and bias in m, drift in m/s (times 1 s)."""
    m = 0.0
    for a in range(ws.n_state):
        m = max(m, abs(dx[a]))
    return m


@numba.njit(cache=True, error_model="numpy")
def _radius(x):
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


@numba.njit(cache=True, error_model="numpy")
def _record(ws, k, cost, step, mu, accepted):
    ws.record_len = k + 1
    ws.iter_cost[k] = cost
    ws.iter_step_norm[k] = step
    ws.iter_mu[k] = mu
    ws.iter_accepted[k] = 1 if accepted else 0


@numba.njit(cache=True, error_model="numpy")
def _gauss_newton(ws, st):
    """Unweighted Gauss-Newton (paper eq. 9): x += (J^T J)^-1 J^T r until the step is small."""
    ns = ws.n_state
    for k in range(st.max_iter):
        chi2, cost = accumulate(ws, st, ws.x, ACC_UNWEIGHTED, ws.normal, ws.rhs, ws.normal_aux)
        if not _finite(cost):
            ws.iterations = k
            return st_codes.DIVERGED
        s = cholesky(ws.normal, ws.chol, ns, st.pivot_rel_tol)
        if s != st_codes.CONVERGED:
            ws.iterations = k
            return s
        cholesky_solve(ws.chol, ws.rhs, ws.dx, ns)
        step = _step_size(ws, ws.dx)
        for a in range(ns):
            ws.x[a] += ws.dx[a]
        _record(ws, k, cost, step, 0.0, True)
        ws.iterations = k + 1
        if not (_finite(step) and _radius(ws.x) < st.max_radius_m):
            return st_codes.DIVERGED
        if step < st.step_tol_m:
            return st_codes.CONVERGED
    return st_codes.ITERATION_CAP


@numba.njit(cache=True, error_model="numpy")
def _levenberg_marquardt(ws, st):
    """Weighted LM (paper eq. 10) with Marquardt's diagonal scaling, (N + mu diag(N)) h = g, and
    Nielsen's gain-ratio damping update: a rejected step multiplies mu by nu (doubling nu), an
    accepted one scales it by max(1/3, 1 - (2 rho - 1)^3)."""
    ns = ws.n_state
    chi2, cost = accumulate(ws, st, ws.x, ACC_WEIGHTED, ws.normal, ws.rhs, ws.normal_aux)
    if not _finite(cost):
        ws.iterations = 0
        return st_codes.DIVERGED
    mu = st.lm_mu_init
    nu = 2.0
    for k in range(st.max_iter):
        # damped matrix N + mu diag(N) in normal_trial (free until the trial point is evaluated)
        for a in range(ns):
            ws.diag_scale[a] = ws.normal[a, a]
            for c in range(ns):
                ws.normal_trial[a, c] = ws.normal[a, c]
            ws.normal_trial[a, a] += mu * ws.diag_scale[a]
        s = cholesky(ws.normal_trial, ws.chol, ns, st.pivot_rel_tol)
        if s != st_codes.CONVERGED:
            ws.iterations = k
            return s
        cholesky_solve(ws.chol, ws.rhs, ws.dx, ns)
        step = _step_size(ws, ws.dx)
        if not _finite(step):
            ws.iterations = k
            return st_codes.DIVERGED
        if step < st.step_tol_m:
            for a in range(ns):
                ws.x[a] += ws.dx[a]
            _record(ws, k, cost, step, mu, True)
            ws.iterations = k + 1
            return st_codes.CONVERGED
        # predicted reduction of the linear model: 0.5 h^T (mu D h + g)
        pred = 0.0
        for a in range(ns):
            pred += ws.dx[a] * (mu * ws.diag_scale[a] * ws.dx[a] + ws.rhs[a])
        pred *= 0.5
        if pred <= COST_REL_EPS * cost:
            # the model promises less than the cost's own rounding: a trial could not be judged
            for a in range(ns):
                ws.x[a] += ws.dx[a]
            _record(ws, k, cost, step, mu, True)
            ws.iterations = k + 1
            return st_codes.CONVERGED
        for a in range(ns):
            ws.x_trial[a] = ws.x[a] + ws.dx[a]
        if _radius(ws.x_trial) > st.max_radius_m:
            trial_cost = math.inf
        else:
            trial_chi2, trial_cost = accumulate(ws, st, ws.x_trial, ACC_WEIGHTED, ws.normal_trial,
                                                ws.rhs_trial, ws.normal_aux)
        gain = (cost - trial_cost) / pred if pred > 0.0 else -1.0
        accepted = _finite(trial_cost) and gain > 0.0
        _record(ws, k, cost, step, mu, accepted)
        ws.iterations = k + 1
        if accepted:
            for a in range(ns):
                ws.x[a] = ws.x_trial[a]
                ws.rhs[a] = ws.rhs_trial[a]
                for c in range(ns):
                    ws.normal[a, c] = ws.normal_trial[a, c]
            cost = trial_cost
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
        else:
            mu *= nu
            nu *= 2.0
            if mu > st.lm_mu_max:
                return st_codes.DAMPING_LIMIT
    return st_codes.ITERATION_CAP


@numba.njit(cache=True, error_model="numpy")
def _covariance(ws, st):
    """Formal covariance at ws.x into ws.cov, residual statistics, horizontal/vertical sigma.

    LM (weighted): (J^T W J)^-1. GN (unweighted): the sandwich (J^T J)^-1 J^T Sigma J (J^T J)^-1,
    which is the true covariance of an unweighted estimate. Pinned states get zero rows.
    """
    ns = ws.n_state
    if st.solver == SOLVER_GN:
        chi2, cost = accumulate(ws, st, ws.x, ACC_SANDWICH, ws.normal, ws.rhs, ws.normal_aux)
    else:
        chi2, cost = accumulate(ws, st, ws.x, ACC_WEIGHTED, ws.normal, ws.rhs, ws.normal_aux)
    ws.chi2 = chi2
    ws.cost = cost
    s = cholesky(ws.normal, ws.chol, ns, st.pivot_rel_tol)
    if s != st_codes.CONVERGED:
        return s
    cholesky_inverse(ws.chol, ws.cov, ws.dx, ns)
    if st.solver == SOLVER_GN:
        # normal <- aux * inv ; chol <- inv * normal ; cov <- chol
        for a in range(ns):
            for c in range(ns):
                acc = 0.0
                for k in range(ns):
                    acc += ws.normal_aux[a, k] * ws.cov[k, c]
                ws.normal[a, c] = acc
        for a in range(ns):
            for c in range(ns):
                acc = 0.0
                for k in range(ns):
                    acc += ws.cov[a, k] * ws.normal[k, c]
                ws.chol[a, c] = acc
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
        if ws.meas_has_pr[i] and not ws.meas_excl_pr[i]:
            spr += ws.meas_res_pr_m[i] ** 2
            npr += 1
        if ws.meas_has_dopp[i] and not ws.meas_excl_rr[i]:
            srr += ws.meas_res_rr_mps[i] ** 2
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


@numba.njit(cache=True, error_model="numpy")
def _select(a, n, k):
    """k-th smallest of a[0:n], in place (Hoare's selection; O(n) on average, no allocation)."""
    lo, hi = 0, n - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return a[k]
    return a[k]


@numba.njit(cache=True, error_model="numpy")
def _robust_scale(ws, use_pr, pass_idx=-1):
    """1.4826 * median |res / sigma| over the included observations of one type (>= 1), of one
    pass or (pass_idx = -1) of all."""
    m = 0
    for i in range(ws.n_meas):
        if pass_idx >= 0 and ws.meas_pass[i] != pass_idx:
            continue
        if use_pr and ws.meas_has_pr[i] and not ws.meas_excl_pr[i]:
            ws.meas_scratch[m] = abs(ws.meas_res_pr_m[i] / ws.meas_sigma_pr_m[i])
            m += 1
        elif not use_pr and ws.meas_has_dopp[i] and not ws.meas_excl_rr[i]:
            ws.meas_scratch[m] = abs(ws.meas_res_rr_mps[i] / ws.meas_sigma_rr_mps[i])
            m += 1
    if m == 0:
        return 1.0
    return max(1.0, 1.4826 * _select(ws.meas_scratch, m, m // 2))


@numba.njit(cache=True, error_model="numpy")
def _clear_exclusions(ws):
    """No exclusions and unit pass scales: every solve starts from the data as given."""
    for i in range(ws.n_meas):
        ws.meas_excl_pr[i] = 0
        ws.meas_excl_rr[i] = 0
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
    accumulate(ws, st, ws.x, ACC_COST, ws.normal, ws.rhs, ws.normal_aux)
    changed = False
    for p in range(ws.n_pass):
        k_pr = _robust_scale(ws, True, p)
        k_rr = _robust_scale(ws, False, p)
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
def _iterate(ws, st):
    if st.solver == SOLVER_GN:
        return _gauss_newton(ws, st)
    return _levenberg_marquardt(ws, st)


@numba.njit(cache=True, error_model="numpy")
def _review(ws, excl, i, z, thr, limit):
    """Exclude observation i (flag array excl) above thr, re-include it below REINCLUDE_FRACTION
    of thr; returns 1 when its flag changed. Exclusions stop at limit."""
    if excl[i] and z < REINCLUDE_FRACTION * thr:
        excl[i] = 0
        ws.n_excluded -= 1
        return 1
    if not excl[i] and z > thr and ws.n_excluded + 1 <= limit:
        excl[i] = 1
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
        n_obs += ws.meas_has_pr[i] + ws.meas_has_dopp[i]
    total_iter = ws.iterations
    for _round in range(st.fde_max_rounds):
        accumulate(ws, st, ws.x, ACC_COST, ws.normal, ws.rhs, ws.normal_aux)
        thr_pr = st.fde_k * _robust_scale(ws, True)
        thr_rr = st.fde_k * _robust_scale(ws, False)
        # exclusions made while outliers still pulled the estimate are undone once they fit
        # (REINCLUDE_FRACTION of the threshold: a hysteresis, so the rounds settle)
        limit = st.fde_max_fraction * n_obs
        changed = 0
        for i in range(ws.n_meas):
            if ws.meas_has_pr[i]:
                changed += _review(ws, ws.meas_excl_pr, i, abs(ws.meas_res_pr_m[i] / ws.meas_sigma_pr_m[i]),
                                   thr_pr, limit)
            if ws.meas_has_dopp[i]:
                changed += _review(ws, ws.meas_excl_rr, i, abs(ws.meas_res_rr_mps[i] / ws.meas_sigma_rr_mps[i]),
                                   thr_rr, limit)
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


@numba.njit(cache=True, error_model="numpy")
def solve_from(ws, st):
    """Solve from the position in ws.x[0:3] (clocks initialised from the data).

    Returns the status, also stored in ws.status; on status >= 0 ws.x, ws.cov and the outputs
    hold the estimate.
    """
    _clear_exclusions(ws)
    s = prepare(ws, st)
    if s != st_codes.CONVERGED:
        ws.status = s
        ws.iterations = 0
        return s
    for k in range(ws.iter_cost.shape[0]):
        _record(ws, k, 0.0, 0.0, 0.0, False)
    ws.record_len = 0
    for a in range(ws.n_state, ws.x.shape[0]):
        ws.x[a] = 0.0
    init_clocks(ws, st)
    s = _iterate(ws, st)
    if s >= 0 and st.reweight:
        s = _reweight_passes(ws, st, s)
    if s >= 0 and st.fde:
        s = _fault_exclusion(ws, st, s)
    if s >= 0:
        c = _covariance(ws, st)
        if c != st_codes.CONVERGED:
            s = c
    if s >= 0 and not _plausible(ws, st):
        s = st_codes.DIVERGED
    ws.status = s
    return s


@numba.njit(cache=True, error_model="numpy")
def _plausible(ws, st):
    """The estimate is somewhere a receiver can be: its height in [height_min_m, height_max_m]."""
    _lat, _lon, h = geodetic_from_ecef(ws.x[0], ws.x[1], ws.x[2])
    return st.height_min_m <= h <= st.height_max_m


@numba.njit(cache=True, error_model="numpy")
def _passes_test(ws):
    return (ws.integrity_flags & FLAG_CHI2_FAILED) == 0


@numba.njit(cache=True, error_model="numpy")
def solve_init(ws, st):
    """Solve from the given start in ws.x[0:3]. When that iteration fails (SINGULAR, DIVERGED) or
    its fit fails the chi-square test, and st.init_fallback is set, run the cold start as well and
    keep its fit when the start had none, or when the cold fit is a distinct one (farther than
    max(5 sigma_h, ambiguity_min_sep_m)) with a lower chi-square: then ws.init_rejected = 1.
    Otherwise the start's own fit is solved again and kept (a failed test on it then stands in its
    flags). Bounded: at most two solves from the start and one cold start."""
    x0, y0, z0 = ws.x[0], ws.x[1], ws.x[2]
    ws.init_rejected = 0
    ws.n_candidates = 0
    s = solve_from(ws, st)
    ws.total_iterations = ws.iterations
    # another start helps only an iteration that went wrong, not input the cold start would refuse too
    start_failed = s == st_codes.SINGULAR or s == st_codes.DIVERGED
    if not st.init_fallback or (s >= 0 and _passes_test(ws)) or (s < 0 and not start_failed):
        return s
    have_init = s >= 0
    init_chi2 = ws.chi2
    ix, iy, iz = ws.x[0], ws.x[1], ws.x[2]
    sep = max(5.0 * ws.sigma_h_m, st.ambiguity_min_sep_m)
    used = ws.iterations
    sc = solve_cold(ws, st)
    used += ws.total_iterations
    if sc >= 0 or not have_init:
        d = math.sqrt((ws.x[0] - ix) ** 2 + (ws.x[1] - iy) ** 2 + (ws.x[2] - iz) ** 2)
        if not have_init or (d > sep and ws.chi2 < init_chi2):
            ws.init_rejected = 1
            ws.total_iterations = used
            return sc
    ws.x[0], ws.x[1], ws.x[2] = x0, y0, z0
    s = solve_from(ws, st)
    ws.n_candidates = 0
    ws.total_iterations = used + ws.iterations
    return s


# ---------------------------------------------------------------------------------------------
# cold start


@numba.njit(cache=True, error_model="numpy")
def _ellipsoid_radius(sin_geocentric_lat):
    """WGS-84 radius at a geocentric latitude: a b / sqrt((b cos)^2 + (a sin)^2)."""
    b = WGS84_A_M * math.sqrt(1.0 - WGS84_E2)
    s = sin_geocentric_lat
    c2 = max(1.0 - s * s, 0.0)
    return WGS84_A_M * b / math.sqrt(b * b * c2 + WGS84_A_M * WGS84_A_M * s * s)


@numba.njit(cache=True, error_model="numpy")
def _add_candidate(ws, n, px, py, pz):
    if n < ws.cand_pos_m.shape[0]:
        ws.cand_pos_m[n, 0] = px
        ws.cand_pos_m[n, 1] = py
        ws.cand_pos_m[n, 2] = pz
        return n + 1
    return n


@numba.njit(cache=True, error_model="numpy")
def _sv_seen_before(ws, i):
    for j in range(i):
        if ws.meas_sv[j] == ws.meas_sv[i]:
            return True
    return False


@numba.njit(cache=True, error_model="numpy")
def _longest_doppler_pass(ws, sv):
    """The pass (clock segment) in which satellite ``sv`` has the most Doppler rows: its fly-by
    geometry is read there. Passes have their own clock drift, and a short pass near the horizon
    has a flat, misleading range-rate curve; mixing passes found the wrong closest approach."""
    best_p, best_count = 0, -1
    for p in range(ws.n_pass):
        count = 0
        for j in range(ws.n_meas):
            if ws.meas_sv[j] == sv and ws.meas_pass[j] == p and ws.meas_has_dopp[j]:
                count += 1
        if count > best_count:
            best_p, best_count = p, count
    return best_p


@numba.njit(cache=True, error_model="numpy")
def cold_start_candidates(ws, st):
    """Fill ws.cand_pos_m with start positions that need no prior; returns how many.

    1. Pseudoranges from 4 or more satellites: the Earth's centre (the classic GNSS start).
    2. For each satellite with Doppler (in order of appearance), the closest-approach geometry of
       a straight fly-by, read off its longest pass: the row with the smallest |range-rate| and the local slope of
       the range-rate curve there: rho_dot = v sin(a), slope = v^2 cos(a)^2 / rho, so closest
       approach comes (rho sin(a) / v) later, and the sub-satellite point then follows. Along the
       cross-track great circle through it, on the WGS-84 ellipsoid, chi-square (clocks fitted at
       each point by init_clocks) is scanned on each side out to the satellite's horizon (its
       central angle plus 0.5 deg: 23 deg at 520 km, 34 deg at 1200 km) in SCAN_STEPS steps; the best
       point of each side is a candidate (a single pass cannot tell the two sides apart by
       geometry alone, and the cross-track distance the Doppler slope implies is too rough near an
       overhead pass). Works without a zero crossing (a < 90 deg). Bounded: 2 * SCAN_LINES *
       SCAN_STEPS cost evaluations per satellite.
    3. Nothing usable: the sub-satellite point of the first row.
    The receiver clock drift shifts the zero crossing by drift / slope (seconds for a TCXO), and
    the fly-by is not straight: candidates are starts, not fixes. Needs prepare() first (sigmas).
    """
    n = 0
    n_sv_pr = 0
    for i in range(ws.n_meas):
        if ws.meas_has_pr[i] and not _sv_seen_before(ws, i):
            n_sv_pr += 1
    if n_sv_pr >= 4:
        n = _add_candidate(ws, n, 0.0, 0.0, 0.0)
    for i in range(ws.n_meas):
        if n + 2 > ws.cand_pos_m.shape[0]:
            break
        if _sv_seen_before(ws, i):
            continue
        sv = ws.meas_sv[i]
        p = _longest_doppler_pass(ws, sv)
        # row of this satellite in that pass with the smallest |range-rate|
        best = -1
        best_rr = math.inf
        for j in range(i, ws.n_meas):
            if ws.meas_sv[j] == sv and ws.meas_pass[j] == p and ws.meas_has_dopp[j]:
                rr = -C_MPS / ws.meas_freq_hz[j] * ws.meas_dopp_hz[j]
                if abs(rr) < best_rr:
                    best_rr = abs(rr)
                    best = j
        if best < 0:
            continue
        prev, nxt = -1, -1
        for j in range(best - 1, -1, -1):
            if (ws.meas_sv[j] == sv and ws.meas_pass[j] == p and ws.meas_has_dopp[j]
                    and ws.meas_t_s[j] < ws.meas_t_s[best]):
                prev = j
                break
        for j in range(best + 1, ws.n_meas):
            if (ws.meas_sv[j] == sv and ws.meas_pass[j] == p and ws.meas_has_dopp[j]
                    and ws.meas_t_s[j] > ws.meas_t_s[best]):
                nxt = j
                break
        a = prev if prev >= 0 else best
        b = nxt if nxt >= 0 else best
        if a == b:
            continue
        rr_a = -C_MPS / ws.meas_freq_hz[a] * ws.meas_dopp_hz[a]
        rr_b = -C_MPS / ws.meas_freq_hz[b] * ws.meas_dopp_hz[b]
        slope = (rr_b - rr_a) / (ws.meas_t_s[b] - ws.meas_t_s[a])
        if not slope > 0.0:
            continue
        vx, vy, vz = ws.meas_sat_vel_mps[best, 0], ws.meas_sat_vel_mps[best, 1], ws.meas_sat_vel_mps[best, 2]
        v = math.sqrt(vx * vx + vy * vy + vz * vz)
        rr = -C_MPS / ws.meas_freq_hz[best] * ws.meas_dopp_hz[best]
        sin_a = max(-0.99, min(0.99, rr / v))
        cos_a = math.sqrt(1.0 - sin_a * sin_a)
        rho = v * v * cos_a * cos_a / slope
        dt_ca = -rho * sin_a / v   # closest approach is this much after the row
        sx = ws.meas_sat_pos_m[best, 0] + vx * dt_ca
        sy = ws.meas_sat_pos_m[best, 1] + vy * dt_ca
        sz = ws.meas_sat_pos_m[best, 2] + vz * dt_ca
        rs = math.sqrt(sx * sx + sy * sy + sz * sz)
        # orbit normal (cross-track direction)
        nx, ny, nz = sy * vz - sz * vy, sz * vx - sx * vz, sx * vy - sy * vx
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn == 0.0:
            continue
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        # scan the cross-track great circle through the closest-approach sub-satellite point; the
        # lowest chi-square on each side of the ground track is a candidate
        # along-track unit vector (in the orbit plane, ahead of the satellite)
        ax_, ay_, az_ = ny * sz / rs - nz * sy / rs, nz * sx / rs - nx * sz / rs, nx * sy / rs - ny * sx / rs
        # the user sees the satellite, so it lies within the horizon's central angle of the track
        step_rad = (math.acos(min(1.0, EARTH_RADIUS_M / rs)) + SCAN_HORIZON_MARGIN_RAD) / SCAN_STEPS
        for side in (1.0, -1.0):
            best_chi2 = math.inf
            best_x, best_y, best_z = 0.0, 0.0, 0.0
            for line in range(SCAN_LINES):
                # parallel lines a few seconds of flight apart: the closest-approach time read off
                # the Doppler is off by drift / slope, and a wrong line can miss the true minimum
                phi = (line - (SCAN_LINES - 1) // 2) * SCAN_LINE_RAD
                cx = math.cos(phi) * sx / rs + math.sin(phi) * ax_
                cy = math.cos(phi) * sy / rs + math.sin(phi) * ay_
                cz = math.cos(phi) * sz / rs + math.sin(phi) * az_
                for j in range(SCAN_STEPS):
                    theta = side * (j + 0.5) * step_rad
                    dx_ = math.cos(theta) * cx + math.sin(theta) * nx
                    dy_ = math.cos(theta) * cy + math.sin(theta) * ny
                    dz_ = math.cos(theta) * cz + math.sin(theta) * nz
                    # on the ellipsoid, not a sphere: 20 km of radius between equator and pole
                    # would otherwise outweigh the cross-track signal being scanned for
                    r_e = _ellipsoid_radius(dz_)
                    ws.x[0], ws.x[1], ws.x[2] = r_e * dx_, r_e * dy_, r_e * dz_
                    init_clocks(ws, st)
                    chi2, _cost = accumulate(ws, st, ws.x, ACC_COST, ws.normal, ws.rhs, ws.normal_aux)
                    if chi2 < best_chi2:
                        best_chi2 = chi2
                        best_x, best_y, best_z = ws.x[0], ws.x[1], ws.x[2]
            n = _add_candidate(ws, n, best_x, best_y, best_z)
    if n == 0 and ws.n_meas > 0:
        sx, sy, sz = ws.meas_sat_pos_m[0, 0], ws.meas_sat_pos_m[0, 1], ws.meas_sat_pos_m[0, 2]
        rs = math.sqrt(sx * sx + sy * sy + sz * sz)
        n = _add_candidate(ws, n, EARTH_RADIUS_M * sx / rs, EARTH_RADIUS_M * sy / rs,
                           EARTH_RADIUS_M * sz / rs)
    return n


@numba.njit(cache=True, error_model="numpy")
def solve_cold(ws, st):
    """Solve without a prior: every cold-start candidate is solved, and the one with the lowest
    chi-square among those that converged (else among those with an estimate) is solved again so
    the workspace holds its full result. Iterations over all candidates are in
    ws.total_iterations; bounded by (MAX_CANDIDATES + 1) * max_iter."""
    _clear_exclusions(ws)
    s = prepare(ws, st)
    if s != st_codes.CONVERGED:
        ws.status = s
        ws.iterations = 0
        ws.total_iterations = 0
        ws.n_candidates = 0
        return s
    nc = cold_start_candidates(ws, st)
    ws.n_candidates = nc
    total = 0
    best = -1
    first_fail = st_codes.SINGULAR
    for c in range(nc):
        ws.x[0] = ws.cand_pos_m[c, 0]
        ws.x[1] = ws.cand_pos_m[c, 1]
        ws.x[2] = ws.cand_pos_m[c, 2]
        s = solve_from(ws, st)
        total += ws.iterations
        ws.cand_status[c] = s
        ws.cand_chi2[c] = ws.chi2 if s >= 0 else math.inf
        for a in range(3):
            ws.cand_final_pos_m[c, a] = ws.x[a]
        if s < 0:
            if c == 0:
                first_fail = s
            continue
        if best < 0:
            best = c
        elif ws.cand_status[c] < ws.cand_status[best] or (
                ws.cand_status[c] == ws.cand_status[best] and ws.cand_chi2[c] < ws.cand_chi2[best]):
            best = c
    if best < 0:
        ws.status = first_fail
        ws.total_iterations = total
        return first_fail
    ws.x[0] = ws.cand_pos_m[best, 0]
    ws.x[1] = ws.cand_pos_m[best, 1]
    ws.x[2] = ws.cand_pos_m[best, 2]
    s = solve_from(ws, st)
    ws.total_iterations = total + ws.iterations
    if s == st_codes.CONVERGED:
        s = _ambiguity(ws, st, best, nc)
        ws.status = s
    return s


@numba.njit(cache=True, error_model="numpy")
def _ambiguity(ws, st, best, nc):
    """AMBIGUOUS when a candidate converged to a distinct fit (farther than max(5 sigma_h, the
    minimum separation)) whose chi-square is within ambiguity_dchi2 of the best's; that fit is
    kept in ws.alt_pos_m / ws.alt_chi2 (alt_chi2 = inf when there is none)."""
    sep = max(5.0 * ws.sigma_h_m, st.ambiguity_min_sep_m)
    alt = -1
    for c in range(nc):
        if c == best or ws.cand_status[c] < 0:
            continue
        d = 0.0
        for a in range(3):
            d += (ws.cand_final_pos_m[c, a] - ws.x[a]) ** 2
        if math.sqrt(d) > sep and (alt < 0 or ws.cand_chi2[c] < ws.cand_chi2[alt]):
            alt = c
    ws.alt_chi2 = math.inf
    if alt < 0:
        return st_codes.CONVERGED
    ws.alt_chi2 = ws.cand_chi2[alt]
    for a in range(3):
        ws.alt_pos_m[a] = ws.cand_final_pos_m[alt, a]
    if ws.cand_chi2[alt] - ws.chi2 < st.ambiguity_dchi2:
        return st_codes.AMBIGUOUS
    return st_codes.CONVERGED
