/* Frame conversions on WGS-84 (firmware_ref/kernels/geometry.py). */
#include <math.h>

#include "ssp_internal.h"

SSP_API void ssp_geodetic_from_ecef(double x, double y, double z, double *lat_out, double *lon_out, double *h_out)
{
    double p = sqrt(x * x + y * y), lat, h = 0.0;
    int k;
    if (p < 1e3 && fabs(z) < 1e3) {
        /* the Earth's centre, a cold-start point: height -a switches height models off */
        *lat_out = 0.0;
        *lon_out = 0.0;
        *h_out = -SSP_WGS84_A_M;
        return;
    }
    *lon_out = atan2(y, x);
    lat = atan2(z, p * (1.0 - SSP_WGS84_E2));
    for (k = 0; k < SSP_GEODETIC_ITER; k++) {
        double s = sin(lat);
        double n = SSP_WGS84_A_M / sqrt(1.0 - SSP_WGS84_E2 * s * s);
        double c = cos(lat);
        if (fabs(c) > 1e-10)
            h = p / c - n;
        else
            h = fabs(z) - n * (1.0 - SSP_WGS84_E2);
        lat = atan2(z, p * (1.0 - SSP_WGS84_E2 * n / (n + h)));
    }
    *lat_out = lat;
    *h_out = h;
}

SSP_API void ssp_ecef_from_geodetic(double lat, double lon, double h, double ecef[3])
{
    double s = sin(lat), n = SSP_WGS84_A_M / sqrt(1.0 - SSP_WGS84_E2 * s * s), c = cos(lat);
    ecef[0] = (n + h) * c * cos(lon);
    ecef[1] = (n + h) * c * sin(lon);
    ecef[2] = (n * (1.0 - SSP_WGS84_E2) + h) * s;
}

SSP_API void ssp_enu_basis(double lat, double lon, double e[9])
{
    double sl = sin(lat), cl = cos(lat), so = sin(lon), co = cos(lon);
    e[0] = -so; e[1] = co; e[2] = 0.0;
    e[3] = -sl * co; e[4] = -sl * so; e[5] = cl;
    e[6] = cl * co; e[7] = cl * so; e[8] = sl;
}
