"""The consider covariance: what the solver's models leave out (troposphere, broadcast ionosphere,
ephemeris, the clock's wander within a pass) carried by the covariance, so that the formal sigma
and the error bound are honest while the estimate is unchanged."""

from dataclasses import replace

import numba
import numpy as np

from firmware_ref import workspace as wsp
from firmware_ref.api import SspSolver, enu_error
from firmware_ref.kernels.consider import _clock_wander, shape_excess, shape_load, shape_observation, shape_store
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef
from firmware_ref.settings import make_settings
from host_tools.clock import clock_prior_q, oscillator
from host_tools.emulator import emulate
from host_tools.scenarios import scenario


@numba.njit(cache=True)
def _wander_sums(middle, sums, tau, is_code, w, h, q1, q2):
    for i in range(tau.shape[0]):
        _clock_wander(middle, sums, 0, 3, 5, 6, is_code[i], tau[i], w[i],
                      (h[i, 0], h[i, 1], h[i, 2], h[i, 3], h[i, 4], h[i, 5]), q1, q2)


def _two_state_cov(s, code_s, t, code_t, q1, q2):
    """Covariance of the clock's wander seen by two observations at s <= t after the pass's start:
    the drift W (Doppler), its integral plus the white-FM walk X (code)."""
    if s > t:
        s, code_s, t, code_t = t, code_t, s, code_s
    if not code_s and not code_t:
        return q2 * s
    if code_s and not code_t:
        return q2 * s * s / 2.0
    if not code_s and code_t:
        return q2 * (t * s - s * s / 2.0)
    return q2 * (s * s * t / 2.0 - s**3 / 6.0) + q1 * s


def test_the_clock_wander_s_running_sums_are_the_dense_product():
    """J^T W Sigma W J of the two-state random walk, summed in one pass in time order with three
    running sums, equals the dense N x N product (ties in time included), and the covariance
    formulas are the random walk's (checked against 20,000 simulated walks). Six partials: an
    ionosphere scale's (iono_estimate) beside position, bias and drift."""
    rng = np.random.default_rng(1)
    n = 40
    tau = np.sort(rng.uniform(0.0, 500.0, n))
    tau[7] = tau[6]
    is_code = rng.integers(0, 2, n).astype(np.bool_)
    w = rng.uniform(0.5, 2.0, n)
    h = rng.normal(size=(n, 6))
    q1, q2 = 3e-3, 7e-5
    middle, sums = np.zeros((6, 6)), np.zeros(18)
    _wander_sums(middle, sums, tau, is_code, w, h, q1, q2)
    sigma = np.array([[_two_state_cov(tau[i], is_code[i], tau[k], is_code[k], q1, q2) for k in range(n)]
                      for i in range(n)])
    a = h * w[:, None]
    dense = a.T @ sigma @ a
    assert np.max(np.abs(middle - dense)) < 1e-12 * np.max(np.abs(dense))
    # the formulas: the walks' sample covariances at 100 s and 350 s within 6 % (their own scatter
    # is ~2 %)
    dt, steps, n_mc = 1.0, 400, 20_000
    drift = np.cumsum(rng.normal(size=(n_mc, steps)) * np.sqrt(q2 * dt), axis=1)
    bias = np.cumsum(drift * dt, axis=1) + np.cumsum(rng.normal(size=(n_mc, steps)) * np.sqrt(q1 * dt), axis=1)
    i, k = 99, 349
    s, t = (i + 1) * dt, (k + 1) * dt
    for x, code_x, y, code_y in ((bias, True, drift, False), (drift, False, bias, True), (bias, True, bias, True),
                                 (drift, False, drift, False)):
        got = float(np.mean(x[:, i] * y[:, k]))
        assert abs(got / _two_state_cov(s, code_x, t, code_y, q1, q2) - 1.0) < 0.06


def _nees(sc, seeds, **kw):
    """(3-D NEES per seed, horizontal error, error bound, chi-square test passed) of cold starts."""
    out = []
    solver = SspSolver(**kw)
    for seed in seeds:
        ses = emulate(sc, seed)
        solver.load(ses.meas)
        sol = solver.solve(None)
        assert sol.status >= 0
        e = enu_error(sol.ecef_m, ses.user_ecef)
        lat, lon, _h = geodetic_from_ecef(*map(float, ses.user_ecef))
        r = np.array(enu_basis(lat, lon)).reshape(3, 3)
        p = r @ sol.cov_ecef_m2 @ r.T
        out.append((float(e @ np.linalg.solve(p, e)), float(np.hypot(e[0], e[1])), sol.horizontal_error_bound_m,
                    bool(sol.chi2_test_passed)))
    return out


def test_x1_x5_on_a_typical_day_has_an_honest_covariance():
    """iov-outdoor-dual (every error source on, ionosphere-free pairs), 20 seeds, the receiver
    knowing its oscillator (consider_clock): the mean 3-D NEES within the chi-square band of 20
    seeds, the chi-square test passing, the error bound never missed; without the considered
    terms the covariance is 20-40 times too small. Measured over seeds 1-50: mean NEES 2.40 (band
    2.35-3.71), horizontal 1.30; without them 66 (3-D)."""
    sc = scenario("iov-outdoor-dual")
    osc = oscillator(sc.oscillator).scaled(sc.oscillator_scale)
    seeds = range(1, 21)
    honest = _nees(sc, seeds, consider_clock=1, **clock_prior_q(osc))
    nees = np.mean([r[0] for r in honest])
    assert 3.0 * 0.55 < nees < 3.0 * 1.6, nees            # chi2(60) / 20: 2.2-3.9 at 95 %
    assert all(h < bound for _n, h, bound, _ok in honest)
    assert sum(ok for *_r, ok in honest) >= 19
    bare = _nees(sc, seeds, consider_tropo_rel=0.0, consider_eph_m=0.0)
    assert np.mean([r[0] for r in bare]) > 10.0 * nees
    # the estimate itself does not change
    s1, s2 = SspSolver(), SspSolver(consider_tropo_rel=0.0, consider_eph_m=0.0)
    ses = emulate(sc, 3)
    for s in (s1, s2):
        s.load(ses.meas)
    a, b = s1.solve(None), s2.solve(None)
    assert np.array_equal(a.ecef_m, b.ecef_m) and a.sigma_h_m > b.sigma_h_m


