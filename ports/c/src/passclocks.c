/* Each pass's clocks from one model pass over every stride-th row, for the clock initialisation
 * and the cold start's scan (firmware_ref/kernels/passclocks.py): the zero-clock residuals summed
 * per pass, relative to the pass's first one. */
#include "ssp_internal.h"

/* row i's zero-clock residuals into its pass's sums */
static void add_row(const ssp_workspace_t *ws, const ssp_settings_t *st, double *pr_sums, double *rr_sums, int i,
                    double rng, double rate)
{
    unsigned f = ws->meas_flags[i];
    int p = ws->meas_pass[i], q = p * SSP_PR_STRIDE, r = p * SSP_RR_STRIDE;
    if (f & SSP_HAS_PR) {
        double res = ws->meas_pr_m[i] - rng, dt, w;
        if (pr_sums[q + SSP_N_PR] == 0.0)
            pr_sums[q + SSP_REF_PR] = res;
        res -= pr_sums[q + SSP_REF_PR];
        dt = ws->meas_t_s[i] - ws->pass_t0_s[p];
        w = 1.0 / ssp_pr_variance(ws, st, i);
        pr_sums[q + SSP_N_PR] += 1.0;
        pr_sums[q + SSP_S_PR] += res;
        pr_sums[q + SSP_S_DT] += dt;
        pr_sums[q + SSP_W_PR] += w;
        pr_sums[q + SSP_WR_PR] += w * res;
        pr_sums[q + SSP_WRR_PR] += w * res * res;
        pr_sums[q + SSP_WDT] += w * dt;
        pr_sums[q + SSP_WDTT] += w * dt * dt;
        pr_sums[q + SSP_WRDT] += w * res * dt;
    }
    if (f & SSP_HAS_DOPP) {
        double res = ws->meas_rr_mps[i] - rate, w;
        if (rr_sums[r + SSP_N_RR] == 0.0)
            rr_sums[r + SSP_REF_RR] = res;
        res -= rr_sums[r + SSP_REF_RR];
        w = 1.0 / ssp_rr_variance(ws, st, i);
        rr_sums[r + SSP_N_RR] += 1.0;
        rr_sums[r + SSP_S_RR] += res;
        rr_sums[r + SSP_W_RR] += w;
        rr_sums[r + SSP_WR_RR] += w * res;
        rr_sums[r + SSP_WRR_RR] += w * res * res;
    }
}

/* the per-pass sums at r over every stride-th row (the model without the ionosphere), flat in
 * ws->normal (code) and ws->normal_trial (Doppler); returns the height of r */
SSP_API double ssp_clock_sums(ssp_workspace_t *ws, const ssp_settings_t *st, double rx, double ry, double rz,
                              int stride)
{
    double *pr_sums = &ws->normal[0][0], *rr_sums = &ws->normal_trial[0][0];
    ssp_site_t site;
    int k, i0 = 0;
    for (k = 0; k < ws->n_pass * SSP_PR_STRIDE; k++)
        pr_sums[k] = 0.0;
    for (k = 0; k < ws->n_pass * SSP_RR_STRIDE; k++)
        rr_sums[k] = 0.0;
    ssp_site(rx, ry, rz, (int)st->use_tropo, &site);
    while (i0 < ws->n_meas) {
        int m = ssp_block_len(ws, i0, stride), j;
        ssp_model_block(ws, i0, stride, m, rx, ry, rz, &site, 0, NULL, st, 1.0);
        for (j = 0; j < m; j++)
            add_row(ws, st, pr_sums, rr_sums, i0 + j * stride, ws->block_scratch[0 * SSP_BLOCK_ROWS + j],
                    ws->block_scratch[1 * SSP_BLOCK_ROWS + j]);
        i0 += m * stride;
    }
    return site.h;
}

/* pass p's bias and drift from ssp_clock_sums' sums, and b_c, d_c, the same relative to the pass's
 * first residuals; a pinned drift is 0, a pass without sampled code rows has bias 0 */
SSP_API void ssp_pass_clocks(const ssp_workspace_t *ws, const double *pr_sums, const double *rr_sums, int p,
                             double *bias, double *drift, double *b_c, double *d_c)
{
    int q = p * SSP_PR_STRIDE, r = p * SSP_RR_STRIDE;
    double n_pr = pr_sums[q + SSP_N_PR];
    if (rr_sums[r + SSP_N_RR] > 0.0 && !ws->pass_drift_pinned[p]) {
        *d_c = rr_sums[r + SSP_S_RR] / rr_sums[r + SSP_N_RR];
        *drift = rr_sums[r + SSP_REF_RR] + *d_c;
    } else {
        *drift = 0.0;
        *d_c = -rr_sums[r + SSP_REF_RR];
    }
    *b_c = n_pr > 0.0 ? (pr_sums[q + SSP_S_PR] - *drift * pr_sums[q + SSP_S_DT]) / n_pr : 0.0;
    *bias = n_pr > 0.0 ? pr_sums[q + SSP_REF_PR] + *b_c : 0.0;
}
