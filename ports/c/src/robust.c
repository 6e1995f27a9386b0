/* The robust stages after convergence: per-pass variance scaling and fault detection and
 * exclusion on a robust residual scale (firmware_ref/kernels/robust.py). */
#include <math.h>

#include "ssp_internal.h"

#define KEEP_INPUT_FLAGS (SSP_HAS_PR | SSP_HAS_DOPP | SSP_HAS_CN0 | SSP_UNPAIRED)
#define MEDIAN_TRIALS ((1 << SSP_MEDIAN_LEVELS) - 1)   /* the trial values of one pass's steps */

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

/* SSP_MEDIAN_LEVELS steps of robust_scale's bisection in one pass over the rows: the MEDIAN_TRIALS
 * trial values those steps can meet, in heap order (node n at n - 1 halves its interval, its
 * children 2n and 2n + 1 the halves), each row counted into the bin between two neighbouring
 * trials by a walk down the tree (SSP_MEDIAN_LEVELS compares), then the steps taken down the
 * tree from the bins' counts: the same trials and decisions as that many passes. (The Python
 * reference counts the rows at or below every trial instead, which x86 does without branches;
 * here the walk is fewer instructions a row; both give the same counts.) */
static void median_steps(const ssp_workspace_t *ws, const ssp_settings_t *st, int use_pr, int pass_idx, int k,
                         double *lo, double *hi)
{
    double t[MEDIAN_TRIALS], q[MEDIAN_TRIALS], end_lo[MEDIAN_TRIALS], end_hi[MEDIAN_TRIALS];
    int bins[MEDIAN_TRIALS + 1] = {0}, i, j, node, below = 0, first = 0, width = MEDIAN_TRIALS + 1;
    end_lo[0] = *lo;
    end_hi[0] = *hi;
    for (j = 0; j < MEDIAN_TRIALS; j++) {
        /* node j (0-based here) halves [end_lo, end_hi]; its children 2j + 1 and 2j + 2 the halves */
        t[j] = 0.5 * (end_lo[j] + end_hi[j]);
        q[j] = t[j] * t[j];
        if (2 * j + 2 < MEDIAN_TRIALS) {
            end_lo[2 * j + 1] = end_lo[j];
            end_hi[2 * j + 1] = t[j];
            end_lo[2 * j + 2] = t[j];
            end_hi[2 * j + 2] = end_hi[j];
        }
    }
    for (i = 0; i < ws->n_meas; i++) {
        double z2 = abs_z2(ws, st, i, use_pr, pass_idx);
        if (z2 >= 0.0) {
            node = 1;
            for (j = 0; j < SSP_MEDIAN_LEVELS; j++)
                node = 2 * node + (z2 > q[node - 1]);
            bins[node - (MEDIAN_TRIALS + 1)] += 1;
        }
    }
    /* at node n the rows at or below its trial are those of the bins left of its subtree (below)
     * and of its left half */
    node = 1;
    for (j = 0; j < SSP_MEDIAN_LEVELS; j++) {
        int left = 0, b;
        width /= 2;
        for (b = first; b < first + width; b++)
            left += bins[b];
        if (below + left >= k + 1) {
            *hi = t[node - 1];
            node = 2 * node;
        } else {
            *lo = t[node - 1];
            below += left;
            first += width;
            node = 2 * node + 1;
        }
    }
}

/* 1.4826 * median |res / sigma| (at least 1), the median by bisection on its value: no scratch
 * of N_MAX entries, no reordering; rows compared squared (no root per row and step); four steps a
 * pass over the rows (median_steps) */
static double robust_scale(const ssp_workspace_t *ws, const ssp_settings_t *st, int use_pr, int pass_idx)
{
    int m = 0, k, i, done;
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
    for (done = 0; done < SSP_MEDIAN_BISECTIONS; done += SSP_MEDIAN_LEVELS)
        median_steps(ws, st, use_pr, pass_idx, k, &lo, &hi);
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

SSP_API int ssp_reweight_passes(ssp_workspace_t *ws, const ssp_settings_t *st, int s, int *changed)
{
    /* one round: a pass whose robust scale of one type exceeds reweight_ratio gets its sigmas
     * of that type scaled by it, and the solve resumes from the estimate; the rows' residuals are
     * at ws->x as the covariance's pass left them (ssp_solve_from forms it first) */
    int p, p_status, before;
    *changed = 0;
    if (ws->n_pass < 2)
        return s;
    for (p = 0; p < ws->n_pass; p++) {
        double k_pr = robust_scale(ws, st, 1, p), k_rr = robust_scale(ws, st, 0, p);
        if (k_pr > st->reweight_ratio) {
            ws->pass_scale_pr[p] = k_pr;
            *changed = 1;
        }
        if (k_rr > st->reweight_ratio) {
            ws->pass_scale_rr[p] = k_rr;
            *changed = 1;
        }
    }
    if (!*changed)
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

SSP_API int ssp_fault_exclusion(ssp_workspace_t *ws, const ssp_settings_t *st, int s, int current, int *changed_any)
{
    int n_obs = 0, total_iter = ws->iterations, i, round;
    *changed_any = 0;
    for (i = 0; i < ws->n_meas; i++)
        n_obs += ((ws->meas_flags[i] & SSP_HAS_PR) ? 1 : 0) + ((ws->meas_flags[i] & SSP_HAS_DOPP) ? 1 : 0);
    for (round = 0; round < st->fde_max_rounds; round++) {
        double chi2, cost, thr_pr, thr_rr, limit;
        int changed = 0, p;
        if (round > 0 || !current)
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
        *changed_any = 1;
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
