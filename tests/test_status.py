"""Issue 2, test 5: every status code, each reached by perturbing one nominal case; N > N_MAX and
K > K_MAX refused cleanly."""

import math

import numpy as np
import pytest
from scenarios import USER_ECEF, exact_rows, iov_orbit

from firmware_ref import solver as kern
from firmware_ref.api import InputError, Measurements, SspSolver
from firmware_ref.ephemeris import Ephemeris
from firmware_ref.settings import SettingsError, make_settings
from firmware_ref.status import MESSAGES, Status

T = np.arange(100.0, 540.0, 4.0)


@pytest.fixture(scope="module")
def nominal():
    return exact_rows(iov_orbit(), USER_ECEF, T, bias_m=100.0, drift_mps=-3.0)


def meas_of(cols, **changes):
    c = {k: (v if k == "ephemeris" else np.array(v, copy=True)) for k, v in cols.items()}
    c.update(changes)
    return Measurements.from_columns(**c)


def solver_for(meas, n_max=2048, k_max=4, **settings):
    s = SspSolver(n_max=n_max, k_max=k_max, use_tropo=0, **settings)
    s.load(meas)
    return s


def push_row(s, cols, i=0, **over):
    """Push row i of cols into solver s's workspace directly, with fields overridden (the row's
    ephemeris segment first, when the table is still empty)."""
    if s.ws.n_seg == 0:
        e = cols["ephemeris"]
        assert kern.eph_push(s.ws, int(e.sv[0]), e.t0_s[0], e.t1_s[0], np.ascontiguousarray(e.coef[0])) == 0
    r = dict(t=cols["t_rx_s"][i], sv=1, p=0, pr=cols["pr_m"][i], has_pr=True, dopp=cols["dopp_hz"][i],
             has_dopp=True, cn0=45.0, has_cn0=True, f=cols["freq_hz"][i])
    r.update(over)
    return kern.buffer_push(s.ws, s.st, r["t"], r["sv"], r["p"], r["pr"], r["has_pr"],
                            r["dopp"], r["has_dopp"], r["cn0"], r["has_cn0"], r["f"])


def test_nominal_converges(nominal):
    assert solver_for(meas_of(nominal)).solve().status == Status.CONVERGED


def test_iteration_cap(nominal):
    sol = solver_for(meas_of(nominal), max_iter=1).solve(USER_ECEF + 5000.0)
    assert sol.status == Status.ITERATION_CAP and sol.status.has_estimate and sol.iterations == 1


def test_singular_when_satellite_does_not_move(nominal):
    # an ephemeris that holds the satellite still (only the constant terms): position not observable
    e = nominal["ephemeris"]
    still = e.coef.copy()
    still[:, :, 1:] = 0.0
    frozen = Ephemeris(e.sv, e.t0_s, e.t1_s, still)
    sol = solver_for(meas_of(nominal, ephemeris=frozen)).solve(USER_ECEF + 100.0)
    assert sol.status == Status.SINGULAR and sol.ecef_m is None


def test_diverged_when_ranges_are_absurd(nominal):
    # pseudoranges fifty times too long, no Doppler to hold the fit: Gauss-Newton flies off
    meas = meas_of(nominal, pr_m=nominal["pr_m"] * 50.0, dopp_hz=np.full(T.size, np.nan))
    assert solver_for(meas, solver=0).solve(USER_ECEF).status == Status.DIVERGED
    # LM accepts only steps that lower the cost, so on the same data it stalls instead (given room:
    # where it stalls is no place for a receiver, which the default height limits call DIVERGED,
    # and the cold start the default fallback tries finds nothing better)
    roomy = {"init_fallback": 0, "height_min_m": -1e6, "height_max_m": 1e7}
    sol = solver_for(meas, solver=1, **roomy).solve(USER_ECEF)
    assert sol.status == Status.ITERATION_CAP
    assert all(np.diff([r["cost"] for r in sol.iteration_record]) <= 0.0)
    sol = solver_for(meas, solver=1).solve(USER_ECEF)
    assert sol.status == Status.DIVERGED and sol.init_rejected and sol.ecef_m is None


def test_too_few_measurements(nominal):
    cols = {k: (v if k == "ephemeris" else v[:2]) for k, v in nominal.items()}     # 4 observations, 5 unknowns
    assert solver_for(meas_of(cols)).solve().status == Status.TOO_FEW_MEASUREMENTS


