/* One case with the port, for one workspace size: compiled once per (SSP_N_MAX, SSP_K_MAX) with
 * VEC_RUN_CASE naming the function, the port's sources included here with static linkage, so
 * that one runner holds the workspaces of every group of the vector set. A firmware build
 * compiles src/ as it is, once, at its own sizes.
 *
 * The trace follows the recipe of host_tools/vectors.py (_trace): the state before iteration k
 * from a solve capped at k iterations (k = 0: the clock initialisation alone), the damping, step
 * norm and acceptance of iteration k from a solve capped at k + 1, and what that iteration saw
 * (normal matrix, right-hand side, step, cost, residual RMS) from the kernels at that state. */
#define SSP_API static
#include "../src/buffer.c"
#include "../src/clockproc.c"
#include "../src/coldstart.c"
#include "../src/consider.c"
#include "../src/covariance.c"
#include "../src/ephemeris.c"
#include "../src/estimators.c"
#include "../src/geometry.c"
#include "../src/ionosphere.c"
#include "../src/linalg.c"
#include "../src/models.c"
#include "../src/normal.c"
#include "../src/passclocks.c"
#include "../src/prepare.c"
#include "../src/robust.c"
#include "../src/solve.c"
#include "../src/trig.c"

#include <string.h>

#include "vectors_case.h"
#ifdef VEC_ON_TARGET
#include "cm_timer.h"
#endif

#if SSP_N_STATE > VEC_MAX_STATE
#error "the runner's result arrays are smaller than this build's state"
#endif

static ssp_workspace_t ws_a, ws_b;   /* the state before an iteration, and the run capped after it */

/* a fresh workspace holding the case's segments and rows; the push status (0: all stored) */
static int load(ssp_workspace_t *ws, const ssp_settings_t *st, const vec_case_t *c, vec_result_t *r)
{
    int j;
    memset(ws, 0, sizeof *ws);
    ssp_buffer_reset(ws);
    for (j = 0; j < c->n_segments; j++) {
        const vec_segment_t *g = &c->segments[j];
        int code = ssp_eph_push(ws, g->sv, g->t0_s, g->t1_s, &g->coef[0][0]);
        if (code != 0) {
            r->refused_segment = j;
            return code;
        }
    }
    for (j = 0; j < c->n_rows; j++) {
        const vec_row_t *w = &c->rows[j];
        int code = ssp_buffer_push(ws, st, w->t_rx_s, w->sv, w->pass_index, w->pr_m, w->has_pr, w->dopp_hz,
                                   w->has_dopp, w->cn0_dbhz, w->has_cn0, w->freq_hz);
        if (code != 0) {
            r->refused_row = j;
            return code;
        }
    }
    for (j = 0; j < c->n_adjust; j++)
        ssp_buffer_clock_adjust(ws, c->adjust_pass[j], c->adjust_m[j]);
    return 0;
}

static void start_at(ssp_workspace_t *ws, const vec_case_t *c)
{
    ws->x[0] = c->start[0];
    ws->x[1] = c->start[1];
    ws->x[2] = c->start[2];
}

static double rms_of(const ssp_workspace_t *ws, unsigned flag)
{
    double s = 0.0;
    int n = 0, i;
    for (i = 0; i < ws->n_meas; i++)
        if (ws->meas_flags[i] & flag) {
            double v = flag == SSP_HAS_PR ? ws->meas_res_pr_m[i] : ws->meas_res_rr_mps[i];
            s += v * v;
            n += 1;
        }
    return n > 0 ? sqrt(s / n) : 0.0;
}

