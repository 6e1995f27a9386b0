"""The emulator's truth ionosphere, its broadcast (Klobuchar) sets, and the rows it delays."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from firmware_ref.constants import C_MPS
from host_tools import ionosphere as io
from host_tools.emulator import Errors, ScenarioError, emulate
from host_tools.observables import iono_fraction_below
from host_tools.scenarios import MONTREAL, scenario


def test_pierce_point_geometry():
    """At the zenith the pierce point is the site and the obliquity 1; at 10 deg elevation the
    shell at 350 km is crossed 11.0 deg of arc away, at an obliquity of 2.79 (the thin shell's
    1 / cos of the zenith angle there, asin(R cos E / (R + h)))."""
    lat, lon, ob = io.pierce_point(45.0, -73.0, 0.3, math.pi / 2)
    assert lat == pytest.approx(45.0, abs=1e-9) and lon == pytest.approx(-73.0, abs=1e-9) and ob == pytest.approx(1.0)
    lat, lon, ob = io.pierce_point(0.0, 0.0, 0.0, math.radians(10.0))        # due north
    zen = math.asin(6371.0 / 6721.0 * math.cos(math.radians(10.0)))
    assert lat == pytest.approx(80.0 - math.degrees(zen), abs=1e-9) and abs(lon) < 1e-9
    assert ob == pytest.approx(1.0 / math.cos(zen)) and 2.7 < ob < 2.9


def test_klobuchar_form():
    """The broadcast model's fixed points: at night 5 ns times the slant factor; at the zenith
    F = 1 + 16 (0.53 - 0.5)^3; at 14:00 local time at the pierce point 5 ns + AMP."""
    alpha, beta = (1e-8, 0.0, 0.0, 0.0), (1e5, 0.0, 0.0, 0.0)
    f_zen = 1.0 + 16.0 * 0.03**3
    night = io.klobuchar_delay_s(alpha, beta, 0.0, 0.0, 0.0, math.pi / 2, 2.0 * 3600.0)
    assert night == pytest.approx(5e-9 * f_zen, rel=1e-12)
    noon = io.klobuchar_delay_s(alpha, beta, 0.0, 0.0, 0.0, math.pi / 2, 14.0 * 3600.0)
    assert noon == pytest.approx((5e-9 + 1e-8) * f_zen, rel=1e-12)
    low = io.klobuchar_delay_s(alpha, beta, 0.0, 0.0, 0.0, math.radians(10.0), 2.0 * 3600.0)
    assert low / night == pytest.approx((1.0 + 16.0 * (0.53 - 10.0 / 180.0) ** 3) / f_zen)


def test_broadcast_sets_fit_their_climatology_and_remove_about_half_of_a_typical_day():
    """Each level's set fits the level's mean better than the set it starts from; on a typical day
    it removes about half of the RMS slant delay (the day's weather is what it cannot know), on a
    quiet one little (its 5 ns night floor is 9 TECU, above the quiet night's 3)."""
    for name, lv in io.LEVELS.items():
        lat, lt = np.meshgrid(io.FIT_LAT_DEG, io.FIT_LT_H, indexing="ij")
        target = io.IONO_K * io.climatology_tecu(lv, lat, lt) * io.TECU / io.FREQ_L1_HZ**2 / C_MPS
        a, b = io.broadcast_coefficients(name)
        fitted = io.klobuchar_vertical_s(a, b, lat / 180.0, lt * 3600.0) - target
        start = io.klobuchar_vertical_s([v * lv.day_tecu / 20.0 for v in io._ALPHA0], io._BETA0,
                                        lat / 180.0, lt * 3600.0) - target
        assert np.sqrt(np.mean(fitted**2)) < np.sqrt(np.mean(start**2)), name
    typical = io.broadcast_removal("typical", *MONTREAL[:2], range(10))
    assert 0.40 < typical["removed"] < 0.70 and abs(typical["mean_after_m"]) < 0.5
    assert io.broadcast_removal("quiet", *MONTREAL[:2], range(10))["removed"] < 0.3


def test_weather_differs_by_seed_and_the_gradient_moves_the_delay_across_a_pass():
    a = io.TruthIonosphere.draw("typical", np.random.default_rng(1), 45.0, -73.0)
    b = io.TruthIonosphere.draw("typical", np.random.default_rng(2), 45.0, -73.0)
    assert a.level_factor != b.level_factor and a.gradient_per_m != b.gradient_per_m
    assert a == io.TruthIonosphere.draw("typical", np.random.default_rng(1), 45.0, -73.0)
    # 1,000 km north and south of the site at one instant: the gradient and waves, not the clock
    v = a.vtec_tecu(np.array([36.0, 45.0, 54.0]), -73.0, 3600.0)
    assert np.all(v > 0) and np.ptp(v) > 0.05 * v[1]
    with pytest.raises(ValueError, match="unknown ionosphere level 'stormy'"):
        io.TruthIonosphere.draw("stormy", np.random.default_rng(1), 0.0, 0.0)


def test_emulated_rows_carry_the_truth_delay_on_code_and_its_advance_on_carrier():
    """With only the ionosphere on, a row's pseudorange less the geometric range is the truth's
    slant delay below the satellite; its range-rate less the geometric rate is minus that delay's
    rate (phase advance); the broadcast set is the level's."""
    base = scenario("iov-outdoor", utc0_h=18.0)
    only_iono = replace(Errors.none(), ionosphere=True, iono_level="typical")
    ses = emulate(replace(base, errors=only_iono), 3)
    geo = emulate(replace(base, errors=Errors.none()), 3)
    assert ses.broadcast_iono == io.broadcast_coefficients("typical") and geo.broadcast_iono is None
    d_pr = ses.meas.pr_m - geo.meas.pr_m
    d_rr = -C_MPS / ses.meas.freq_hz * (ses.meas.dopp_hz - geo.meas.dopp_hz)
    truth = io.TruthIonosphere.draw("typical", np.random.default_rng(
        np.random.SeedSequence(3).spawn(9)[8]), *MONTREAL[:2], 18.0 * 3600.0)
    assert ses.budget["ionosphere"]["weather"]["level_factor"] == truth.level_factor
    assert 1.0 < d_pr.min() and d_pr.max() < 40.0                 # metres at X1, below 520 km
    # the delay's rate from the rows' own delays (central differences at 1 Hz) against the carrier's
    rate = np.gradient(d_pr, ses.meas.t_rx_s)
    assert np.abs(d_rr[5:-5] + rate[5:-5]).max() < 2e-3 * np.abs(rate).max() + 1e-4
    assert 0.75 < iono_fraction_below(520e3) < 0.9


def test_bad_ionosphere_settings_are_named():
    with pytest.raises(ScenarioError, match="unknown ionosphere level 'stormy'; known: residual, quiet"):
        scenario("iov-outdoor").__class__.validate(
            replace(scenario("iov-outdoor"), errors=replace(Errors(), iono_level="stormy")))
    with pytest.raises(ScenarioError, match="utc0_h 24.0 is outside"):
        scenario("iov-outdoor", utc0_h=24.0)


def _klobuchar_solver(ses_alpha, ses_beta, utc0_s, **kw):
    from firmware_ref.api import SspSolver
    from firmware_ref.settings import klobuchar_settings

    return SspSolver(**{**klobuchar_settings(ses_alpha, ses_beta, utc0_s), **kw})


@pytest.mark.parametrize("level,utc0_h,freq", [("typical", 18.0, "X1"), ("active", 20.0, "X5"), ("quiet", 3.0, "X1")])
def test_the_solver_s_broadcast_model_is_the_broadcast_model(level, utc0_h, freq):
    """Exact rows delayed by the broadcast model itself (the host's own evaluation, with the
    emulator's geometry) solve to millimetres with the solver's model on, and to metres without
    it: the solver's model, its share below the satellite, its carrier scaling and its rate are
    right."""
    from scenarios import USER_ECEF, exact_rows, iov_orbit

    from firmware_ref.api import Measurements, SspSolver
    from firmware_ref.constants import FREQ_X1_HZ, FREQ_X5_HZ

    alpha, beta = io.broadcast_coefficients(level)
    truth = io.KlobucharTruth(alpha, beta, utc0_h * 3600.0)
    f = FREQ_X1_HZ if freq == "X1" else FREQ_X5_HZ
    rows = exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 2.0), bias_m=3e4, drift_mps=-2.0,
                      freq_hz=f, ionosphere=truth)
    meas = Measurements.from_columns(**rows)
    with_model = _klobuchar_solver(alpha, beta, utc0_h * 3600.0, use_tropo=0)
    with_model.load(meas)
    good = with_model.solve(USER_ECEF + 300.0)
    without = SspSolver(use_tropo=0, iono_estimate=0)
    without.load(meas)
    bad = without.solve(USER_ECEF + 300.0)
    assert good.status == bad.status == 0
    assert np.linalg.norm(good.ecef_m - USER_ECEF) < 1e-3      # measured 3-4e-5 m (LM step tolerance)
    assert np.linalg.norm(bad.ecef_m - USER_ECEF) > 1.0


