"""The consider covariance: what the models leave out, carried by the covariance.

The troposphere model's zenith error, the broadcast ionosphere's error, the ephemeris's position
error and the clock's wander within a pass are biases over a pass (or correlated errors), not
white noise: the estimate absorbs part of each, so the residuals and the chi-square test cannot
see them, and no white weight makes the error bound cover them. The covariance carries them as
parameters the solve does not estimate, in the middle of the sandwich N^-1 (M + J^T W Sigma_c W J)
N^-1 (covariance.py), the estimate unchanged. Their sums ride along the covariance's own pass over
the rows (normal.accumulate with ACC_CONSIDER): no extra model evaluation; the troposphere's and
the ionosphere's g rows lane by lane like the normal equations' own sums, the ephemeris's from
those sums.

- The troposphere's relative zenith error (consider_tropo_rel), one parameter for all rows:
  g = J^T W d with d the model's slant delay on code, its rate on Doppler; middle += sigma^2 g g^T.
- The broadcast ionosphere's relative error per pass (consider_iono_rel, with iono_model): d the
  model's delay on code, minus its rate on Doppler (zero on ionosphere-free rows). Not with
  iono_estimate: the pass's scale is then a state, its uncertainty in the covariance itself.
- The receiver clock's wander within each pass (consider_clock): the two-state random walk
  (clock_q_white_m2ps, clock_q_rw_m2ps3) from the pass's first row, whose constant bias and drift
  the pass's states absorb. Its covariance between rows is exact and separable in time (a drift W
  with Cov(W_s, W_t) = q2 s, the bias X its integral plus the white-FM walk, s <= t: Cov(X_s, W_t)
  = q2 s^2 / 2, Cov(W_s, X_t) = q2 (t s - s^2 / 2), Cov(X_s, X_t) = q2 (s^2 t / 2 - s^3 / 6) + q1 s),
  so one pass in time order with three running sums per pass gives J^T W Sigma W J without the
  N x N matrix.
- The ephemeris's position error per pass (consider_eph_m per axis, constant over the pass): an
  offset of the satellite moves its rows as the opposite offset of the receiver does, so g_k =
  -N_p e_k with N_p the pass's share of the normal matrix: its clock entries are the normal
  matrix's own, its 3 x 3 position block is summed here.

An observation touches six state entries with iono_estimate (its pass's ionosphere scale, the
sixth), five without.

The chi-square test's ionosphere shape (consider_iono_shape_rel, _tc_s; with the model
ionosphere): the covariance's sums above leave the test alone, and the day's ionosphere has a
shape over a pass that neither the broadcast model nor its estimated scale follows (the pierce
point crosses its gradient and travelling waves): white weights then fail the test on most
nominal passes (37 of 40 on a typical day, measured). The rows' delay is taken as the model's
D (1 + c + delta(t)): c a constant (consider_iono_rel when the scale is not estimated, else 0),
delta a stationary Matern-3/2 process (1-sigma consider_iono_shape_rel, correlation time
consider_iono_shape_tc_s; differentiable, so the Doppler sees its rate: minus D' (c + delta) +
D delta'). A three-state Kalman filter per pass, run along the covariance's pass in time order,
whitens the residuals against it; the test compares chi2_test = chi2 + sum(nu^2 / S - r^2 /
sigma^2) over the rows (nu, S the filter's innovation and its variance), exactly r^T (Sigma +
D Q D^T)^-1 r of the rows under that process. The estimate and the covariance are unchanged.

Scratch, free while the covariance is formed: ws.cov (the g rows, 1 + n_pass <= N_STATE, then
SHAPE_PER_PASS entries a pass for the shape filter: (2 + K_MAX) N_STATE + 12 (K_MAX + 1) <=
N_STATE^2 at every K_MAX, N_STATE = 6 + 3 K_MAX) and ws.chol (SUMS_PER_PASS entries a pass: the
clock's three running sums of 6, the position block).
"""

import math

import numba

from .ionosphere import iono_estimated, iono_modelled

SUMS_PER_PASS = 27     # 3 x 6 running sums, 3 x 3 position block; 27 (K_MAX + 1) <= N_STATE^2
_EPH = 18              # where a pass's position block starts in its sums
SHAPE_PER_PASS = 12    # the shape filter, in ws.cov after the g rows: z (3: c, delta, delta'), P (6: 00 01 02
                       # 11 12 22), its last time, its started flag, the pass's chi-square excess


