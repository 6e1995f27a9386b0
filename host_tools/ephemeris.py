"""Ephemeris segments from an orbit: what the receiver's table holds for the emulator's broadcast
orbit (the truth plus the ephemeris error model) or a TLE, with the fit error stated.

The broadcast orbit is a trajectory in its own right: its velocity is its position's derivative
(the error's rate included), as a real broadcast ephemeris is, so the fitted table and the
per-row states a log v1 file carries describe the same satellite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_ref.ephemeris import Ephemeris, fit_function

from .orbits import CircularOrbit, eci_to_ecef

SPAN_MARGIN_S = 0.1    # a pass's segments reach this far beyond its rows: transmit times precede
                       # the receive tags by the light time (<= 15 ms in LEO)


def ecef_state(orbit, t_s) -> tuple[np.ndarray, np.ndarray]:
    """True ECEF position and velocity (frame of each instant) of a CircularOrbit or TleOrbit."""
    t = np.atleast_1d(np.asarray(t_s, float))
    return eci_to_ecef(*orbit.eci(t), t)


@dataclass(frozen=True)
class EphemerisError:
    """What the broadcast orbit gets wrong, per axis: a constant, a once-per-revolution term and a
    velocity offset integrated into the position (so position and velocity stay consistent)."""

    bias_m: np.ndarray
    amp_m: np.ndarray
    phase_rad: np.ndarray
    rate_radps: float
    vel_offset_mps: np.ndarray
    t_ref_s: float

    @classmethod
    def draw(cls, rng, sigma_m: float, vel_sigma_mps: float, orbit, t_ref_s: float) -> EphemerisError:
        """Half of the variance in the constant, half in the once-per-revolution term (sigma_m per
        axis in all); the velocity error is the position error's own derivative (~sigma n: 0.5 mm/s
        for 0.5 m in LEO), plus an extra offset of vel_sigma_mps when asked."""
        if isinstance(orbit, CircularOrbit):
            n = math.sqrt(orbit.mu / orbit.a_m**3)
        else:
            n = 2 * math.pi / 5700.0   # a LEO revolution; TLE orbits are Pulsar-0-like
        b = rng.normal(0.0, sigma_m / math.sqrt(2.0), 3)
        amp = rng.normal(0.0, sigma_m, 3)      # sin has RMS amp / sqrt(2)
        ph = rng.uniform(0.0, 2 * math.pi, 3)
        dv = rng.normal(0.0, vel_sigma_mps, 3) if vel_sigma_mps > 0.0 else np.zeros(3)
        return cls(b, amp, ph, n, dv, t_ref_s)

    def __call__(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t_s, float))[:, None]
        arg = self.rate_radps * t + self.phase_rad[None, :]
        de = (self.bias_m[None, :] + self.amp_m[None, :] * np.sin(arg)
              + self.vel_offset_mps[None, :] * (t - self.t_ref_s))
        dv = self.amp_m[None, :] * self.rate_radps * np.cos(arg) + self.vel_offset_mps[None, :]
        return de, dv


def broadcast_state_fn(orbit, error: EphemerisError | None = None):
    """t -> (position, velocity) of the broadcast orbit: the truth plus ``error``."""
    def state(t):
        pos, vel = ecef_state(orbit, t)
        if error is None:
            return pos, vel
        de, dv = error(t)
        return pos + de, vel + dv
    return state


def fit_orbit(sv: int, orbit, t_first_s: float, t_last_s: float, error: EphemerisError | None = None) -> Ephemeris:
    """Segments of ``sv`` covering rows received from t_first_s to t_last_s (SPAN_MARGIN_S either
    side), fitted to the broadcast orbit."""
    return fit_function(sv, broadcast_state_fn(orbit, error), t_first_s - SPAN_MARGIN_S, t_last_s + SPAN_MARGIN_S)