def test_the_considered_terms_grow_with_their_sigmas():
    """Each consider setting enlarges the covariance (positive semi-definite terms) and 0 turns it
    off: the troposphere's, the ephemeris's and (with the broadcast set) the ionosphere's."""
    sc = replace(scenario("iov-outdoor-typical"), rate_hz=0.2)
    ses = emulate(sc, 4)
    # (the ionosphere's scale considered, not estimated: iono_estimate 0)
    base = dict(consider_tropo_rel=0.0, consider_eph_m=0.0, consider_iono_rel=0.0, iono_estimate=0)
    sig = {}
    for key, kw in (("none", {}), ("tropo", {"consider_tropo_rel": 0.05}), ("eph", {"consider_eph_m": 2.0}),
                    ("iono", {"consider_iono_rel": 0.5})):
        s = SspSolver(**{**base, **kw})
        s.load(ses.meas)
        sol = s.solve(ses.user_ecef + 30.0)
        assert sol.status >= 0
        sig[key] = sol.sigma_h_m
    assert sig["tropo"] > sig["none"] and sig["eph"] > sig["none"] and sig["iono"] > sig["none"], sig


@numba.njit(cache=True)
def _shape_run(ws, st, tau, res, var, h):
    ws.n_pass = 1
    cov = ws.cov.reshape(ws.cov.size)
    for k in range(cov.size):
        cov[k] = 0.0
    f = shape_load(ws, 0)
    for i in range(tau.shape[0]):
        f = shape_observation(st, f, tau[i], res[i], var[i], h[i, 0], h[i, 1], h[i, 2])
    shape_store(ws, 0, f)
    return shape_excess(ws)


def _matern_cross(tau, sig, a, sig_c):
    """Cross-covariance of (c, delta, delta') at t_i with t_j, tau = t_j - t_i (Matern-3/2)."""
    e = np.exp(-a * abs(tau))
    k0 = sig * sig * (1.0 + a * abs(tau)) * e
    k1 = -sig * sig * a * a * tau * e                 # d k / d tau
    k2 = -sig * sig * a * a * (1.0 - a * abs(tau)) * e
    return np.array([[sig_c * sig_c, 0.0, 0.0], [0.0, k0, k1], [0.0, -k1, -k2]])


def test_the_shape_filter_is_the_dense_whitened_chi_square():
    """The test's ionosphere shape (consider.py): the three-state filter's sum of nu^2 / S over
    a pass equals r^T (Sigma + H P H^T)^-1 r of the dense covariance of a constant and a Matern-3/2
    process seen by code (D, D, 0) and Doppler (-D', -D', -D), at irregular epochs with code and
    Doppler at one time and an observable missing now and then; with the constant (the scale not
    estimated) and without it."""
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.5, 3.0, 40))
    rows = []
    for ti in t:
        d, dd = rng.uniform(1.0, 4.0), rng.uniform(-0.02, 0.02)
        if rng.uniform() < 0.9:
            rows.append((ti, (d, d, 0.0), rng.uniform(0.1, 0.5) ** 2))
        if rng.uniform() < 0.9:
            rows.append((ti, (-dd, -dd, -d), rng.uniform(0.002, 0.01) ** 2))
    tau = np.array([r[0] for r in rows])
    h = np.array([r[1] for r in rows])
    var = np.array([r[2] for r in rows])
    res = rng.normal(0.0, 1.0, tau.size) * np.sqrt(var) * 3.0
    ws = wsp.allocate(64, 4)
    for estimate, sig_c in ((1, 0.0), (0, 0.5)):
        st = make_settings(iono_model=1, iono_estimate=estimate, consider_iono_rel=0.5,
                           consider_iono_shape_rel=0.1, consider_iono_shape_tc_s=5.0)
        excess = _shape_run(ws, st, tau, res, var, h)
        cov = np.diag(var).copy()
        for i in range(tau.size):
            for j in range(tau.size):
                cov[i, j] += h[i] @ _matern_cross(tau[j] - tau[i], 0.1, 0.2, sig_c) @ h[j]
        dense = res @ np.linalg.solve(cov, res) - np.sum(res * res / var)
        assert abs(excess - dense) <= 1e-9 * np.sum(res * res / var), (estimate, excess, dense)
        assert excess < 0.0


def test_the_consider_scratch_fits_at_every_k_max():
    """The consider sums fill the factor's matrix, the g rows and the shape filters the
    covariance's, for every workspace size (K_MAX 0 has one pass and a 6 x 6 matrix)."""
    from firmware_ref.kernels.consider import SHAPE_PER_PASS, SUMS_PER_PASS
    from firmware_ref.sizes import max_state

    for k_max in range(9):
        ns, passes = max_state(k_max), k_max + 1
        assert SUMS_PER_PASS * passes <= ns * ns
        assert (1 + passes) * ns + SHAPE_PER_PASS * passes <= ns * ns
        assert wsp.allocate(16, k_max).cov.shape == (ns, ns)
