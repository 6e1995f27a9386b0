/* The robust stages after convergence: per-pass variance scaling and fault detection and
 * exclusion on a robust residual scale (firmware_ref/kernels/robust.py). */
#include <math.h>

#include "ssp_internal.h"

#define KEEP_INPUT_FLAGS (SSP_HAS_PR | SSP_HAS_DOPP | SSP_HAS_CN0 | SSP_UNPAIRED)

/* (res / sigma)^2 of row i's pseudorange (use_pr) or range-rate, in double precision */
static double z2_of(const ssp_workspace_t *ws, const ssp_settings_t *st, int i, int use_pr)
{
    double res;
    if (use_pr) {
        res = ws->meas_res_pr_m[i];
        return res * res / ssp_pr_variance(ws, st, i);
    }
    res = ws->meas_res_rr_mps[i];
    return res * res / ssp_rr_variance(ws, st, i);
}

/* |res / sigma| */
static double z_of(const ssp_workspace_t *ws, const ssp_settings_t *st, int i, int use_pr)
{
    return sqrt(z2_of(ws, st, i, use_pr));
}

/* z2_of an included observation of one type in pass pass_idx (-1: any), else -1 */
static double abs_z2(const ssp_workspace_t *ws, const ssp_settings_t *st, int i, int use_pr, int pass_idx)
{
    unsigned f = ws->meas_flags[i];
    int used;
    if (pass_idx >= 0 && ws->meas_pass[i] != pass_idx)
        return -1.0;
    used = use_pr ? (f & SSP_HAS_PR) && !(f & SSP_EXCL_PR) : (f & SSP_HAS_DOPP) && !(f & SSP_EXCL_RR);
    return used ? z2_of(ws, st, i, use_pr) : -1.0;
}

/* 1.4826 * median |res / sigma| (at least 1), the median by bisection on its value: no scratch
 * of N_MAX entries, no reordering; rows compared squared (no root per row and step) */
static double robust_scale(const ssp_workspace_t *ws, const ssp_settings_t *st, int use_pr, int pass_idx)
{
    int m = 0, k, i, it;
    double hi2 = 0.0, lo = 0.0, hi;
    for (i = 0; i < ws->n_meas; i++) {
        double z2 = abs_z2(ws, st, i, use_pr, pass_idx);
        if (z2 >= 0.0) {
            m += 1;
            hi2 = ssp_max(hi2, z2);
        }
    }
    if (m == 0)
        return 1.0;
    k = m / 2;
    hi = sqrt(hi2);
    for (it = 0; it < SSP_MEDIAN_BISECTIONS; it++) {
        double mid = 0.5 * (lo + hi), mid2 = mid * mid;
        int count = 0;
        for (i = 0; i < ws->n_meas; i++) {
            double z2 = abs_z2(ws, st, i, use_pr, pass_idx);
            if (0.0 <= z2 && z2 <= mid2)
                count += 1;
        }
        if (count >= k + 1)
            hi = mid;
        else
            lo = mid;
    }
    return ssp_max(1.0, 1.4826 * hi);
}

SSP_API void ssp_clear_exclusions(ssp_workspace_t *ws)
{
    int i, p;
    for (i = 0; i < ws->n_meas; i++)
        ws->meas_flags[i] &= KEEP_INPUT_FLAGS;
    ws->n_excluded = 0;
    for (p = 0; p < SSP_P_MAX; p++) {
        ws->pass_scale_pr[p] = 1.0;
        ws->pass_scale_rr[p] = 1.0;
    }
}

SSP_API int ssp_reweight_passes(ssp_workspace_t *ws, const ssp_settings_t *st, int s)
{
    /* one round: a pass whose robust scale of one type exceeds reweight_ratio gets its sigmas
     * of that type scaled by it, and the solve resumes from the estimate */
    double chi2, cost;
    int changed = 0, p, p_status, before;
    if (ws->n_pass < 2)
        return s;
    ssp_accumulate(ws, st, ws->x, SSP_ACC_COST, ws->normal, ws->rhs, ws->normal_trial, &chi2, &cost);
    for (p = 0; p < ws->n_pass; p++) {
        double k_pr = robust_scale(ws, st, 1, p), k_rr = robust_scale(ws, st, 0, p);
        if (k_pr > st->reweight_ratio) {
            ws->pass_scale_pr[p] = k_pr;
            changed = 1;
        }
        if (k_rr > st->reweight_ratio) {
            ws->pass_scale_rr[p] = k_rr;
            changed = 1;
        }
    }
    if (!changed)
        return s;
    p_status = ssp_prepare(ws, st);
    if (p_status != SSP_CONVERGED)
        return p_status;
    before = ws->iterations;
    s = ssp_iterate(ws, st);
    ws->iterations += before;
    return s;
}

/* exclude above thr, re-include below REINCLUDE_FRACTION of thr; 1 when the flag changed */
static int review(ssp_workspace_t *ws, int i, unsigned bit, double z, double thr, double limit)
{
    unsigned excluded = ws->meas_flags[i] & bit;
    if (excluded && z < SSP_REINCLUDE_FRACTION * thr) {
        ws->meas_flags[i] = (uint8_t)(ws->meas_flags[i] & ~bit & 0xFFu);
        ws->n_excluded -= 1;
        return 1;
    }
    if (!excluded && z > thr && ws->n_excluded + 1 <= limit) {
        ws->meas_flags[i] = (uint8_t)(ws->meas_flags[i] | bit);
        ws->n_excluded += 1;
        return 1;
    }
    return 0;
}

SSP_API int ssp_fault_exclusion(ssp_workspace_t *ws, const ssp_settings_t *st, int s)
{
    int n_obs = 0, total_iter = ws->iterations, i, round;
    for (i = 0; i < ws->n_meas; i++)
        n_obs += ((ws->meas_flags[i] & SSP_HAS_PR) ? 1 : 0) + ((ws->meas_flags[i] & SSP_HAS_DOPP) ? 1 : 0);
    for (round = 0; round < st->fde_max_rounds; round++) {
        double chi2, cost, thr_pr, thr_rr, limit;
        int changed = 0, p;
        ssp_accumulate(ws, st, ws->x, SSP_ACC_COST, ws->normal, ws->rhs, ws->normal_trial, &chi2, &cost);
        thr_pr = st->fde_k * robust_scale(ws, st, 1, -1);
        thr_rr = st->fde_k * robust_scale(ws, st, 0, -1);
        limit = st->fde_max_fraction * n_obs;
        for (i = 0; i < ws->n_meas; i++) {
            unsigned f = ws->meas_flags[i];
            if (f & SSP_HAS_PR)
                changed += review(ws, i, SSP_EXCL_PR, z_of(ws, st, i, 1), thr_pr, limit);
            if (f & SSP_HAS_DOPP)
                changed += review(ws, i, SSP_EXCL_RR, z_of(ws, st, i, 0), thr_rr, limit);
        }
        if (changed == 0)
            break;
        p = ssp_prepare(ws, st);
        if (p != SSP_CONVERGED) {
            ws->iterations = total_iter;
            return p;
        }
        s = ssp_iterate(ws, st);
        total_iter += ws->iterations;
        if (s < 0)
            break;
    }
    ws->iterations = total_iter;
    return s;
}
