"""Kernel-level checks: analytic partials against finite differences, tracking-noise formulas,
the footprint report, Cholesky pivot handling."""

import math

import numba
import numpy as np
import pytest
from scenarios import USER_ECEF, exact_rows, iov_orbit

from firmware_ref import solver as kern
from firmware_ref import workspace as wsp
from firmware_ref.constants import C_MPS
from firmware_ref.kernels import trig
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef
from firmware_ref.kernels.models import dll_sigma_m, fll_sigma_mps, predict, tropo_delay_and_rate, tropo_zenith_m
from firmware_ref.status import SINGULAR


@pytest.fixture(scope="module")
def rows():
    return exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 40.0))


def _seg(rows):
    e = rows["ephemeris"]
    return e.power_series(), 0, e.t0_s[0], e.t1_s[0]


def test_partials_match_finite_differences(rows):
    """Range and range-rate partials, the light time's own dependence on r included (the satellite
    moves along its ephemeris as the light time changes), agree with central differences of the
    model to ~1e-8 of the gradient (the range-rate's through the light time uses point-mass gravity
    for the satellite's acceleration: J2, or the emulator's precessing orbit, differ by ~1e-3 of a
    term that is ~4e-6 of the gradient)."""
    seg = _seg(rows)
    for i in range(len(rows["t_rx_s"])):
        t = rows["t_rx_s"][i]
        out = predict(*seg, t, *USER_ECEF)
        grad_rho, grad_rr = np.array(out[2:5]), np.array(out[5:8])
        for k in range(3):
            d = np.zeros(3)
            d[k] = 0.5
            up, dn = predict(*seg, t, *(USER_ECEF + d)), predict(*seg, t, *(USER_ECEF - d))
            assert up[0] - dn[0] == pytest.approx(grad_rho[k], abs=1e-8)
            assert abs((up[1] - dn[1]) - grad_rr[k]) < 1e-7 * np.linalg.norm(grad_rr)


def test_troposphere_gradients_match_finite_differences(rows):
    """Slant delay and delay-rate gradients (position), against central differences of the same
    model with the zenith delay, up vector and geometry all re-evaluated at the moved point."""
    lat, lon, h = geodetic_from_ecef(*USER_ECEF)

    seg = _seg(rows)

    def tropo_at(r, t):
        la, lo, hh = geodetic_from_ecef(*r)
        zen = tropo_zenith_m(la, hh)
        dzen = 0.5 * (tropo_zenith_m(la, hh + 1.0) - tropo_zenith_m(la, hh - 1.0))
        o = predict(*seg, t, *r)
        return tropo_delay_and_rate(zen, dzen, *enu_basis(la, lo)[6:9], *o[8:11], *o[11:14], 1.0 / o[0],
                                    1.0 / np.linalg.norm(r))

    for t in rows["t_rx_s"]:
        out = tropo_at(USER_ECEF, t)
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1.0
            up, dn = tropo_at(USER_ECEF + d, t), tropo_at(USER_ECEF - d, t)
            assert 0.5 * (up[0] - dn[0]) == pytest.approx(out[2 + k], rel=2e-3, abs=1e-9)
            assert 0.5 * (up[1] - dn[1]) == pytest.approx(out[5 + k], rel=2e-3, abs=1e-11)


def test_tracking_noise_formulas_at_45_dbhz():
    # DLL: B d / (2 C/N0) chip^2 with B = 1 Hz, d = 0.5, chip = 293 m; FLL at 20 ms, 1 Hz
    cn0 = 10 ** 4.5
    dll = C_MPS / 1.023e6 * math.sqrt(0.5 / (2 * cn0) * (1 + 2 / (0.02 * cn0 * 1.5)))
    assert dll_sigma_m(45.0, 1.023e6, 1.0, 0.5, 0.02) == pytest.approx(dll, rel=1e-12)
    fll = math.sqrt(4 / cn0 * (1 + 1 / (0.02 * cn0))) / (2 * math.pi * 0.02) * C_MPS / 1593.3225e6
    assert fll_sigma_mps(45.0, 1593.3225e6, 1.0, 0.02) == pytest.approx(fll, rel=1e-12)
    assert 0.5 < dll < 1.0 and 0.01 < fll < 0.03   # the sizes docs/conventions.md's Doppler-noise figure assumes
    assert dll_sigma_m(35.0, 1.023e6, 1.0, 0.5, 0.02) > 3 * dll   # noise grows as C/N0 falls