@pytest.mark.parametrize("set_name,scale", [("typical", 1.6), ("zero", 2.3)])
def test_a_pass_s_ionosphere_scale_is_estimated_to_the_truth_s(set_name, scale):
    """Exact rows delayed by the model's shape times a scale the solver is not told (the broadcast
    set's, and the zero set's constant night delay): with iono_estimate the fix is exact and the
    scale is the truth's; without, the fix is metres off. (The scale's prior is made weaker than
    its default here: at a sigma of 1 it pulled the exact fix by ~0.1 m towards the set as given.)"""
    from scenarios import USER_ECEF, exact_rows, iov_orbit

    from firmware_ref.api import Measurements
    from firmware_ref.constants import FREQ_X1_HZ

    alpha, beta = io.broadcast_coefficients("typical") if set_name == "typical" else ((0.0,) * 4, (0.0,) * 4)
    truth = io.KlobucharTruth(alpha, beta, 18.0 * 3600.0, scale=scale)
    rows = exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 2.0), bias_m=3e4, drift_mps=-2.0,
                      freq_hz=FREQ_X1_HZ, ionosphere=truth)
    meas = Measurements.from_columns(**rows)
    fixes = {}
    for estimate in (1, 0):
        solver = _klobuchar_solver(alpha, beta, 18.0 * 3600.0, use_tropo=0, iono_estimate=estimate,
                                   iono_scale_sigma=1e3)
        solver.load(meas)
        fixes[estimate] = solver.solve(USER_ECEF + 300.0)
    good, bad = fixes[1], fixes[0]
    assert good.status == bad.status == 0
    assert np.linalg.norm(good.ecef_m - USER_ECEF) < 1e-3
    assert abs(good.clocks[0].iono_scale - scale) < 1e-4 and 0.0 < good.clocks[0].iono_scale_sigma < 0.5
    assert np.linalg.norm(bad.ecef_m - USER_ECEF) > 1.0 and bad.clocks[0].iono_scale is None
    assert good.dof == bad.dof and good.to_json_dict()["clock"][0]["iono_scale"] == good.clocks[0].iono_scale


