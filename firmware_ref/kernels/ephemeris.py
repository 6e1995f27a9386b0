"""The receiver's ephemeris: per satellite and pass segment, a Chebyshev series per ECEF axis.

A segment covers [t0, t1] (receiver time scale, at most EPH_MAX_SPAN_S) with
    p_axis(t) = sum_k c[axis, k] T_k(u),  u = (2 t - t0 - t1) / (t1 - t0),
the satellite's ECEF position in the ECEF frame of time t. The series arrives in Chebyshev form
(what a fit gives and a message carries); the table keeps the same polynomial in powers of u
(eph_poly: eph_push converts it once, with the T_k's integer power coefficients), which the
model evaluates with its first three derivatives in one Horner sweep of four chains: 40
multiply-adds an axis, against 110 operations for Clenshaw's recurrence and its three
derivatives (docs/ephemeris.md, "Evaluation": the same accuracy, the row model ~8 ns faster).
A row is tied at push time to the segment that covers its time tag; its transmit time t_rx - tau
lies up to tau (~10 ms) before that, so a row at a segment's very start evaluates the series
slightly outside [-1, 1], where it stays as accurate (the error of a degree-n series grows like
n^2 |u - 1|: 1e-3 relative at 10 ms of a 900 s segment).
"""

import math

import numba
import numpy as np

from .. import status as st_codes
from ..sizes import EPH_MAX_SPAN_S, EPH_NCOEF
from .ionosphere import EARTH_RADIUS_M as IONO_EARTH_RADIUS_M
from .ionosphere import share_below

SAT_RADIUS_MIN_M = 6.2e6    # a satellite below this radius is impossible input
SAT_RADIUS_MAX_M = 1.0e8
SAT_SPEED_MAX_MPS = 2.0e4
SV_MAX = 65535              # satellite ids fit the CAN SV field (16 bits)
SPAN_TOLERANCE = 1e-9       # relative: a segment of exactly EPH_MAX_SPAN_S survives rounding


@numba.njit(cache=True, error_model="numpy")
def eph_state(poly, seg, t0, t1, t):
    """ECEF position [m] and velocity [m/s] of segment ``seg`` of a table of power series (ws.eph_poly)
    at time t: (px, py, pz, vx, vy, vz) (the first six of eph_motion_at: the cold start reads a
    state twice per satellite, the model every row through eph_motion_at itself)."""
    u, inv_half = eph_normalised_time(t0, t1, t)
    m = eph_motion_at(poly, seg, u, inv_half)
    return m[0], m[1], m[2], m[3], m[4], m[5]


@numba.njit(cache=True, error_model="numpy")
def eph_normalised_time(t0, t1, t):
    """(u, d u / d t) of time t in segment [t0, t1]. A caller that moves along the segment by small
    offsets (the light time) forms u once and subtracts offset * du/dt: at t ~ 5e4 s a double
    resolves only 7e-12 s (5e-8 m of LEO flight), which would make the range jitter as the light
    time changes; the normalised time resolves 1e-13 s."""
    inv_half = 2.0 / (t1 - t0)
    return (t - 0.5 * (t0 + t1)) * inv_half, inv_half


def _chebyshev_powers(n: int) -> np.ndarray:
    """Row k: T_k's coefficients of u^0 .. u^(n-1), from T_0 = 1, T_1 = u and
    T_{k+1} = 2 u T_k - T_{k-1} (integers, exact in doubles far beyond degree 10)."""
    m = np.zeros((n, n))
    m[0, 0] = 1.0
    if n > 1:
        m[1, 1] = 1.0
    for k in range(1, n - 1):
        m[k + 1, 1:] = 2.0 * m[k, :-1]
        m[k + 1] -= m[k - 1]
    return m


CHEBYSHEV_POWERS = _chebyshev_powers(EPH_NCOEF)   # a global array: numba compiles it in as a constant


@numba.njit(cache=True, error_model="numpy")
def power_series(coef, a, out):
    """Axis a of a 3 x EPH_NCOEF Chebyshev series as its coefficients of u^0 .. u^EPH_DEGREE into
    ``out``: out[j] = sum over k = j, j + 1, ... of coef[a, k] times T_k's coefficient of u^j, in
    that order (a port sums in the same order and stores the same bits)."""
    for j in range(EPH_NCOEF):
        acc = 0.0
        for k in range(j, EPH_NCOEF):
            acc += coef[a, k] * CHEBYSHEV_POWERS[k, j]
        out[j] = acc


