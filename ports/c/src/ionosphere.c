/* The broadcast ionosphere model (firmware_ref/kernels/ionosphere.py): the Klobuchar set applied to
 * each row's code (a delay) and carrier (an advance), scaled below the satellite and to the row's
 * carrier, with its rate and its gradient with respect to the receiver by the chain rule. */
#include <math.h>

#include "ssp_internal.h"

SSP_API int ssp_iono_estimated(const ssp_settings_t *st)
{
    return st->iono_estimate == 1 && st->solver != SSP_SOLVER_GN;
}

SSP_API int ssp_iono_modelled(const ssp_settings_t *st)
{
    return st->iono_model == SSP_IONO_KLOBUCHAR || ssp_iono_estimated(st);
}

SSP_API double ssp_iono_scale_prior(const ssp_settings_t *st)
{
    return st->iono_model == SSP_IONO_KLOBUCHAR ? 1.0 : 0.0;
}

/* the model's delay's multiplier that sizes the chi-square test's shape process (ionosphere.py
 * iono_shape_ref): 1 with a broadcast set, SSP_ZERO_SET_SHAPE_REF on the zero set; never the
 * estimated scale */
SSP_API double ssp_iono_shape_ref(const ssp_settings_t *st)
{
    return st->iono_model == SSP_IONO_KLOBUCHAR ? 1.0 : SSP_ZERO_SET_SHAPE_REF;
}

SSP_API int ssp_iono_scale_pinned(const ssp_workspace_t *ws, int p)
{
    return ws->pass_n_pr[p] == 0 || ws->pass_n_rr[p] == 0;
}

SSP_API double ssp_iono_share_below(double altitude_m)
{
    return exp(-exp(-(altitude_m - SSP_IONO_SHELL_M) / SSP_IONO_TOPSIDE_SCALE_M));
}

/* c0 + c1 p + c2 p^2 + c3 p^3 and its derivative */
static void poly3(double c0, double c1, double c2, double c3, double p, double *v, double *dv)
{
    *v = c0 + p * (c1 + p * (c2 + p * c3));
    *dv = c1 + p * (2.0 * c2 + p * 3.0 * c3);
}

/* the L1 slant delay [m] and its response to the line of sight: out = (D, K_E, K_A, K_T) with
 * dD = K_E dE + K_A dA + K_T dt (E, A in radians); h = sqrt(ue^2 + un^2), the caller's */