def test_the_ionosphere_scale_is_the_default_with_lm_and_fits_every_pass_the_state_holds():
    """iono_estimate is on by default: LM estimates a scale per pass (without a broadcast set, of the
    zero set's constant night delay), for as many passes as the workspace holds (6 + 3 K_MAX states);
    Gauss-Newton, which cannot weigh the scale's prior, solves without it; a bad sigma is named."""
    from dataclasses import replace as dc_replace

    from firmware_ref import sizes
    from firmware_ref.api import SspSolver
    from firmware_ref.settings import SOLVER_GN, SettingsError, make_settings

    with pytest.raises(SettingsError, match="'iono_scale_sigma' = 0.0 is outside"):
        make_settings(iono_scale_sigma=0.0)
    ses = emulate(dc_replace(scenario("iov-outdoor-3pass"), n_passes=sizes.P_MAX, rate_hz=0.1), 1)
    lm = SspSolver(ignore_broadcast_iono=True)
    assert lm.st["iono_estimate"] == 1 and lm.st["iono_model"] == 0
    lm.load(ses.meas)
    sol = lm.solve(None)
    assert sol.status >= 0 and len(sol.clocks) == sizes.P_MAX
    assert sol.cov_state.shape == (sizes.N_STATE, sizes.N_STATE) == (3 + 3 * sizes.P_MAX,) * 2
    assert all(c.iono_scale is not None and c.iono_scale_sigma > 0.0 for c in sol.clocks)
    gn = SspSolver(solver=SOLVER_GN)
    gn.load(ses.meas)
    sol = gn.solve(None)
    assert sol.status >= 0 and sol.cov_state.shape == (3 + 2 * sizes.P_MAX,) * 2
    assert all(c.iono_scale is None for c in sol.clocks)


