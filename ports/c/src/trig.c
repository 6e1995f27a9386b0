/* Sine, cosine and arcsine by polynomials (firmware_ref/kernels/trig.py): the same reduction, series
 * and order of operations as the reference, so that a port's ionosphere is the reference's to the
 * last bits, whatever its C library does (and a microcontroller's libm sin is no cheaper). */
#include <math.h>

#include "ssp_internal.h"

static const double sin_taylor[SSP_SIN_TAYLOR_N] = SSP_SIN_TAYLOR;
static const double cos_taylor[SSP_COS_TAYLOR_N] = SSP_COS_TAYLOR;
static const double asin_taylor_lo[SSP_ASIN_TAYLOR_LO_N] = SSP_ASIN_TAYLOR_LO;
static const double asin_taylor_hi[SSP_ASIN_TAYLOR_HI_N] = SSP_ASIN_TAYLOR_HI;

/* Horner's scheme continued from p: c[0] + z (c[1] + ... + z (c[n-1] + z p)) (trig.py _horner_from) */
static double horner_from(const double *c, int n, double z, double p)
{
    int k;
    for (k = n - 1; k >= 0; k--)
        p = c[k] + z * p;
    return p;
}

/* c[0] + z (c[1] + z (...)) (trig.py _horner) */
static double horner(const double *c, int n, double z)
{
    return horner_from(c, n - 1, z, c[n - 1]);
}

SSP_API void ssp_sin_cos(double x, double *sin_x, double *cos_x)
{
    double k = floor(x * SSP_TWO_OVER_PI + 0.5);
    double r = ((x - k * SSP_PIO2_1) - k * SSP_PIO2_2) - k * SSP_PIO2_3;
    double z = r * r;
    double s = r + r * z * horner(sin_taylor, SSP_SIN_TAYLOR_N, z);
    double c = 1.0 + z * horner(cos_taylor, SSP_COS_TAYLOR_N, z);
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
    p = t + t * z * horner_from(asin_taylor_lo, SSP_ASIN_TAYLOR_LO_N, z,
                                horner(asin_taylor_hi, SSP_ASIN_TAYLOR_HI_N, z));
    v = small ? p : SSP_PI_HALF - 2.0 * p;
    return s >= 0.0 ? v : -v;
}
