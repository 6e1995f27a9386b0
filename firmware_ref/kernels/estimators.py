"""The estimators: Gauss-Newton (paper eq. 9) and weighted Levenberg-Marquardt (paper eq. 10),
with the clock initialisation and the iteration record."""

import math

import numba

from .. import status as st_codes
from ..settings import SOLVER_GN
from .ephemeris import _finite
from .ionosphere import iono_estimated, iono_scale_prior
from .linalg import cholesky, cholesky_solve
from .normal import ACC_UNWEIGHTED, ACC_WEIGHTED, _radius, accumulate
from .passclocks import clock_sums, pass_clocks

# LM: a predicted gain below this fraction of the cost cannot be judged by a trial. The residual of
# a 2,000 km range carries ~1e-9 m of rounding, which gives chi-square a noise of ~1e-10 of itself
# (measured along a 1 mm step); at 1e-12 a converged single-pass solve spent 5-9 rejected trials
# on a 1 mm step whose promised gain, 1.2e-10, was below that noise. A chi-square change of 1e-9
# of itself is statistically nothing; the step is applied and the solve ends CONVERGED.
COST_REL_EPS = 1e-9
# rows of the shortest pass the clock initialisation reads at least (every n-th row): against every
# row, 370 emulated sessions kept their statuses and iterations (docs/solver.md, "The clocks' start")
CLOCK_INIT_ROWS = 32


