/* Covariance, residual statistics and the integrity outputs at the estimate
 * (firmware_ref/kernels/covariance.py). */
#include <math.h>

#include "ssp_internal.h"

/* a^T C b over the position block */
static double bilinear(ssp_mat_t *cov, const double a[3], const double b[3])
{
    double acc = 0.0;
    int i, j;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            acc += a[i] * cov[i][j] * b[j];
    return acc;
}

/* every estimated, observed ionosphere scale within [SSP_IONO_SCALE_MIN, SSP_IONO_SCALE_MAX] to
 * SSP_PRIOR_Z of its formal sigma (covariance.py _iono_scale_plausible) */
static int iono_scale_plausible(const ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int p;
    if (!ssp_iono_estimated(st))
        return 1;
    for (p = 0; p < ws->n_pass; p++) {
        int k = 3 + 2 * ws->n_pass + p;
        double margin;
        if (ssp_iono_scale_pinned(ws, p))
            continue;
        margin = SSP_PRIOR_Z * sqrt(ssp_max(ws->cov[k][k], 0.0));
        if (ws->x[k] + margin < SSP_IONO_SCALE_MIN || ws->x[k] - margin > SSP_IONO_SCALE_MAX)
            return 0;
    }
    return 1;
}

/* chi-square test of chi2_test (chi2 with the ionosphere's shape whitened out; Wilson-Hilferty
 * threshold, false alarm 1e-3) and of each estimated ionosphere scale against its physical range
 * (one outside fails the test too; so does an exclusion of more than SSP_EXCLUSION_SHARE_MAX of the
 * observations), horizontal error bound (inflated by the white chi2: the
 * covariance does not carry the shape), weak-geometry flag */
static void integrity(ssp_workspace_t *ws, const ssp_settings_t *st, const double e[9], double var_e,
                      double var_n)
{
    double cov_en = bilinear(ws->cov, &e[0], &e[3]);
    double half_tr = 0.5 * (var_e + var_n);
    double disc = sqrt(ssp_max(0.25 * (var_e - var_n) * (var_e - var_n) + cov_en * cov_en, 0.0));
    double major = sqrt(ssp_max(half_tr + disc, 0.0)), minor = sqrt(ssp_max(half_tr - disc, 0.0)), inflate;
    int flags = 0;
    if (ws->dof > 0) {
        double d = (double)ws->dof, a = 2.0 / (9.0 * d), q = 1.0 - a + SSP_CHI2_Z * sqrt(a);
        ws->chi2_threshold = d * (q * q * q);
        if (ws->chi2_test > ws->chi2_threshold)
            flags |= SSP_FLAG_CHI2_FAILED;
        {
            double lo = 1.0 - a - SSP_CHI2_Z * sqrt(a);
            if (ws->chi2 < d * (lo * lo * lo))   /* the sigmas far wider than the residuals: a report */
                flags |= SSP_FLAG_WEIGHTS_LOOSE;
        }
        inflate = ssp_max(1.0, sqrt(ws->chi2 / d));
    } else {
        ws->chi2_threshold = INFINITY;
        inflate = 1.0;
    }
    if (!iono_scale_plausible(ws, st))
        flags |= SSP_FLAG_IONO_SCALE | SSP_FLAG_CHI2_FAILED;
    if (ws->n_excluded > SSP_EXCLUSION_SHARE_MAX * (ws->n_pr + ws->n_rr + ws->n_excluded))
        flags |= SSP_FLAG_EXCLUSION_UNISOLATED | SSP_FLAG_CHI2_FAILED;
    if (minor <= 0.0 || major > SSP_WEAK_AXIS_RATIO * minor)
        flags |= SSP_FLAG_WEAK_GEOMETRY;
    ws->integrity_flags = flags;
    ws->hor_error_bound_m = SSP_K_MD * major * inflate;
}

