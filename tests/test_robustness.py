"""Solver robustness (issue 8, in part): cold start over emulated passes, the AMBIGUOUS status,
the iteration bound, and fault detection and exclusion of gross errors."""

from dataclasses import replace

import numpy as np
import pytest

from firmware_ref.api import SspSolver, enu_error
from firmware_ref.sizes import MAX_CANDIDATES
from firmware_ref.status import Status
from host_tools.emulator import Errors, emulate
from host_tools.scenarios import scenario

WHITE = replace(Errors.none(), tracking_noise=True)


def iter_passes(seed=0):
    """Users from -60 to 60 deg, Pulsar-0 and FOC satellites, passes culminating above 20 deg,
    white tracking noise only (exact geometry otherwise)."""
    rng = np.random.default_rng(seed)
    k = 0
    while True:
        lat, lon = float(rng.uniform(-60, 60)), float(rng.uniform(-180, 180))
        if k % 2 == 0:
            sc = replace(scenario("iov-outdoor"), user_lla=(lat, lon, 0.0), errors=WHITE, min_max_elevation_deg=20.0,
                         iov_node_offset_deg=float(rng.uniform(-25, 25)), iov_arg_lat_deg=float(rng.uniform(0, 360)),
                         search_s=86400.0)
        else:
            sc = replace(scenario("foc-lat0"), user_lla=(lat, lon, 0.0), errors=WHITE, min_max_elevation_deg=20.0,
                         mask_deg=10.0)
        k += 1
        try:
            yield emulate(sc, k)
        except ValueError:
            continue   # no qualifying pass in the search window


def random_passes(n, seed=0):
    gen = iter_passes(seed)
    return [next(gen) for _ in range(n)]


def outcome(ses):
    s = SspSolver(use_tropo=0)
    s.load(ses.meas)
    sol = s.solve()
    if not sol.status.has_estimate:
        return "failed", sol
    err = np.linalg.norm(enu_error(sol.ecef_m, ses.user_ecef))
    right = err < 5.0 * np.sqrt(np.trace(sol.cov_ecef_m2))
    if sol.status == Status.AMBIGUOUS:
        return "ambiguous", sol
    return ("right" if right else "wrong"), sol


def test_cold_start_over_forty_passes():
    results = [outcome(ses)[0] for ses in random_passes(40, seed=1)]
    print({k: results.count(k) for k in set(results)})
    assert results.count("wrong") == 0
    assert results.count("right") >= 39


@pytest.mark.slow
def test_cold_start_issue_criterion_over_two_hundred_passes():
    """Issue 8's criterion: at least 99 % right, none of the rest converged on the wrong side
    (measured: 220 of 220; about 80 s, hence slow)."""
    results = [outcome(ses)[0] for ses in random_passes(220, seed=0)]
    print({k: results.count(k) for k in set(results)})
    assert results.count("right") >= 0.99 * len(results) and results.count("wrong") == 0


def test_overhead_pass_from_30_km_and_from_no_start():
    ses = next(s for s in iter_passes(seed=2) if s.passes[0].max_elevation_deg > 80.0)
    s = SspSolver(use_tropo=0)
    s.load(ses.meas)
    cold = s.solve()
    up = ses.user_ecef / np.linalg.norm(ses.user_ecef)
    east = np.cross([0.0, 0.0, 1.0], up)
    east /= np.linalg.norm(east)
    warm = s.solve(ses.user_ecef + 30e3 * east)
    for sol in (cold, warm):
        assert sol.status == Status.CONVERGED
        assert np.linalg.norm(sol.ecef_m - ses.user_ecef) < 5.0 * np.sqrt(np.trace(sol.cov_ecef_m2))


def test_ambiguous_status_reports_the_other_fit():
    ses = random_passes(1, seed=3)[0]
    # this pass's mirror fit is 116 km up, which the default height limit (100 km) refuses: allow it
    loose = SspSolver(use_tropo=0, ambiguity_dchi2=1e15, ambiguity_min_sep_m=0.0, height_max_m=1e7)
    loose.load(ses.meas)
    sol = loose.solve()
    # any distinct second fit is 'about as good' under this threshold
    assert sol.status == Status.AMBIGUOUS and sol.alternative_ecef_m is not None
    assert np.linalg.norm(sol.alternative_ecef_m - sol.ecef_m) > 0.0
    strict = SspSolver(use_tropo=0, ambiguity_dchi2=0.0)
    strict.load(ses.meas)
    assert strict.solve().status == Status.CONVERGED