static void trace_iteration(const vec_case_t *c, int k, vec_iteration_t *it)
{
    ssp_settings_t st = c->settings, st2 = c->settings;
    vec_result_t scratch;
    double x[SSP_N_STATE], chi2, cost;
    int ns, a, b, u = 0;
    load(&ws_a, &st, c, &scratch);
    start_at(&ws_a, c);
    if (k == 0) {
        ssp_prepare(&ws_a, &st);
        for (a = ws_a.n_state; a < SSP_N_STATE; a++)
            ws_a.x[a] = 0.0;
        ssp_init_clocks(&ws_a, &st);
    } else {
        st.max_iter = k;
        ssp_solve_from(&ws_a, &st);
    }
    ns = ws_a.n_state;
    memcpy(x, ws_a.x, sizeof x);
    st2.max_iter = k + 1;
    load(&ws_b, &st2, c, &scratch);
    start_at(&ws_b, c);
    ssp_solve_from(&ws_b, &st2);
    it->mu = ws_b.iter_mu[k];
    it->step_norm = ws_b.iter_step_norm[k];
    it->accepted = ws_b.iter_accepted[k];
    ssp_prepare(&ws_a, &st);
    ssp_accumulate(&ws_a, &st, x, st.solver == SSP_SOLVER_LM ? SSP_ACC_WEIGHTED : SSP_ACC_UNWEIGHTED,
                   ws_a.normal, ws_a.rhs, ws_a.normal_trial, &chi2, &cost);
    it->cost = cost;
    it->chi2 = chi2;
    for (a = 0; a < ns; a++) {
        it->x[a] = x[a];
        it->rhs[a] = ws_a.rhs[a];
        it->dx[a] = 0.0;
        for (b = a; b < ns; b++)
            it->normal_upper[u++] = ws_a.normal[a][b];
        /* the damped matrix into normal_trial (free now), its factor into chol */
        for (b = 0; b < ns; b++)
            ws_a.normal_trial[a][b] = ws_a.normal[a][b];
    }
    if (st.solver == SSP_SOLVER_LM)
        for (a = 0; a < ns; a++)
            ws_a.normal_trial[a][a] += it->mu * ws_a.normal[a][a];
    if (ssp_cholesky(ws_a.normal_trial, ws_a.chol, ns, st.pivot_rel_tol) == SSP_CONVERGED)
        ssp_cholesky_solve(ws_a.chol, ws_a.rhs, it->dx, ns);
    it->rms_pr_m = rms_of(&ws_a, SSP_HAS_PR);
    it->rms_rr_mps = rms_of(&ws_a, SSP_HAS_DOPP);
}

int VEC_RUN_CASE(const vec_case_t *c, vec_result_t *r)
{
    ssp_settings_t st = c->settings;
    int code, a, k;
    memset(r, 0, sizeof *r);
    r->refused_row = -1;
    r->refused_segment = -1;
    r->solve_ticks = -1;
    r->stack_bytes = -1;
    code = load(&ws_a, &st, c, r);
    if (code != 0) {
        r->status = code;
        return code;
    }
    if (!c->cold)
        start_at(&ws_a, c);
    {
#ifdef VEC_ON_TARGET
        uint64_t t0;
        cm_stack_paint();
        t0 = cm_ticks();
#endif
        code = c->cold ? ssp_solve_cold(&ws_a, &st) : ssp_solve_from(&ws_a, &st);
#ifdef VEC_ON_TARGET
        r->solve_ticks = (long long)(cm_ticks() - t0);
        r->stack_bytes = (long)cm_stack_used();
#else
        r->solve_ticks = -1;
        r->stack_bytes = -1;
#endif
    }
    r->status = code;
    r->iterations = ws_a.iterations;
    r->n_state = code >= 0 ? ws_a.n_state : 0;
    for (a = 0; a < r->n_state; a++) {
        r->state[a] = ws_a.x[a];
        r->cov_diag[a] = ws_a.cov[a][a];
    }
    r->integrity[0] = ws_a.chi2;
    r->integrity[1] = ws_a.chi2_test;
    r->integrity[2] = ws_a.chi2_threshold;
    r->integrity[3] = ws_a.hor_error_bound_m;
    r->integrity[4] = (double)ws_a.integrity_flags;
    r->n_trace = !c->cold && c->n_trace > 0 && ws_a.iterations > 0 ? ws_a.iterations : 0;
    if (r->n_trace > VEC_MAX_TRACE)
        r->n_trace = VEC_MAX_TRACE;
    for (k = 0; k < r->n_trace; k++)
        trace_iteration(c, k, &r->trace[k]);
    return code;
}