@numba.njit(cache=True, error_model="numpy")
def init_clocks(ws, st):
    """Clock states from the data at the current position: drift = mean range-rate residual,
    bias = mean pseudorange residual after the drift, per pass (passclocks), from every stride-th
    row, the stride such that the shortest pass keeps CLOCK_INIT_ROWS. Linear, so one pass over
    the data spares the estimator iterations (and LM damping) on states it could solve exactly;
    the means of a few dozen rows do that as well as all of them, at a fraction of a pass. The
    ionosphere scales (iono_estimate) start at their prior (1 with a broadcast set, 0 without)."""
    shortest = ws.n_meas
    for p in range(ws.n_pass):
        ws.x[3 + 2 * p] = 0.0
        ws.x[4 + 2 * p] = 0.0
        if iono_estimated(st):
            ws.x[3 + 2 * ws.n_pass + p] = iono_scale_prior(st)
        n_p = max(ws.pass_n_pr[p], ws.pass_n_rr[p])
        if n_p > 0:
            shortest = min(shortest, n_p)
    stride = max(1, shortest // CLOCK_INIT_ROWS)
    pr_sums, rr_sums, _h = clock_sums(ws, st, ws.x[0], ws.x[1], ws.x[2], stride)
    for p in range(ws.n_pass):
        bias, drift, _b_c, _d_c = pass_clocks(ws, pr_sums, rr_sums, p)
        ws.x[3 + 2 * p] = bias
        ws.x[4 + 2 * p] = drift


@numba.njit(cache=True, error_model="numpy")
def _step_size(ws, dx):
    """Largest step component, position and bias in m, drift in m/s (times 1 s)."""
    m = 0.0
    for a in range(ws.n_state):
        m = max(m, abs(dx[a]))
    return m


@numba.njit(cache=True, error_model="numpy")
def _solve_step(ws, st, mat):
    """The step ws.dx solving mat dx = ws.rhs through ws.chol; SINGULAR when mat's factorisation
    fails (the caller then stops with that status)."""
    s = cholesky(mat, ws.chol, ws.n_state, st.pivot_rel_tol)
    if s == st_codes.CONVERGED:
        cholesky_solve(ws.chol, ws.rhs, ws.dx, ws.n_state)
    return s


@numba.njit(cache=True, error_model="numpy")
def _record(ws, k, cost, step, mu, accepted):
    ws.record_len = k + 1
    ws.iter_cost[k] = cost
    ws.iter_step_norm[k] = step
    ws.iter_mu[k] = mu
    ws.iter_accepted[k] = 1 if accepted else 0


@numba.njit(cache=True, error_model="numpy")
def _gauss_newton(ws, st):
    """Unweighted Gauss-Newton (paper eq. 9): x += (J^T J)^-1 J^T r until the step is small."""
    ns = ws.n_state
    for k in range(st.max_iter):
        chi2, cost = accumulate(ws, st, ws.x, ACC_UNWEIGHTED, ws.normal, ws.rhs, ws.normal_trial)
        if not _finite(cost):
            ws.iterations = k
            return st_codes.DIVERGED
        s = _solve_step(ws, st, ws.normal)
        if s != st_codes.CONVERGED:
            ws.iterations = k
            return s
        step = _step_size(ws, ws.dx)
        for a in range(ns):
            ws.x[a] += ws.dx[a]
        _record(ws, k, cost, step, 0.0, True)
        ws.iterations = k + 1
        if not (_finite(step) and _radius(ws.x) < st.max_radius_m):
            return st_codes.DIVERGED
        if step < st.step_tol_m:
            return st_codes.CONVERGED
    return st_codes.ITERATION_CAP


@numba.njit(cache=True, error_model="numpy")
def _levenberg_marquardt(ws, st):
    """Weighted LM (paper eq. 10) with Marquardt's diagonal scaling, (N + mu diag(N)) h = g, and
    Nielsen's gain-ratio damping update: a rejected step multiplies mu by nu (doubling nu), an
    accepted one scales it by max(1/3, 1 - (2 rho - 1)^3)."""
    ns = ws.n_state
    chi2, cost = accumulate(ws, st, ws.x, ACC_WEIGHTED, ws.normal, ws.rhs, ws.normal_trial)
    if not _finite(cost):
        ws.iterations = 0
        return st_codes.DIVERGED
    mu = st.lm_mu_init
    nu = 2.0
    for k in range(st.max_iter):
        # damped matrix N + mu diag(N) in normal_trial (free until the trial point is evaluated)
        for a in range(ns):
            ws.diag_scale[a] = ws.normal[a, a]
            for c in range(ns):
                ws.normal_trial[a, c] = ws.normal[a, c]
            ws.normal_trial[a, a] += mu * ws.diag_scale[a]
        s = _solve_step(ws, st, ws.normal_trial)
        if s != st_codes.CONVERGED:
            ws.iterations = k
            return s
        step = _step_size(ws, ws.dx)
        if not _finite(step):
            ws.iterations = k
            return st_codes.DIVERGED
        # predicted reduction of the linear model: 0.5 h^T (mu D h + g)
        pred = 0.0
        for a in range(ns):
            pred += ws.dx[a] * (mu * ws.diag_scale[a] * ws.dx[a] + ws.rhs[a])
        pred *= 0.5
        # converged: the step is below tolerance, or the model promises less than the cost's own
        # rounding (a trial could not be judged); the step is applied either way
        if step < st.step_tol_m or pred <= COST_REL_EPS * cost:
            for a in range(ns):
                ws.x[a] += ws.dx[a]
            _record(ws, k, cost, step, mu, True)
            ws.iterations = k + 1
            return st_codes.CONVERGED
        for a in range(ns):
            ws.x_trial[a] = ws.x[a] + ws.dx[a]
        if _radius(ws.x_trial) > st.max_radius_m:
            trial_cost = math.inf
        else:
            trial_chi2, trial_cost = accumulate(ws, st, ws.x_trial, ACC_WEIGHTED, ws.normal_trial,
                                                ws.rhs_trial, ws.normal_trial)
        gain = (cost - trial_cost) / pred if pred > 0.0 else -1.0
        accepted = _finite(trial_cost) and gain > 0.0
        _record(ws, k, cost, step, mu, accepted)
        ws.iterations = k + 1
        if accepted:
            for a in range(ns):
                ws.x[a] = ws.x_trial[a]
                ws.rhs[a] = ws.rhs_trial[a]
                for c in range(ns):
                    ws.normal[a, c] = ws.normal_trial[a, c]
            cost = trial_cost
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
        else:
            mu *= nu
            nu *= 2.0
            if mu > st.lm_mu_max:
                return st_codes.DAMPING_LIMIT
    return st_codes.ITERATION_CAP


@numba.njit(cache=True, error_model="numpy")
def _iterate(ws, st):
    if st.solver == SOLVER_GN:
        return _gauss_newton(ws, st)
    return _levenberg_marquardt(ws, st)
