"""The receiver's ephemeris: per satellite and pass segment, a Chebyshev series per ECEF axis.

A segment covers [t0, t1] (receiver time scale, at most EPH_MAX_SPAN_S) with
    p_axis(t) = sum_k c[axis, k] T_k(u),  u = (2 t - t0 - t1) / (t1 - t0),
the satellite's ECEF position in the ECEF frame of time t; the velocity is the series' derivative
(Clenshaw's recurrence gives both in one sweep). A row is tied at push time to the segment that
covers its time tag; its transmit time t_rx - tau lies up to tau (~10 ms) before that, so a row at a
segment's very start evaluates the series slightly outside [-1, 1], where it stays as accurate (the
error of a degree-n series grows like n^2 |u - 1|: 1e-3 relative at 10 ms of a 900 s segment).
"""

import math

import numba

from .. import status as st_codes
from ..sizes import EPH_MAX_SPAN_S

SAT_RADIUS_MIN_M = 6.2e6    # a satellite below this radius is impossible input
SAT_RADIUS_MAX_M = 1.0e8
SAT_SPEED_MAX_MPS = 2.0e4
SV_MAX = 65535              # satellite ids fit the CAN SV field (16 bits)
SPAN_TOLERANCE = 1e-9       # relative: a segment of exactly EPH_MAX_SPAN_S survives rounding


@numba.njit(cache=True, error_model="numpy")
def _clenshaw(coef, seg, axis, u):
    """sum_k c_k T_k(u) and its derivative d/du, by Clenshaw's recurrence (one sweep, no powers)."""
    b1, b2, d1, d2 = 0.0, 0.0, 0.0, 0.0
    two_u = 2.0 * u
    for k in range(coef.shape[2] - 1, 0, -1):
        b0 = two_u * b1 - b2 + coef[seg, axis, k]
        d0 = 2.0 * b1 + two_u * d1 - d2
        b2, b1 = b1, b0
        d2, d1 = d1, d0
    return coef[seg, axis, 0] + u * b1 - b2, b1 + u * d1 - d2


@numba.njit(cache=True, error_model="numpy")
def _clenshaw3(coef, seg, axis, u):
    """sum_k c_k T_k(u) and its first three derivatives d^n/du^n, in one sweep: differentiating
    b_k = 2u b_{k+1} - b_{k+2} + c_k n times gives b^(n)_k = 2n b^(n-1)_{k+1} + 2u b^(n)_{k+1} - b^(n)_{k+2},
    and f^(n) = n b^(n-1)_1 + u b^(n)_1 - b^(n)_2."""
    b1, b2, d1, d2, e1, e2, g1, g2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    two_u = 2.0 * u
    for k in range(coef.shape[2] - 1, 0, -1):
        b0 = two_u * b1 - b2 + coef[seg, axis, k]
        d0 = 2.0 * b1 + two_u * d1 - d2
        e0 = 4.0 * d1 + two_u * e1 - e2
        g0 = 6.0 * e1 + two_u * g1 - g2
        b2, b1 = b1, b0
        d2, d1 = d1, d0
        e2, e1 = e1, e0
        g2, g1 = g1, g0
    return (coef[seg, axis, 0] + u * b1 - b2, b1 + u * d1 - d2, 2.0 * d1 + u * e1 - e2,
            3.0 * e1 + u * g1 - g2)


@numba.njit(cache=True, error_model="numpy")
def eph_taylor(coef, seg, u, inv_half):
    """Position, velocity, acceleration and jerk (ECEF, frame of the instant) at normalised time u:
    (px, py, pz, vx, vy, vz, ax, ay, az, jx, jy, jz). The light-time solution moves along the cubic
    they define (models.predict): over a light time of 15 ms the next term is ~1e-14 m, and the
    satellite is evaluated at a time that does not depend on the receiver, so its rounding does
    not jitter with the light time as the position moves (which made LM's cost test reject good
    steps)."""
    h1, h2 = inv_half, inv_half * inv_half
    h3 = h2 * inv_half
    px, vx, ax, jx = _clenshaw3(coef, seg, 0, u)
    py, vy, ay, jy = _clenshaw3(coef, seg, 1, u)
    pz, vz, az, jz = _clenshaw3(coef, seg, 2, u)
    return (px, py, pz, vx * h1, vy * h1, vz * h1, ax * h2, ay * h2, az * h2, jx * h3, jy * h3, jz * h3)