def test_the_solves_take_a_record_or_its_handle_alike(rows):
    """solve_from, solve_init and solve_cold on the records' 1-element arrays (workspace.handle,
    what SspSolver passes) leave the workspace exactly as on the records; a record that no
    allocation made has no handle."""
    from scenarios import stack

    from firmware_ref.api import SspSolver

    meas = stack(rows)
    outputs = []
    for use_handle in (False, True):
        s = SspSolver()
        s.load(meas)
        ws, st = (wsp.handle(s.ws), wsp.handle(s.st)) if use_handle else (s.ws, s.st)
        got = []
        s.ws.x[:3] = USER_ECEF + 900.0
        got.append((kern.solve_from(ws, st), s.ws.x.copy(), s.ws.cov.copy()))
        s.ws.x[:3] = USER_ECEF + 900.0
        got.append((kern.solve_init(ws, st), s.ws.x.copy(), s.ws.cov.copy()))
        got.append((kern.solve_cold(ws, st), s.ws.x.copy(), s.ws.cov.copy()))
        outputs.append(got)
    for (c0, x0, p0), (c1, x1, p1) in zip(*outputs):
        assert c0 == c1 and np.array_equal(x0, x1) and np.array_equal(p0, p1)
    with pytest.raises(ValueError, match="not a record allocated"):
        wsp.handle(np.zeros(2, dtype=wsp.workspace_dtype(16, 0))[1])


def test_the_normal_equations_are_the_rows_partials_summed():
    """accumulate's J^T W J and J^T W r (summed in lanes, normal._lane_sums, with each pass's
    ionosphere scale column) are the rows' partials stacked as a Jacobian and multiplied out: three
    passes whose runs end inside a block of rows, rows without code or without Doppler, excluded
    observations of each type; LM's weights and Gauss-Newton's (its sandwich's J^T Sigma J too)."""
    from dataclasses import replace

    from firmware_ref.api import SspSolver
    from firmware_ref.kernels import normal
    from firmware_ref.settings import SOLVER_GN
    from firmware_ref.sizes import BLOCK_ROWS
    from host_tools.emulator import emulate
    from host_tools.scenarios import scenario

    ses = emulate(replace(scenario("iov-outdoor-3pass"), rate_hz=0.2), 2)
    for solver in (0, SOLVER_GN):
        s = SspSolver(solver=solver) if solver else SspSolver()
        s.load(ses.meas)
        ws, st = s.ws, s.st
        n = int(ws.n_meas)
        runs = np.bincount(ws.meas_pass[:n])
        assert len(runs) == 3 and np.any(runs % BLOCK_ROWS != 0)
        flags = ws.meas_flags
        flags[5] &= np.uint8(~wsp.HAS_PR & 0xFF)
        flags[6] &= np.uint8(~wsp.HAS_DOPP & 0xFF)
        flags[[9, 40, 41]] |= wsp.EXCL_PR
        flags[[10, 77]] |= wsp.EXCL_RR
        assert kern.prepare(ws, st) == 0
        ws.x[:3] = ses.user_ecef + np.array([300.0, -200.0, 100.0])
        kern.init_clocks(ws, st)
        estimate = solver != SOLVER_GN
        mode = kern.ACC_WEIGHTED if estimate else kern.ACC_SANDWICH
        aux = np.zeros_like(ws.normal)
        kern.accumulate(ws, st, ws.x, mode, ws.normal, ws.rhs, aux)
        # the rows' partials from the model's block, as accumulate evaluates it
        x, ns, blk = ws.x, int(ws.n_state), ws.block_scratch
        rx, ry, rz = x[:3]
        site = normal.site(rx, ry, rz, st.use_tropo)[1:]
        sig_pr, sig_rr = np.zeros(n), np.zeros(n)
        kern.row_sigmas(ws, st, sig_pr, sig_rr)
        jac, res, var = [], [], []
        i0 = 0
        while i0 < n:
            m = normal.block_len(ws, i0, 1)
            p = int(ws.meas_pass[i0])
            b, v = 3 + 2 * p, 3 + 2 * int(ws.n_pass) + p
            if estimate:
                normal.model_block_iono(ws, np.int64(i0), m, rx, ry, rz, *site, normal.iono_site(rx, ry, rz),
                                        normal.klobuchar_set(st), x[v])
            else:
                normal.model_block(ws, np.int64(i0), np.int64(1), m, rx, ry, rz, *site)
            for j in range(m):
                i, f = i0 + j, flags[i0 + j]
                dt = ws.meas_t_s[i] - ws.pass_t0_s[p]
                g = [blk[c + j] for c in (normal.BLK_GX, normal.BLK_GY, normal.BLK_GZ, normal.BLK_HX, normal.BLK_HY,
                                          normal.BLK_HZ)]
                d = (blk[normal.BLK_IONO + j], blk[normal.BLK_IONO_RATE + j]) if estimate else (0.0, 0.0)
                if f & wsp.HAS_PR and not f & wsp.EXCL_PR:
                    row = np.zeros(ns)
                    row[:3], row[b], row[b + 1], row[v] = g[:3], 1.0, dt, d[0]
                    jac.append(row)
                    res.append(ws.meas_pr_m[i] - (blk[normal.BLK_RNG + j] + x[b] + x[b + 1] * dt))
                    var.append(sig_pr[i] ** 2)
                if f & wsp.HAS_DOPP and not f & wsp.EXCL_RR:
                    row = np.zeros(ns)
                    row[:3], row[b + 1], row[v] = g[3:], 1.0, -d[1]
                    jac.append(row)
                    res.append(ws.meas_rr_mps[i] - (blk[normal.BLK_RATE + j] + x[b + 1]))
                    var.append(sig_rr[i] ** 2)
            i0 += m
        jac, res, var = np.array(jac), np.array(res), np.array(var)
        if not estimate:
            jac = jac[:, :3 + 2 * int(ws.n_pass)]
        w = 1.0 / var if estimate else np.ones_like(var)
        want_n, want_r = jac.T @ (w[:, None] * jac), jac.T @ (w * res)
        if estimate:
            # each scale's prior, which accumulate adds after the rows
            vs = np.arange(3 + 2 * int(ws.n_pass), ns)
            want_n[vs, vs] += 1.0 / st.iono_scale_sigma**2
            want_r[vs] += (normal.iono_scale_prior(st) - x[vs]) / st.iono_scale_sigma**2
        k = want_n.shape[0]
        scale = np.sqrt(np.outer(np.diag(want_n), np.diag(want_n)))
        assert np.max(np.abs(ws.normal[:k, :k] - want_n) / scale) < 1e-12
        assert np.max(np.abs(ws.rhs[:k] - want_r) / np.sqrt(np.diag(want_n) * np.sum(w * res**2))) < 1e-12
        if not estimate:
            want_a = jac.T @ (var[:, None] * jac)
            assert np.max(np.abs(aux[:k, :k] - want_a) / np.sqrt(np.outer(np.diag(want_a), np.diag(want_a)))) < 1e-12


