"""The receiver clock as a process: generalized least squares along each pass.

Within a pass the receiver clock is the pass's bias and drift states plus the wander of its
oscillator, the two-state random walk (phase e_x [m], frequency e_y [m/s]; white-FM density
q1 = clock_q_white_m2ps, random-walk-FM density q2 = clock_q_rw_m2ps3) from zero at the pass's
first observation: the code sees b + d dt + e_x, the Doppler d + e_y (the frequency at the epoch,
as the emulator's truth clock is sampled). Over a step dt the process moves by
F = [[1, dt], [0, 1]] and gains Q = [[q1 dt + q2 dt^3 / 3, q2 dt^2 / 2], [q2 dt^2 / 2, q2 dt]], so
epochs at any spacing and gaps inside a pass are the same model.

With settings.clock_process the estimator (LM) weighs the rows by (R + C)^-1, C the process's
covariance between them, without forming C: a two-state Kalman filter of the wander, run along
each pass in time order, whitens every column the normal equations need (the partials, the
residual, the consider covariance's directions). An observation's whitened value is its
innovation against the filter's prediction from the pass's earlier observations, nu = a - h z_a,
with variance S = h P h^T + sigma^2; the gains depend on the times and sigmas alone, so one filter
serves every column, each column carrying its own prediction z_a. Then
    N = sum nu_J nu_J^T / S,   J^T W r = sum nu_J nu_r / S,   chi2 = sum nu_r^2 / S,
exactly J^T (R + C)^-1 J and its kin, in O(rows) time and O(passes) memory. With q1 = q2 = 0 the
gains are 0 and the sums are the white weighting's (normal.accumulate then keeps its lane sums).

The rows' residuals (ws.meas_res_*) are then the whitened ones, nu_r sqrt(sigma^2 / S): what the
robust stages read as |res / sigma|, which a wandering clock would otherwise dominate. An
excluded observation gets its innovation too (the filter not updated by it), so that it can be
re-included when it fits.

The chi-square test (settings.consider_iono_shape_rel on, the model ionosphere) whitens the
ionosphere's shape process (consider.py) and the clock's wander together: a five-state filter
(e_x, e_y, the shape's c, delta, delta') run in the covariance's pass at the estimate, its sum
nu^2 / S the rows' share of chi2_test: r^T (R + C + D Q D^T)^-1 r.

Each pass's filter (SWEEP_PER_PASS entries) lives in the block scratch's lanes, which the white
weighting's lane sums use and the process leaves free (sizes.block_scratch_len); the test's filter
lives in ws.cov after the consider covariance's g rows, like the shape filter it replaces there.
"""

import math

import numba

from ..sizes import CLOCK_SWEEP_PER_PASS
from ..workspace import EXCL_PR, EXCL_RR, HAS_DOPP, HAS_PR
from .consider import consider_add_position_block, shape_sigmas, state_entry, test_state_base
from .ionosphere import iono_shape_ref
from .prepare import clock_link, link_steps, pr_variance, rr_variance

# a pass's sweep: P (00, 01, 11), the last time, the started flag, then each column's prediction
# (e_x, e_y): the partials on position (3), bias, drift, the ionosphere (its scale's partial, or its
# consider direction), the residual, and the troposphere's consider direction (last: only the
# covariance's pass whitens it)
P00, P01, P11, T_LAST, STARTED, Z0 = 0, 1, 2, 3, 4, 5
N_COLS = 8
COL_IONO, COL_RES, COL_TROPO = 5, 6, 7
SWEEP_PER_PASS = Z0 + 2 * N_COLS
assert SWEEP_PER_PASS == CLOCK_SWEEP_PER_PASS, "sizes.CLOCK_SWEEP_PER_PASS sizes the block scratch for it"
# the test's five-state filter: z (5), P packed upper (15), its last time, its started flag, the
# pass's sum nu^2 / S
N_TEST = 5
TEST_Z, TEST_P, TEST_T, TEST_STARTED, TEST_SUM = 0, 5, 20, 21, 22
TEST_PER_PASS = 23


@numba.njit(cache=True, error_model="numpy")
def process_on(st):
    """Whether the estimator carries the clock as a process (clock_process and a density > 0)."""
    return st.clock_process == 1 and (st.clock_q_white_m2ps > 0.0 or st.clock_q_rw_m2ps3 > 0.0)


