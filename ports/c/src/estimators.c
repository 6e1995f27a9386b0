/* Gauss-Newton (paper eq. 9) and weighted Levenberg-Marquardt (paper eq. 10), the clock
 * initialisation and the iteration record (firmware_ref/kernels/estimators.py). */
#include <math.h>

#include "ssp_internal.h"

SSP_API void ssp_init_clocks(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    /* drift = mean range-rate residual, bias = mean pseudorange residual after the drift, from
     * every stride-th row: the shortest pass keeps SSP_CLOCK_INIT_ROWS (estimators.py) */
    int p, shortest = ws->n_meas, stride;
    for (p = 0; p < ws->n_pass; p++) {
        int n_p = ws->pass_n_pr[p] > ws->pass_n_rr[p] ? ws->pass_n_pr[p] : ws->pass_n_rr[p];
        ws->x[3 + 2 * p] = 0.0;
        ws->x[4 + 2 * p] = 0.0;
        if (ssp_iono_estimated(st))
            ws->x[3 + 2 * ws->n_pass + p] = ssp_iono_scale_prior(st);   /* 1 with a broadcast set, 0 without */
        if (n_p > 0 && n_p < shortest)
            shortest = n_p;
    }
    stride = shortest / SSP_CLOCK_INIT_ROWS;
    if (stride < 1)
        stride = 1;
    ssp_clock_sums(ws, st, ws->x[0], ws->x[1], ws->x[2], stride);
    for (p = 0; p < ws->n_pass; p++) {
        double b_c, d_c;
        ssp_pass_clocks(ws, &ws->normal[0][0], &ws->normal_trial[0][0], p, &ws->x[3 + 2 * p], &ws->x[4 + 2 * p],
                        &b_c, &d_c);
    }
}

/* largest step component: position and bias in m, drift in m/s (times 1 s) */
static double step_size(const ssp_workspace_t *ws, const double *dx)
{
    double m = 0.0;
    int a;
    for (a = 0; a < ws->n_state; a++)
        m = ssp_max(m, fabs(dx[a]));
    return m;
}

/* the step ws->dx solving mat dx = ws->rhs through ws->chol; SINGULAR when mat does not factor */
static int solve_step(ssp_workspace_t *ws, const ssp_settings_t *st, ssp_mat_t *mat)
{
    int s = ssp_cholesky(mat, ws->chol, ws->n_state, st->pivot_rel_tol);
    if (s == SSP_CONVERGED)
        ssp_cholesky_solve(ws->chol, ws->rhs, ws->dx, ws->n_state);
    return s;
}

SSP_API void ssp_record(ssp_workspace_t *ws, int k, double cost, double step, double mu, int accepted)
{
    ws->record_len = k + 1;
    ws->iter_cost[k] = cost;
    ws->iter_step_norm[k] = step;
    ws->iter_mu[k] = mu;
    ws->iter_accepted[k] = accepted ? 1 : 0;
}

static int gauss_newton(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int ns = ws->n_state, k, a;
    for (k = 0; k < st->max_iter; k++) {
        double chi2, cost, step;
        int s;
        ssp_accumulate(ws, st, ws->x, SSP_ACC_UNWEIGHTED, ws->normal, ws->rhs, ws->normal_trial, &chi2, &cost);
        if (!ssp_finite(cost)) {
            ws->iterations = k;
            return SSP_DIVERGED;
        }
        s = solve_step(ws, st, ws->normal);
        if (s != SSP_CONVERGED) {
            ws->iterations = k;
            return s;
        }
        step = step_size(ws, ws->dx);
        for (a = 0; a < ns; a++)
            ws->x[a] += ws->dx[a];
        ssp_record(ws, k, cost, step, 0.0, 1);
        ws->iterations = k + 1;
        if (!(ssp_finite(step) && ssp_radius(ws->x) < st->max_radius_m))
            return SSP_DIVERGED;
        if (step < st->step_tol_m)
            return SSP_CONVERGED;
    }
    return SSP_ITERATION_CAP;
}

/* Marquardt's diagonal scaling (N + mu diag(N)) h = g and Nielsen's gain-ratio damping update */
static int levenberg_marquardt(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int ns = ws->n_state, k, a, c;
    double chi2, cost, mu = st->lm_mu_init, nu = 2.0;
    ssp_accumulate(ws, st, ws->x, SSP_ACC_WEIGHTED, ws->normal, ws->rhs, ws->normal_trial, &chi2, &cost);
    if (!ssp_finite(cost)) {
        ws->iterations = 0;
        return SSP_DIVERGED;
    }
    for (k = 0; k < st->max_iter; k++) {
        double step, pred = 0.0, trial_cost, gain;
        int s, accepted;
        for (a = 0; a < ns; a++) {
            ws->diag_scale[a] = ws->normal[a][a];
            for (c = 0; c < ns; c++)
                ws->normal_trial[a][c] = ws->normal[a][c];
            ws->normal_trial[a][a] += mu * ws->diag_scale[a];
        }
        s = solve_step(ws, st, ws->normal_trial);
        if (s != SSP_CONVERGED) {
            ws->iterations = k;
            return s;
        }
        step = step_size(ws, ws->dx);
        if (!ssp_finite(step)) {
            ws->iterations = k;
            return SSP_DIVERGED;
        }
        /* predicted reduction of the linear model: 0.5 h^T (mu D h + g) */
        for (a = 0; a < ns; a++)
            pred += ws->dx[a] * (mu * ws->diag_scale[a] * ws->dx[a] + ws->rhs[a]);
        pred *= 0.5;
        /* converged: the step is below tolerance, or the model promises less than the cost's own
         * rounding (a trial could not judge it); the step is applied either way */
        if (step < st->step_tol_m || pred <= SSP_COST_REL_EPS * cost) {
            for (a = 0; a < ns; a++)
                ws->x[a] += ws->dx[a];
            ssp_record(ws, k, cost, step, mu, 1);
            ws->iterations = k + 1;
            return SSP_CONVERGED;
        }
        for (a = 0; a < ns; a++)
            ws->x_trial[a] = ws->x[a] + ws->dx[a];
        if (ssp_radius(ws->x_trial) > st->max_radius_m) {
            trial_cost = INFINITY;
        } else {
            double trial_chi2;
            ssp_accumulate(ws, st, ws->x_trial, SSP_ACC_WEIGHTED, ws->normal_trial, ws->rhs_trial, ws->normal_trial,
                           &trial_chi2, &trial_cost);
        }
        gain = pred > 0.0 ? (cost - trial_cost) / pred : -1.0;
        accepted = ssp_finite(trial_cost) && gain > 0.0;
        ssp_record(ws, k, cost, step, mu, accepted);
        ws->iterations = k + 1;
        if (accepted) {
            double g = 2.0 * gain - 1.0;
            for (a = 0; a < ns; a++) {
                ws->x[a] = ws->x_trial[a];
                ws->rhs[a] = ws->rhs_trial[a];
                for (c = 0; c < ns; c++)
                    ws->normal[a][c] = ws->normal_trial[a][c];
            }
            cost = trial_cost;
            mu *= ssp_max(1.0 / 3.0, 1.0 - g * g * g);
            nu = 2.0;
        } else {
            mu *= nu;
            nu *= 2.0;
            if (mu > st->lm_mu_max)
                return SSP_DAMPING_LIMIT;
        }
    }
    return SSP_ITERATION_CAP;
}

SSP_API int ssp_iterate(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    return st->solver == SSP_SOLVER_GN ? gauss_newton(ws, st) : levenberg_marquardt(ws, st);
}