def test_footprint_formula_and_report():
    for n_max, k_max, n_seg in [(1, 0, None), (64, 1, None), (2048, 4, None), (4096, 8, 40), (1024, 4, 3)]:
        exact = wsp.footprint_bytes(n_max, k_max, n_seg)
        assert 0 <= exact - wsp.footprint_estimate(n_max, k_max, n_seg) < 32   # alignment padding only
        assert sum(b for _n, _o, b in wsp.footprint(n_max, k_max, n_seg)) <= exact
    table = wsp.footprint_table()
    assert "eph_poly" in table and "meas_rr_mps" in table and str(wsp.footprint_bytes()) in table
    # the low-power targets: the whole workspace in 64 KiB at N_MAX 1024, K_MAX 4 and in 100 KiB
    # at N_MAX 2048 (read as 100 kB, 100,000 B, until the normal equations' lane sums, 2026-12-22:
    # 101,184 B, then 101,248 B with the model as four loops over the block; 99,872 B with
    # BLOCK_ROWS 4, ~10 % slower passes on the host)
    assert wsp.footprint_bytes(1024, 4) <= 64 * 1024
    assert wsp.footprint_bytes(2048, 4) <= 100 * 1024
    with pytest.raises(ValueError):
        wsp.workspace_dtype(0, 4)


def test_cholesky_flags_singular_and_solves_regular():
    a = np.array([[4.0, 2.0, 0.0], [2.0, 3.0, 0.0], [0.0, 0.0, 0.0]])
    low = np.zeros((3, 3))
    assert kern.cholesky(a, low, 3, 1e-13) == SINGULAR
    a[2, 2] = 2.0
    assert kern.cholesky(a, low, 3, 1e-13) == 0
    b = np.array([1.0, 2.0, 3.0])
    x = np.zeros(3)
    kern.cholesky_solve(low, b, x, 3)
    np.testing.assert_allclose(a @ x, b, rtol=1e-14)
    # nearly dependent columns: the relative pivot test catches what a > 0 test would not
    c = np.array([[1.0, 1.0], [1.0, 1.0 + 1e-15]])
    assert kern.cholesky(c, np.zeros((2, 2)), 2, 1e-13) == SINGULAR


@numba.njit(cache=True)
def _trig_over(xs, us, s, c, a):
    for i in range(xs.size):
        s[i], c[i] = trig.sin_cos(xs[i])
        a[i] = trig.asin(us[i])


def test_polynomial_trigonometry_matches_libm():
    """The ionosphere's branch-free sine, cosine and arcsine (kernels/trig.py) against libm's, on
    arguments past the model's (|x| up to 20 rad, every s in [-1, 1], and around the reduction's
    and the arcsine's switch points): within 4e-16 absolute (a rounding or two), and the arcsine
    clamped outside [-1, 1] rather than NaN."""
    xs = np.concatenate([np.linspace(-20.0, 20.0, 400_001), np.pi / 4 * np.arange(-24, 25) + 1e-15,
                         np.pi / 4 * np.arange(-24, 25) - 1e-15])
    u = xs / np.abs(xs).max()
    s, c, a = np.empty_like(xs), np.empty_like(xs), np.empty_like(xs)
    _trig_over(xs, u, s, c, a)
    assert np.max(np.abs(s - np.sin(xs))) < 4e-16
    assert np.max(np.abs(c - np.cos(xs))) < 4e-16
    assert np.max(np.abs(a - np.arcsin(u))) < 4e-16
    edges = np.array([-1.0, -0.5 - 1e-16, -0.5, 0.0, 0.5, 0.5 + 1e-16, np.nextafter(1.0, 0.0), 1.0])
    assert max(abs(trig.asin(v) - math.asin(v)) for v in edges) < 4e-16
    assert trig.asin(1.0 + 1e-12) == trig.asin(1.0) and trig.asin(-1.5) == -trig.asin(1.0)
