/* The receiver's ephemeris (firmware_ref/kernels/ephemeris.py): per satellite and pass segment,
 * a Chebyshev series per ECEF axis over [t0, t1], kept as the same polynomial in powers of u
 * (converted at push); one Horner sweep of four chains gives the position and its first three
 * derivatives. */
#include <math.h>

#include "ssp_internal.h"

#if SSP_EPH_NCOEF != 11
#error "the ephemeris evaluation below is written for EPH_DEGREE 10"
#endif

SSP_API int ssp_finite(double v)
{
    return !(isnan(v) || isinf(v));
}

SSP_API void ssp_eph_normalised_time(double t0, double t1, double t, double *u, double *inv_half)
{
    /* u is formed once and moved by offsets (the light time): see ephemeris.py */
    *inv_half = 2.0 / (t1 - t0);
    *u = (t - 0.5 * (t0 + t1)) * *inv_half;
}

/* one axis's polynomial and its first three derivatives with respect to u, the second halved and
 * the third divided by six (f, f', f''/2, f'''/6): Horner's chain differentiated (horner_axis) */
static void horner_axis(const double pp[SSP_EPH_NCOEF], double u, double f[4])
{
    /* the derivatives' chains start at zero: their first steps (0 u + x = x) are copies */
    double b = pp[SSP_EPH_NCOEF - 1], d, e, g;
    int k;
    d = b;
    b = b * u + pp[SSP_EPH_NCOEF - 2];
    e = d;
    d = d * u + b;
    b = b * u + pp[SSP_EPH_NCOEF - 3];
    g = e;
    e = e * u + d;
    d = d * u + b;
    b = b * u + pp[SSP_EPH_NCOEF - 4];
    for (k = SSP_EPH_NCOEF - 5; k >= 0; k--) {
        g = g * u + e;
        e = e * u + d;
        d = d * u + b;
        b = b * u + pp[k];
    }
    f[0] = b;
    f[1] = d;
    f[2] = e;
    f[3] = g;
}

/* T_k's coefficients of u^j at [k * NCOEF + j] (generated from the reference's table) */
static const double cheb_powers[SSP_CHEBYSHEV_POWERS_N] = SSP_CHEBYSHEV_POWERS;

/* axis a of a Chebyshev series (coef[a * NCOEF + k]) as its power coefficients: out[j] sums
 * coef[a, k] times T_k's coefficient of u^j over k = j, j + 1, ... in that order (power_series:
 * the same bits) */
static void power_series(const double *coef, int a, double out[SSP_EPH_NCOEF])
{
    int j, k;
    for (j = 0; j < SSP_EPH_NCOEF; j++) {
        double acc = 0.0;
        for (k = j; k < SSP_EPH_NCOEF; k++)
            acc += coef[a * SSP_EPH_NCOEF + k] * cheb_powers[k * SSP_EPH_NCOEF + j];
        out[j] = acc;
    }
}

SSP_API void ssp_eph_motion(const double cx[SSP_EPH_NCOEF], const double cy[SSP_EPH_NCOEF],
                            const double cz[SSP_EPH_NCOEF], double u, double inv_half, double out[12])
{
    double fx[4], fy[4], fz[4];
    /* f''/2 and f'''/6 to f'' and f''' in seconds */
    double h1 = inv_half, h2 = 2.0 * h1 * h1, h3 = 3.0 * h1 * h2;
    horner_axis(cx, u, fx);
    horner_axis(cy, u, fy);
    horner_axis(cz, u, fz);
    out[0] = fx[0]; out[1] = fy[0]; out[2] = fz[0];
    out[3] = fx[1] * h1; out[4] = fy[1] * h1; out[5] = fz[1] * h1;
    out[6] = fx[2] * h2; out[7] = fy[2] * h2; out[8] = fz[2] * h2;
    out[9] = fx[3] * h3; out[10] = fy[3] * h3; out[11] = fz[3] * h3;
}

SSP_API void ssp_eph_state(const ssp_workspace_t *ws, int seg, double t, double out[6])
{
    double u, inv_half, m[12];
    int a;
    ssp_eph_normalised_time(ws->eph_t0_s[seg], ws->eph_t1_s[seg], t, &u, &inv_half);
    ssp_eph_motion(ws->eph_poly[seg][0], ws->eph_poly[seg][1], ws->eph_poly[seg][2], u, inv_half, m);
    for (a = 0; a < 6; a++)
        out[a] = m[a];
}

