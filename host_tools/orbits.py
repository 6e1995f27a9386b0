"""Satellite orbits for the emulator, propagated in an inertial frame.

Inertial frame: the ECEF axes frozen at t = 0 (Earth rotation angle theta(t) = omega_E * t), so
ECEF = Rz(theta(t)) ECI. Circular Kepler orbits with optional J2 secular rates of the node and of
the argument of latitude (Vallado, sec. 9.6). For e = 0, with k = 1.5 J2 (Re / a)^2:
    d Omega / dt = -k n cos i,
    d u / dt     = d omega / dt + d M / dt = 0.5 k n (5 cos^2 i - 1) + n (1 + 0.5 k (3 cos^2 i - 1)).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from firmware_ref.constants import MU_M3PS2, OMEGA_E_RADPS, WGS84_A_M

J2 = 1.08262668e-3


@dataclass(frozen=True)
class CircularOrbit:
    """A circular orbit: semi-major axis [m], inclination, node and argument of latitude at t = 0
    [rad] (node measured in the t = 0 ECEF frame, so it is the node's longitude at t = 0)."""

    a_m: float
    inc_rad: float
    raan_rad: float
    arg_lat_rad: float
    j2: bool = True
    mu: float = MU_M3PS2

    def __post_init__(self):
        if not (self.a_m > WGS84_A_M and math.isfinite(self.a_m)):
            raise ValueError(f"orbit semi-major axis {self.a_m} m is not above the Earth's surface")

    def _rates(self) -> tuple[float, float]:
        n = math.sqrt(self.mu / self.a_m**3)
        if not self.j2:
            return 0.0, n
        k = 1.5 * J2 * (WGS84_A_M / self.a_m) ** 2
        ci = math.cos(self.inc_rad)
        raan_dot = -k * n * ci
        # argument of perigee + mean anomaly rates for e = 0
        argp_dot = 0.5 * k * n * (5.0 * ci * ci - 1.0)
        m_dot = n * (1.0 + 0.5 * k * (3.0 * ci * ci - 1.0))
        return raan_dot, argp_dot + m_dot

    def _angles(self, t_s, raan_dot, u_dot):
        """cos and sin of the argument of latitude and of the node at t_s (their rates from _rates),
        and of the inclination."""
        t = np.asarray(t_s, dtype=float)
        raan = self.raan_rad + raan_dot * t
        u = self.arg_lat_rad + u_dot * t
        return np.cos(u), np.sin(u), np.cos(raan), np.sin(raan), math.cos(self.inc_rad), math.sin(self.inc_rad)

    def eci_position(self, t_s: np.ndarray) -> np.ndarray:
        """Position [m] in the inertial frame, shape (n, 3): eci's, without the velocity (the light
        time iterates on the position alone)."""
        return self._position(*self._angles(t_s, *self._rates()))

    def _position(self, cu, su, co, so, ci, si) -> np.ndarray:
        return self.a_m * np.stack([co * cu - so * su * ci, so * cu + co * su * ci, su * si], axis=-1)

    def eci(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and velocity [m/s] in the inertial frame, shape (n, 3)."""
        raan_dot, u_dot = self._rates()
        cu, su, co, so, ci, si = self._angles(t_s, raan_dot, u_dot)
        a = self.a_m
        pos = self._position(cu, su, co, so, ci, si)
        # d/dt with both u and raan moving
        dpos_du = a * np.stack([-co * su - so * cu * ci, -so * su + co * cu * ci, cu * si], axis=-1)
        dpos_draan = a * np.stack([-so * cu - co * su * ci, co * cu - so * su * ci, 0.0 * cu], axis=-1)
        vel = dpos_du * u_dot + dpos_draan * raan_dot
        return pos, vel


def rotation(t):
    """cos and sin of the Earth's rotation angle since t = 0."""
    th = OMEGA_E_RADPS * t
    return np.cos(th), np.sin(th)


def rotated_to_ecef(pos_i, c, s):
    """Inertial position -> ECEF at t (c, s: rotation(t)): Rz(theta) r_i."""
    x, y, z = pos_i[..., 0], pos_i[..., 1], pos_i[..., 2]
    return np.stack([c * x + s * y, -s * x + c * y, z], axis=-1)


def unrotated(vec_e, c, s):
    """A vector in ECEF axes at t in the axes frozen at t = 0 (c, s: rotation(t)), rotated_to_ecef's
    inverse: Rz(-theta) v. One vector against many instants broadcasts."""
    x, y, z = vec_e[..., 0], vec_e[..., 1], vec_e[..., 2]
    return np.stack([c * x - s * y, s * x + c * y, np.broadcast_to(z, np.shape(c * x))], axis=-1)


def eci_to_ecef(pos_i: np.ndarray, vel_i: np.ndarray, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Inertial -> ECEF at time t: r_e = Rz(theta) r_i, v_e = Rz(theta) v_i - omega x r_e."""
    c, s = rotation(np.asarray(t_s, dtype=float))
    pe = rotated_to_ecef(pos_i, c, s)
    ve = rotated_to_ecef(vel_i, c, s)
    ve[..., 0] += OMEGA_E_RADPS * pe[..., 1]
    ve[..., 1] -= OMEGA_E_RADPS * pe[..., 0]
    return pe, ve


def ecef_to_eci_position(pos_e: np.ndarray, t_s) -> np.ndarray:
    """ECEF -> inertial position at time t (a static receiver's inertial position)."""
    return unrotated(pos_e, *rotation(np.asarray(t_s, dtype=float)))


# ---------------------------------------------------------------------------------------------
# SGP4 from a TLE


@functools.lru_cache(maxsize=1)
def _timescale():
    """skyfield's timescale from its bundled data (no download)."""
    from skyfield.api import load
    return load.timescale(builtin=True)


class TleError(ValueError):
    """A two-line element set that cannot be used (the message says why)."""


def _tle_checksum_ok(line: str) -> bool:
    digits = sum(int(ch) for ch in line[:68] if ch.isdigit()) + line[:68].count("-")
    return line[68].isdigit() and digits % 10 == int(line[68])


@dataclass(frozen=True)
class TleOrbit:
    """SGP4 propagation of a two-line element set; ``t = 0`` is ``epoch_jd`` (a Julian date, UTC).

    SGP4 gives TEME; ECEF (ITRS) follows through skyfield's TEME frame with its built-in timescale
    (UT1 from its bundled Earth-orientation table; polar motion is not in the built-in data, < 15 m
    at the satellite). Measured on tests/data/iss-2008.tle over three days: 0.06 m from skyfield's
    own EarthSatellite; the rotation through GMST computed from UTC that this replaced was 237 m
    off (UT1 - UTC was -0.48 s). Skyfield over astropy: it converts TEME itself, reads no file from
    the network, and is a small dependency. ``eci`` returns the state in the same inertial frame as
    CircularOrbit (the ECEF axes frozen at t = 0), so the light-time solution in ``observables``
    treats both alike.
    """

    line1: str
    line2: str
    epoch_jd: float | None = None

    def __post_init__(self):
        from sgp4.api import Satrec

        for k, line in ((1, self.line1), (2, self.line2)):
            if len(line.rstrip()) < 69:
                raise TleError(f"TLE line {k} has {len(line.rstrip())} characters, 69 expected")
            if not line.startswith(f"{k} "):
                raise TleError(f"TLE line {k} must start with '{k} '")
            if not _tle_checksum_ok(line):
                raise TleError(f"TLE line {k}: checksum digit does not match")
        sat = Satrec.twoline2rv(self.line1, self.line2)
        if sat.error != 0:
            raise TleError(f"TLE rejected by SGP4 (error code {sat.error})")
        object.__setattr__(self, "_sat", sat)
        if self.epoch_jd is None:
            object.__setattr__(self, "epoch_jd", sat.jdsatepoch + sat.jdsatepochF)

    def _teme(self, t_s):
        # A Julian date in one float64 resolves only ~25 microseconds (0.2 m along track, and
        # noise in any numerical rate): keep the whole day and the fraction apart throughout.
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        day0 = math.floor(self.epoch_jd)
        frac = (self.epoch_jd - day0) + t / 86400.0
        whole = np.full(t.shape, float(day0))
        err, r, v = self._sat.sgp4_array(whole, frac)
        if np.any(err != 0):
            raise TleError(f"SGP4 failed (error {int(err[err != 0][0])}) within the requested interval")
        return (day0 - 2451545.0) + frac, r * 1e3, v * 1e3

    def _itrs(self, t_s) -> np.ndarray:
        """ECEF (ITRS) position [m] at times t_s, through skyfield's TEME -> ITRS."""
        from skyfield.framelib import itrs
        from skyfield.positionlib import ICRF
        from skyfield.sgp4lib import TEME
        from skyfield.units import Distance, Velocity

        _days, r, _v = self._teme(t_s)
        e = self._epoch_time()
        t = e.ts.tt_jd(e.whole, e.tt_fraction + np.atleast_1d(np.asarray(t_s, dtype=float)) / 86400.0)
        p = ICRF.from_time_and_frame_vectors(t, TEME, Distance(m=r.T), Velocity(km_per_s=np.zeros_like(r.T)))
        return p.frame_xyz(itrs).m.T

    def _epoch_time(self):
        """epoch_jd (UTC) as a skyfield Time, made once."""
        if getattr(self, "_epoch", None) is None:
            day = math.floor(self.epoch_jd - 0.5) + 0.5             # UTC midnight
            days_since_2000 = int(round(day - 2451544.5))
            epoch = _timescale().utc(2000, 1, 1 + days_since_2000, 0, 0, (self.epoch_jd - day) * 86400.0)
            object.__setattr__(self, "_epoch", epoch)
        return self._epoch

    def ecef(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """ECEF position [m] and velocity [m/s] at times t_s (seconds after epoch_jd). The velocity
        is the position's own time derivative (five-point stencil, h = 1 s: ~1e-9 m/s): SGP4's
        analytic velocity differs from the derivative of its position by up to ~1 cm/s, and an
        emulator whose Doppler follows the position must hand out the matching velocity (an
        ephemeris fit of both could not honour a mismatch)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        h = 1.0
        f = [self._itrs(t + k * h) for k in (-2, -1, 1, 2)]
        return self.ecef_position(t), (f[0] - 8.0 * f[1] + 8.0 * f[2] - f[3]) / (12.0 * h)

    def ecef_position(self, t_s) -> np.ndarray:
        """ecef's position alone (one SGP4 evaluation a time; ecef's velocity stencil takes four more)."""
        return self._itrs(np.atleast_1d(np.asarray(t_s, dtype=float)))

    def eci(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """State in the frozen-at-t=0 ECEF frame (see class doc), via ECEF at each instant."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        pe, ve = self.ecef(t)
        c, s = rotation(t)
        vi = ve.copy()
        vi[:, 0] -= OMEGA_E_RADPS * pe[:, 1]
        vi[:, 1] += OMEGA_E_RADPS * pe[:, 0]
        return unrotated(pe, c, s), unrotated(vi, c, s)

    def eci_position(self, t_s) -> np.ndarray:
        """eci's position alone (ecef_position's), for the light time, which iterates on the position."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return unrotated(self.ecef_position(t), *rotation(t))


# ---------------------------------------------------------------------------------------------
# constellations

# Table 1 of the paper (nominal constellations)
IOV_ALT_M = 520e3
FOC_ALT_M = 1080e3
GPS_RADIUS_M = 26551e3 + 0.0


def walker(n_planes: int, per_plane: int, inc_deg: float, a_m: float, phasing: int,
           raan0_deg: float = 0.0, first_id: int = 1) -> list[tuple[int, CircularOrbit]]:
    """Walker-delta style planes: node spread evenly over 360 deg, satellites evenly in each
    plane, and satellite k of plane p shifted in argument of latitude by p * phasing * 360 / T
    (T = total satellites): the fixed phasing between adjacent planes."""
    total = n_planes * per_plane
    out = []
    sid = first_id
    for p in range(n_planes):
        raan = math.radians(raan0_deg + 360.0 * p / n_planes)
        for k in range(per_plane):
            u = math.radians(360.0 * k / per_plane + 360.0 * phasing * p / total)
            out.append((sid, CircularOrbit(a_m, math.radians(inc_deg), raan, u)))
            sid += 1
    return out


def constellation(name: str) -> list[tuple[int, CircularOrbit]]:
    """Preset constellations: pulsar-iov, pulsar-foc (258), gps (24). Ids are satellite numbers."""
    re = WGS84_A_M
    if name == "pulsar-iov":
        return [(1, CircularOrbit(re + IOV_ALT_M, math.radians(97.0), 0.0, 0.0))]
    if name == "pulsar-foc":
        # 6 polar planes x 11 at 97 deg and 12 inclined x 16 at 53 deg, phasing factor 1
        polar = walker(6, 11, 97.0, re + FOC_ALT_M, phasing=1)
        inclined = walker(12, 16, 53.0, re + FOC_ALT_M, phasing=1, raan0_deg=15.0, first_id=101)
        return polar + inclined
    if name == "gps":
        return walker(6, 4, 55.0, GPS_RADIUS_M, phasing=1, first_id=1)
    raise ValueError(f"unknown constellation {name!r}; known: pulsar-iov, pulsar-foc, gps")


# ---------------------------------------------------------------------------------------------
# pass prediction


@dataclass(frozen=True)
class Pass:
    t_rise_s: float
    t_set_s: float
    t_max_s: float
    max_elevation_deg: float

    @property
    def duration_s(self) -> float:
        return self.t_set_s - self.t_rise_s


def elevation_deg(orbit, user_ecef, t_s) -> np.ndarray:
    """Geometric elevation of the satellite (ECEF at t, no light time: for prediction only)."""
    from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef

    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    if isinstance(orbit, TleOrbit):
        pe = orbit.ecef_position(t)
    else:
        pe = rotated_to_ecef(orbit.eci_position(t), *rotation(t))
    user = np.asarray(user_ecef, dtype=float)
    lat, lon, _ = geodetic_from_ecef(*user)
    up = np.array(enu_basis(lat, lon)[6:9])
    los = pe - user
    return np.degrees(np.arcsin(los @ up / np.linalg.norm(los, axis=1)))


def find_passes(orbit, user_ecef, t_start_s: float, t_end_s: float, mask_deg: float = 0.0,
                step_s: float = 20.0) -> list[Pass]:
    """Passes above ``mask_deg`` in [t_start, t_end], edges refined to 0.01 s by bisection."""
    t = np.arange(t_start_s, t_end_s + step_s, step_s)
    el = elevation_deg(orbit, user_ecef, t)
    above = el > mask_deg

    def edge(a, b, rising):
        for _ in range(40):
            m = 0.5 * (a + b)
            if (elevation_deg(orbit, user_ecef, m)[0] > mask_deg) == rising:
                b = m
            else:
                a = m
            if b - a < 0.01:
                break
        return 0.5 * (a + b)

    passes = []
    k = 0
    while k < len(t):
        if not above[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(t) and above[j + 1]:
            j += 1
        if k == 0 or j == len(t) - 1:   # cut by the window: not a whole pass
            k = j + 1
            continue
        rise = edge(t[k - 1], t[k], True)
        set_ = edge(t[j], t[j + 1], False)
        fine = np.linspace(rise, set_, 400)
        e = elevation_deg(orbit, user_ecef, fine)
        passes.append(Pass(float(rise), float(set_), float(fine[np.argmax(e)]), float(e.max())))
        k = j + 1
    return passes