@numba.njit(cache=True, error_model="numpy")
def consider_flags(st):
    """(troposphere, ionosphere, clock, ephemeris): which considered terms the settings ask for."""
    tropo = st.consider_tropo_rel > 0.0 and st.use_tropo == 1
    iono = iono_modelled(st) and st.consider_iono_rel > 0.0 and not iono_estimated(st)
    # the clock's wander as a consider term, unless the estimator carries it (clockproc.py)
    clock = (st.consider_clock == 1 and st.clock_process == 0
             and (st.clock_q_white_m2ps > 0.0 or st.clock_q_rw_m2ps3 > 0.0))
    return tropo, iono, clock, st.consider_eph_m > 0.0


@numba.njit(cache=True, error_model="numpy")
def shape_on(st):
    """Whether the chi-square test whitens the ionosphere's shape (the model ionosphere on)."""
    return iono_modelled(st) and st.consider_iono_shape_rel > 0.0


@numba.njit(cache=True, error_model="numpy")
def consider_begin(ws, middle):
    """Zero the g rows, the sums and the middle before the pass over the rows."""
    ns = ws.n_state
    for j in range(1 + ws.n_pass):
        for a in range(ns):
            ws.cov[j, a] = 0.0
    sums = ws.chol.reshape(ws.chol.size)
    for k in range(SUMS_PER_PASS * ws.n_pass):
        sums[k] = 0.0
    shape, base = _shape_state(ws)
    for k in range(SHAPE_PER_PASS * ws.n_pass):
        shape[base + k] = 0.0
    for a in range(ns):
        for c in range(ns):
            middle[a, c] = 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def shape_sigmas(st):
    """The shape process's parameters: the constant c's 1-sigma (consider_iono_rel when the scale is
    not estimated, else 0), delta's and delta''s stationary variances and the inverse correlation
    time a."""
    sig = st.consider_iono_shape_rel
    a = 1.0 / st.consider_iono_shape_tc_s
    c_sig = st.consider_iono_rel if not iono_estimated(st) else 0.0
    return c_sig, sig * sig, a * a * sig * sig, a


@numba.njit(cache=True, error_model="numpy", inline="always")
def test_state_base(ws):
    """Where the chi-square test's filters start: ws.cov as one array, after the g rows (the shape
    filter's, or with the clock process the five-state one of clockproc.py)."""
    return _shape_state(ws)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _shape_state(ws):
    """The shape filters' scratch: ws.cov as one array and where pass 0's state starts (after the
    g rows)."""
    return ws.cov.reshape(ws.cov.size), (1 + ws.n_pass) * ws.cov.shape[1]


@numba.njit(cache=True, error_model="numpy", inline="always")
def consider_add_row(ws, row, b, v, ne, g0, g1, g2, g3, g4, g5):
    """A run of rows' share of g row ``row`` (0 the troposphere's, 1 + p pass p's ionosphere's) over
    the entries (0, 1, 2, b, b + 1, v), the sixth only when ne == 6 (the pass's ionosphere scale
    estimated; without it v is b). The row loop sums the shares lane by lane (normal._lane_tropo,
    and the ionosphere's as the scale's column, _lane_column): one observation's is w d h, h its
    partials and d what the model puts on it."""
    g = ws.cov
    g[row, 0] += g0
    g[row, 1] += g1
    g[row, 2] += g2
    g[row, b] += g3
    g[row, b + 1] += g4
    if ne == 6:
        g[row, v] += g5


@numba.njit(cache=True, error_model="numpy", inline="always")
def consider_add_position_block(ws, p, n00, n01, n02, n11, n12, n22):
    """A run of pass p's rows' share of the pass's 3 x 3 position block of the normal matrix (the
    ephemeris's term, consider_finish), from the normal equations' own sums of the run (its upper
    triangle: the block is symmetric)."""
    sums = ws.chol.reshape(ws.chol.size)
    o = p * SUMS_PER_PASS + _EPH
    sums[o] += n00
    sums[o + 1] += n01
    sums[o + 2] += n02
    sums[o + 3] += n01
    sums[o + 4] += n11
    sums[o + 5] += n12
    sums[o + 6] += n02
    sums[o + 7] += n12
    sums[o + 8] += n22