def test_buffer_full_at_kernel_and_refused_at_edge(nominal):
    s = SspSolver(n_max=3, use_tropo=0)
    for i in range(3):
        assert push_row(s, nominal, i) == 0
    assert push_row(s, nominal, 3) == Status.BUFFER_FULL and s.ws.n_meas == 3
    with pytest.raises(InputError, match=r"exceed the buffer \(N_MAX = 3\)"):
        SspSolver(n_max=3).load(meas_of(nominal))


def test_pass_out_of_range_at_kernel_and_refused_at_edge(nominal):
    s = SspSolver(k_max=1)
    assert push_row(s, nominal, 0, p=2) == Status.PASS_OUT_OF_RANGE
    assert push_row(s, nominal, 0, p=-1) == Status.PASS_OUT_OF_RANGE
    pass_id = np.arange(T.size) % 3                      # three passes: K = 2 > K_MAX = 1
    with pytest.raises(InputError, match="K = 2 extra passes, more than K_MAX = 1"):
        SspSolver(k_max=1).load(meas_of(nominal, pass_id=pass_id))


@pytest.mark.parametrize("over", [
    {"pr": math.nan}, {"dopp": math.inf}, {"t": math.nan}, {"sv": 70000}, {"sv": -1},
    {"f": -1.0}, {"cn0": 120.0}, {"pr": -5.0}, {"has_pr": False, "has_dopp": False},
])
def test_invalid_input_rows(nominal, over):
    s = SspSolver()
    assert push_row(s, nominal, 0, **over) == Status.INVALID_INPUT
    assert s.ws.n_meas == 0


def test_time_not_monotonic(nominal):
    s = SspSolver()
    assert push_row(s, nominal, 5) == 0
    assert push_row(s, nominal, 4) == Status.TIME_NOT_MONOTONIC


def test_invalid_settings_at_kernel_and_edge(nominal):
    s = solver_for(meas_of(nominal))
    s.st.max_iter = 10_000
    assert s.solve().status == Status.INVALID_SETTINGS
    with pytest.raises(SettingsError, match="'max_iter' = 0 is outside"):
        make_settings(max_iter=0)
    with pytest.raises(SettingsError, match="unknown solver setting 'dampign'"):
        make_settings(dampign=1.0)


def test_edge_names_the_bad_row(nominal):
    """from_columns applies load's column rules; each names the row by its label."""
    pr = nominal["pr_m"].copy()
    pr[7] = np.inf
    labels = [f"log.csv:{i + 2}" for i in range(len(pr))]
    with pytest.raises(InputError, match="log.csv:9: column 'pr_m': infinite"):
        meas_of(nominal, pr_m=pr, row_labels=labels)
    m = meas_of(nominal, row_labels=labels)
    m.pr_m = pr                       # a Measurements changed after it was built: load checks again
    with pytest.raises(InputError, match="log.csv:9: column 'pr_m': infinite"):
        SspSolver().load(m)


def test_every_status_has_a_message():
    assert set(MESSAGES) == set(Status)


def test_bulk_load_equals_row_by_row_push():
    """SspSolver.load (one jitted loop) stores exactly what push() does row by row, pass slots in
    order of first appearance included, so the solves are bit-identical."""
    from host_tools.emulator import emulate
    from host_tools.scenarios import scenario

    meas = emulate(scenario("iov-outdoor-3pass"), 2).meas
    meas.pass_id = np.array([7, 3, 9])[meas.pass_id]          # any integers, not in sorted order
    bulk, rows = SspSolver(), SspSolver()
    bulk.load(meas)
    for i in range(len(meas)):
        if i == 0:
            e = meas.ephemeris
            for j in range(len(e)):
                assert rows.push_segment(e.sv[j], e.t0_s[j], e.t1_s[j], e.coef[j]) == 0
        assert rows.push(meas.t_rx_s[i], int(meas.sv[i]), int(meas.pass_id[i]), meas.pr_m[i], meas.dopp_hz[i],
                         meas.cn0_dbhz[i], meas.freq_hz[i]) == 0
    assert bulk._pass_ids == rows._pass_ids == [7, 3, 9]
    for name in ("meas_t_s", "meas_pass", "meas_seg", "meas_pr_m", "meas_rr_mps", "meas_flags", "eph_poly",
                 "pass_t0_s", "pass_n_pr", "pass_n_rr"):
        assert np.array_equal(getattr(bulk.ws, name), getattr(rows.ws, name)), name
    a, b = bulk.solve(), rows.solve()
    assert a.status == b.status and np.array_equal(a.ecef_m, b.ecef_m)
