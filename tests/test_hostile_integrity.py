"""Hostile faults on the measurements: the chi-square test cannot be argued out of a fault.

A fault that looks like the ionosphere (code and Doppler diverging) is what the estimated scale
and the test's shape process are there to absorb; neither may absorb a fault whole. Each test here
failed on the tree before its fix: a range-rate step of 1 m/s on half a pass drove the scale to -26,
the shape process sized by that scale whitened the step, and the test passed a fix 153 m off with
sigma_h 8 m.
"""

import numpy as np
import pytest
from scenarios import USER_ECEF, exact_rows, iov_orbit

from firmware_ref.api import Measurements, SspSolver
from firmware_ref.constants import FREQ_X1_HZ
from host_tools import ionosphere as io
from host_tools.emulator import emulate
from host_tools.meas_faults import K_SIGMA, SIZES, inject, sweep
from host_tools.scenarios import scenario


def _solve(meas, **settings):
    s = SspSolver(**settings)
    s.load(meas)
    return s.solve()


@pytest.fixture(scope="module")
def typical_days():
    """iov-outdoor-typical on the two seeds the step was found on."""
    return {seed: emulate(scenario("iov-outdoor-typical"), seed) for seed in (13, 29)}


@pytest.mark.parametrize("seed", [13, 29])
@pytest.mark.parametrize("step", [0.5, 1.0, 3.76])
def test_a_range_rate_step_on_half_a_pass_fails_the_test(typical_days, seed, step):
    """Before: steps of 1 and 3.76 m/s passed the test on seed 13 (fixes 153 and 605 m off, scale
    -26 and -101)."""
    sol = _solve(inject(typical_days[seed].meas, "rr-step", step))
    assert sol.ecef_m is not None and not sol.chi2_test_passed, (sol.chi2_test, sol.chi2_threshold)


def test_the_nominal_pass_still_passes(typical_days):
    for ses in typical_days.values():
        sol = _solve(ses.meas)
        assert sol.chi2_test_passed and sol.iono_scale_plausible and sol.exclusion_isolated


def _scaled_rows(scale):
    """Exact rows delayed by the typical day's broadcast set times ``scale`` (the solver is given the
    set as is)."""
    alpha, beta = io.broadcast_coefficients("typical")
    truth = io.KlobucharTruth(alpha, beta, 18.0 * 3600.0, scale=scale)
    rows = exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 2.0), bias_m=3e4, drift_mps=-2.0,
                      freq_hz=FREQ_X1_HZ, ionosphere=truth)
    from firmware_ref.settings import klobuchar_settings
    return Measurements.from_columns(**rows), klobuchar_settings(alpha, beta, 18.0 * 3600.0)


@pytest.mark.parametrize("scale,plausible", [(1.6, True), (0.0, True), (-3.0, False), (25.0, False)])
def test_an_ionosphere_scale_outside_its_physical_range_fails_the_test(scale, plausible):
    """Exact rows whose ionosphere is the set's times ``scale``: the fit is exact (white chi-square
    near 0) and its scale the truth's, but a negative delay (code advanced: no ionosphere does that)
    or 25 times the model is no physical ionosphere, and the test says so."""
    meas, iono = _scaled_rows(scale)
    sol = _solve(meas, use_tropo=0, **iono)
    assert sol.ecef_m is not None and abs(sol.clocks[0].iono_scale - scale) < 1e-2   # the prior pulls 25 by 5e-3
    assert sol.iono_scale_plausible is plausible
    assert sol.chi2_test_passed is plausible
    assert sol.to_json_dict()["integrity"]["iono_scale_plausible"] is plausible


@pytest.mark.parametrize("share,isolated", [(0.05, True), (0.15, False)])
def test_an_exclusion_of_more_than_a_tenth_of_the_observations_fails_the_test(typical_days, share, isolated):
    """Fault exclusion is for outliers; before, a step on half a pass's pseudoranges (seeds 30,001,
    30,006, 30,018) was excluded in part (17-20 % of the observations) and the rest passed the test
    45-106 m off. Here: ``share`` of the pseudoranges 100 m off and of the range-rates 5 m/s off, at
    random rows; at 5 % (the exclusion's own test) the fix stands, at 15 % it fails the test."""
    from dataclasses import replace
    meas = typical_days[13].meas
    n = len(meas)
    rng = np.random.default_rng(7)
    pr, dopp = np.array(meas.pr_m, copy=True), np.array(meas.dopp_hz, copy=True)
    pr[rng.choice(n, int(share * n), replace=False)] += 100.0
    rows = rng.choice(n, int(share * n), replace=False)
    dopp[rows] -= 5.0 * meas.freq_hz[rows] / 299792458.0
    sol = _solve(replace(meas, pr_m=pr, dopp_hz=dopp))
    total = sol.n_pr + sol.n_rr + sol.n_rejected
    assert sol.ecef_m is not None and (sol.n_rejected > 0.1 * total) is not isolated, (sol.n_rejected, total)
    assert sol.exclusion_isolated is isolated and sol.chi2_test_passed is isolated


@pytest.mark.parametrize("level", ["typical", "active"])
def test_a_range_rate_step_either_fails_the_test_or_barely_moves_the_fix(level):
    """The sweep over range-rate steps of 0.02-10 m/s (seeds 31,000-31,002, not used for any
    choice): each faulted solve fails the test or stays within K_SIGMA formal sigma of the clean
    fix. The ramps and pseudorange steps are not yet held to this (docs/solver.md)."""
    from dataclasses import replace
    sc = scenario("iov-outdoor-typical")
    sc = replace(sc, errors=replace(sc.errors, iono_level=level))
    outcomes = []
    for seed in range(31000, 31003):
        ses = emulate(sc, seed)
        outcomes += sweep(ses.meas, ses.user_ecef, seed, kinds=("rr-step",))
    assert len(outcomes) == 3 * len(SIZES["rr-step"])
    bad = [(o.seed, o.size, round(o.moved_h_m / o.sigma_h_m, 1)) for o in outcomes if o.undetected_too_far]
    assert not bad, f"passed the test and moved beyond {K_SIGMA} sigma: {bad}"
    # the large steps are all caught
    assert not any(o.passed for o in outcomes if o.size >= 0.2)