@numba.njit(cache=True, error_model="numpy", inline="always")
def consider_clock_observation(ws, st, middle, p, b, is_code, tau, w, h, v):
    """One used observation's share of the clock's wander (st.consider_clock), w its weight, h its
    six partials (position, its pass's bias and drift, its ionosphere scale: zero without
    iono_estimate), tau its time in its pass."""
    sums = ws.chol.reshape(ws.chol.size)
    ne = 6 if iono_estimated(st) else 5
    _clock_wander(middle, sums, p * SUMS_PER_PASS, b, v, ne, is_code, tau, w, h, st.clock_q_white_m2ps,
                  st.clock_q_rw_m2ps3)


@numba.njit(cache=True, error_model="numpy", inline="always")
def state_entry(e, b, v):
    """State index of an observation's partial e: position 0-2, bias b, drift b + 1, scale v."""
    if e < 3:
        return e
    return b + e - 3 if e < 5 else v


@numba.njit(cache=True, error_model="numpy", inline="always")
def _wander_earlier(sums, k, is_code, tau, q1, q2):
    """Entry k of the pass's earlier observations' weighted covariance with one at tau (code: the
    bias walk, else the drift), from the running sums C1, C2, C3 at k, k + 6, k + 12."""
    if is_code:
        return q2 * (tau * sums[k] - sums[k + 6]) + q1 * sums[k + 12]
    return q2 * sums[k]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _clock_wander(middle, sums, o, b, v, ne, is_code, tau, w, h, q1, q2):
    """One observation's share of the clock wander's J^T W Sigma W J over its ne partials: its
    covariance with every earlier observation of its pass through the running sums C1, C2, C3
    (sums[o + 6 c + e]), with itself, then its own terms into the sums."""
    k_self = q2 * tau * tau * tau / 3.0 + q1 * tau if is_code else q2 * tau
    # the observation's weighted partials and its covariance with the earlier ones, once
    a = (w * h[0], w * h[1], w * h[2], w * h[3], w * h[4], w * h[5])
    c_e = (_wander_earlier(sums, o, is_code, tau, q1, q2), _wander_earlier(sums, o + 1, is_code, tau, q1, q2),
           _wander_earlier(sums, o + 2, is_code, tau, q1, q2), _wander_earlier(sums, o + 3, is_code, tau, q1, q2),
           _wander_earlier(sums, o + 4, is_code, tau, q1, q2), _wander_earlier(sums, o + 5, is_code, tau, q1, q2))
    for e in range(ne):
        ia = state_entry(e, b, v)
        for c in range(ne):
            ic = state_entry(c, b, v)
            middle[ia, ic] += a[e] * c_e[c] + c_e[e] * a[c] + a[e] * a[c] * k_self
    for e in range(ne):
        a_e = a[e]
        if is_code:
            sums[o + e] += a_e * 0.5 * tau * tau
            sums[o + 6 + e] += a_e * tau * tau * tau / 6.0
            sums[o + 12 + e] += a_e * tau
        else:
            sums[o + e] += a_e * tau
            sums[o + 6 + e] += a_e * 0.5 * tau * tau


@numba.njit(cache=True, error_model="numpy", inline="always")
def shape_load(ws, p):
    """Pass p's shape filter (SHAPE_PER_PASS entries) as values, for the row loop to hold over the
    pass's run of rows (the filter is a chain of dependent updates, which through memory waits on
    every store): z (c, delta, delta'), P (00 01 02 11 12 22), its last
    time, its started flag, the pass's chi-square excess."""
    s, base = _shape_state(ws)
    o = base + p * SHAPE_PER_PASS
    return (s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4], s[o + 5], s[o + 6], s[o + 7], s[o + 8], s[o + 9],
            s[o + 10], s[o + 11])


@numba.njit(cache=True, error_model="numpy", inline="always")
def shape_store(ws, p, f):
    """shape_load's values back."""
    s, base = _shape_state(ws)
    o = base + p * SHAPE_PER_PASS
    (s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4], s[o + 5], s[o + 6], s[o + 7], s[o + 8], s[o + 9], s[o + 10],
     s[o + 11]) = f


