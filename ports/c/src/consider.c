/* The consider covariance (firmware_ref/kernels/consider.py): what the models leave out
 * (troposphere, broadcast ionosphere, ephemeris, the clock's wander within a pass) summed along
 * the covariance's own pass over the rows into the sandwich's middle, and the chi-square test's
 * ionosphere shape filter (one three-state Kalman filter a pass). Scratch: ws->cov (the g rows)
 * and ws->chol (CONSIDER_SUMS_PER_PASS entries a pass). */
#include <math.h>

#include "ssp_internal.h"

#define CONSIDER_SUMS_PER_PASS 27   /* a pass's sums: 3 x 6 running sums (the clock), */
#define CONSIDER_EPH 18             /* then the 3 x 3 position block (the ephemeris) */
#define CONSIDER_SHAPE_PER_PASS 12  /* the shape filter, in ws->cov after the g rows: z (3), P (6), its
                                       last time, its started flag, the pass's chi-square excess */

#if CONSIDER_SUMS_PER_PASS * SSP_P_MAX > SSP_N_STATE * SSP_N_STATE
#error "the consider sums do not fit the factor's matrix"
#endif
#if (1 + SSP_P_MAX) * SSP_N_STATE + CONSIDER_SHAPE_PER_PASS * SSP_P_MAX > SSP_N_STATE * SSP_N_STATE
#error "the g rows and the shape filters do not fit the covariance's matrix"
#endif

/* the shape filters' scratch: pass 0's state, after the g rows of ws->cov (consider.py _shape_state) */
static double *shape_state(ssp_workspace_t *ws)
{
    return &ws->cov[0][0] + (1 + ws->n_pass) * SSP_N_STATE;
}

SSP_API void ssp_consider_flags(const ssp_settings_t *st, int *tropo, int *iono, int *clock, int *eph)
{
    *tropo = st->consider_tropo_rel > 0.0 && st->use_tropo == 1;
    *iono = ssp_iono_modelled(st) && st->consider_iono_rel > 0.0 && !ssp_iono_estimated(st);
    /* the clock's wander as a consider term, unless the estimator carries it (clockproc.c) */
    *clock = st->consider_clock == 1 && st->clock_process == 0
             && (st->clock_q_white_m2ps > 0.0 || st->clock_q_rw_m2ps3 > 0.0);
    *eph = st->consider_eph_m > 0.0;
}