if EPH_NCOEF != 11:
    raise ImportError("eph_axis_poly writes the series' 11 coefficients out: change it with EPH_DEGREE")


@numba.njit(cache=True, error_model="numpy", inline="always")
def eph_axis_poly(poly, seg, a):
    """The power coefficients of one axis of a segment as a tuple: values, not memory, so that a
    loop over rows of one segment holds them in registers (a load from the workspace inside the
    loop could alias its outputs, and LLVM then does not vectorise it)."""
    c = poly[seg, a]
    return (c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10])


@numba.njit(cache=True, error_model="numpy", inline="always")
def horner_axis(pp, u):
    """One axis's polynomial (pp from eph_axis_poly) and its first three derivatives with respect
    to u at u, the second halved and the third divided by six. Horner's b_k = u b_(k+1) + a_k,
    differentiated n times and divided by n!, is b[n]_k = u b[n]_(k+1) + b[n-1]_(k+1): four
    chains of multiply-adds in one loop, each a step behind the one it reads. The derivatives'
    chains start at zero, where a step's 0 u + x is x exactly: their first steps are written as
    the copies they are (the same bits; 6 of an axis's 40 multiply-adds spared, on the Cortex-M7
    4.2 % of a single-pass solve's instructions, measured). Needs EPH_DEGREE >= 3."""
    b = pp[EPH_NCOEF - 1]
    d = b
    b = b * u + pp[EPH_NCOEF - 2]
    e = d
    d = d * u + b
    b = b * u + pp[EPH_NCOEF - 3]
    g = e
    e = e * u + d
    d = d * u + b
    b = b * u + pp[EPH_NCOEF - 4]
    for k in range(EPH_NCOEF - 5, -1, -1):
        g = g * u + e
        e = e * u + d
        d = d * u + b
        b = b * u + pp[k]
    return b, d, e, g


@numba.njit(cache=True, error_model="numpy", inline="always")
def eph_motion_at(poly, seg, u, inv_half):
    """Position, velocity, acceleration and jerk (ECEF, frame of the instant) of segment ``seg``
    at normalised time u: eph_motion on its coefficients."""
    return eph_motion(eph_axis_poly(poly, seg, 0), eph_axis_poly(poly, seg, 1), eph_axis_poly(poly, seg, 2),
                      u, inv_half)


@numba.njit(cache=True, error_model="numpy", inline="always")
def eph_motion(cx, cy, cz, u, inv_half):
    """(px, py, pz, vx, vy, vz, ax, ay, az, jx, jy, jz) at normalised time u from the three axes'
    coefficient tuples (eph_axis_poly), by horner_axis, the derivatives scaled to seconds. The
    light time moves the satellite along the cubic they define (models.predict): over 15 ms the
    next term is ~1e-14 m. Measured on the way: point-mass gravity instead of the second
    derivative left the velocity 8e-5 m/s off after 5 ms (J2), and dropping the jerk 1e-7 m/s
    (0.5 mm on an exact fix)."""
    px, vx, ax, jx = horner_axis(cx, u)
    py, vy, ay, jy = horner_axis(cy, u)
    pz, vz, az, jz = horner_axis(cz, u)
    h1 = inv_half
    h2 = 2.0 * h1 * h1     # horner_axis's f'' / 2 and f''' / 6 to f'' and f''' in seconds
    h3 = 3.0 * h1 * h2
    return px, py, pz, vx * h1, vy * h1, vz * h1, ax * h2, ay * h2, az * h2, jx * h3, jy * h3, jz * h3


@numba.njit(cache=True, error_model="numpy")
def _finite(v):
    return not (math.isnan(v) or math.isinf(v))


@numba.njit(cache=True, error_model="numpy")
def _at_node(coef, axis, where):
    """(value, d/du) of a series given as a 3 x n array at u = -1 (where 0), 0 (1) or +1 (2), from
    T_k(1) = 1, T_k(-1) = (-1)^k, T_k(0) = cos(k pi / 2) and T_k'(1) = k^2, T_k'(-1) = (-1)^(k+1) k^2,
    T_k'(0) = k sin(k pi / 2): exact, and it needs no table slot to stage the series in."""
    f, df = 0.0, 0.0
    for k in range(coef.shape[1]):
        c = coef[axis, k]
        if where == 2:
            f += c
            df += k * k * c
        elif where == 0:
            sign = 1.0 if k % 2 == 0 else -1.0
            f += sign * c
            df -= sign * k * k * c
        elif k % 2 == 0:
            f += (1.0 if k % 4 == 0 else -1.0) * c
        else:
            df += (1.0 if k % 4 == 1 else -1.0) * k * c
    return f, df