@numba.njit(cache=True, error_model="numpy")
def sweep_begin(ws, base):
    """Every pass's filter unstarted (ws.block_scratch from base), before a pass over the rows."""
    for k in range(base, base + SWEEP_PER_PASS * ws.n_pass):
        ws.block_scratch[k] = 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def _predict(s, tau, q1, q2, ncol):
    """The pass's filter s (its first ncol columns) moved to time tau (started at its first
    observation, P = 0)."""
    if s[STARTED] == 0.0:
        s[STARTED] = 1.0
        s[T_LAST] = tau
        return
    dt = tau - s[T_LAST]
    if dt == 0.0:
        return
    p00, p01, p11 = s[P00], s[P01], s[P11]
    s[P00] = p00 + 2.0 * dt * p01 + dt * dt * p11 + q1 * dt + q2 * dt * dt * dt / 3.0
    s[P01] = p01 + dt * p11 + 0.5 * q2 * dt * dt
    s[P11] = p11 + q2 * dt
    for c in range(ncol):
        s[Z0 + 2 * c] += dt * s[Z0 + 2 * c + 1]
    s[T_LAST] = tau


@numba.njit(cache=True, error_model="numpy", inline="always")
def _whiten(s, col, ncol, is_code, var, used):
    """One observation (code: h = (1, 0), Doppler: (0, 1)) with variance var through the pass's
    filter s: its first ncol columns' values in col become their innovations; returns S. Only a
    used observation updates the filter."""
    if is_code:
        sv = s[P00] + var
        k0, k1, off = s[P00] / sv, s[P01] / sv, 0
    else:
        sv = s[P11] + var
        k0, k1, off = s[P01] / sv, s[P11] / sv, 1
    for c in range(ncol):
        nu = col[c] - s[Z0 + 2 * c + off]
        col[c] = nu
        if used:
            s[Z0 + 2 * c] += k0 * nu
            s[Z0 + 2 * c + 1] += k1 * nu
    if used:
        hp0, hp1 = (s[P00], s[P01]) if is_code else (s[P01], s[P11])
        s[P00] -= k0 * hp0
        s[P01] -= k0 * hp1
        s[P11] -= k1 * hp1
    return sv


@numba.njit(cache=True, error_model="numpy", inline="always")
def _add_whitened(ws, nmat, rhs, col, inv_s, p, b, v, ne, build, c_tropo, c_iono, c_eph):
    """One whitened observation's terms: the normal equations over its ne state entries (upper
    triangle: the entries' indices increase with e), the consider covariance's g rows (the
    troposphere's, pass p's ionosphere's) and the pass's position block."""
    if build:
        for e in range(ne):
            ie = state_entry(e, b, v)
            a = col[e] * inv_s
            rhs[ie] += a * col[COL_RES]
            for f in range(e, ne):
                nmat[ie, state_entry(f, b, v)] += a * col[f]
    if c_tropo:
        t = col[COL_TROPO] * inv_s
        for e in range(ne):
            ws.cov[0, state_entry(e, b, v)] += t * col[e]
    if c_iono:
        d = col[COL_IONO] * inv_s
        for e in range(5):
            ws.cov[1 + p, state_entry(e, b, v)] += d * col[e]
    if c_eph:
        consider_add_position_block(ws, p, col[0] * col[0] * inv_s, col[0] * col[1] * inv_s,
                                    col[0] * col[2] * inv_s, col[1] * col[1] * inv_s, col[1] * col[2] * inv_s,
                                    col[2] * col[2] * inv_s)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sweep_observation(ws, st, nmat, rhs, s, col, ncol, is_code, tau, res, var, used, p, b, v, ne, build, c_tropo,
                       c_iono, c_eph, shape, h2, h3, h4):
    """One observation (its columns in col, its residual res) through the pass's filter s, its terms
    into the sums when used, and into the test's filter (shape; h2-h4 its partials on the shape's
    states). Returns its chi2 term (0 when not used) and its whitened residual."""
    q1, q2 = st.clock_q_white_m2ps, st.clock_q_rw_m2ps3
    _predict(s, tau, q1, q2, ncol)
    sv = _whiten(s, col, ncol, is_code, var, used)
    term = 0.0
    if used:
        term = col[COL_RES] * col[COL_RES] / sv
        _add_whitened(ws, nmat, rhs, col, 1.0 / sv, p, b, v, ne, build, c_tropo, c_iono, c_eph)
        if shape:
            test_observation(ws, st, p, tau, res, var, is_code, h2, h3, h4, term)
    return term, col[COL_RES] * math.sqrt(var / sv)


