/* Settings check and the preparation every solve starts with (firmware_ref/kernels/prepare.py):
 * the carriers' noise models, the pass table's pinned flags, the active state size, the observation counts. */
#include <math.h>

#include "ssp_internal.h"

SSP_API int ssp_settings_check(const ssp_settings_t *st, int max_iter_slots)
{
    /* the ranges are generated from settings.RANGES into ssp_settings.h */
    return ssp_settings_in_range(st) && st->max_iter <= max_iter_slots
           && !(st->clock_prior && st->solver == SSP_SOLVER_GN)
           && !(st->clock_process && (st->solver == SSP_SOLVER_GN || st->consider_clock)) ? SSP_CONVERGED
                                                                                         : SSP_INVALID_SETTINGS;
}

/* row i's variance of one observable: its carrier's tracking noise at its C/N0, lin u (1 + quad u)
 * with u = N0 / C (or the fixed sigma squared times the carrier's variance gain), times its pass's
 * scale squared; no power or root */
static inline double row_variance(const ssp_workspace_t *ws, const ssp_settings_t *st, int i, const double *pass_scale,
                                  const double *lin, const double *quad, double sigma)
{
    double s = pass_scale[ws->meas_pass[i]], v;
    if (st->weight_mode == SSP_WEIGHT_CN0 && (ws->meas_flags[i] & SSP_HAS_CN0)) {
        int k = ws->meas_carrier[i];
        double u = ws->meas_n0_per_c_s[i];
        v = lin[k] * u * (1.0 + quad[k] * u);
    } else {
        v = sigma * sigma * ws->carrier_var_gain[ws->meas_carrier[i]];
    }
    return v * (s * s);
}

SSP_API double ssp_pr_variance(const ssp_workspace_t *ws, const ssp_settings_t *st, int i)
{
    return row_variance(ws, st, i, ws->pass_scale_pr, ws->carrier_pr_lin_m2hz, ws->carrier_pr_quad_hz,
                        st->sigma_pr_m);
}

SSP_API double ssp_rr_variance(const ssp_workspace_t *ws, const ssp_settings_t *st, int i)
{
    return row_variance(ws, st, i, ws->pass_scale_rr, ws->carrier_rr_lin_m2ps2hz, ws->carrier_rr_quad_hz,
                        st->sigma_rr_mps);
}

/* seconds from the first to the last row of pass p when one satellite made all its rows;
 * infinity when several did */
static double single_satellite_span(const ssp_workspace_t *ws, int p)
{
    double t_last = ws->pass_t0_s[p];
    int sv = -1, i;
    for (i = 0; i < ws->n_meas; i++) {
        if (ws->meas_pass[i] == p) {
            if (sv >= 0 && ssp_row_sv(ws, i) != sv)
                return INFINITY;
            sv = ssp_row_sv(ws, i);
            t_last = ws->meas_t_s[i];
        }
    }
    return t_last - ws->pass_t0_s[p];
}

/* (lin, quad) of g_a^2 a_lin u (1 + a_quad u) + g_b^2 b_lin kappa u (1 + b_quad kappa u) */
static void pair_polynomial(double g_a, double g_b, double kappa, double a_lin, double a_quad, double b_lin,
                            double b_quad, double *lin, double *quad)
{
    double l = g_a * g_a * a_lin + g_b * g_b * b_lin * kappa;
    *quad = (g_a * g_a * a_lin * a_quad + g_b * g_b * b_lin * b_quad * kappa * kappa) / l;
    *lin = l;
}

/* carrier k's tracking-noise polynomials and ionosphere scale; an ionosphere-free pair's from both
 * carriers' and the pair's mean N0 / C ratio (prepare.py _carrier_model) */
static void carrier_model(ssp_workspace_t *ws, const ssp_settings_t *st, int k)
{
    double f = ws->carrier_hz[k], f_b = ws->carrier_pair_hz[k];
    double pr_lin, pr_quad, rr_lin, rr_quad;
    ssp_dll_variance_coefficients(ssp_chip_rate_for(f), st->dll_bw_hz, st->dll_spacing_chip, st->t_coh_s, &pr_lin,
                                  &pr_quad);
    ssp_fll_variance_coefficients(f, st->fll_bw_hz, st->t_coh_s, &rr_lin, &rr_quad);
    if (f_b > 0.0) {
        double g_a, g_b, b_lin, b_quad;
        double kappa = ws->carrier_pair_count[k] > 0.0 ? ws->carrier_pair_u_ratio[k] : 1.0;
        ssp_iono_free_gains(f, f_b, &g_a, &g_b);
        ssp_dll_variance_coefficients(ssp_chip_rate_for(f_b), st->dll_bw_hz, st->dll_spacing_chip, st->t_coh_s,
                                      &b_lin, &b_quad);
        pair_polynomial(g_a, g_b, kappa, pr_lin, pr_quad, b_lin, b_quad, &pr_lin, &pr_quad);
        ssp_fll_variance_coefficients(f_b, st->fll_bw_hz, st->t_coh_s, &b_lin, &b_quad);
        pair_polynomial(g_a, g_b, kappa, rr_lin, rr_quad, b_lin, b_quad, &rr_lin, &rr_quad);
        ws->carrier_iono_scale[k] = 0.0;
        ws->carrier_var_gain[k] = g_a * g_a + g_b * g_b;
    } else {
        ws->carrier_iono_scale[k] = (SSP_IONO_FREQ_L1_HZ / f) * (SSP_IONO_FREQ_L1_HZ / f);
        ws->carrier_var_gain[k] = 1.0;
    }
    ws->carrier_pr_lin_m2hz[k] = pr_lin;
    ws->carrier_pr_quad_hz[k] = pr_quad;
    ws->carrier_rr_lin_m2ps2hz[k] = rr_lin;
    ws->carrier_rr_quad_hz[k] = rr_quad;
}

