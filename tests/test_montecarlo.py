"""Issue 2, test 2: noisy Monte Carlo against the Cramer-Rao bound of the same scenario.

The bound is the inverse Fisher matrix at the truth, built from a numerical Jacobian of the
independent inertial-frame generator (not from the solver's model); for LM it includes the pass's
ionosphere scale, which LM estimates by default (its column the host's own evaluation of the zero
set's night delay, its prior 0 +- iono_scale_sigma), and the bound on the first five states is
that inverse's block. With white Gaussian noise of
known sigma, the weighted LM estimate should be efficient: its sample covariance matches the bound
within the chi-square limits of R runs, it is unbiased, and its formal covariance matches both.
The unweighted GN estimate is not efficient; its sandwich covariance must match its own scatter.
"""

import numpy as np
import pytest
from scenarios import USER_ECEF, exact_rows, iov_orbit, stack
from scipy import stats

from firmware_ref.api import SspSolver
from firmware_ref.constants import C_MPS, FREQ_X1_HZ
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef
from firmware_ref.settings import DEFAULTS, SOLVER_GN, SOLVER_LM, WEIGHT_FIXED
from host_tools.ionosphere import KlobucharTruth
from host_tools.observables import exact_observables

RUNS = 200
SIGMA_PR_M = 1.0
SIGMA_RR_MPS = 0.02
T = np.arange(100.0, 540.0, 1.0)
BIAS_M, DRIFT_MPS = 250.0, -7.5
P_LIMIT = 1e-3  # two-sided probability of a false alarm per check


def fisher_at_truth(with_scale=True):
    """J^T W J with position columns by central differences of the exact generator, and (with_scale)
    the ionosphere scale's column, the zero set's delay and minus its rate, and its prior."""
    orbit = iov_orbit()
    n = T.size
    jac = np.zeros((2 * n, 6 if with_scale else 5))
    h = 1.0
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        up = exact_observables(orbit, USER_ECEF + d, T)
        dn = exact_observables(orbit, USER_ECEF - d, T)
        jac[:n, k] = (up.range_m - dn.range_m) / (2 * h)
        jac[n:, k] = (up.range_rate_mps - dn.range_rate_mps) / (2 * h)
    jac[:n, 3] = 1.0
    jac[:n, 4] = T - T[0]
    jac[n:, 4] = 1.0
    if with_scale:
        night = exact_rows(orbit, USER_ECEF, T, ionosphere=KlobucharTruth((0.0,) * 4, (0.0,) * 4))
        none = exact_rows(orbit, USER_ECEF, T)
        jac[:n, 5] = night["pr_m"] - none["pr_m"]
        jac[n:, 5] = -(night["dopp_hz"] - none["dopp_hz"]) * C_MPS / FREQ_X1_HZ
    w = np.concatenate([np.full(n, SIGMA_PR_M**-2), np.full(n, SIGMA_RR_MPS**-2)])
    fisher = jac.T @ (w[:, None] * jac)
    if with_scale:
        fisher[5, 5] += DEFAULTS["iono_scale_sigma"] ** -2
    return fisher


def crb_of(solver):
    """The bound on position, bias and drift of each estimator's own state."""
    return np.linalg.inv(fisher_at_truth(with_scale=solver == SOLVER_LM))[:5, :5]


def enu_rotation():
    lat, lon, _ = geodetic_from_ecef(*USER_ECEF)
    return np.array(enu_basis(lat, lon)).reshape(3, 3)


@pytest.fixture(scope="module")
def campaign():
    exact = exact_rows(iov_orbit(), USER_ECEF, T, bias_m=BIAS_M, drift_mps=DRIFT_MPS)
    rng = np.random.default_rng(20261212)
    results = {}
    for solver in (SOLVER_LM, SOLVER_GN):
        # white noise alone: nothing for the covariance to consider (the ephemeris is exact)
        s = SspSolver(solver=solver, use_tropo=0, weight_mode=WEIGHT_FIXED, sigma_pr_m=SIGMA_PR_M,
                      sigma_rr_mps=SIGMA_RR_MPS, consider_eph_m=0.0)
        errs, formal = [], []
        for _ in range(RUNS):
            cols = dict(exact)
            cols["pr_m"] = exact["pr_m"] + rng.normal(0.0, SIGMA_PR_M, T.size)
            cols["dopp_hz"] = exact["dopp_hz"] - rng.normal(0.0, SIGMA_RR_MPS, T.size) * FREQ_X1_HZ / C_MPS
            s.load(stack(cols))
            sol = s.solve(USER_ECEF + np.array([800.0, -600.0, 400.0]))
            assert sol.status == 0
            errs.append(np.concatenate([sol.ecef_m - USER_ECEF,
                                        [sol.clocks[0].bias_m - BIAS_M, sol.clocks[0].drift_mps - DRIFT_MPS]]))
            formal.append(sol.cov_state[:5, :5])
        results[solver] = (np.array(errs), np.mean(formal, axis=0))
    return results


