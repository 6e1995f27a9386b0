"""Satellite orbits for the emulator, propagated in an inertial frame.

Inertial frame: the ECEF axes frozen at t = 0 (Earth rotation angle theta(t) = omega_E * t), so
ECEF = Rz(theta(t)) ECI. Circular Kepler orbits with optional J2 secular rates of the node and of
the argument of latitude (Vallado, sec. 9.6). For e = 0, with k = 1.5 J2 (Re / a)^2:
    d Omega / dt = -k n cos i,
    d u / dt     = d omega / dt + d M / dt = 0.5 k n (5 cos^2 i - 1) + n (1 + 0.5 k (3 cos^2 i - 1)).
"""

from __future__ import annotations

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

    def eci(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and velocity [m/s] in the inertial frame, shape (n, 3)."""
        t = np.asarray(t_s, dtype=float)
        raan_dot, u_dot = self._rates()
        raan = self.raan_rad + raan_dot * t
        u = self.arg_lat_rad + u_dot * t
        cu, su = np.cos(u), np.sin(u)
        co, so = np.cos(raan), np.sin(raan)
        ci, si = math.cos(self.inc_rad), math.sin(self.inc_rad)
        a = self.a_m
        pos = a * np.stack([co * cu - so * su * ci, so * cu + co * su * ci, su * si], axis=-1)
        # d/dt with both u and raan moving
        dpos_du = a * np.stack([-co * su - so * cu * ci, -so * su + co * cu * ci, cu * si], axis=-1)
        dpos_draan = a * np.stack([-so * cu - co * su * ci, co * cu - so * su * ci, 0.0 * cu], axis=-1)
        vel = dpos_du * u_dot + dpos_draan * raan_dot
        return pos, vel


def eci_to_ecef(pos_i: np.ndarray, vel_i: np.ndarray, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Inertial -> ECEF at time t: r_e = Rz(theta) r_i, v_e = Rz(theta) v_i - omega x r_e."""
    th = OMEGA_E_RADPS * np.asarray(t_s, dtype=float)
    c, s = np.cos(th), np.sin(th)
    x, y, z = pos_i[..., 0], pos_i[..., 1], pos_i[..., 2]
    pe = np.stack([c * x + s * y, -s * x + c * y, z], axis=-1)
    vx, vy, vz = vel_i[..., 0], vel_i[..., 1], vel_i[..., 2]
    ve = np.stack([c * vx + s * vy, -s * vx + c * vy, vz], axis=-1)
    ve[..., 0] += OMEGA_E_RADPS * pe[..., 1]
    ve[..., 1] -= OMEGA_E_RADPS * pe[..., 0]
    return pe, ve


def ecef_to_eci_position(pos_e: np.ndarray, t_s) -> np.ndarray:
    """ECEF -> inertial position at time t (a static receiver's inertial position)."""
    th = OMEGA_E_RADPS * np.asarray(t_s, dtype=float)
    c, s = np.cos(th), np.sin(th)
    x, y, z = pos_e[..., 0], pos_e[..., 1], pos_e[..., 2]
    return np.stack([c * x - s * y, s * x + c * y, np.broadcast_to(z, np.shape(c * x))], axis=-1)