SSP_API int ssp_shape_on(const ssp_settings_t *st)
{
    return ssp_iono_modelled(st) && st->consider_iono_shape_rel > 0.0;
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
    for (k = 0; k < CONSIDER_SHAPE_PER_PASS * ws->n_pass; k++)
        shape_state(ws)[k] = 0.0;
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
SSP_API int ssp_state_entry(int e, int b, int v)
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
        int ia = ssp_state_entry(e, b, v);
        for (c = 0; c < ne; c++) {
            int ic = ssp_state_entry(c, b, v);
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

/* a run of rows' share of g row `row` (0 the troposphere's, 1 + p pass p's ionosphere's) over the
 * entries (0, 1, 2, b, b + 1, v), the sixth only when ne == 6 (consider.py consider_add_row) */
SSP_API void ssp_consider_add_row(ssp_workspace_t *ws, int row, int b, int v, int ne, const double g[6])
{
    int e;
    for (e = 0; e < ne; e++)
        ws->cov[row][ssp_state_entry(e, b, v)] += g[e];
}

/* a run of pass p's rows' share of the pass's 3 x 3 position block of the normal matrix, from its
 * upper triangle (consider.py consider_add_position_block) */
SSP_API void ssp_consider_add_position_block(ssp_workspace_t *ws, int p, double n00, double n01, double n02,
                                             double n11, double n12, double n22)
{
    double *sums = &ws->chol[0][0] + p * CONSIDER_SUMS_PER_PASS + CONSIDER_EPH;
    sums[0] += n00; sums[1] += n01; sums[2] += n02;
    sums[3] += n01; sums[4] += n11; sums[5] += n12;
    sums[6] += n02; sums[7] += n12; sums[8] += n22;
}

/* one used observation's share of the clock's wander (consider.py consider_clock_observation): w its
 * weight, h its six partials, tau its time in its pass */
SSP_API void ssp_consider_clock_observation(ssp_workspace_t *ws, const ssp_settings_t *st, ssp_mat_t *middle, int p,
                                            int b, int is_code, double tau, double w, const double h[6], int v)
{
    clock_wander(middle, &ws->chol[0][0], p * CONSIDER_SUMS_PER_PASS, b, v, ssp_iono_estimated(st) ? 6 : 5, is_code,
                 tau, w, h, st->clock_q_white_m2ps, st->clock_q_rw_m2ps3);
}

/* one used observation of pass p through the pass's shape filter (consider.py shape_observation):
 * h0, h1, h2 its partials of (c, delta, delta') */
SSP_API void ssp_shape_observation(ssp_workspace_t *ws, const ssp_settings_t *st, int p, double tau, double res,
                                   double var, double h0, double h1, double h2)
{
    double *s = shape_state(ws) + p * CONSIDER_SHAPE_PER_PASS;
    double sig = st->consider_iono_shape_rel, a = 1.0 / st->consider_iono_shape_tc_s;
    double q1 = sig * sig, q2 = a * a * sig * sig, dt, p00, p01, p02, p11, p12, p22, ph0, ph1, ph2, sv, nu, g;
    double inv_sv, k0, k1, k2;
    int k;
    if (s[10] == 0.0) {
        double c_sig = ssp_iono_estimated(st) ? 0.0 : st->consider_iono_rel;
        for (k = 0; k < 9; k++)
            s[k] = 0.0;
        s[3] = c_sig * c_sig;
        s[6] = q1;
        s[8] = q2;
        s[9] = tau;
        s[10] = 1.0;
    }
    dt = tau - s[9];
    if (dt != 0.0) {
        /* delta's transition over dt; P <- F (P - P_inf) F^T + P_inf, c's cross terms P_c. F^T */
        double e = exp(-a * dt);
        double f00 = e * (1.0 + a * dt), f01 = e * dt, f10 = -e * a * a * dt, f11 = e * (1.0 - a * dt);
        double z1 = s[1], z2 = s[2], c1 = s[4], c2 = s[5], m11 = s[6] - q1, m12 = s[7], m22 = s[8] - q2;
        double t00 = f00 * m11 + f01 * m12, t01 = f00 * m12 + f01 * m22;
        double t10 = f10 * m11 + f11 * m12, t11 = f10 * m12 + f11 * m22;
        s[1] = f00 * z1 + f01 * z2;
        s[2] = f10 * z1 + f11 * z2;
        s[4] = f00 * c1 + f01 * c2;
        s[5] = f10 * c1 + f11 * c2;
        s[6] = t00 * f00 + t01 * f01 + q1;
        s[7] = t00 * f10 + t01 * f11;
        s[8] = t10 * f10 + t11 * f11 + q2;
        s[9] = tau;
    }
    p00 = s[3]; p01 = s[4]; p02 = s[5]; p11 = s[6]; p12 = s[7]; p22 = s[8];
    ph0 = p00 * h0 + p01 * h1 + p02 * h2;
    ph1 = p01 * h0 + p11 * h1 + p12 * h2;
    ph2 = p02 * h0 + p12 * h1 + p22 * h2;
    sv = h0 * ph0 + h1 * ph1 + h2 * ph2 + var;
    inv_sv = 1.0 / sv;   /* one division where the update has eight */
    nu = res - (h0 * s[0] + h1 * s[1] + h2 * s[2]);
    g = nu * inv_sv;
    s[11] += nu * g - res * res / var;
    k0 = ph0 * inv_sv;   /* the gain */
    k1 = ph1 * inv_sv;
    k2 = ph2 * inv_sv;
    s[0] += ph0 * g;
    s[1] += ph1 * g;
    s[2] += ph2 * g;
    s[3] = p00 - ph0 * k0;
    s[4] = p01 - ph0 * k1;
    s[5] = p02 - ph0 * k2;
    s[6] = p11 - ph1 * k1;
    s[7] = p12 - ph1 * k2;
    s[8] = p22 - ph2 * k2;
}

SSP_API double ssp_shape_excess(ssp_workspace_t *ws)
{
    const double *s = shape_state(ws);
    double acc = 0.0;
    int p;
    for (p = 0; p < ws->n_pass; p++)
        acc += s[p * CONSIDER_SHAPE_PER_PASS + 11];
    return acc;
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
                int ia = ssp_state_entry(e, b, v);
                for (f = 0; f < ne; f++) {
                    int ic = ssp_state_entry(f, b, v);
                    middle[ia][ic] += v2 * gk[e] * gk[f];
                }
            }
        }
    }
}
