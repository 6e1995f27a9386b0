"""Issue 2, test 1: exact, noise-free data from the independent inertial-frame generator.

Tolerances: position 1 cm, bias 1 cm, drift 1 mm/s. What is seen in practice is ~1e-6 m or better,
so these tests fail on any model error (a missing Sagnac term costs ~10 m, the light-time factor
in the range-rate ~1 m).
"""

import numpy as np
import pytest
from scenarios import CLOCK_STEP_M, THREE_PASS_TIMES, USER_ECEF, exact_rows, iov_orbit, one_clock_passes, stack

from firmware_ref.api import SspSolver, enu_error
from firmware_ref.constants import FREQ_X5_HZ
from firmware_ref.settings import SOLVER_GN, SOLVER_LM
from firmware_ref.status import Status

ONE_PASS_T = np.arange(100.0, 540.0, 1.0)
PASSES = list(zip(THREE_PASS_TIMES, (1523.4, -820.0, 77.7), (-41.2, 12.5, 3.3)))


def solve(meas, init=None, **settings):
    s = SspSolver(**settings)
    s.load(meas)
    return s.solve(init)


def assert_exact(sol, truth_clocks, pos_tol=0.01, bias_tol=0.01, drift_tol=1e-3):
    assert sol.status == Status.CONVERGED, sol.status
    err = np.linalg.norm(sol.ecef_m - USER_ECEF)
    assert err < pos_tol, f"position error {err} m"
    for c, (bias, drift) in zip(sol.clocks, truth_clocks):
        if bias is not None:
            assert abs(c.bias_m - bias) < bias_tol, (c.pass_id, c.bias_m, bias)
        assert abs(c.drift_mps - drift) < drift_tol, (c.pass_id, c.drift_mps, drift)


@pytest.mark.parametrize("solver", [SOLVER_GN, SOLVER_LM])
def test_one_pass_cold_start(solver):
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, ONE_PASS_T, bias_m=1234.5, drift_mps=-56.7))
    sol = solve(meas, solver=solver, use_tropo=0)
    assert_exact(sol, [(1234.5, -56.7)])
    assert sol.n_candidates >= 2          # both mirror candidates were tried
    assert sol.rms_pr_m < 1e-3 and sol.rms_rr_mps < 1e-4


@pytest.mark.parametrize("solver", [SOLVER_GN, SOLVER_LM])
def test_three_passes_own_clocks(solver):
    parts = [exact_rows(iov_orbit(), USER_ECEF, t, pass_id=k, bias_m=b, drift_mps=d)
             for k, (t, b, d) in enumerate(PASSES)]
    sol = solve(stack(*parts), solver=solver, use_tropo=0)
    # 6 + 3k, k = 2 with LM (the ionosphere scales), 5 + 2k with Gauss-Newton
    assert len(sol.clocks) == 3 and sol.cov_state.shape == ((12, 12) if solver == SOLVER_LM else (9, 9))
    assert_exact(sol, [(b, d) for _t, b, d in PASSES])


def test_two_satellites_share_one_clock():
    t = np.arange(100.0, 370.0, 1.0)
    second = iov_orbit(node_offset_deg=-8.0, arg_lat_deg=30.0)
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, t, sv=1, bias_m=-300.0, drift_mps=20.0),
                 exact_rows(second, USER_ECEF, t, sv=2, bias_m=-300.0, drift_mps=20.0))
    sol = solve(meas, use_tropo=0)
    assert_exact(sol, [(-300.0, 20.0)])
    assert sol.n_used == 2 * t.size


def test_doppler_only_pass_pins_bias():
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, ONE_PASS_T, drift_mps=-56.7, with_pr=False))
    sol = solve(meas, use_tropo=0)
    assert sol.clocks[0].bias_pinned and sol.clocks[0].bias_m is None
    assert_exact(sol, [(None, -56.7)])
    assert np.all(sol.cov_state[3, :] == 0.0)        # pinned state carries no false information


def test_code_only_pass():
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, ONE_PASS_T, bias_m=50.0, drift_mps=2.0,
                            with_dopp=False))
    sol = solve(meas, init=USER_ECEF + 2000.0, use_tropo=0)
    assert_exact(sol, [(50.0, 2.0)])


def test_troposphere_model_and_rate_match_exact_slant_delay():
    """The generator adds the slant delay and differentiates it numerically; the solver's analytic
    rate term must agree (at low elevation it is worth ~0.1 m/s)."""
    t = np.arange(100.0, 540.0, 1.0)
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, t, bias_m=10.0, drift_mps=1.0, with_tropo=True))
    sol = solve(meas, use_tropo=1)
    assert_exact(sol, [(10.0, 1.0)])
    assert sol.rms_rr_mps < 1e-4
    off = solve(meas, use_tropo=0)   # ignoring a real delay must show: metres of error
    assert np.linalg.norm(off.ecef_m - USER_ECEF) > 1.0