@numba.njit(cache=True, error_model="numpy", inline="always")
def shape_observation(st, f, tau, res, var, h0, h1, h2):
    """One used observation at tau (residual res, variance var) through its pass's shape filter f
    (shape_load): h its partials of (c, delta, delta') (code: D, D, 0; Doppler: -D', -D', -D).
    Returns the filter after it, the observation's nu^2 / S - res^2 / var added to the excess."""
    z0, z1, z2, p00, p01, p02, p11, p12, p22, t_last, started, excess = f
    c_sig, q1, q2, a = shape_sigmas(st)   # q1, q2: the stationary variances of delta and delta'
    if started == 0.0:
        z0 = z1 = z2 = 0.0
        p00, p01, p02, p11, p12, p22 = c_sig * c_sig, 0.0, 0.0, q1, 0.0, q2
        t_last, started = tau, 1.0
    dt = tau - t_last
    if dt != 0.0:
        # delta's transition over dt: e^(-a dt) [[1 + a dt, dt], [-a^2 dt, 1 - a dt]]; the stationary
        # process's P <- F (P - P_inf) F^T + P_inf (c is a constant: its cross terms P_c. F^T)
        e = math.exp(-a * dt)
        f00, f01, f10, f11 = e * (1.0 + a * dt), e * dt, -e * a * a * dt, e * (1.0 - a * dt)
        z1, z2 = f00 * z1 + f01 * z2, f10 * z1 + f11 * z2
        p01, p02 = f00 * p01 + f01 * p02, f10 * p01 + f11 * p02
        m11, m12, m22 = p11 - q1, p12, p22 - q2
        t00, t01 = f00 * m11 + f01 * m12, f00 * m12 + f01 * m22      # F M
        t10, t11 = f10 * m11 + f11 * m12, f10 * m12 + f11 * m22
        p11 = t00 * f00 + t01 * f01 + q1
        p12 = t00 * f10 + t01 * f11
        p22 = t10 * f10 + t11 * f11 + q2
        t_last = tau
    ph0 = p00 * h0 + p01 * h1 + p02 * h2
    ph1 = p01 * h0 + p11 * h1 + p12 * h2
    ph2 = p02 * h0 + p12 * h1 + p22 * h2
    sv = h0 * ph0 + h1 * ph1 + h2 * ph2 + var
    inv_sv = 1.0 / sv   # one division where the update has eight (each a chain's slowest step)
    nu = res - (h0 * z0 + h1 * z1 + h2 * z2)
    g = nu * inv_sv
    excess += nu * g - res * res / var
    k0, k1, k2 = ph0 * inv_sv, ph1 * inv_sv, ph2 * inv_sv   # the gain
    return (z0 + ph0 * g, z1 + ph1 * g, z2 + ph2 * g, p00 - ph0 * k0, p01 - ph0 * k1, p02 - ph0 * k2,
            p11 - ph1 * k1, p12 - ph1 * k2, p22 - ph2 * k2, t_last, started, excess)


@numba.njit(cache=True, error_model="numpy")
def shape_excess(ws):
    """The chi-square excess of the shape filters of every pass: chi2_test - chi2."""
    s, base = _shape_state(ws)
    acc = 0.0
    for p in range(ws.n_pass):
        acc += s[base + p * SHAPE_PER_PASS + 11]
    return acc


@numba.njit(cache=True, error_model="numpy")
def consider_finish(ws, st, nmat, middle):
    """After the pass (nmat the symmetric normal matrix): the troposphere's and ionosphere's
    sigma^2 g g^T and the ephemeris's terms into middle (the clock's are there already)."""
    ns = ws.n_state
    tropo, iono, _clock, eph = consider_flags(st)
    g = ws.cov
    for j in range(1 + ws.n_pass):
        if j == 0:
            sig = st.consider_tropo_rel if tropo else 0.0
        else:
            sig = st.consider_iono_rel if iono else 0.0
        if sig > 0.0:
            for a in range(ns):
                for c in range(ns):
                    middle[a, c] += sig * sig * g[j, a] * g[j, c]
    if eph:
        sums = ws.chol.reshape(ws.chol.size)
        v2 = st.consider_eph_m * st.consider_eph_m
        ne = 6 if iono_estimated(st) else 5
        for p in range(ws.n_pass):
            o = p * SUMS_PER_PASS + _EPH
            b = 3 + 2 * p
            v = 3 + 2 * ws.n_pass + p if ne == 6 else b
            for k in range(3):
                # g_k = N_p e_k: the pass's position block, and its clock and scale entries (nmat's own)
                gk = (sums[o + k], sums[o + 3 + k], sums[o + 6 + k], nmat[b, k], nmat[b + 1, k], nmat[v, k])
                for e in range(ne):
                    ia = state_entry(e, b, v)
                    for f in range(ne):
                        ic = state_entry(f, b, v)
                        middle[ia, ic] += v2 * gk[e] * gk[f]
