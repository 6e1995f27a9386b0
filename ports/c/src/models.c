/* Measurement models (firmware_ref/kernels/models.py): light time, Earth rotation, range-rate,
 * troposphere, and the tracking-noise sigmas. Frames and the derivation of every partial are in
 * the Python module's docstrings; the arithmetic here follows it operation for operation. */
#include <math.h>

#include "ssp_internal.h"


SSP_API double ssp_tropo_zenith_m(double lat, double h)
{
    /* Saastamoinen, standard atmosphere (RTKLIB's values) */
    double hgt, pres, temp, e, dry, wet;
    if (h < SSP_TROPO_MIN_HEIGHT_M || h > SSP_TROPO_OFF_ABOVE_M)
        return 0.0;
    hgt = ssp_min(ssp_max(h, 0.0), SSP_TROPO_MAX_HEIGHT_M);
    pres = SSP_STD_PRESSURE_HPA * pow(1.0 - 2.2557e-5 * hgt, 5.2568);
    temp = SSP_STD_TEMPERATURE_C - 6.5e-3 * hgt + 273.16;
    e = 6.108 * SSP_STD_HUMIDITY * exp((17.15 * temp - 4684.0) / (temp - 38.45));
    dry = 0.0022768 * pres / (1.0 - 0.00266 * cos(2.0 * lat) - 0.00028 * hgt / 1e3);
    wet = 0.002277 * (1255.0 / temp + 0.05) * e;
    if (h > SSP_TROPO_MAX_HEIGHT_M)   /* above the tropopause: an exponential stratosphere (models.py) */
        return (dry + wet) * exp((SSP_TROPO_MAX_HEIGHT_M - h) / SSP_TROPO_SCALE_HEIGHT_M);
    return dry + wet;
}

/* m = 1.001 / sqrt(0.002001 + sin^2 el) and its first two derivatives in sin(el), clamped at 0 */
static void tropo_mapping(double sin_el, double *m, double *dm, double *d2m)
{
    double above = sin_el > 0.0 ? 1.0 : 0.0;
    double se = ssp_max(sin_el, 0.0);
    double q = 0.002001 + se * se;
    double rq = 1.0 / sqrt(q);
    *m = 1.001 * rq;
    *dm = -1.001 * se * rq * rq * rq;
    *d2m = -1.001 * (rq * rq * rq - 3.0 * se * se * rq * rq * rq * rq * rq) * above;
}

/* cos and sin of the rotation over a light time by Taylor series (exact below 1e-5 rad) */
static void small_angle_cos_sin(double th, double *c, double *s)
{
    double t2 = th * th;
#if SSP_MUTATION == SSP_MUTATION_NO_SAGNAC
    (void)t2;
    *c = 1.0;
    *s = 0.0;
#else
    *c = 1.0 - 0.5 * t2;
    *s = th * (1.0 - t2 * SSP_ONE_SIXTH);
#endif
}

/* f(t - tau) from f and its first three derivatives at t, the second and third given as f''/2 and
 * f'''/6 (once a row, not once an iteration) */
static double back(double f, double df, double half_d2f, double sixth_d3f, double tau)
{
    return f - tau * (df - tau * (half_d2f - tau * sixth_d3f));
}

