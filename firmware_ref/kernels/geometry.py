"""Frame conversions (WGS-84), as scalar-in / tuple-out kernels that never allocate."""

import math

import numba

from ..constants import WGS84_A_M, WGS84_E2

GEODETIC_ITER = 6  # fixed iterations: < 1e-9 m in height for |h| < 1e5 m


@numba.njit(cache=True, error_model="numpy")
def geodetic_from_ecef(x, y, z):
    """ECEF [m] -> (lat [rad], lon [rad], h [m]) on WGS-84.

    Near the Earth's centre (p and |z| below 1 km) returns (0, 0, -a): callers use the height to
    switch height-dependent models off, so the centre is a harmless cold-start point.
    """
    p = math.sqrt(x * x + y * y)
    if p < 1e3 and abs(z) < 1e3:
        return 0.0, 0.0, -WGS84_A_M
    lon = math.atan2(y, x)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    h = 0.0
    for _ in range(GEODETIC_ITER):
        s = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
        c = math.cos(lat)
        if abs(c) > 1e-10:
            h = p / c - n
        else:
            h = abs(z) - n * (1.0 - WGS84_E2)
        lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    return lat, lon, h


@numba.njit(cache=True, error_model="numpy")
def ecef_from_geodetic(lat, lon, h):
    """(lat [rad], lon [rad], h [m]) -> ECEF [m] on WGS-84."""
    s = math.sin(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
    c = math.cos(lat)
    return ((n + h) * c * math.cos(lon), (n + h) * c * math.sin(lon), (n * (1.0 - WGS84_E2) + h) * s)


@numba.njit(cache=True, error_model="numpy")
def enu_basis(lat, lon):
    """Unit vectors east, north, up in ECEF, as a flat 9-tuple (ex, ey, ez, nx, ny, nz, ux, uy, uz)."""
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    return (-so, co, 0.0, -sl * co, -sl * so, cl, cl * co, cl * so, sl)