def test_a_typical_day_with_its_broadcast_set_loses_most_of_the_ionosphere_s_error():
    """iov-outdoor with the typical day's truth and every other source on, 10 seeds: the solver
    applies the set the session carries (Measurements.iono_klobuchar) unless told not to, and the
    median horizontal error falls to well under half (measured over seeds 1-20: 59.6 -> 10.2 m,
    afternoon pass)."""
    from firmware_ref.api import SspSolver, enu_error

    sc = scenario("iov-outdoor", utc0_h=18.0)
    sc = replace(sc, errors=replace(sc.errors, iono_level="typical"))
    with_set, without = SspSolver(iono_estimate=0), SspSolver(ignore_broadcast_iono=True, iono_estimate=0)
    h = {True: [], False: []}
    for seed in range(1, 11):
        ses = emulate(sc, seed)
        assert len(ses.meas.iono_klobuchar) == 9
        for solver, key in ((with_set, True), (without, False)):
            solver.load(ses.meas)
            sol = solver.solve(None)
            e = enu_error(sol.ecef_m, ses.user_ecef) if sol.status >= 0 else (np.inf, np.inf)
            h[key].append(float(np.hypot(e[0], e[1])))
    assert with_set.st["iono_model"] == 1 and without.st["iono_model"] == 0
    assert np.median(h[True]) < 0.4 * np.median(h[False]) and np.median(h[True]) < 20.0


def test_the_broadcast_set_travels_in_the_log_and_bad_ones_are_named(tmp_path):
    from firmware_ref.measlog import LogError, read_log, write_log
    from firmware_ref.settings import SettingsError, make_settings

    sc = scenario("iov-outdoor", utc0_h=18.0)
    ses = emulate(replace(sc, errors=replace(sc.errors, iono_level="active")), 2)
    path = tmp_path / "a.csv"
    write_log(path, ses.meas)
    back = read_log(path)
    assert back.iono_klobuchar == ses.meas.iono_klobuchar
    assert back.iono_klobuchar[:8] == (*io.broadcast_coefficients("active")[0], *io.broadcast_coefficients("active")[1])
    assert back.iono_klobuchar[8] == 18.0 * 3600.0
    text = path.read_text()
    for bad, msg in (("1 2 3", "must be nine finite numbers"), ("a b c d e f g h i", "must be nine numbers"),
                     ("1e-3 0 0 0 0 0 0 0 0", "'iono_alpha0' = 0.001 is outside"),
                     ("0 0 0 0 0 0 0 0 90000", "tod0_s 90000.0 is not a second of day")):
        lines = text.splitlines()
        lines[0] = f"# iono_klobuchar: {bad}"
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(LogError, match=f"a.csv:1: iono_klobuchar.*{msg}"):
            read_log(path)
    with pytest.raises(SettingsError, match="'iono_beta2' = 1000000000.0 is outside"):
        make_settings(iono_beta2=1e9)
    with pytest.raises(SettingsError, match="four alpha and four beta"):
        from firmware_ref.settings import klobuchar_settings
        klobuchar_settings((1.0,), (2.0,), 0.0)


