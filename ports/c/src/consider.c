/* The consider covariance (firmware_ref/kernels/consider.py): what the models leave out
 * (troposphere, broadcast ionosphere, ephemeris, the clock's wander within a pass) summed along
 * the covariance's own pass over the rows into the sandwich's middle. Scratch: ws->cov (the g
 * rows) and ws->chol (CONSIDER_SUMS_PER_PASS entries a pass). */
#include "ssp_internal.h"

#define CONSIDER_SUMS_PER_PASS 27   /* a pass's sums: 3 x 6 running sums (the clock), */
#define CONSIDER_EPH 18             /* then the 3 x 3 position block (the ephemeris) */

#if CONSIDER_SUMS_PER_PASS * SSP_P_MAX > SSP_N_STATE * SSP_N_STATE
#error "the consider sums do not fit the factor's matrix"
#endif

SSP_API void ssp_consider_flags(const ssp_settings_t *st, int *tropo, int *iono, int *clock, int *eph)
{
    *tropo = st->consider_tropo_rel > 0.0 && st->use_tropo == 1;
    *iono = ssp_iono_modelled(st) && st->consider_iono_rel > 0.0 && !ssp_iono_estimated(st);
    *clock = st->consider_clock == 1 && (st->clock_q_white_m2ps > 0.0 || st->clock_q_rw_m2ps3 > 0.0);
    *eph = st->consider_eph_m > 0.0;
}

SSP_API void ssp_consider_begin(ssp_workspace_t *ws, ssp_mat_t *middle)
{
    double *sums = &ws->chol[0][0];
    int ns = ws->n_state, j, a, c, k;
    for (j = 0; j < 1 + ws->n_pass; j++)
        for (a = 0; a < ns; a++)
            ws->cov[j][a] = 0.0;
    for (k = 0; k < CONSIDER_SUMS_PER_PASS * ws->n_pass; k++)
        sums[k] = 0.0;
    for (a = 0; a < ns; a++)
        for (c = 0; c < ns; c++)
            middle[a][c] = 0.0;
}

/* entry k of the pass's earlier observations' weighted covariance with one at tau (consider.py
 * _wander_earlier) */
static double wander_earlier(const double *sums, int k, int is_code, double tau, double q1, double q2)
{
    return is_code ? q2 * (tau * sums[k] - sums[k + 6]) + q1 * sums[k + 12] : q2 * sums[k];
}

/* state index of an observation's partial e: position 0-2, bias b, drift b + 1, scale v */
static int entry(int e, int b, int v)
{
    return e < 3 ? e : (e < 5 ? b + e - 3 : v);
}

/* one observation's share of the clock wander's J^T W Sigma W J (consider.py _clock_wander) */
static void clock_wander(ssp_mat_t *middle, double *sums, int o, int b, int v, int ne, int is_code, double tau,
                         double w, const double h[6], double q1, double q2)
{
    int e, c;
    double k_self = is_code ? q2 * tau * tau * tau / 3.0 + q1 * tau : q2 * tau, a[6], c_e[6];
    /* the observation's weighted partials and its covariance with the earlier ones, once */
    for (e = 0; e < 6; e++) {
        a[e] = w * h[e];
        c_e[e] = wander_earlier(sums, o + e, is_code, tau, q1, q2);
    }
    for (e = 0; e < ne; e++) {
        int ia = entry(e, b, v);
        for (c = 0; c < ne; c++) {
            int ic = entry(c, b, v);
            middle[ia][ic] += a[e] * c_e[c] + c_e[e] * a[c] + a[e] * a[c] * k_self;
        }
    }
    for (e = 0; e < ne; e++) {
        double a_e = a[e];
        if (is_code) {
            sums[o + e] += a_e * 0.5 * tau * tau;
            sums[o + 6 + e] += a_e * tau * tau * tau / 6.0;
            sums[o + 12 + e] += a_e * tau;
        } else {
            sums[o + e] += a_e * tau;
            sums[o + 6 + e] += a_e * 0.5 * tau * tau;
        }
    }
}

SSP_API void ssp_consider_observation(ssp_workspace_t *ws, const ssp_settings_t *st, ssp_mat_t *middle, int p, int b,
                                      int is_code, double tau, double w, const double h[6], int v, double d_tropo,
                                      double d_iono)
{
    double *sums = &ws->chol[0][0];
    int o = p * CONSIDER_SUMS_PER_PASS, e, a, k, ne = ssp_iono_estimated(st) ? 6 : 5;
    for (e = 0; e < ne; e++) {
        int ia = entry(e, b, v);
        ws->cov[0][ia] += w * d_tropo * h[e];
        ws->cov[1 + p][ia] += w * d_iono * h[e];
    }
    for (a = 0; a < 3; a++)
        for (k = 0; k < 3; k++)
            sums[o + CONSIDER_EPH + a * 3 + k] += w * h[a] * h[k];
    if (st->consider_clock == 1)
        clock_wander(middle, sums, o, b, v, ne, is_code, tau, w, h, st->clock_q_white_m2ps, st->clock_q_rw_m2ps3);
}

SSP_API void ssp_consider_finish(ssp_workspace_t *ws, const ssp_settings_t *st, ssp_mat_t *nmat, ssp_mat_t *middle)
{
    const double *sums = &ws->chol[0][0];
    int ns = ws->n_state, tropo, iono, clock, eph, j, a, c, p, k, e, f, ne = ssp_iono_estimated(st) ? 6 : 5;
    ssp_consider_flags(st, &tropo, &iono, &clock, &eph);
    (void)clock;
    for (j = 0; j < 1 + ws->n_pass; j++) {
        double sig = j == 0 ? (tropo ? st->consider_tropo_rel : 0.0) : (iono ? st->consider_iono_rel : 0.0);
        if (sig > 0.0)
            for (a = 0; a < ns; a++)
                for (c = 0; c < ns; c++)
                    middle[a][c] += sig * sig * ws->cov[j][a] * ws->cov[j][c];
    }
    if (!eph)
        return;
    for (p = 0; p < ws->n_pass; p++) {
        int o = p * CONSIDER_SUMS_PER_PASS + CONSIDER_EPH, b = 3 + 2 * p, v = ne == 6 ? 3 + 2 * ws->n_pass + p : b;
        double v2 = st->consider_eph_m * st->consider_eph_m;
        for (k = 0; k < 3; k++) {
            /* g_k = N_p e_k: the pass's position block, and its clock and scale entries (nmat's own) */
            double gk[6];
            gk[0] = sums[o + k];
            gk[1] = sums[o + 3 + k];
            gk[2] = sums[o + 6 + k];
            gk[3] = nmat[b][k];
            gk[4] = nmat[b + 1][k];
            gk[5] = nmat[v][k];
            for (e = 0; e < ne; e++) {
                int ia = entry(e, b, v);
                for (f = 0; f < ne; f++) {
                    int ic = entry(f, b, v);
                    middle[ia][ic] += v2 * gk[e] * gk[f];
                }
            }
        }
    }
}