/* (value, d/du) of one axis at u = -1 (where 0), 0 (1) or +1 (2), from the values of T_k there */
static void at_node(const double *coef, int axis, int where, double *f_out, double *df_out)
{
    double f = 0.0, df = 0.0;
    int k;
    for (k = 0; k < SSP_EPH_NCOEF; k++) {
        double c = coef[axis * SSP_EPH_NCOEF + k];
        if (where == 2) {
            f += c;
            df += k * k * c;
        } else if (where == 0) {
            double sign = k % 2 == 0 ? 1.0 : -1.0;
            f += sign * c;
            df -= sign * k * k * c;
        } else if (k % 2 == 0) {
            f += (k % 4 == 0 ? 1.0 : -1.0) * c;
        } else {
            df += (k % 4 == 1 ? 1.0 : -1.0) * k * c;
        }
    }
    *f_out = f;
    *df_out = df;
}

/* the series is a satellite at its start, middle and end: radius and speed in range */
static int segment_plausible(const double *coef, double t0, double t1)
{
    double inv_half = 2.0 / (t1 - t0);
    int where;
    for (where = 0; where < 3; where++) {
        double px, vx, py, vy, pz, vz, r, v;
        at_node(coef, 0, where, &px, &vx);
        at_node(coef, 1, where, &py, &vy);
        at_node(coef, 2, where, &pz, &vz);
        r = sqrt(px * px + py * py + pz * pz);
        v = sqrt(vx * vx + vy * vy + vz * vz) * inv_half;
        if (!(SSP_SAT_RADIUS_MIN_M <= r && r <= SSP_SAT_RADIUS_MAX_M && v <= SSP_SAT_SPEED_MAX_MPS))
            return 0;
    }
    return 1;
}

SSP_API int ssp_eph_push(ssp_workspace_t *ws, int sv, double t0, double t1, const double *coef)
{
    int n = ws->n_seg, slot = n, a, k, j;
    if (sv < 0 || sv > SSP_SV_MAX || !(ssp_finite(t0) && ssp_finite(t1)))
        return SSP_INVALID_INPUT;
    if (!(t1 > t0 && t1 - t0 <= SSP_EPH_MAX_SPAN_S * (1.0 + SSP_SPAN_TOLERANCE)))
        return SSP_INVALID_INPUT;
    for (a = 0; a < 3; a++)
        for (k = 0; k < SSP_EPH_NCOEF; k++)
            if (!ssp_finite(coef[a * SSP_EPH_NCOEF + k]))
                return SSP_INVALID_INPUT;
    if (!segment_plausible(coef, t0, t1))
        return SSP_INVALID_INPUT;
    for (j = 0; j < n; j++) {
        if (ws->eph_sv[j] == sv && t0 < ws->eph_t1_s[j] && ws->eph_t0_s[j] < t1) {
            if (ws->eph_t0_s[j] != t0 || ws->eph_t1_s[j] != t1)
                return SSP_EPHEMERIS_OVERLAP;
            slot = j;   /* the same span: a changed ephemeris replaces the held one */
        }
    }
    if (slot == n && n >= SSP_MAX_SEGMENTS)
        return SSP_EPHEMERIS_FULL;
    for (a = 0; a < 3; a++)
        power_series(coef, a, ws->eph_poly[slot][a]);
    ws->eph_t0_s[slot] = t0;
    ws->eph_t1_s[slot] = t1;
    ws->eph_sv[slot] = (uint16_t)sv;
    {
        /* the satellite's altitude at the segment's middle sets its share of the ionosphere */
        double px, py, pz, vx, vy, vz;
        at_node(coef, 0, 1, &px, &vx);
        at_node(coef, 1, 1, &py, &vy);
        at_node(coef, 2, 1, &pz, &vz);
        ws->eph_iono_share[slot] = ssp_iono_share_below(sqrt(px * px + py * py + pz * pz) - SSP_IONO_EARTH_RADIUS_M);
    }
    if (slot == n)
        ws->n_seg = n + 1;
    return SSP_CONVERGED;
}

SSP_API int ssp_eph_find(const ssp_workspace_t *ws, int sv, double t)
{
    int j;
    for (j = 0; j < ws->n_seg; j++)
        if (ws->eph_sv[j] == sv && ws->eph_t0_s[j] <= t && t <= ws->eph_t1_s[j])
            return j;
    return -1;
}

SSP_API int ssp_eph_reset(ssp_workspace_t *ws)
{
    /* a row's satellite and orbit are its segment's: not while rows refer to them */
    if (ws->n_meas > 0)
        return SSP_EPHEMERIS_IN_USE;
    ws->n_seg = 0;
    return SSP_CONVERGED;
}