def test_x1_and_x5_together_are_two_measurements_of_one_epoch():
    """--signal X1+X5: every epoch of the X1 session and, where X5 is tracked, its X5 row: the X1
    rows are the single-signal session's, byte for byte; X5 carries the ionosphere (f1/f5)^2 times
    and the satellite's inter-frequency code bias; the solver takes both (one satellite on two
    carriers at one epoch is no duplicate) and solves."""
    from firmware_ref.api import SspSolver
    from firmware_ref.constants import FREQ_X1_HZ, FREQ_X5_HZ

    sc = scenario("iov-outdoor", utc0_h=18.0)
    sc = replace(sc, errors=replace(sc.errors, iono_level="typical"))
    one = emulate(sc, 2).meas
    both = emulate(replace(sc, signal="X1+X5"), 2).meas
    x1 = both.freq_hz == FREQ_X1_HZ
    assert np.array_equal(both.pr_m[x1], one.pr_m) and np.array_equal(both.dopp_hz[x1], one.dopp_hz)
    assert (both.freq_hz == FREQ_X5_HZ).sum() > 0.9 * len(one)
    # code minus the geometry of the same epoch: X5 - X1 is the ionosphere's (f1/f5)^2 - 1 share
    # plus the bias and noise; it grows with the delay (low elevation)
    exact = replace(sc, errors=replace(Errors.none(), ionosphere=True, iono_level="typical"), signal="X1+X5")
    ex = emulate(exact, 2).meas
    d1 = ex.pr_m[ex.freq_hz == FREQ_X1_HZ]
    d5 = ex.pr_m[ex.freq_hz == FREQ_X5_HZ]
    n = min(d1.size, d5.size)
    g = (FREQ_X1_HZ / FREQ_X5_HZ) ** 2
    t1 = ex.t_rx_s[ex.freq_hz == FREQ_X1_HZ][:n]
    t5 = ex.t_rx_s[ex.freq_hz == FREQ_X5_HZ][:n]
    same = t1 == t5
    delay1 = d1[:n] - emulate(replace(exact, errors=Errors.none(), signal="X1"), 2).meas.pr_m[:n]
    assert np.allclose((d5[:n] - d1[:n])[same], ((g - 1.0) * delay1)[same], atol=1e-6)
    # with the satellite's biases on, X5's code carries its constant inter-frequency bias besides
    biased = emulate(replace(exact, errors=replace(exact.errors, sat_clock=True)), 2).meas
    b1, b5 = biased.pr_m[biased.freq_hz == FREQ_X1_HZ][:n], biased.pr_m[biased.freq_hz == FREQ_X5_HZ][:n]
    ifb = (b5 - b1 - (d5[:n] - d1[:n]))[same]
    assert np.ptp(ifb) < 1e-6 and 1e-3 < abs(ifb[0]) < 5.0
    s = SspSolver(iono_free=0)
    s.load(both)
    sol = s.solve(None)
    assert sol.status >= 0 and int(s.ws.n_meas) == len(both) and int(s.ws.n_carrier) == 2


def _dual_exact(level="active", seed=2):
    """An iov-outdoor session on X1 and X5 whose only error is the truth ionosphere of a day."""
    sc = replace(scenario("iov-outdoor", utc0_h=18.0), signal="X1+X5",
                 errors=replace(Errors.none(), ionosphere=True, iono_level=level))
    return emulate(sc, seed)