SSP_API void ssp_predict_motion(const double m[12], double rx, double ry, double rz, double out[14])
{
    double px = m[0], py = m[1], pz = m[2], qvx = m[3], qvy = m[4], qvz = m[5];
    double ax = m[6], ay = m[7], az = m[8], jx = m[9], jy = m[10], jz = m[11];
    double dx = px - rx, dy = py - ry, dz = pz - rz;
    double tau = sqrt(dx * dx + dy * dy + dz * dz) * SSP_INV_C;
    double sx, sy, sz, vx, vy, vz, c, s, spx, spy, rho, inv_rho, ux, uy, uz;
    double vix, viy, viz, t_x, w2, aix, aiy, aiz, wx, wy, wz, num, uv, den, inv_den, rr;
    double grx, gry, grz, qx, qy, qz, pwx, pwy, pwz, pvx, pvy, pvz, vpw, vpv, ua;
    double gnx, gny, gnz, gdx, gdy, gdz, rr_d;
    double hax = 0.5 * ax, hay = 0.5 * ay, haz = 0.5 * az;
    double sjx = jx * SSP_ONE_SIXTH, sjy = jy * SSP_ONE_SIXTH, sjz = jz * SSP_ONE_SIXTH;
    double delta, dnum, dden, k, vrx, vry;
    /* 1. the light time's first guess, |s(t_rx) - r| / c (above); its Newton step is step 5 */
    /* the satellite at t_rx - tau: position, velocity, acceleration */
    sx = back(px, qvx, hax, sjx, tau);
    sy = back(py, qvy, hay, sjy, tau);
    sz = back(pz, qvz, haz, sjz, tau);
    vx = back(qvx, ax, 0.5 * jx, 0.0, tau);
    vy = back(qvy, ay, 0.5 * jy, 0.0, tau);
    vz = back(qvz, az, 0.5 * jz, 0.0, tau);
    ax = ax - jx * tau;
    ay = ay - jy * tau;
    az = az - jz * tau;
    /* 2. rotation with the first guess */
    small_angle_cos_sin(SSP_OMEGA_E_RADPS * tau, &c, &s);
    spx = sx * c + sy * s;
    spy = sy * c - sx * s;
    dx = spx - rx;
    dy = spy - ry;
    dz = sz - rz;
    rho = sqrt(dx * dx + dy * dy + dz * dz);
    inv_rho = 1.0 / rho;
    ux = dx * inv_rho;
    uy = dy * inv_rho;
    uz = dz * inv_rho;
    vix = vx - SSP_OMEGA_E_RADPS * sy;   /* inertial velocity v + omega x s, transmit-time axes */
    viy = vy + SSP_OMEGA_E_RADPS * sx;
    t_x = vix * c + viy * s;
    viy = viy * c - vix * s;
    vix = t_x;
    viz = vz;
    w2 = SSP_OMEGA_E_RADPS * SSP_OMEGA_E_RADPS;   /* inertial acceleration, rotated */
    aix = ax - 2.0 * SSP_OMEGA_E_RADPS * vy - w2 * sx;
    aiy = ay + 2.0 * SSP_OMEGA_E_RADPS * vx - w2 * sy;
    t_x = aix * c + aiy * s;
    aiy = aiy * c - aix * s;
    aix = t_x;
    aiz = az;
    /* 3. range-rate with the receiver's own inertial velocity and the light-time factor */
    wx = vix + SSP_OMEGA_E_RADPS * ry;
    wy = viy - SSP_OMEGA_E_RADPS * rx;
    wz = viz;
    num = ux * wx + uy * wy + uz * wz;
    uv = ux * vix + uy * viy + uz * viz;
#if SSP_MUTATION == SSP_MUTATION_NO_LT_FACTOR
    den = 1.0;
#else
    den = 1.0 + uv * SSP_INV_C;
#endif
    inv_den = 1.0 / den;
    rr = num * inv_den;
    /* 4. partials, the light time's own dependence on r included */
    grx = -ux * inv_den;
    gry = -uy * inv_den;
    grz = -uz * inv_den;
    qx = grx * SSP_INV_C;
    qy = gry * SSP_INV_C;
    qz = grz * SSP_INV_C;
    pwx = wx - num * ux;
    pwy = wy - num * uy;
    pwz = wz - num * uz;
    pvx = vix - uv * ux;
    pvy = viy - uv * uy;
    pvz = viz - uv * uz;
    vpw = vix * pwx + viy * pwy + viz * pwz;
    vpv = vix * pvx + viy * pvy + viz * pvz;
    ua = ux * aix + uy * aiy + uz * aiz;
    gnx = -(pwx + vpw * qx) * inv_rho - ua * qx - SSP_OMEGA_E_RADPS * uy;
    gny = -(pwy + vpw * qy) * inv_rho - ua * qy + SSP_OMEGA_E_RADPS * ux;
    gnz = -(pwz + vpw * qz) * inv_rho - ua * qz;
    gdx = (-(pvx + vpv * qx) * inv_rho - ua * qx) * SSP_INV_C;
    gdy = (-(pvy + vpv * qy) * inv_rho - ua * qy) * SSP_INV_C;
    gdz = (-(pvz + vpv * qz) * inv_rho - ua * qz) * SSP_INV_C;
    rr_d = rr * inv_den;
    out[2] = grx;
    out[3] = gry;
    out[4] = grz;
    out[5] = gnx * inv_den - rr_d * gdx;
    out[6] = gny * inv_den - rr_d * gdy;
    out[7] = gnz * inv_den - rr_d * gdz;
    vrx = vx * c + vy * s;   /* satellite velocity relative to the static receiver, rotating frame */
    vry = vy * c - vx * s;
    /* 5. the Newton step: tau's error delta, the outputs moved along their derivatives in tau */
    delta = (rho * SSP_INV_C - tau) * inv_den;
    dnum = -vpw * inv_rho - ua;
    dden = (-vpv * inv_rho - ua) * SSP_INV_C;
    out[0] = rho - uv * delta;
    out[1] = rr + delta * (dnum - rr * dden) * inv_den;
    k = delta * inv_rho;
    out[8] = ux - k * pvx;
    out[9] = uy - k * pvy;
    out[10] = uz - k * pvz;
    out[11] = vrx - delta * (ax * c + ay * s - SSP_OMEGA_E_RADPS * vry);
    out[12] = vry - delta * (ay * c - ax * s + SSP_OMEGA_E_RADPS * vrx);
    out[13] = vz - delta * az;
}