@numba.njit(cache=True, error_model="numpy")
def clock_sweep(ws, st, nmat, rhs, blk_cols, i0, m, p, b, v, estimate, iono, build, c_tropo, c_iono, c_eph, shape):
    """The block's m rows from i0 (pass p, bias index b, scale index v) through pass p's clock
    filter in time order, code before Doppler at an epoch: their whitened terms into the normal
    equations (build), the consider sums, the rows' whitened residuals, and (shape) the test's
    filter. ``blk_cols`` are normal.py's block columns (rng/res_pr, res_rr, g x3, h x3, trop,
    trop_rate, iono, iono_rate, dt, the weights, a spare one) and where the filters start (its
    lanes), in ws.block_scratch. Returns the block's chi2."""
    blk = ws.block_scratch
    (c_res_pr, c_res_rr, c_gx, c_gy, c_gz, c_hx, c_hy, c_hz, c_trop, c_trop_rate, c_iono_d, c_iono_rate,
     c_dt, c_w_pr, c_w_rr, c_spare, base) = blk_cols
    o = base + p * SWEEP_PER_PASS
    s = blk[o:o + SWEEP_PER_PASS]
    ne = 6 if estimate else 5
    ncol = N_COLS if c_tropo else N_COLS - 1
    ref = iono_shape_ref(st)
    col = blk[c_spare:c_spare + N_COLS]
    chi2 = 0.0
    for j in range(m):
        i = i0 + j
        f = ws.meas_flags[i]
        dt = blk[c_dt + j]
        d, d_rate = (blk[c_iono_d + j], blk[c_iono_rate + j]) if iono else (0.0, 0.0)
        if f & HAS_PR:
            used = f & EXCL_PR == 0
            # a used observation's variance is its weight's inverse (normal._stage_residuals')
            var = 1.0 / blk[c_w_pr + j] if used else pr_variance(ws, st, i)
            res = blk[c_res_pr + j] if used else ws.meas_res_pr_m[i]
            col[0], col[1], col[2], col[3], col[4] = blk[c_gx + j], blk[c_gy + j], blk[c_gz + j], 1.0, dt
            col[COL_IONO], col[COL_RES], col[COL_TROPO] = d, res, blk[c_trop + j]
            term, ws.meas_res_pr_m[i] = _sweep_observation(ws, st, nmat, rhs, s, col, ncol, True, dt, res, var, used,
                                                           p, b, v, ne, build, c_tropo, c_iono, c_eph, shape,
                                                           ref * d, ref * d, 0.0)
            chi2 += term
        if f & HAS_DOPP:
            used = f & EXCL_RR == 0
            var = 1.0 / blk[c_w_rr + j] if used else rr_variance(ws, st, i)
            res = blk[c_res_rr + j] if used else ws.meas_res_rr_mps[i]
            col[0], col[1], col[2], col[3], col[4] = blk[c_hx + j], blk[c_hy + j], blk[c_hz + j], 0.0, 1.0
            col[COL_IONO], col[COL_RES], col[COL_TROPO] = -d_rate, res, blk[c_trop_rate + j]
            term, ws.meas_res_rr_mps[i] = _sweep_observation(ws, st, nmat, rhs, s, col, ncol, False, dt, res, var,
                                                             used, p, b, v, ne, build, c_tropo, c_iono, c_eph, shape,
                                                             -ref * d_rate, -ref * d_rate, -ref * d)
            chi2 += term
    return chi2


