"""Kernel-level checks: analytic partials against finite differences, tracking-noise formulas,
the footprint report, Cholesky pivot handling."""

import math

import numpy as np
import pytest
from scenarios import USER_ECEF, exact_rows, iov_orbit

from firmware_ref import solver as kern
from firmware_ref import workspace as wsp
from firmware_ref.constants import C_MPS
from firmware_ref.geometry import enu_basis, geodetic_from_ecef
from firmware_ref.models import dll_sigma_m, fll_sigma_mps, predict, tropo_delay_and_rate, tropo_zenith_m
from firmware_ref.status import SINGULAR


@pytest.fixture(scope="module")
def rows():
    return exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 40.0))


def test_partials_match_finite_differences(rows):
    """Range and range-rate partials, the light time's own dependence on r included, agree with
    central differences of the model to ~1e-8 relative."""
    for i in range(len(rows["t_rx_s"])):
        s, v = rows["sat_pos_m"][i], rows["sat_vel_mps"][i]
        out = predict(*s, *v, *USER_ECEF)
        grad_rho, grad_rr = np.array(out[2:5]), np.array(out[5:8])
        for k in range(3):
            d = np.zeros(3)
            d[k] = 0.5
            up, dn = predict(*s, *v, *(USER_ECEF + d)), predict(*s, *v, *(USER_ECEF - d))
            assert up[0] - dn[0] == pytest.approx(grad_rho[k], abs=1e-8)
            assert up[1] - dn[1] == pytest.approx(grad_rr[k], rel=1e-7, abs=1e-12)


def test_troposphere_gradients_match_finite_differences(rows):
    """Slant delay and delay-rate gradients (position), against central differences of the same
    model with the zenith delay, up vector and geometry all re-evaluated at the moved point."""
    lat, lon, h = geodetic_from_ecef(*USER_ECEF)

    def tropo_at(r, s, v):
        la, lo, hh = geodetic_from_ecef(*r)
        zen = tropo_zenith_m(la, hh)
        dzen = 0.5 * (tropo_zenith_m(la, hh + 1.0) - tropo_zenith_m(la, hh - 1.0))
        o = predict(*s, *v, *r)
        return tropo_delay_and_rate(zen, dzen, *enu_basis(la, lo)[6:9], *o[8:11], *o[11:14], o[0],
                                    np.linalg.norm(r))

    for i in range(len(rows["t_rx_s"])):
        s, v = rows["sat_pos_m"][i], rows["sat_vel_mps"][i]
        out = tropo_at(USER_ECEF, s, v)
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1.0
            up, dn = tropo_at(USER_ECEF + d, s, v), tropo_at(USER_ECEF - d, s, v)
            assert 0.5 * (up[0] - dn[0]) == pytest.approx(out[2 + k], rel=2e-3, abs=1e-9)
            assert 0.5 * (up[1] - dn[1]) == pytest.approx(out[5 + k], rel=2e-3, abs=1e-11)


def test_tracking_noise_formulas_at_45_dbhz():
    # DLL: B d / (2 C/N0) chip^2 with B = 1 Hz, d = 0.5, chip = 293 m; FLL at 20 ms, 1 Hz
    cn0 = 10 ** 4.5
    dll = C_MPS / 1.023e6 * math.sqrt(0.5 / (2 * cn0) * (1 + 2 / (0.02 * cn0 * 1.5)))
    assert dll_sigma_m(45.0, 1.023e6, 1.0, 0.5, 0.02) == pytest.approx(dll, rel=1e-12)
    fll = math.sqrt(4 / cn0 * (1 + 1 / (0.02 * cn0))) / (2 * math.pi * 0.02) * C_MPS / 1593.3225e6
    assert fll_sigma_mps(45.0, 1593.3225e6, 1.0, 0.02) == pytest.approx(fll, rel=1e-12)
    assert 0.5 < dll < 1.0 and 0.01 < fll < 0.03   # the sizes DESIGN.md assumes
    assert dll_sigma_m(35.0, 1.023e6, 1.0, 0.5, 0.02) > 3 * dll   # noise grows as C/N0 falls


def test_footprint_formula_and_report():
    for n_max, k_max in [(1, 0), (64, 1), (2048, 4), (4096, 8)]:
        exact = wsp.footprint_bytes(n_max, k_max)
        assert 0 <= exact - wsp.footprint_estimate(n_max, k_max) < 32   # alignment padding only
        assert sum(b for _n, _o, b in wsp.footprint(n_max, k_max)) <= exact
    table = wsp.footprint_table()
    assert "meas_sat_pos_m" in table and str(wsp.footprint_bytes()) in table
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