SSP_API void ssp_tropo_delay_and_rate(double zenith_m, double dzenith_dh, const double up[3], const double u[3],
                                      const double vr[3], double inv_rho, double inv_r, double out[8])
{
    double upx = up[0], upy = up[1], upz = up[2], ux = u[0], uy = u[1], uz = u[2];
    double vrx = vr[0], vry = vr[1], vrz = vr[2];
    double s = upx * ux + upy * uy + upz * uz;
    double m, dm, d2m, uv, pvx, pvy, pvz, pux, puy, puz, up_pv, ds_dt, dsx, dsy, dsz;
    double inv_r2, inv_rr, ddx, ddy, ddz, a, b, c;
    tropo_mapping(s, &m, &dm, &d2m);
    uv = ux * vrx + uy * vry + uz * vrz;
    pvx = vrx - uv * ux;
    pvy = vry - uv * uy;
    pvz = vrz - uv * uz;
    pux = upx - s * ux;
    puy = upy - s * uy;
    puz = upz - s * uz;
    up_pv = upx * pvx + upy * pvy + upz * pvz;
    ds_dt = up_pv * inv_rho;
    dsx = -pux * inv_rho + (ux - s * upx) * inv_r;
    dsy = -puy * inv_rho + (uy - s * upy) * inv_r;
    dsz = -puz * inv_rho + (uz - s * upz) * inv_r;
    out[2] = m * dzenith_dh * upx + zenith_m * dm * dsx;
    out[3] = m * dzenith_dh * upy + zenith_m * dm * dsy;
    out[4] = m * dzenith_dh * upz + zenith_m * dm * dsz;
    inv_r2 = inv_rho * inv_rho;
    inv_rr = inv_rho * inv_r;
    ddx = (s * pvx + uv * pux + up_pv * ux) * inv_r2 + (pvx - up_pv * upx) * inv_rr;
    ddy = (s * pvy + uv * puy + up_pv * uy) * inv_r2 + (pvy - up_pv * upy) * inv_rr;
    ddz = (s * pvz + uv * puz + up_pv * uz) * inv_r2 + (pvz - up_pv * upz) * inv_rr;
    a = dzenith_dh * dm * ds_dt;
    b = zenith_m * d2m * ds_dt;
    c = zenith_m * dm;
    out[0] = zenith_m * m;
    out[1] = zenith_m * dm * ds_dt;
    out[5] = a * upx + b * dsx + c * ddx;
    out[6] = a * upy + b * dsy + c * ddy;
    out[7] = a * upz + b * dsz + c * ddz;
}

SSP_API double ssp_chip_rate_for(double freq_hz)
{
    return freq_hz < 1.3e9 ? 10.23e6 : 1.023e6;
}

/* code tracking (non-coherent early-minus-late DLL, Kaplan & Hegarty 8.57) noise as a polynomial
 * in u = N0 / C: sigma^2 = lin u (1 + quad u) */
SSP_API void ssp_dll_variance_coefficients(double chip_rate_cps, double bw_hz, double spacing_chip, double t_coh_s,
                                           double *lin, double *quad)
{
    double chip_m = SSP_C_MPS / chip_rate_cps;
    *lin = chip_m * chip_m * bw_hz * spacing_chip / 2.0;
    *quad = 2.0 / (t_coh_s * (2.0 - spacing_chip));
}

/* FLL noise as range-rate, the same form */
SSP_API void ssp_fll_variance_coefficients(double freq_hz, double bw_hz, double t_coh_s, double *lin, double *quad)
{
    double lam_m = SSP_C_MPS / freq_hz;
    double k = lam_m / (2.0 * SSP_PI * t_coh_s);
    *lin = 4.0 * bw_hz * k * k;
    *quad = 1.0 / t_coh_s;
}

SSP_API double ssp_n0_per_c_s(double cn0_dbhz)
{
    return pow(10.0, -cn0_dbhz / 10.0);
}

/* (g_a, g_b) of the ionosphere-free combination g_a x_a - g_b x_b on carriers f_a and f_b
 * (models.py iono_free_gains): g_a - g_b = 1, and the first-order ionosphere cancels */
SSP_API void ssp_iono_free_gains(double f_a, double f_b, double *g_a, double *g_b)
{
    double a2 = f_a * f_a, b2 = f_b * f_b, d = a2 - b2;
    *g_a = a2 / d;
    *g_b = b2 / d;
}