def test_x5_carrier():
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, ONE_PASS_T, bias_m=1.0, drift_mps=0.5,
                            freq_hz=FREQ_X5_HZ))
    assert_exact(solve(meas, use_tropo=0), [(1.0, 0.5)])


def test_enu_error_is_zero_at_truth_and_axes_are_local():
    assert np.allclose(enu_error(USER_ECEF, USER_ECEF), 0.0)
    up = USER_ECEF / np.linalg.norm(USER_ECEF)
    assert enu_error(USER_ECEF + 10.0 * up, USER_ECEF)[2] == pytest.approx(10.0, abs=0.04)


def test_clock_prior_on_one_oscillator_stepped_by_milliseconds():
    """Issue 19, section 4: three passes of one receiver clock (one drift, the bias running on
    between passes), which the receiver stepped by whole milliseconds at each pass as it keeps its
    bias within one: with the clock prior the fix stays exact, the prior's pseudo-observations add
    2 degrees of freedom a link and nothing to chi-square (the steps fall on its modulus)."""
    from host_tools.clock import clock_prior_q, oscillator

    parts, truth = one_clock_passes(report_steps=False)
    q = clock_prior_q(oscillator("tcxo"))
    off = solve(stack(*parts), use_tropo=0)
    on = solve(stack(*parts), use_tropo=0, clock_prior=1, **q)
    assert_exact(on, truth)
    assert on.dof == off.dof + 4 and on.chi2 < 1e-6
    # a clock that jumped by 1 km between passes (no whole step): the prior's chi-square says so
    parts[2] = exact_rows(iov_orbit(), USER_ECEF, THREE_PASS_TIMES[2], pass_id=2, bias_m=truth[2][0] + 1e3,
                          drift_mps=truth[2][1])
    jumped = solve(stack(*parts), use_tropo=0, clock_prior=1, **q)
    assert jumped.chi2 > 1e3 * max(on.chi2, 1e-9)


def test_clock_prior_with_the_receiver_s_reported_clock_adjustments():
    """The receiver reports how far it stepped its clock back at each pass (clk_adj_ms, one value
    a pass): the bias link then holds exactly, so a clock that jumped by one whole millisecond more
    than reported, which the modulo link cannot see, is a chi-square of thousands; the fix with the
    true adjustments stays exact. Adjustments that change within a pass are refused, naming the row."""
    from dataclasses import replace

    from firmware_ref.api import InputError
    from host_tools.clock import clock_prior_q, oscillator

    parts, truth = one_clock_passes(report_steps=True)
    q = clock_prior_q(oscillator("ocxo"))
    meas = stack(*parts)
    on = solve(meas, use_tropo=0, clock_prior=1, **q)
    assert_exact(on, truth)
    assert on.chi2 < 1e-6
    # one more whole millisecond on the last pass than the receiver reported
    late = meas.pass_id == 2
    stepped = replace(meas, pr_m=np.where(late, meas.pr_m + CLOCK_STEP_M, meas.pr_m))
    modulo = solve(replace(stepped, clk_adj_ms=None), use_tropo=0, clock_prior=1, **q)
    reported = solve(stepped, use_tropo=0, clock_prior=1, **q)
    assert modulo.chi2 < 1e-6
    assert reported.chi2 > 1e3
    # a value that changes within a pass
    adj = meas.clk_adj_ms.copy()
    k = int(np.flatnonzero(late)[5])
    adj[k] += 1.0
    with pytest.raises(InputError, match=rf"row {k}: clk_adj_ms .* within one"):
        SspSolver(clock_prior=1, **q).load(replace(meas, clk_adj_ms=adj))
    adj[k] = np.inf
    with pytest.raises(InputError, match=rf"row {k}: column 'clk_adj_ms': infinite"):
        SspSolver().load(replace(meas, clk_adj_ms=adj))


def test_clock_prior_needs_the_weighted_solver():
    from firmware_ref.settings import SettingsError

    with pytest.raises(SettingsError, match="clock_prior"):
        SspSolver(solver=SOLVER_GN, clock_prior=1)
    # a record made by hand (or over a bus) gets the same refusal from the kernel
    from firmware_ref import solver as kern
    from firmware_ref.settings import make_settings
    from firmware_ref.workspace import allocate

    st = make_settings(clock_prior=1)
    st.solver = SOLVER_GN
    assert kern.settings_check(st, 50) == Status.INVALID_SETTINGS
    assert kern.prepare(allocate(64, 2), st) == Status.INVALID_SETTINGS
