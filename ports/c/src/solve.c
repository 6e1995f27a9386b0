/* One solve from a given start (firmware_ref/kernels/solve.py): preparation, clock
 * initialisation, the estimator, the robust stages, covariance and the plausibility check. */
#include "ssp_internal.h"

/* the estimate is somewhere a receiver can be: its height in [height_min_m, height_max_m] */
static int estimate_plausible(const ssp_workspace_t *ws, const ssp_settings_t *st)
{
    double lat, lon, h;
    ssp_geodetic_from_ecef(ws->x[0], ws->x[1], ws->x[2], &lat, &lon, &h);
    return st->height_min_m <= h && h <= st->height_max_m;
}

SSP_API int ssp_solve_from(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int s, k, a, c, current = 1, changed;
    ssp_clear_exclusions(ws);
    s = ssp_prepare(ws, st);
    if (s != SSP_CONVERGED) {
        ws->status = s;
        ws->iterations = 0;
        return s;
    }
    for (k = 0; k < SSP_MAX_ITER; k++)
        ssp_record(ws, k, 0.0, 0.0, 0.0, 0);
    ws->record_len = 0;
    for (a = ws->n_state; a < SSP_N_STATE; a++)
        ws->x[a] = 0.0;
    ssp_init_clocks(ws, st);
    s = ssp_iterate(ws, st);
    /* the covariance's pass leaves every row's residual at the estimate: the robust stages start
     * from those (one pass over the rows less each), the covariance formed again only when they
     * moved the estimate or its weights */
    c = s >= 0 ? ssp_covariance(ws, st) : SSP_CONVERGED;
    if (s >= 0 && st->reweight) {
        s = ssp_reweight_passes(ws, st, s, &changed);
        current = !changed;
    }
    if (s >= 0 && st->fde) {
        s = ssp_fault_exclusion(ws, st, s, current, &changed);
        current = current && !changed;
    }
    if (s >= 0 && !current)
        c = ssp_covariance(ws, st);
    if (s >= 0 && c != SSP_CONVERGED)
        s = c;
    if (s >= 0 && !estimate_plausible(ws, st))
        s = SSP_DIVERGED;
    ws->status = s;
    return s;
}