def test_iono_free_pairs_cancel_the_ionosphere_and_take_one_row_each():
    """With iono_free (the default), an X5 row whose satellite has an X1 row at its epoch joins it
    as one ionosphere-free row: exact rows whose only error is an active day's ionosphere solve to
    a tenth of a millimetre (the emulator's delay is first order, as the combination assumes),
    against metres as two raw rows without a model. Rows without a partner stay single-carrier
    rows, left out at the solve when their satellite has pairs; a re-sent row of either carrier is
    still a duplicate."""
    from firmware_ref.api import SspSolver, Status
    from firmware_ref.constants import FREQ_X1_HZ, FREQ_X5_HZ
    from firmware_ref.workspace import UNPAIRED

    ses = _dual_exact()
    meas = ses.meas
    epochs_both = len(set(meas.t_rx_s[meas.freq_hz == FREQ_X1_HZ]) & set(meas.t_rx_s[meas.freq_hz == FREQ_X5_HZ]))
    assert epochs_both > 100
    combined, raw = SspSolver(use_tropo=0), SspSolver(use_tropo=0, iono_free=0)
    errors = {}
    for solver, key in ((combined, "if"), (raw, "raw")):
        solver.load(meas)
        sol = solver.solve(ses.user_ecef + 300.0)
        assert sol.status == 0
        errors[key] = float(np.linalg.norm(sol.ecef_m - ses.user_ecef))
    assert errors["if"] < 1e-3 and errors["raw"] > 10.0       # measured 7.1e-5 m and 24 m
    ws = combined.ws
    assert int(ws.n_meas) == len(meas) - epochs_both and int(raw.ws.n_meas) == len(meas)
    pair = [k for k in range(int(ws.n_carrier)) if ws.carrier_pair_hz[k] > 0.0]
    assert len(pair) == 1 and ws.carrier_hz[pair[0]] == FREQ_X1_HZ and ws.carrier_pair_hz[pair[0]] == FREQ_X5_HZ
    assert ws.carrier_iono_scale[pair[0]] == 0.0
    # without the X5 rows of the first 20 epochs, their X1 rows stay X1 rows
    early = np.unique(meas.t_rx_s)[20]
    part = meas.select(~((meas.t_rx_s < early) & (meas.freq_hz == FREQ_X5_HZ)))
    combined.load(part)
    x1_alone = int(np.sum((part.t_rx_s < early) & (part.freq_hz == FREQ_X1_HZ)))
    assert x1_alone == 20 and int(ws.n_meas) == len(part) - (epochs_both - x1_alone)
    assert int(np.sum(ws.carrier_pair_hz[ws.meas_carrier[: int(ws.n_meas)]] == 0.0)) == x1_alone
    # ... and at the solve they are left out (their satellite's other rows are pairs: the whole
    # delay they carry would bias the fix), counted and reported, not lost silently
    sol = combined.solve(ses.user_ecef + 300.0)
    assert sol.status == 0 and np.linalg.norm(sol.ecef_m - ses.user_ecef) < 1e-3
    left_out = (ws.meas_flags[: int(ws.n_meas)] & UNPAIRED) != 0
    assert int(left_out.sum()) == x1_alone and sol.n_pr == int(ws.n_meas) - x1_alone
    assert sol.n_unpaired == x1_alone and sol.n_iono_free == int(ws.n_meas) - x1_alone
    assert np.isnan(combined.residuals()["res_pr_m"][left_out]).all()
    last = len(meas) - 1
    row = dict(t_rx_s=meas.t_rx_s[last], sv=meas.sv[last], pass_id=meas.pass_id[last], pr_m=meas.pr_m[last],
               dopp_hz=meas.dopp_hz[last], cn0_dbhz=meas.cn0_dbhz[last])
    for f in (FREQ_X1_HZ, FREQ_X5_HZ):
        if np.any((meas.t_rx_s == row["t_rx_s"]) & (meas.freq_hz == f)):
            assert combined.push(**row, freq_hz=f) == Status.DUPLICATE_ROW
            assert "already in the buffer" in combined.last_refusal


