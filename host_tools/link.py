"""Link budget: received power by elevation, antenna, receiver noise and environment -> C/N0.

Received power (paper Table 2) is the X1 specification: -148.2 dBW at 10 deg elevation (minimum)
to -139.1 dBW (maximum, zenith); X5 -144.9 to -136.2 dBW. Between them it follows the free-space
loss of the slant range, scaled so that the two ends match (the satellite antenna's shaping is
what makes the spread smaller than the free-space one); below 10 deg it keeps falling the same way.

C/N0 = P_r + G_ant(el) - L_impl - A_env - N0, N0 = 10 log10(k T_sys), T_sys = T_ant + 290 (F - 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BOLTZMANN_DBW = -228.6    # 10 log10(k) [dBW / K / Hz]
EARTH_RADIUS_M = 6371e3

POWER_DBW = {"X1": (-148.2, -139.1), "X5": (-144.9, -136.2)}   # (at 10 deg, maximum)


@dataclass(frozen=True)
class Environment:
    name: str
    attenuation_db: float      # mean extra loss (building, window)
    fading_sigma_db: float     # slow log-normal fading, 1 sigma
    fading_tau_s: float        # its correlation time
    outlier_prob: float        # per-measurement multipath / NLOS probability
    description: str


ENVIRONMENTS = {
    e.name: e for e in (
        Environment("outdoor", 0.0, 0.0, 1.0, 0.0, "open sky, roof antenna"),
        Environment("window", 12.0, 2.0, 10.0, 0.01, "behind a window, 3rd floor"),
        Environment("indoor", 33.0, 3.0, 8.0, 0.05, "5th-floor stairwell: attenuated, multipath"),
    )
}


@dataclass(frozen=True)
class Receiver:
    """Antenna and front end. Patch antenna: +3 dBic at zenith, -2 dBic at 10 deg, -5 at 0 deg."""

    noise_figure_db: float = 2.0
    antenna_temp_k: float = 100.0
    implementation_loss_db: float = 2.0
    tracking_threshold_dbhz: float = 30.0   # standard-sensitivity receiver (not a high-sensitivity one)

    def antenna_gain_dbi(self, el_rad):
        el = np.degrees(np.asarray(el_rad, dtype=float))
        return np.interp(el, [0.0, 10.0, 90.0], [-5.0, -2.0, 3.0])

    @property
    def n0_dbw_hz(self) -> float:
        t_sys = self.antenna_temp_k + 290.0 * (10.0 ** (self.noise_figure_db / 10.0) - 1.0)
        return BOLTZMANN_DBW + 10.0 * math.log10(t_sys)


def slant_range_m(el_rad, altitude_m):
    el = np.asarray(el_rad, dtype=float)
    r, a = EARTH_RADIUS_M, EARTH_RADIUS_M + altitude_m
    return np.sqrt(a * a - (r * np.cos(el)) ** 2) - r * np.sin(el)


def received_power_dbw(el_rad, altitude_m: float, signal: str = "X1"):
    """Received isotropic power by elevation: the specification's two ends, free-space shape."""
    p_min, p_max = POWER_DBW[signal]
    loss = 20.0 * np.log10(slant_range_m(el_rad, altitude_m) / altitude_m)
    loss_10 = 20.0 * np.log10(slant_range_m(math.radians(10.0), altitude_m) / altitude_m)
    return p_max - (p_max - p_min) * loss / loss_10


def cn0_dbhz(el_rad, altitude_m: float, receiver: Receiver, env: Environment, fading_db=0.0,
             signal: str = "X1"):
    """C/N0 [dB-Hz] for elevations el_rad (array), with an optional fading sequence [dB]."""
    return (received_power_dbw(el_rad, altitude_m, signal) + receiver.antenna_gain_dbi(el_rad)
            - receiver.implementation_loss_db - env.attenuation_db - receiver.n0_dbw_hz + fading_db)


def fading_db(env: Environment, t_s: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Slow log-normal fading: first-order Gauss-Markov with the environment's sigma and tau."""
    t = np.asarray(t_s, dtype=float)
    out = np.zeros_like(t)
    if rng is None or env.fading_sigma_db == 0.0 or t.size == 0:
        return out
    out[0] = rng.normal(0.0, env.fading_sigma_db)
    for k in range(1, t.size):
        phi = math.exp(-(t[k] - t[k - 1]) / env.fading_tau_s)
        out[k] = phi * out[k - 1] + rng.normal(0.0, env.fading_sigma_db * math.sqrt(1.0 - phi * phi))
    return out