def var_bounds(runs):
    lo, hi = stats.chi2.ppf([P_LIMIT / 2, 1 - P_LIMIT / 2], runs - 1) / (runs - 1)
    return lo, hi


def test_lm_is_efficient_nees(campaign):
    errs, _ = campaign[SOLVER_LM]
    crb = crb_of(SOLVER_LM)
    nees = np.einsum("ri,ij,rj->r", errs, np.linalg.inv(crb), errs).sum()
    lo, hi = stats.chi2.ppf([P_LIMIT / 2, 1 - P_LIMIT / 2], 5 * RUNS)
    print(f"NEES sum {nees:.0f}, chi2({5 * RUNS}) interval [{lo:.0f}, {hi:.0f}]")
    assert lo < nees < hi


def test_lm_sample_variance_matches_crb_per_axis(campaign):
    errs, formal = campaign[SOLVER_LM]
    crb = crb_of(SOLVER_LM)
    rot = enu_rotation()
    enu = errs[:, :3] @ rot.T
    crb_enu = rot @ crb[:3, :3] @ rot.T
    lo, hi = var_bounds(RUNS)
    for k, axis in enumerate("ENU"):
        ratio = enu[:, k].var(ddof=1) / crb_enu[k, k]
        print(f"{axis}: sample sigma {enu[:, k].std(ddof=1):.2f} m, CRB {np.sqrt(crb_enu[k, k]):.2f} m, "
              f"ratio of variances {ratio:.3f} (limits {lo:.2f}-{hi:.2f})")
        assert lo < ratio < hi, axis
        # unbiased: the mean error within the 99.9 % band of its standard error
        assert abs(enu[:, k].mean()) < 3.3 * np.sqrt(crb_enu[k, k] / RUNS), axis
    for k, name in enumerate(("bias", "drift")):
        ratio = errs[:, 3 + k].var(ddof=1) / crb[3 + k, 3 + k]
        assert lo < ratio < hi, name


def test_lm_formal_covariance_equals_crb(campaign):
    _, formal = campaign[SOLVER_LM]
    crb = crb_of(SOLVER_LM)
    np.testing.assert_allclose(np.diag(formal), np.diag(crb), rtol=0.02)


def test_gn_sandwich_covariance_matches_its_scatter(campaign):
    errs, formal = campaign[SOLVER_GN]
    lo, hi = var_bounds(RUNS)
    rot = enu_rotation()
    enu = errs[:, :3] @ rot.T
    formal_enu = rot @ formal[:3, :3] @ rot.T
    crb_enu = rot @ crb_of(SOLVER_GN)[:3, :3] @ rot.T
    for k, axis in enumerate("ENU"):
        ratio = enu[:, k].var(ddof=1) / formal_enu[k, k]
        print(f"GN {axis}: sample sigma {enu[:, k].std(ddof=1):.2f} m, sandwich "
              f"{np.sqrt(formal_enu[k, k]):.2f} m, CRB {np.sqrt(crb_enu[k, k]):.2f} m")
        assert lo < ratio < hi, axis
    # unweighted mixing of metres and m/s throws the Doppler information away: worse than the bound
    assert np.trace(formal_enu) > 1.5 * np.trace(crb_enu)


def test_horizontal_error_figure(campaign):
    errs, formal = campaign[SOLVER_LM]
    enu = errs[:, :3] @ enu_rotation().T
    h = np.hypot(enu[:, 0], enu[:, 1])
    print(f"LM horizontal error: 68th pct {np.percentile(h, 68):.2f} m, 95th {np.percentile(h, 95):.2f} m")
    assert np.all(np.isfinite(h))
