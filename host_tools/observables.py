"""Exact observables of a static receiver, computed in the inertial frame.

This is the emulator's geometric core and, for the tests, an independent check of the solver:
it shares no model code with ``firmware_ref.models``. The light time is solved in the inertial
frame (receiver at receive time, satellite at transmit time), the range-rate is the numerical
time derivative of the solved range (a five-point stencil), and the satellite state handed to the
receiver is its ECEF state at transmit time in the ECEF frame of transmit time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_ref.constants import C_MPS, OMEGA_E_RADPS
from firmware_ref.geometry import enu_basis, geodetic_from_ecef
from firmware_ref.models import tropo_mapping, tropo_zenith_m

from .orbits import CircularOrbit, ecef_to_eci_position, eci_to_ecef

LIGHT_TIME_ITER = 12   # plenty: the fixed point contracts by v/c ~ 3e-5 per iteration
DERIV_STEP_S = 0.05    # five-point stencil step: truncation ~ h^4, round-off ~ 1e-9 m/s


@dataclass
class Observables:
    """Per receive epoch: geometric range and range-rate (+ troposphere if asked), satellite ECEF
    state at transmit time, elevation."""

    t_rx_s: np.ndarray
    range_m: np.ndarray
    range_rate_mps: np.ndarray
    sat_pos_m: np.ndarray
    sat_vel_mps: np.ndarray
    elevation_rad: np.ndarray


def _light_time(orbit: CircularOrbit, user_ecef: np.ndarray, t_rx: np.ndarray):
    r_i = ecef_to_eci_position(np.asarray(user_ecef, float), t_rx)
    tau = np.zeros_like(t_rx)
    for _ in range(LIGHT_TIME_ITER):
        s_i, _v = orbit.eci(t_rx - tau)
        tau = np.linalg.norm(s_i - r_i, axis=-1) / C_MPS
    return tau, r_i


def _slant_delay(orbit, user_ecef, t_rx, with_tropo):
    """Range plus troposphere (if asked) as a function of receive time, and the elevation."""
    tau, r_i = _light_time(orbit, user_ecef, t_rx)
    rng = C_MPS * tau
    s_i, _ = orbit.eci(t_rx - tau)
    los_i = s_i - r_i
    # line of sight in the receive-time ECEF frame
    th = OMEGA_E_RADPS * t_rx
    c, s = np.cos(th), np.sin(th)
    los_e = np.stack([c * los_i[:, 0] + s * los_i[:, 1], -s * los_i[:, 0] + c * los_i[:, 1],
                      los_i[:, 2]], axis=-1)
    lat, lon, h = geodetic_from_ecef(*map(float, user_ecef))
    up = np.array(enu_basis(lat, lon)[6:9])
    sin_el = los_e @ up / np.linalg.norm(los_e, axis=-1)
    if with_tropo:
        zen = tropo_zenith_m(lat, h)
        rng = rng + np.array([zen * tropo_mapping(v)[0] for v in sin_el])
    return rng, np.arcsin(sin_el), tau


def exact_observables(orbit: CircularOrbit, user_ecef, t_rx_s, with_tropo: bool = False) -> Observables:
    """Exact range/range-rate of ``orbit`` seen from the static ECEF point ``user_ecef``."""
    t = np.asarray(t_rx_s, dtype=float)
    user = np.asarray(user_ecef, dtype=float)
    rng, el, tau = _slant_delay(orbit, user, t, with_tropo)
    h = DERIV_STEP_S
    f = [_slant_delay(orbit, user, t + k * h, with_tropo)[0] for k in (-2, -1, 1, 2)]
    rate = (f[0] - 8.0 * f[1] + 8.0 * f[2] - f[3]) / (12.0 * h)
    t_tx = t - tau
    s_i, v_i = orbit.eci(t_tx)
    pos_e, vel_e = eci_to_ecef(s_i, v_i, t_tx)
    return Observables(t, rng, rate, pos_e, vel_e, el)