# packed index of the upper triangle's (i, j) of a 5 x 5 matrix, either order
PACKED = tuple(tuple(min(i, j) * N_TEST - min(i, j) * (min(i, j) - 1) // 2 + abs(j - i) for j in range(N_TEST))
               for i in range(N_TEST))


@numba.njit(cache=True, error_model="numpy")
def process_link(ws, st, x, build, nmat, rhs, base, estimate):
    """The clock prior with the clock as a process (settings.clock_prior): the same random walk
    continued from each pass's last observation over the gap to the next pass's first. Pass p's
    filter (ws.block_scratch from base, left by the sweep) predicts the wander at its last
    observation T as a linear function of the states, e(delta) = z_r - sum_c z_c delta_c, with
    covariance P_T; over the gap g = t0_{p+1} - t0_p - T it moves by F = [[1, g], [0, 1]] and gains
    Q(g). The pseudo-observations of zero
        b_{p+1} - b_p - d_p tau - (e_x + g e_y)  and  d_{p+1} - d_p - e_y,   tau = t0_{p+1} - t0_p,
    have covariance F P_T F^T + Q(g): the link adds only what the passes' own sweeps have not seen
    (a link from pass start to pass start counted the wander within pass p twice). The bias link
    takes the receiver's clock steps out as the white one does (prepare.link_steps). Passes that
    overlap in time are linked at pass p's last observation (g = 0). Returns the links' chi2; with
    build, their terms over (position, b_p, d_p, b_{p+1}, d_{p+1}, pass p's scale)."""
    chi2 = 0.0
    q1, q2 = st.clock_q_white_m2ps, st.clock_q_rw_m2ps3
    blk = ws.block_scratch
    for p in range(ws.n_pass - 1):
        if not clock_link(ws, st, p):
            continue
        o = base + p * SWEEP_PER_PASS
        tau = ws.pass_t0_s[p + 1] - ws.pass_t0_s[p]
        g = max(tau - blk[o + T_LAST], 0.0)
        a00 = (blk[o + P00] + 2.0 * g * blk[o + P01] + g * g * blk[o + P11] + q1 * g
               + q2 * g * g * g / 3.0)
        a01 = blk[o + P01] + g * blk[o + P11] + 0.5 * q2 * g * g
        a11 = blk[o + P11] + q2 * g
        det = a00 * a11 - a01 * a01
        w11, w12, w22 = a11 / det, -a01 / det, a00 / det
        zr = Z0 + 2 * COL_RES
        ex = blk[o + zr] + g * blk[o + zr + 1]      # the predicted wander at t0_{p+1}, at x
        ey = blk[o + zr + 1]
        i = 3 + 2 * p
        e1 = link_steps(ws, st, p, -(x[i + 2] - x[i] - x[i + 1] * tau - ex))   # observed 0 less predicted
        e2 = -(x[i + 3] - x[i + 1] - ey)
        g1 = w11 * e1 + w12 * e2
        g2 = w12 * e1 + w22 * e2
        chi2 += e1 * g1 + e2 * g2
        if not build:
            continue
        # the predictions' partials: the explicit ones, and -(-z_c) through the wander's estimate
        v = 3 + 2 * ws.n_pass + p
        n_e = 8 if estimate else 7
        idx = (0, 1, 2, i, i + 1, i + 2, i + 3, v)
        cols = (0, 1, 2, 3, 4, -1, -1, COL_IONO)   # pass p's whitened column behind each entry
        h1s = (0.0, 0.0, 0.0, -1.0, -tau, 1.0, 0.0, 0.0)
        h2s = (0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0)
        for r in range(n_e):
            cr = cols[r]
            h1r = h1s[r] + (blk[o + Z0 + 2 * cr] + g * blk[o + Z0 + 2 * cr + 1] if cr >= 0 else 0.0)
            h2r = h2s[r] + (blk[o + Z0 + 2 * cr + 1] if cr >= 0 else 0.0)
            rhs[idx[r]] += h1r * g1 + h2r * g2
            for c in range(r, n_e):
                cc = cols[c]
                h1c = h1s[c] + (blk[o + Z0 + 2 * cc] + g * blk[o + Z0 + 2 * cc + 1] if cc >= 0 else 0.0)
                h2c = h2s[c] + (blk[o + Z0 + 2 * cc + 1] if cc >= 0 else 0.0)
                nmat[idx[r], idx[c]] += w11 * h1r * h1c + w12 * (h1r * h2c + h2r * h1c) + w22 * h2r * h2c
    return chi2


@numba.njit(cache=True, error_model="numpy", inline="always")
def _pk(i, j):
    return PACKED[i][j]


@numba.njit(cache=True, error_model="numpy")
def test_begin(ws):
    """Every pass's test filter unstarted (in ws.cov after the g rows; consider_begin has zeroed
    the shape's scratch, which this one overlays)."""
    t, base = test_state_base(ws)
    for k in range(TEST_PER_PASS * ws.n_pass):
        t[base + k] = 0.0


@numba.njit(cache=True, error_model="numpy")
def test_excess(ws):
    """chi2_test - chi2: every pass's test filter's excess."""
    t, base = test_state_base(ws)
    acc = 0.0
    for p in range(ws.n_pass):
        acc += t[base + p * TEST_PER_PASS + TEST_SUM]
    return acc


@numba.njit(cache=True, error_model="numpy")
def test_observation(ws, st, p, tau, res, var, is_code, h2, h3, h4, clock_term):
    """One used observation at tau (its residual at the estimate, variance var) through pass p's
    five-state test filter: states (e_x, e_y, c, delta, delta'), h = (1, 0, D, D, 0) on the code and
    (0, 1, -D', -D', -D) on the Doppler (h2-h4 given: the shape's partials, as consider.py's). Its
    nu^2 / S less clock_term (the observation's term of the estimator's chi2) joins the pass's
    excess: chi2_test = chi2 + the excesses, as with the shape filter alone."""
    t, base = test_state_base(ws)
    o = base + p * TEST_PER_PASS
    zo, po = o + TEST_Z, o + TEST_P
    q1, q2 = st.clock_q_white_m2ps, st.clock_q_rw_m2ps3
    c_sig, s1, s2, a = shape_sigmas(st)
    if t[o + TEST_STARTED] == 0.0:
        for k in range(N_TEST + 15):
            t[zo + k] = 0.0
        t[po + _pk(2, 2)] = c_sig * c_sig
        t[po + _pk(3, 3)] = s1
        t[po + _pk(4, 4)] = s2
        t[o + TEST_T] = tau
        t[o + TEST_STARTED] = 1.0
    dt = tau - t[o + TEST_T]
    if dt != 0.0:
        e = math.exp(-a * dt)
        # F: the clock's [[1, dt], [0, 1]], the constant c, the shape's Matern-3/2 transition F_m;
        # each row of F has at most two entries: row i = fa_i e_(ra_i) + fb_i e_(rb_i)
        m00, m01, m10, m11 = e * (1.0 + a * dt), e * dt, -e * a * a * dt, e * (1.0 - a * dt)
        f = ((0, 1.0, 1, dt), (1, 1.0, 1, 0.0), (2, 1.0, 2, 0.0), (3, m00, 4, m01), (3, m10, 4, m11))
        z1, z3, z4 = t[zo + 1], t[zo + 3], t[zo + 4]
        t[zo] += dt * z1
        t[zo + 3] = m00 * z3 + m01 * z4
        t[zo + 4] = m10 * z3 + m11 * z4
        # P <- F P F^T + Q_d: the clock's Q(dt), the shape's P_inf - F_m P_inf F_m^T (P_inf = diag(s1, s2))
        fpf = _fpft(t, po, f)
        for k in range(15):
            t[po + k] = fpf[k]
        t[po + _pk(0, 0)] += q1 * dt + q2 * dt * dt * dt / 3.0
        t[po + _pk(0, 1)] += 0.5 * q2 * dt * dt
        t[po + _pk(1, 1)] += q2 * dt
        t[po + _pk(3, 3)] += s1 - (m00 * m00 * s1 + m01 * m01 * s2)
        t[po + _pk(3, 4)] -= m00 * m10 * s1 + m01 * m11 * s2
        t[po + _pk(4, 4)] += s2 - (m10 * m10 * s1 + m11 * m11 * s2)
        t[o + TEST_T] = tau
    h = (1.0 if is_code else 0.0, 0.0 if is_code else 1.0, h2, h3, h4)
    ph = (_prow(t, po, 0, h), _prow(t, po, 1, h), _prow(t, po, 2, h), _prow(t, po, 3, h), _prow(t, po, 4, h))
    sv = var
    nu = res
    for k in range(N_TEST):
        sv += h[k] * ph[k]
        nu -= h[k] * t[zo + k]
    g = nu / sv
    t[o + TEST_SUM] += nu * g - clock_term
    for i in range(N_TEST):
        t[zo + i] += ph[i] * g
        for j in range(i, N_TEST):
            t[po + _pk(i, j)] -= ph[i] * ph[j] / sv


@numba.njit(cache=True, error_model="numpy", inline="always")
def _prow(t, po, i, h):
    """(P h)_i of the packed P at po."""
    acc = 0.0
    for k in range(N_TEST):
        acc += t[po + _pk(i, k)] * h[k]
    return acc


@numba.njit(cache=True, error_model="numpy", inline="always")
def _fpf(t, po, f, i, j):
    """(F P F^T)_ij, F's rows as f's (index, coefficient) pairs, P packed at po."""
    ai, fa, bi, fb = f[i]
    aj, ga, bj, gb = f[j]
    return (fa * (ga * t[po + _pk(ai, aj)] + gb * t[po + _pk(ai, bj)])
            + fb * (ga * t[po + _pk(bi, aj)] + gb * t[po + _pk(bi, bj)]))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _fpft(t, po, f):
    """F P F^T's packed upper triangle."""
    return (_fpf(t, po, f, 0, 0), _fpf(t, po, f, 0, 1), _fpf(t, po, f, 0, 2), _fpf(t, po, f, 0, 3),
            _fpf(t, po, f, 0, 4), _fpf(t, po, f, 1, 1), _fpf(t, po, f, 1, 2), _fpf(t, po, f, 1, 3),
            _fpf(t, po, f, 1, 4), _fpf(t, po, f, 2, 2), _fpf(t, po, f, 2, 3), _fpf(t, po, f, 2, 4),
            _fpf(t, po, f, 3, 3), _fpf(t, po, f, 3, 4), _fpf(t, po, f, 4, 4))