def test_cold_start_is_bounded():
    ses = random_passes(1, seed=4)[0]
    s = SspSolver(use_tropo=0)
    s.load(ses.meas)
    sol = s.solve()
    assert sol.n_candidates <= MAX_CANDIDATES
    assert sol.total_iterations <= (MAX_CANDIDATES + 1) * s.st.max_iter


def test_gross_errors_are_excluded_and_reported():
    """5 % of pseudoranges 100 m off and 5 % of range-rates 5 m/s off: exactly those are excluded,
    and the fix stays within twice the clean solution's formal sigma."""
    ses = emulate(replace(scenario("iov-outdoor"), errors=WHITE), 5)
    s = SspSolver(use_tropo=0)
    s.load(ses.meas)
    clean = s.solve()
    assert clean.n_rejected == 0                     # white noise at its stated sigma loses nothing
    m = ses.meas
    rng = np.random.default_rng(5)
    n = len(m)
    bad_pr = rng.choice(n, n // 20, replace=False)
    bad_rr = rng.choice(n, n // 20, replace=False)
    m.pr_m = m.pr_m.copy()
    m.pr_m[bad_pr] += 100.0
    m.dopp_hz = m.dopp_hz.copy()
    m.dopp_hz[bad_rr] += 5.0 * m.freq_hz[bad_rr] / 299792458.0
    s.load(m)
    sol = s.solve()
    assert sol.status == Status.CONVERGED
    assert set(sol.excluded_pr_rows) == set(bad_pr.tolist()) and set(sol.excluded_rr_rows) == set(bad_rr.tolist())
    assert sol.n_rejected == 2 * (n // 20)
    assert np.linalg.norm(sol.ecef_m - clean.ecef_m) < 2.0 * clean.sigma_h_m
    off = SspSolver(use_tropo=0, fde=0)
    off.load(m)
    assert np.linalg.norm(off.solve().ecef_m - clean.ecef_m) > 10.0 * clean.sigma_h_m   # what it saves


def test_one_noisy_pass_of_three_is_reweighted():
    """One of three passes with ten times the noise its C/N0 claims: per-pass weighting finds the
    factor and recovers the two-pass accuracy (and an honest sigma); without it the fix is worse
    and over-confident. RMS over 8 seeds."""
    from firmware_ref.constants import C_MPS

    out = {"two": [], "noisy": [], "reweighted": []}
    for seed in range(8):
        ses = emulate(replace(scenario("iov-outdoor-3pass", "none"), oscillator="ideal"), seed)
        m = ses.meas
        rng = np.random.default_rng(seed)
        k = np.where(m.pass_id == 2, 10.0, 1.0)
        m.pr_m = m.pr_m + rng.standard_normal(len(m)) * ses.sigma_pr_m * k
        m.dopp_hz = m.dopp_hz - rng.standard_normal(len(m)) * ses.sigma_rr_mps * k * m.freq_hz / C_MPS
        keep = m.pass_id != 2
        two = m.select(keep)
        for name, meas, kw in (("two", two, {}), ("noisy", m, {"reweight": 0}), ("reweighted", m, {})):
            s = SspSolver(use_tropo=0, **kw)
            s.load(meas)
            sol = s.solve(ses.user_ecef + 500.0)
            e = enu_error(sol.ecef_m, ses.user_ecef)
            out[name].append((np.hypot(e[0], e[1]), sol.sigma_h_m, s.ws.pass_scale_pr[2]))
    rms = {k: float(np.sqrt(np.mean(np.array(v)[:, 0] ** 2))) for k, v in out.items()}
    sig = {k: float(np.mean(np.array(v)[:, 1])) for k, v in out.items()}
    print(rms, sig)
    assert rms["reweighted"] < 1.3 * rms["two"] and rms["noisy"] > 1.5 * rms["reweighted"]
    assert 7.0 < np.mean(np.array(out["reweighted"])[:, 2]) < 13.0        # the factor of ten, found
    assert sig["reweighted"] == pytest.approx(sig["two"], rel=0.25)       # an honest sigma again


def test_height_aiding_tightens_a_single_pass_and_is_off_by_default(tmp_path):
    import json
    import subprocess
    import sys

    from firmware_ref.measlog import write_log

    ses = emulate(replace(scenario("iov-outdoor"), errors=WHITE), 8)
    h_true = scenario("iov-outdoor").user_lla[2]
    plain = SspSolver(use_tropo=0)
    plain.load(ses.meas)
    a = plain.solve()
    assert plain.st.use_height_aid == 0
    aided = SspSolver(use_tropo=0, use_height_aid=1, height_aid_m=h_true, height_aid_sigma_m=1.0)
    aided.load(ses.meas)
    b = aided.solve()
    assert b.status == Status.CONVERGED and b.dof == a.dof + 1
    assert b.sigma_h_m < 0.8 * a.sigma_h_m and b.sigma_v_m < 1.0
    assert np.linalg.norm(b.ecef_m - ses.user_ecef) < 5 * b.sigma_h_m
    log = tmp_path / "p.csv"
    write_log(log, ses.meas)
    p = subprocess.run([sys.executable, "-m", "firmware_ref.cli", str(log), "--no-tropo", "--json",
                        "--height-aid", f"{h_true},1"], capture_output=True, text=True)
    out = json.loads(p.stdout)
    assert out["height_aid"] == {"h_m": h_true, "sigma_m": 1.0} and out["sigma_h_m"] < 0.8 * a.sigma_h_m
    p = subprocess.run([sys.executable, "-m", "firmware_ref.cli", str(log), "--height-aid", "40"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "--height-aid wants H,SIGMA" in p.stderr


def test_integrity_outputs():
    """White noise at its stated sigma: the chi-square test passes and the bound holds. With every
    emulator error on a typical day (an ionosphere whose shape neither the broadcast set nor its
    estimated scale follows, troposphere, clock wander the model lacks) the white chi2 is far over
    the threshold, the test, which whitens the ionosphere's shape, passes, and the bound is still
    inflated by sqrt(chi2 / dof); a 5 m step on half the pass's pseudoranges fails the test."""
    white = emulate(replace(scenario("iov-outdoor"), errors=WHITE), 9)
    s = SspSolver(use_tropo=0)
    s.load(white.meas)
    a = s.solve()
    assert a.chi2_test_passed and a.chi2 < a.chi2_threshold and a.chi2_test <= a.chi2
    assert np.linalg.norm(enu_error(a.ecef_m, white.user_ecef)[:2]) < a.horizontal_error_bound_m
    full = emulate(scenario("iov-outdoor-typical"), 9)
    s.st.use_tropo = 1
    s.load(full.meas)
    b = s.solve()
    assert b.chi2 > 2.0 * b.chi2_threshold and b.chi2_test < b.chi2_threshold and b.chi2_test_passed
    # sigma_major >= sigma_h / sqrt(2), so the inflated bound is at least this
    assert b.horizontal_error_bound_m >= 0.99 * 5.33 * b.sigma_h_m / np.sqrt(2.0) * np.sqrt(b.chi2 / b.dof)
    assert np.linalg.norm(enu_error(b.ecef_m, full.user_ecef)[:2]) < b.horizontal_error_bound_m
    t = full.meas.t_rx_s
    s.load(replace(full.meas, pr_m=full.meas.pr_m + np.where(t >= np.median(t), 5.0, 0.0)))
    c = s.solve()
    assert not c.chi2_test_passed and c.chi2_test > c.chi2_threshold
    assert c.to_json_dict()["integrity"]["chi2_test_passed"] is False
    # without the shape process the test is the white one again, and fails on the nominal day
    s.st.consider_iono_shape_rel = 0.0
    s.load(full.meas)
    d = s.solve()
    assert d.chi2_test == d.chi2 and not d.chi2_test_passed


def test_many_robust_rounds_keep_the_iteration_record_bounded():
    """Indoors (a minute of attenuated, multipath-hit data) exclusion runs several rounds: the total
    iteration count may pass MAX_ITER while the record holds the last round only."""
    from firmware_ref.sizes import MAX_ITER

    for seed in range(4):
        ses = emulate(scenario("iov-indoor"), seed)
        s = SspSolver()
        s.load(ses.meas)
        sol = s.solve()
        assert sol.status.has_estimate
        assert len(sol.iteration_record) <= MAX_ITER and len(sol.iteration_record) <= sol.iterations


# each K_MAX is a numba type of its own (60-95 s of compilation from an empty cache, measured in
# CI): the default run keeps K_MAX 1, where the overlap was worst, and the shipped K_MAX 4
@pytest.mark.parametrize("k_max", [pytest.param(0, marks=pytest.mark.slow), 1,
                                   pytest.param(2, marks=pytest.mark.slow), 4])
def test_the_scan_chi_square_is_the_solvers_at_every_state_size(k_max):
    """scan_chi2 (one model pass, each pass's clocks and the chi-square from per-pass sums) equals
    the chi-square of a full evaluation at those clocks, for workspaces of every K_MAX: the sums
    live in the normal matrices, whose rows are narrower than the sums at small K_MAX (read by row,
    pass 0's sums ran into pass 1's: 3.8e6 times the chi-square at K_MAX 1)."""
    from firmware_ref import solver as kern
    from firmware_ref.kernels.coldstart import scan_chi2
    from firmware_ref.kernels.passclocks import clock_sums, pass_clocks

    rng = np.random.default_rng(2)
    ses = emulate(replace(scenario("iov-outdoor-3pass"), errors=WHITE), 3)
    m = ses.meas
    part = m.select(np.flatnonzero(m.pass_id <= min(k_max, 1)))
    s = SspSolver(k_max=k_max)
    s.load(part)
    ws, st = s.ws, s.st
    assert kern.prepare(ws, st) == 0
    for offset in (np.zeros(3), rng.normal(0.0, 2e4, 3)):
        r = ses.user_ecef + offset
        ws.x[:3] = r
        kern.init_clocks(ws, st)   # the ionosphere scales' start
        pr_sums, rr_sums, _h = clock_sums(ws, st, *r, 1)
        for p in range(ws.n_pass):
            ws.x[3 + 2 * p], ws.x[4 + 2 * p] = pass_clocks(ws, pr_sums, rr_sums, p)[:2]
        full, _cost = kern.accumulate(ws, st, ws.x, kern.ACC_COST, ws.normal, ws.rhs, ws.normal_trial)
        # both in double precision (5e-12 apart, measured); the overlap this guards against was 1 % at K_MAX 2
        assert scan_chi2(ws, st, *r, 1) == pytest.approx(full, rel=1e-8)


def test_the_clock_start_reads_every_nth_row_so_that_the_shortest_pass_keeps_its_minimum():
    """init_clocks takes each pass's clocks by the scan's rule from every n-th row, n such that the
    shortest pass keeps CLOCK_INIT_ROWS: a 454-row pass is read every 14th row, near the all-row
    clocks at the truth (measured 0.32 m, 1 mm/s) and, 2.6 km off, within the km-size trends the
    position puts in the residuals (31 m, 0.10 m/s); a pass shorter than twice that minimum is read
    row by row, the all-row clocks exactly."""
    from firmware_ref import solver as kern
    from firmware_ref.kernels.estimators import CLOCK_INIT_ROWS
    from firmware_ref.kernels.passclocks import clock_sums, pass_clocks

    ses = emulate(replace(scenario("iov-outdoor"), errors=WHITE), 3)
    for rows, (bias_tol, drift_tol) in ((len(ses.meas), (1.0, 0.005)), (2 * CLOCK_INIT_ROWS - 1, (0.0, 0.0))):
        s = SspSolver()
        s.load(ses.meas.select(np.arange(rows)))
        ws, st = s.ws, s.st
        assert kern.prepare(ws, st) == 0
        for offset, scale in ((np.zeros(3), 1.0), (np.array([2000.0, -1500.0, 800.0]), 40.0)):
            ws.x[:3] = ses.user_ecef + offset
            kern.init_clocks(ws, st)
            pr_sums, rr_sums, _h = clock_sums(ws, st, *ws.x[:3], 1)
            every_row = np.array(pass_clocks(ws, pr_sums, rr_sums, 0)[:2])
            off = np.abs(ws.x[3:5] - every_row)
            assert off[0] <= scale * bias_tol and off[1] <= scale * drift_tol, (rows, offset, off)


def test_same_fit_rule_tells_one_optimum_from_two():
    """The cold start keeps its last candidate's solve for the best when both converged to one
    optimum (coldstart._same_fit: same status, fixes within step_tol_m, chi-squares within
    COST_REL_EPS); a fix farther apart, a chi-square really different or another status is a
    different fit, which is solved again."""
    from firmware_ref.kernels.coldstart import _same_fit
    from firmware_ref.kernels.estimators import COST_REL_EPS

    s = SspSolver()
    ws, st = s.ws, s.st
    tol = float(st.step_tol_m)

    def pair(dx, chi2_b, status_b=0):
        ws.cand_status[0], ws.cand_status[1] = 0, status_b
        ws.cand_final_pos_m[0] = (1.2e6, -4.3e6, 4.5e6)
        ws.cand_final_pos_m[1] = ws.cand_final_pos_m[0] + np.array([dx, 0.0, 0.0])
        ws.cand_chi2[0], ws.cand_chi2[1] = 1548.8, chi2_b
        return bool(_same_fit(ws, st, 0, 1))

    assert pair(0.5 * tol, 1548.8 * (1 + 0.5 * COST_REL_EPS))
    assert not pair(2.0 * tol, 1548.8)
    assert not pair(0.0, 1548.8 * (1 + 3 * COST_REL_EPS))
    assert not pair(0.0, 1548.8, status_b=int(Status.ITERATION_CAP))


def _bisection_median(z2, steps):
    """The robust scale's median as the plain bisection takes it, one step a pass (the reference
    its one-pass-for-four-steps form must equal bit for bit)."""
    k = len(z2) // 2
    lo, hi = 0.0, float(np.sqrt(z2.max()))
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if np.count_nonzero(z2 <= mid * mid) >= k + 1:
            hi = mid
        else:
            lo = mid
    return hi


def test_the_robust_scale_takes_the_plain_bisections_steps():
    """_robust_scale (four bisection steps a pass over the rows) returns what the bisection taken
    step by step returns, to the last bit, over heavy-tailed residuals, tied ones, one pass's rows
    and both observables; and that median is the sorted one's to the bisection's 2^-40."""
    from firmware_ref.kernels.robust import MEDIAN_BISECTIONS, _abs_z2, _robust_scale

    ses = emulate(replace(scenario("iov-outdoor-3pass", "none"), errors=WHITE), 1)
    s = SspSolver(use_tropo=0)
    s.load(ses.meas)
    s.solve()
    ws, st = s.ws, s.st
    n = int(ws.n_meas)
    compared = 0
    for trial in range(12):
        rng = np.random.default_rng(trial)
        ws.meas_res_pr_m[:n] = (rng.standard_t(2, n) * 10.0 ** rng.uniform(-1, 2)).astype(np.float32)
        ws.meas_res_rr_mps[:n] = rng.normal(0.0, 0.05, n).astype(np.float32)
        if trial % 3 == 0:
            ws.meas_res_pr_m[:n] = np.round(ws.meas_res_pr_m[:n])      # ties, and zeros
        for use_pr in (True, False):
            for p in range(-1, int(ws.n_pass)):
                z2 = np.array([_abs_z2(ws, st, i, use_pr, p) for i in range(n)])
                z2 = z2[z2 >= 0.0]
                hi = _bisection_median(z2, MEDIAN_BISECTIONS)
                assert _robust_scale(ws, st, use_pr, p) == max(1.0, 1.4826 * hi)
                assert abs(hi - np.sort(np.sqrt(z2))[len(z2) // 2]) <= 2.0 ** -39 * np.sqrt(z2.max())
                compared += 1
    assert compared == 12 * 2 * (1 + int(ws.n_pass))


@pytest.mark.parametrize("case", ["clean", "outliers", "noisy pass"])
def test_the_covariance_is_the_final_estimates(case):
    """The covariance is formed before the robust stages (they start from its residuals) and again
    when they exclude or reweight: what the solve reports is what a fresh evaluation at its
    estimate and weights gives, bit for bit, whether they changed something or not."""
    from firmware_ref.constants import C_MPS
    from firmware_ref.kernels.covariance import _covariance

    ses = emulate(replace(scenario("iov-outdoor-3pass", "none"), errors=WHITE, oscillator="ideal"), 3)
    m = ses.meas
    rng = np.random.default_rng(3)
    if case == "outliers":
        bad = rng.choice(len(m), len(m) // 20, replace=False)
        m.pr_m = m.pr_m.copy()
        m.pr_m[bad] += 100.0
    elif case == "noisy pass":
        k = np.where(m.pass_id == 2, 10.0, 1.0)
        m.dopp_hz = m.dopp_hz - rng.standard_normal(len(m)) * ses.sigma_rr_mps * k * m.freq_hz / C_MPS
    s = SspSolver(use_tropo=0)
    s.load(m)
    sol = s.solve(ses.user_ecef + 500.0)
    assert sol.status == Status.CONVERGED
    changed = {"clean": sol.n_rejected == 0 and s.ws.pass_scale_rr[2] == 1.0,
               "outliers": sol.n_rejected >= len(m) // 20, "noisy pass": s.ws.pass_scale_rr[2] > 3.0}
    assert changed[case]
    reported = (s.ws.cov.copy(), float(s.ws.chi2), float(s.ws.hor_error_bound_m), s.ws.meas_res_pr_m.copy())
    assert _covariance(s.ws, s.st) == 0
    again = (s.ws.cov, float(s.ws.chi2), float(s.ws.hor_error_bound_m), s.ws.meas_res_pr_m)
    assert np.array_equal(reported[0], again[0]) and reported[1:3] == again[1:3]
    assert np.array_equal(reported[3], again[3])