static void klobuchar(const ssp_settings_t *st, double lat_sc, double lon_sc, double s_el, double ue, double un,
                      double h, double tod_s, double out[4])
{
    double cos_a = 1.0, sin_a = 0.0, el, e11, psi, dpsi_de, phi_i, dphi_de, dphi_da;
    double c_phi, s_phi, inv_c_phi, lam_i, k_lam, dlam_de, dlam_da, c_arg, s_arg, phi_m, k_m, dm_de, dm_da;
    double t_day, t, amp, damp, per, dper, inv_per, x, x2, dx_dm, dx_dlam;
    double v = SSP_IONO_NIGHT_S, dv_dm = 0.0, dv_dx = 0.0, q, f, df_de, dv_de, dv_da, dv_dt;
    if (h > 0.0) {
        cos_a = un / h;
        sin_a = ue / h;
    }
    el = ssp_asin(s_el) * SSP_IONO_INV_PI;
    e11 = el + 0.11;
    psi = 0.0137 / e11 - 0.022;
    dpsi_de = -0.0137 / (e11 * e11);
    phi_i = lat_sc + psi * cos_a;
    dphi_de = dpsi_de * cos_a;
    dphi_da = -psi * sin_a;
    if (phi_i > SSP_IONO_PHI_I_MAX_SC || phi_i < -SSP_IONO_PHI_I_MAX_SC) {
        phi_i = phi_i > 0.0 ? SSP_IONO_PHI_I_MAX_SC : -SSP_IONO_PHI_I_MAX_SC;
        dphi_de = 0.0;
        dphi_da = 0.0;
    }
    ssp_sin_cos(phi_i * SSP_PI, &s_phi, &c_phi);
    inv_c_phi = 1.0 / c_phi;
    lam_i = lon_sc + psi * sin_a * inv_c_phi;
    k_lam = psi * sin_a * SSP_PI * s_phi * (inv_c_phi * inv_c_phi);
    dlam_de = dpsi_de * sin_a * inv_c_phi + k_lam * dphi_de;
    dlam_da = psi * cos_a * inv_c_phi + k_lam * dphi_da;
    ssp_sin_cos((lam_i - 1.617) * SSP_PI, &s_arg, &c_arg);
    phi_m = phi_i + 0.064 * c_arg;
    k_m = -0.064 * SSP_PI * s_arg;
    dm_de = dphi_de + k_m * dlam_de;
    dm_da = dphi_da + k_m * dlam_da;
    t_day = 4.32e4 * lam_i + tod_s;
    t = t_day - SSP_IONO_DAY_S * floor(t_day * SSP_IONO_INV_DAY_S);   /* local time, modulo a day */
    poly3(st->iono_alpha0, st->iono_alpha1, st->iono_alpha2, st->iono_alpha3, phi_m, &amp, &damp);
    if (st->iono_model != SSP_IONO_KLOBUCHAR) {
        amp = 0.0;   /* no set (iono_estimated): the night delay alone, whatever the terms hold */
        damp = 0.0;
    }
    if (amp < 0.0) {
        amp = 0.0;
        damp = 0.0;
    }
    poly3(st->iono_beta0, st->iono_beta1, st->iono_beta2, st->iono_beta3, phi_m, &per, &dper);
    if (per < SSP_IONO_PER_MIN_S) {
        per = SSP_IONO_PER_MIN_S;
        dper = 0.0;
    }
    inv_per = 1.0 / per;
    x = 2.0 * SSP_PI * (t - 50400.0) * inv_per;
    dx_dm = -x * dper * inv_per;
    dx_dlam = 2.0 * SSP_PI * 4.32e4 * inv_per;
    x2 = x * x;
    if (fabs(x) < SSP_IONO_DAY_X_MAX) {
        double g = 1.0 - 0.5 * x2 + x2 * x2 * SSP_IONO_ONE_24TH;
        v = SSP_IONO_NIGHT_S + amp * g;
        dv_dm = damp * g;
        dv_dx = amp * (-x + x * x2 * SSP_ONE_SIXTH);
    }
    q = 0.53 - el;
    f = 1.0 + 16.0 * (q * q * q);
    df_de = -48.0 * (q * q);
    dv_de = dv_dm * dm_de + dv_dx * (dx_dm * dm_de + dx_dlam * dlam_de);
    dv_da = dv_dm * dm_da + dv_dx * (dx_dm * dm_da + dx_dlam * dlam_da);
    dv_dt = dv_dx * 2.0 * SSP_PI * inv_per;
    out[0] = SSP_C_MPS * f * v;
    out[1] = SSP_C_MPS * (df_de * v + f * dv_de) * SSP_IONO_INV_PI;
    out[2] = SSP_C_MPS * f * dv_da;
    out[3] = SSP_C_MPS * f * dv_dt;
}

SSP_API void ssp_row_iono(const ssp_settings_t *st, const ssp_iono_site_t *is, const double up[3], const double g[3],
                          const double ud[3], double rho, double t_s, double scale, double out[5])
{
    double inv = 1.0 / sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
    double ux = -g[0] * inv, uy = -g[1] * inv, uz = -g[2] * inv;
    const double *e = is->east, *n = is->north;
    double s_el = ux * up[0] + uy * up[1] + uz * up[2];
    double ue = ux * e[0] + uy * e[1] + uz * e[2];
    double un = ux * n[0] + uy * n[1] + uz * n[2];
    double h2 = ue * ue + un * un, h = sqrt(h2), cos_el = h, k[4], ds_dt, de_dt, dn_dt, el_rate, az_rate, rate;
    double inv_rho, a_e, a_a;
    if (h2 <= 0.0) {   /* straight up: no azimuth (its terms kept finite) */
        h2 = 1e-30;
        cos_el = 1e-15;
    }
    klobuchar(st, is->lat_sc, is->lon_sc, s_el, ue, un, h, st->iono_tod0_s + t_s, k);
    ds_dt = ud[0] * up[0] + ud[1] * up[1] + ud[2] * up[2];
    de_dt = ud[0] * e[0] + ud[1] * e[1] + ud[2] * e[2];
    dn_dt = ud[0] * n[0] + ud[1] * n[1] + ud[2] * n[2];
    el_rate = ds_dt / cos_el;
    az_rate = (un * de_dt - ue * dn_dt) / h2;
    rate = k[1] * el_rate + k[2] * az_rate + k[3];
    inv_rho = 1.0 / rho;
    a_e = -k[1] * inv_rho / cos_el;
    a_a = -k[2] * inv_rho / h2;
    out[0] = scale * k[0];
    out[1] = scale * rate;
    out[2] = scale * (a_e * (up[0] - ux * s_el) + a_a * (un * e[0] - ue * n[0]));
    out[3] = scale * (a_e * (up[1] - uy * s_el) + a_a * (un * e[1] - ue * n[1]));
    out[4] = scale * (a_e * (up[2] - uz * s_el) + a_a * (un * e[2] - ue * n[2]));
}
