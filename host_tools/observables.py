"""Exact observables of a static receiver, computed in the inertial frame.

This is the emulator's geometric core and, for the tests, an independent check of the solver:
it shares no geometry code with ``firmware_ref.kernels.models``. The light time is solved in the inertial
frame (receiver at receive time, satellite at transmit time), rates are numerical time derivatives
of the solved paths (a seven-point stencil), and the satellite state handed to the receiver is its
ECEF state at transmit time in the ECEF frame of transmit time.

Propagation delays ride on the same geometry: the troposphere (the Saastamoinen zenith delay of
``firmware_ref.kernels.models`` times a truth scale factor, the same mapping) and the ionosphere below the
satellite (``ionosphere_delay_m``: a constant vertical TEC, or the day's truth ionosphere of
``host_tools.ionosphere`` at the pierce point), each with its numerically differentiated rate (for the
truth ionosphere that rate includes the pierce point's motion through the day's gradients).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from firmware_ref.constants import C_MPS
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef
from firmware_ref.kernels.ionosphere import share_below
from firmware_ref.kernels.models import tropo_mapping, tropo_zenith_m

from .ionosphere import EARTH_RADIUS_M, IONO_K, IONO_SHELL_M, TECU, KlobucharTruth, TruthIonosphere
from .orbits import ecef_to_eci_position, eci_to_ecef, rotated_to_ecef, rotation

LIGHT_TIME_ITER = 12   # at most: the fixed point contracts by v/c ~ 3e-5 an iteration, and the loop stops on it
DERIV_STEP_S = 1.0     # seven-point stencil step: truncation h^6 / 140 times the range's 7th
                       # derivative (2 s left +-9e-6 m/s around an ISS pass's closest approach, a
                       # systematic that moved the exact-data fix 3.8 cm; 1 s leaves 1e-7), and
                       # SGP4's ~1e-6 m position noise gives ~7e-6 m/s of white noise in the rate


@dataclass
class Observables:
    """Per receive epoch: geometric range and range-rate, the troposphere and ionosphere (code)
    delays and their rates, the satellite ECEF state at transmit time, the elevation."""

    t_rx_s: np.ndarray
    range_m: np.ndarray
    range_rate_mps: np.ndarray
    tropo_m: np.ndarray
    tropo_rate_mps: np.ndarray
    iono_m: np.ndarray
    iono_rate_mps: np.ndarray
    sat_pos_m: np.ndarray
    sat_vel_mps: np.ndarray
    elevation_rad: np.ndarray


@dataclass(frozen=True)
class Atmosphere:
    """Truth atmosphere: tropo_scale multiplies the standard-atmosphere zenith delay (0 = none);
    the ionosphere is ``ionosphere`` (the day's truth) when given, else a constant vertical total
    electron content vtec_tecu (0 = none); sat_altitude_m sets how much of it lies below the
    satellite; freq_hz the carrier."""

    tropo_scale: float = 0.0
    vtec_tecu: float = 0.0
    sat_altitude_m: float = 520e3
    freq_hz: float = 1593.3225e6
    ionosphere: TruthIonosphere | KlobucharTruth | None = None


def iono_fraction_below(altitude_m: float) -> float:
    """Share of the vertical TEC below ``altitude_m`` (a Chapman layer peaking at 350 km; the
    solver's broadcast model scales by the same share: kernels/ionosphere.share_below)."""
    return float(share_below(altitude_m))


def ionosphere_delay_m(lat_deg, lon_deg, az_rad, sin_el, t_s, atm: Atmosphere):
    """Slant ionospheric group delay [m]: 40.3 VTEC F(h_sat) / f^2 times the thin-shell obliquity,
    VTEC at the pierce point of the truth ionosphere or the constant vtec_tecu."""
    below = iono_fraction_below(atm.sat_altitude_m)
    el = np.arcsin(np.clip(sin_el, -1.0, 1.0))
    if atm.ionosphere is not None:
        return atm.ionosphere.slant_delay_m(lat_deg, lon_deg, az_rad, el, t_s, atm.freq_hz, below)
    if atm.vtec_tecu == 0.0:
        return np.zeros_like(sin_el)
    cos_el = np.sqrt(np.clip(1.0 - sin_el**2, 0.0, 1.0))
    obliq = 1.0 / np.sqrt(1.0 - (EARTH_RADIUS_M * cos_el / (EARTH_RADIUS_M + IONO_SHELL_M)) ** 2)
    return IONO_K * atm.vtec_tecu * TECU * below / atm.freq_hz**2 * obliq


@numba.njit(cache=True)
def _mapping(sin_el):
    """The solver's troposphere mapping (models.tropo_mapping) at each elevation, in compiled code:
    the same values as a call a sample from Python, which cost ~10 % of an emulation."""
    out = np.empty(sin_el.shape[0])
    for k in range(sin_el.shape[0]):
        out[k] = tropo_mapping(sin_el[k])[0]
    return out


def _light_time(orbit, user_ecef: np.ndarray, t_rx: np.ndarray):
    r_i = ecef_to_eci_position(np.asarray(user_ecef, float), t_rx)
    tau = np.zeros_like(t_rx)
    for _ in range(LIGHT_TIME_ITER):
        new = np.linalg.norm(orbit.eci_position(t_rx - tau) - r_i, axis=-1) / C_MPS
        if np.array_equal(new, tau):
            break   # an exact fixed point (the fifth iteration repeats the fourth): every further one would too
        tau = new
    return tau, r_i


def _paths(orbit, user_ecef, t_rx, atm: Atmosphere):
    """(geometric range, troposphere, ionosphere, elevation, light time) at receive times t_rx."""
    tau, r_i = _light_time(orbit, user_ecef, t_rx)
    rng = C_MPS * tau
    los_i = orbit.eci_position(t_rx - tau) - r_i
    # line of sight in the receive-time ECEF frame
    los_e = rotated_to_ecef(los_i, *rotation(t_rx))
    lat, lon, h = geodetic_from_ecef(*map(float, user_ecef))
    basis = enu_basis(lat, lon)
    east, north, up = np.array(basis[0:3]), np.array(basis[3:6]), np.array(basis[6:9])
    sin_el = los_e @ up / np.linalg.norm(los_e, axis=-1)
    az = np.arctan2(los_e @ east, los_e @ north)
    if atm.tropo_scale != 0.0:
        zen = atm.tropo_scale * tropo_zenith_m(lat, h)
        trop = zen * _mapping(sin_el)
    else:
        trop = np.zeros_like(rng)
    iono = ionosphere_delay_m(math.degrees(lat), math.degrees(lon), az, sin_el, t_rx, atm)
    return rng, trop, iono, np.arcsin(sin_el), tau


STENCIL = ((-3, -1.0), (-2, 9.0), (-1, -45.0), (1, 45.0), (2, -9.0), (3, 1.0))  # / (60 h)


def _rate(samples, h):
    return sum(w * f for (_k, w), f in zip(STENCIL, samples)) / (60.0 * h)


def exact_observables(orbit, user_ecef, t_rx_s, atmosphere: Atmosphere | None = None) -> Observables:
    """Exact range, range-rate and delays of ``orbit`` seen from the static ECEF point ``user_ecef``
    (no atmosphere unless one is given)."""
    atm = atmosphere if atmosphere is not None else Atmosphere()
    t = np.asarray(t_rx_s, dtype=float)
    user = np.asarray(user_ecef, dtype=float)
    rng, trop, iono, el, tau = _paths(orbit, user, t, atm)
    h = DERIV_STEP_S
    f = [_paths(orbit, user, t + k * h, atm) for k, _w in STENCIL]
    rates = [_rate([fk[j] for fk in f], h) for j in range(3)]
    t_tx = t - tau
    s_i, v_i = orbit.eci(t_tx)
    pos_e, vel_e = eci_to_ecef(s_i, v_i, t_tx)
    return Observables(t, rng, rates[0], trop, rates[1], iono, rates[2], pos_e, vel_e, el)