SSP_API int ssp_covariance(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    /* LM: (J^T W J)^-1; GN: the sandwich (J^T J)^-1 J^T Sigma J (J^T J)^-1; what the models leave
     * out joins the sandwich's middle (consider_middle) */
    int ns = ws->n_state, s, a, c, p, i, npr = 0, nrr = 0, gn = st->solver == SSP_SOLVER_GN, sandwich;
    int tropo, iono, clock, eph, considered, shape = ssp_shape_on(st);
    double chi2, cost, spr = 0.0, srr = 0.0, lat, lon, h, e[9], var_e, var_n, var_u;
    ssp_consider_flags(st, &tropo, &iono, &clock, &eph);
    considered = tropo || iono || clock || eph;
    /* normal_trial: GN's J^T Sigma J, and what is considered (the sandwich's middle) */
    ssp_accumulate(ws, st, ws->x,
                   (gn ? SSP_ACC_SANDWICH : SSP_ACC_WEIGHTED) | (considered || shape ? SSP_ACC_CONSIDER : 0),
                   ws->normal, ws->rhs, ws->normal_trial, &chi2, &cost);
    ws->chi2 = chi2;
    /* the shape filters' sums are in ws->cov, which the inverse below overwrites */
    ws->chi2_test = shape ? chi2 + (ssp_process_on(st) ? ssp_test_excess(ws) : ssp_shape_excess(ws)) : chi2;
    ws->cost = cost;
    if (considered) {
        ssp_consider_finish(ws, st, ws->normal, ws->normal_trial);
        if (!gn)
            for (a = 0; a < ns; a++)
                for (c = 0; c < ns; c++)
                    ws->normal_trial[a][c] += ws->normal[a][c];
    }
    sandwich = considered || gn;
    s = ssp_cholesky(ws->normal, ws->chol, ns, st->pivot_rel_tol);
    if (s != SSP_CONVERGED)
        return s;
    ssp_cholesky_inverse(ws->chol, ws->cov, ws->dx, ns);
    if (sandwich) {
        /* normal_trial holds the middle: normal <- middle inv; chol <- inv normal; cov <- chol */
        ssp_matmul(ws->normal_trial, ws->cov, ws->normal, ns);
        ssp_matmul(ws->cov, ws->normal, ws->chol, ns);
        for (a = 0; a < ns; a++)
            for (c = 0; c < ns; c++)
                ws->cov[a][c] = ws->chol[a][c];
    }
    for (p = 0; p < ws->n_pass; p++) {
        int k, j;
        for (j = 0; j < 3; j++) {
            int pinned;
            if (j == 0) {
                k = 3 + 2 * p;
                pinned = ws->pass_bias_pinned[p];
            } else if (j == 1) {
                k = 4 + 2 * p;
                pinned = ws->pass_drift_pinned[p];
            } else {
                k = 3 + 2 * ws->n_pass + p;
                pinned = ssp_iono_estimated(st) && ssp_iono_scale_pinned(ws, p);
            }
            if (pinned)
                for (a = 0; a < ns; a++) {
                    ws->cov[k][a] = 0.0;
                    ws->cov[a][k] = 0.0;
                }
        }
    }
    for (i = 0; i < ws->n_meas; i++) {
        unsigned f = ws->meas_flags[i];
        if ((f & SSP_HAS_PR) && !(f & SSP_EXCL_PR)) {
            double r = ws->meas_res_pr_m[i];
            spr += r * r;
            npr += 1;
        }
        if ((f & SSP_HAS_DOPP) && !(f & SSP_EXCL_RR)) {
            double r = ws->meas_res_rr_mps[i];
            srr += r * r;
            nrr += 1;
        }
    }
    ws->n_pr = npr;
    ws->n_rr = nrr;
    ws->rms_pr_m = npr > 0 ? sqrt(spr / npr) : 0.0;
    ws->rms_rr_mps = nrr > 0 ? sqrt(srr / nrr) : 0.0;
    ssp_geodetic_from_ecef(ws->x[0], ws->x[1], ws->x[2], &lat, &lon, &h);
    ssp_enu_basis(lat, lon, e);
    var_e = bilinear(ws->cov, &e[0], &e[0]);
    var_n = bilinear(ws->cov, &e[3], &e[3]);
    var_u = bilinear(ws->cov, &e[6], &e[6]);
    ws->sigma_h_m = sqrt(ssp_max(var_e + var_n, 0.0));
    ws->sigma_v_m = sqrt(ssp_max(var_u, 0.0));
    integrity(ws, st, e, var_e, var_n);
    return SSP_CONVERGED;
}
