/* Sine, cosine and arcsine by polynomials (firmware_ref/kernels/trig.py): the same reduction, series
 * and order of operations as the reference, so that a port's ionosphere is the reference's to the
 * last bits that fusing multiply-adds leaves (the reference's model is fused where its CPU has FMA),
 * whatever its C library does (and a microcontroller's libm sin is no cheaper). */
#include <math.h>

#include "ssp_internal.h"

static const double sin_taylor_even[SSP_SIN_TAYLOR_EVEN_N] = SSP_SIN_TAYLOR_EVEN;
static const double sin_taylor_odd[SSP_SIN_TAYLOR_ODD_N] = SSP_SIN_TAYLOR_ODD;
static const double cos_taylor_even[SSP_COS_TAYLOR_EVEN_N] = SSP_COS_TAYLOR_EVEN;
static const double cos_taylor_odd[SSP_COS_TAYLOR_ODD_N] = SSP_COS_TAYLOR_ODD;
static const double asin_taylor_even[SSP_ASIN_TAYLOR_EVEN_N] = SSP_ASIN_TAYLOR_EVEN;
static const double asin_taylor_odd[SSP_ASIN_TAYLOR_ODD_N] = SSP_ASIN_TAYLOR_ODD;

/* Horner's scheme continued from p: c[0] + z (c[1] + ... + z (c[n-1] + z p)) (trig.py _horner_from) */
static double horner_from(const double *c, int n, double z, double p)
{
    int k;
    for (k = n - 1; k >= 0; k--)
        p = c[k] + z * p;
    return p;
}

/* c[0] + z (c[1] + z (...)) */
static double horner(const double *c, int n, double z)
{
    return horner_from(c, n - 1, z, c[n - 1]);
}

/* even[0] + odd[0] z + even[1] z^2 + ... at w = z^2 as E(w) + z O(w), two chains (trig.py _series) */
static double series(const double *even, int n_even, const double *odd, int n_odd, double z, double w)
{
    return horner(even, n_even, w) + z * horner(odd, n_odd, w);
}

SSP_API void ssp_sin_cos(double x, double *sin_x, double *cos_x)
{
    double k = floor(x * SSP_TWO_OVER_PI + 0.5);
    double r = ((x - k * SSP_PIO2_1) - k * SSP_PIO2_2) - k * SSP_PIO2_3;
    double z = r * r, w = z * z;
    double s = r + r * z * series(sin_taylor_even, SSP_SIN_TAYLOR_EVEN_N, sin_taylor_odd, SSP_SIN_TAYLOR_ODD_N, z, w);
    double c = 1.0 + z * series(cos_taylor_even, SSP_COS_TAYLOR_EVEN_N, cos_taylor_odd, SSP_COS_TAYLOR_ODD_N, z, w);
    double q = k - 4.0 * floor(k * 0.25);   /* quadrant 0..3 */
    *sin_x = q == 0.0 ? s : (q == 1.0 ? c : (q == 2.0 ? -s : -c));
    *cos_x = q == 0.0 ? c : (q == 1.0 ? -s : (q == 2.0 ? -c : s));
}

SSP_API double ssp_asin(double s)
{
    double a = ssp_min(fabs(s), 1.0), z, t, p, v;
    int small = a <= 0.5;
    z = small ? a * a : 0.5 * (1.0 - a);
    t = small ? a : sqrt(z);
    p = t + t * z * series(asin_taylor_even, SSP_ASIN_TAYLOR_EVEN_N, asin_taylor_odd, SSP_ASIN_TAYLOR_ODD_N, z, z * z);
    v = small ? p : SSP_PI_HALF - 2.0 * p;
    return s >= 0.0 ? v : -v;
}