/* single-carrier rows of a segment that also has ionosphere-free rows lose their observables
 * (prepare.py _leave_out_unpaired) */
static void leave_out_unpaired(ssp_workspace_t *ws)
{
    int g, i;
    for (g = 0; g < ws->n_seg; g++) {
        int paired = 0;
        for (i = 0; i < ws->n_meas && !paired; i++)
            paired = ws->meas_seg[i] == g && ws->carrier_pair_hz[ws->meas_carrier[i]] > 0.0;
        if (!paired)
            continue;
        for (i = 0; i < ws->n_meas; i++) {
            unsigned f = ws->meas_flags[i];
            if (ws->meas_seg[i] == g && ws->carrier_pair_hz[ws->meas_carrier[i]] == 0.0
                && (f & (SSP_HAS_PR | SSP_HAS_DOPP))) {
                int p = ws->meas_pass[i];
                if (f & SSP_HAS_PR)
                    ws->pass_n_pr[p] -= 1;
                if (f & SSP_HAS_DOPP)
                    ws->pass_n_rr[p] -= 1;
                ws->meas_flags[i] = (uint8_t)((f & ~(unsigned)(SSP_HAS_PR | SSP_HAS_DOPP | SSP_EXCL_PR | SSP_EXCL_RR))
                                              | SSP_UNPAIRED);
            }
        }
    }
}

SSP_API int ssp_prepare(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int s = ssp_settings_check(st, SSP_MAX_ITER);
    int n_obs = 0, n_unknown = 3, undetermined = 0, i, p, k, pairs = 0;
    if (s != SSP_CONVERGED)
        return s;
    for (k = 0; k < ws->n_carrier; k++) {
        carrier_model(ws, st, k);
        pairs = pairs || ws->carrier_pair_hz[k] > 0.0;
    }
    if (pairs && st->iono_free)
        leave_out_unpaired(ws);
    for (i = 0; i < ws->n_meas; i++) {
        unsigned flags = ws->meas_flags[i];
        if ((flags & SSP_HAS_PR) && !(flags & SSP_EXCL_PR))
            n_obs += 1;
        if ((flags & SSP_HAS_DOPP) && !(flags & SSP_EXCL_RR))
            n_obs += 1;
    }
    ws->n_state = 3 + (ssp_iono_estimated(st) ? 3 : 2) * ws->n_pass;
    for (p = 0; p < ws->n_pass; p++) {
        int n_p = ws->pass_n_pr[p] + ws->pass_n_rr[p], clock_unknowns;
        ws->pass_bias_pinned[p] = ws->pass_n_pr[p] == 0 ? 1 : 0;
        ws->pass_drift_pinned[p] = n_p == 0 ? 1 : 0;
        clock_unknowns = 2 - ws->pass_bias_pinned[p] - ws->pass_drift_pinned[p];
        /* a pass must say something about the position beyond its own clock */
        if (n_p > 0 && (n_p < clock_unknowns + SSP_PASS_MIN_EXTRA_OBS
                        || single_satellite_span(ws, p) < st->pass_min_span_s)) {
            if (st->short_pass == SSP_SHORT_PASS_PIN_DRIFT) {
                ws->pass_drift_pinned[p] = 1;
                clock_unknowns -= 1;
            } else {
                undetermined = 1;
            }
        }
        n_unknown += clock_unknowns;
    }
    n_obs += st->use_height_aid ? 1 : 0;
    for (p = 0; p + 1 < ws->n_pass; p++)
        n_obs += ssp_clock_link(ws, st, p) ? 2 : 0;
    if (ssp_iono_estimated(st)) {
        /* one scale per pass and its prior, one pseudo-observation: the degrees of freedom stay */
        n_unknown += ws->n_pass;
        n_obs += ws->n_pass;
    }
    ws->dof = n_obs - n_unknown;
    if (ws->n_meas == 0 || n_obs < n_unknown)
        return SSP_TOO_FEW_MEASUREMENTS;
    if (undetermined)
        return SSP_PASS_UNDETERMINED;
    return SSP_CONVERGED;
}

SSP_API int ssp_clock_link(const ssp_workspace_t *ws, const ssp_settings_t *st, int p)
{
    /* the clock prior links passes p and p + 1: it is on, p + 1 starts after p, no clock pinned */
    return st->clock_prior != 0 && p + 1 < ws->n_pass && ws->pass_t0_s[p + 1] > ws->pass_t0_s[p]
           && !ws->pass_bias_pinned[p] && !ws->pass_drift_pinned[p] && !ws->pass_bias_pinned[p + 1]
           && !ws->pass_drift_pinned[p + 1];
}

/* the bias link's residual e1 between passes p and p + 1 with the receiver's clock steps taken out: the
 * adjustments it reported, or else e1 modulo clock_step_m (prepare.py link_steps) */
SSP_API double ssp_link_steps(const ssp_workspace_t *ws, const ssp_settings_t *st, int p, double e1)
{
    double adj = ws->pass_clock_adj_m[p + 1] - ws->pass_clock_adj_m[p];
    if (isfinite(adj))
        return e1 - adj;
    if (st->clock_step_m > 0.0)
        return e1 - st->clock_step_m * floor(e1 / st->clock_step_m + 0.5);
    return e1;
}