@numba.njit(cache=True, error_model="numpy")
def _plausible(coef, t0, t1):
    """The series is a satellite at its start, middle and end: radius and speed in range."""
    inv_half = 2.0 / (t1 - t0)
    for where in range(3):
        px, vx = _at_node(coef, 0, where)
        py, vy = _at_node(coef, 1, where)
        pz, vz = _at_node(coef, 2, where)
        r = math.sqrt(px * px + py * py + pz * pz)
        v = math.sqrt(vx * vx + vy * vy + vz * vz) * inv_half
        if not (SAT_RADIUS_MIN_M <= r <= SAT_RADIUS_MAX_M and v <= SAT_SPEED_MAX_MPS):
            return False
    return True


@numba.njit(cache=True, error_model="numpy")
def eph_push(ws, sv, t0, t1, coef):
    """Add one segment (coef: 3 x EPH_NCOEF, a Chebyshev series of the position per axis, kept as
    its power series: power_series), or replace the coefficients of the held segment of the same
    satellite and exactly the same span (a changed ephemeris: the rows tied to it use the new one
    from the next solve). Returns 0 or a status, the table unchanged: INVALID_INPUT (non-finite, an
    empty span or one beyond EPH_MAX_SPAN_S, a satellite id outside 0..SV_MAX, or a series that
    leaves the plausible radius or speed at the start, middle or end), EPHEMERIS_OVERLAP (the same
    satellite's segment covers part of [t0, t1] with another span; touching ends are allowed),
    EPHEMERIS_FULL."""
    n = ws.n_seg
    if sv < 0 or sv > SV_MAX or not (_finite(t0) and _finite(t1)):
        return st_codes.INVALID_INPUT
    if not (t1 > t0 and t1 - t0 <= EPH_MAX_SPAN_S * (1.0 + SPAN_TOLERANCE)):
        return st_codes.INVALID_INPUT
    if coef.shape[0] != 3 or coef.shape[1] != ws.eph_poly.shape[2]:
        return st_codes.INVALID_INPUT
    for a in range(3):
        for k in range(coef.shape[1]):
            if not _finite(coef[a, k]):
                return st_codes.INVALID_INPUT
    if not _plausible(coef, t0, t1):
        return st_codes.INVALID_INPUT
    slot = n
    for j in range(n):
        if ws.eph_sv[j] == sv and t0 < ws.eph_t1_s[j] and ws.eph_t0_s[j] < t1:
            if ws.eph_t0_s[j] != t0 or ws.eph_t1_s[j] != t1:
                return st_codes.EPHEMERIS_OVERLAP
            slot = j
    if slot == n and n >= ws.eph_t0_s.shape[0]:
        return st_codes.EPHEMERIS_FULL
    for a in range(3):
        power_series(coef, a, ws.eph_poly[slot, a])
    ws.eph_t0_s[slot] = t0
    ws.eph_t1_s[slot] = t1
    ws.eph_sv[slot] = sv
    # the satellite's altitude at the segment's middle sets its share of the ionosphere
    px, _vx = _at_node(coef, 0, 1)
    py, _vy = _at_node(coef, 1, 1)
    pz, _vz = _at_node(coef, 2, 1)
    ws.eph_iono_share[slot] = share_below(math.sqrt(px * px + py * py + pz * pz) - IONO_EARTH_RADIUS_M)
    if slot == n:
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
    """Forget every segment; refused (EPHEMERIS_IN_USE) while rows refer to them: a row's
    satellite and orbit are its segment's (buffer.buffer_reset empties both)."""
    if ws.n_meas > 0:
        return st_codes.EPHEMERIS_IN_USE
    ws.n_seg = 0
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy", inline="always")
def row_sv(ws, i):
    """Row i's satellite: its ephemeris segment's (a row stores only the segment)."""
    return ws.eph_sv[ws.meas_seg[i]]