@numba.njit(cache=True, error_model="numpy")
def eph_state(coef, seg, t0, t1, t):
    """ECEF position [m] and velocity [m/s] of segment ``seg`` at time t: (px, py, pz, vx, vy, vz)."""
    inv_half = 2.0 / (t1 - t0)
    return eph_state_at(coef, seg, (t - 0.5 * (t0 + t1)) * inv_half, inv_half)


@numba.njit(cache=True, error_model="numpy")
def eph_normalised_time(t0, t1, t):
    """(u, d u / d t) of time t in segment [t0, t1]. A caller that moves along the segment by small
    offsets (the light time) forms u once and subtracts offset * du/dt: at t ~ 5e4 s a double
    resolves only 7e-12 s (5e-8 m of LEO flight), which would make the range jitter as the light
    time changes; the normalised time resolves 1e-13 s."""
    inv_half = 2.0 / (t1 - t0)
    return (t - 0.5 * (t0 + t1)) * inv_half, inv_half


@numba.njit(cache=True, error_model="numpy")
def eph_state_at(coef, seg, u, inv_half):
    """Position and velocity at normalised time u (inv_half = 2 / (t1 - t0) scales the velocity)."""
    px, dx = _clenshaw(coef, seg, 0, u)
    py, dy = _clenshaw(coef, seg, 1, u)
    pz, dz = _clenshaw(coef, seg, 2, u)
    return px, py, pz, dx * inv_half, dy * inv_half, dz * inv_half


@numba.njit(cache=True, error_model="numpy")
def _finite(v):
    return not (math.isnan(v) or math.isinf(v))


@numba.njit(cache=True, error_model="numpy")
def _plausible_at(coef, seg, t0, t1, t):
    px, py, pz, vx, vy, vz = eph_state(coef, seg, t0, t1, t)
    r = math.sqrt(px * px + py * py + pz * pz)
    v = math.sqrt(vx * vx + vy * vy + vz * vz)
    return SAT_RADIUS_MIN_M <= r <= SAT_RADIUS_MAX_M and v <= SAT_SPEED_MAX_MPS


@numba.njit(cache=True, error_model="numpy")
def eph_push(ws, sv, t0, t1, coef):
    """Add one segment (coef: 3 x EPH_NCOEF, position per axis); returns 0 or a status, the table
    unchanged: EPHEMERIS_FULL, INVALID_INPUT (non-finite, an empty span or one beyond
    EPH_MAX_SPAN_S, a satellite id outside 0..SV_MAX, or a series that leaves the plausible radius
    or speed at the start, middle or end), EPHEMERIS_OVERLAP (the same satellite's segment already
    covers part of [t0, t1]; touching ends are allowed)."""
    n = ws.n_seg
    if n >= ws.eph_t0_s.shape[0]:
        return st_codes.EPHEMERIS_FULL
    if sv < 0 or sv > SV_MAX or not (_finite(t0) and _finite(t1)):
        return st_codes.INVALID_INPUT
    if not (t1 > t0 and t1 - t0 <= EPH_MAX_SPAN_S * (1.0 + SPAN_TOLERANCE)):
        return st_codes.INVALID_INPUT
    if coef.shape[0] != 3 or coef.shape[1] != ws.eph_coef.shape[2]:
        return st_codes.INVALID_INPUT
    for a in range(3):
        for k in range(coef.shape[1]):
            if not _finite(coef[a, k]):
                return st_codes.INVALID_INPUT
    for j in range(n):
        if ws.eph_sv[j] == sv and t0 < ws.eph_t1_s[j] and ws.eph_t0_s[j] < t1:
            return st_codes.EPHEMERIS_OVERLAP
    for a in range(3):
        for k in range(coef.shape[1]):
            ws.eph_coef[n, a, k] = coef[a, k]
    ws.eph_t0_s[n] = t0
    ws.eph_t1_s[n] = t1
    ws.eph_sv[n] = sv
    tm = 0.5 * (t0 + t1)
    if not (_plausible_at(ws.eph_coef, n, t0, t1, t0) and _plausible_at(ws.eph_coef, n, t0, t1, tm)
            and _plausible_at(ws.eph_coef, n, t0, t1, t1)):
        return st_codes.INVALID_INPUT   # written into slot n, but n_seg not advanced: not held
    ws.n_seg = n + 1
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def eph_find(ws, sv, t):
    """Index of the segment of satellite ``sv`` covering time t, or -1."""
    for j in range(ws.n_seg):
        if ws.eph_sv[j] == sv and ws.eph_t0_s[j] <= t <= ws.eph_t1_s[j]:
            return j
    return -1


@numba.njit(cache=True, error_model="numpy")
def eph_reset(ws):
    """Forget every segment."""
    ws.n_seg = 0
    return st_codes.CONVERGED