def test_iono_free_rows_are_weighted_by_both_signals_noise():
    """The combined row's variance is g1^2 V1 + g5^2 V5, each signal's tracking noise at its own
    C/N0; the row keeps one N0 / C (X1's) and the pair's mean N0 / C ratio stands in for X5's:
    measured on iov-outdoor, the solver's sigmas are within 0.06 % (code) and 0.5 % (Doppler) of
    the exact ones (the X5 - X1 C/N0 difference moves by a few tenths of a dB over a pass). With
    fixed sigmas the row's are the combination's gain times the given ones."""
    import firmware_ref.solver as kern
    from firmware_ref.api import SspSolver
    from firmware_ref.constants import FREQ_X1_HZ, FREQ_X5_HZ
    from firmware_ref.kernels.models import iono_free_gains

    sc = replace(scenario("iov-outdoor", utc0_h=18.0), signal="X1+X5",
                 errors=replace(scenario("iov-outdoor").errors, iono_level="typical"))
    ses = emulate(sc, 3)
    meas = ses.meas
    g1, g5 = iono_free_gains(FREQ_X1_HZ, FREQ_X5_HZ)
    key = {(t, f): i for i, (t, f) in enumerate(zip(meas.t_rx_s, meas.freq_hz))}
    for kw, exact_pr, exact_rr in (({}, ses.sigma_pr_m, ses.sigma_rr_mps),
                                   ({"weight_mode": 0, "sigma_pr_m": 2.0, "sigma_rr_mps": 0.03},
                                    np.full(len(meas), 2.0), np.full(len(meas), 0.03))):
        solver = SspSolver(**kw)
        solver.load(meas)
        ws, st = solver.ws, solver.st
        assert kern.prepare(ws, st) == 0
        n = int(ws.n_meas)
        sig_pr, sig_rr = np.zeros(n), np.zeros(n)
        kern.row_sigmas(ws, st, sig_pr, sig_rr)
        worst = 0.0
        n_pairs = 0
        for i in range(n):
            if ws.carrier_pair_hz[ws.meas_carrier[i]] == 0.0:
                continue
            t = ws.meas_t_s[i]
            a, b = key[(t, FREQ_X1_HZ)], key[(t, FREQ_X5_HZ)]
            for got, exact in ((sig_pr[i], exact_pr), (sig_rr[i], exact_rr)):
                want = math.hypot(g1 * exact[a], g5 * exact[b])
                worst = max(worst, abs(got / want - 1.0))
            n_pairs += 1
        assert n_pairs > 100
        assert worst < (0.01 if not kw else 1e-12), (kw, worst)



def test_ssp_solve_combines_a_dual_frequency_log_and_says_so(tmp_path, capsys):
    """ssp-solve on an X1 + X5 log: the report names the ionosphere-free rows; --no-iono-free keeps
    the two carriers as rows; --clock-q states the oscillator (its wander joins the estimator:
    sigma grows) and a malformed one is named."""
    from firmware_ref.cli import main as solve_main
    from firmware_ref.measlog import write_log

    ses = emulate(scenario("iov-outdoor-dual"), 5)
    log = tmp_path / "dual.csv"
    write_log(log, ses.meas)
    assert solve_main([str(log)]) in (0, 1)
    out = capsys.readouterr().out
    assert "454 ionosphere-free rows (two carriers combined), 0 left out" in out
    assert solve_main([str(log), "--no-iono-free"]) in (0, 1)
    assert "ionosphere-free" not in capsys.readouterr().out
    sig = {}
    for extra in ([], ["--clock-q", "3.6e-7,7.1e-8"]):
        assert solve_main([str(log), "--json", *extra]) in (0, 1)
        out = json.loads(capsys.readouterr().out)
        assert out["n_iono_free"] == 454 and out["n_unpaired"] == 0
        sig[len(extra)] = out["sigma_h_m"]
    assert sig[2] > sig[0]
    assert solve_main([str(log), "--clock-q", "fast"]) == 2
    assert "--clock-q wants WHITE,RW" in capsys.readouterr().err
