"""Receiver oscillator: bias, drift and the two-state random walk of the power-law model.

The fractional-frequency noise is white FM (h0) plus random-walk FM (h-2) (flicker FM, h-1, has
no finite-state model and is left out; the presets keep its share small at pass time scales).
Two states, phase x [s] and fractional frequency y, over a step dt (Brown & Hwang, sec. 9.3):

    x' = x + y dt + w_x,  y' = y + w_y,
    Q = [[q1 dt + q2 dt^3 / 3, q2 dt^2 / 2], [q2 dt^2 / 2, q2 dt]],  q1 = h0 / 2,  q2 = 2 pi^2 h-2,

whose Allan variance is sigma_y^2(tau) = h0 / (2 tau) + (2 pi^2 / 3) h-2 tau. Bias and drift in
metres and m/s are c x and c y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from firmware_ref.constants import C_MPS
from firmware_ref.oscillators import CLASSES, densities


@dataclass(frozen=True)
class Oscillator:
    """An oscillator class by its Allan parameters and its initial frequency offset spread."""

    name: str
    h0: float          # white FM [s]
    h_2: float         # random-walk FM [1/s]
    freq_offset_sigma: float  # 1-sigma initial fractional frequency offset (drift = c * offset)
    description: str

    def scaled(self, factor: float) -> Oscillator:
        """The same shape with its Allan deviation times ``factor`` (h0 and h-2 times factor^2)."""
        if factor == 1.0:
            return self
        return replace(self, name=f"{self.name}x{factor:g}", h0=self.h0 * factor**2, h_2=self.h_2 * factor**2)

    def allan_deviation(self, tau_s) -> np.ndarray:
        tau = np.asarray(tau_s, dtype=float)
        return np.sqrt(self.h0 / (2.0 * tau) + (2.0 * math.pi**2 / 3.0) * self.h_2 * tau)


# the classes' Allan parameters are the solver's (firmware_ref.oscillators, which cites them); the
# emulator adds each one's spread of initial frequency offset, and "ideal", no wander at all
_OFFSET_SIGMA = {"tcxo": 5e-7, "ocxo": 5e-8, "ocxo-good": 1e-8, "rubidium": 1e-10}
OSCILLATORS = {
    **{name: Oscillator(name, c.h0, c.h_2, _OFFSET_SIGMA[name], c.description) for name, c in CLASSES.items()},
    "ideal": Oscillator("ideal", 0.0, 0.0, 5e-7, "no random walk: constant bias and drift"),
}


def oscillator(name: str) -> Oscillator:
    if name not in OSCILLATORS:
        raise ValueError(f"unknown oscillator {name!r}; known: {', '.join(OSCILLATORS)}")
    return OSCILLATORS[name]


def simulate_clock(osc: Oscillator, t_s: np.ndarray, x0_s: float, y0: float,
                   rng: np.random.Generator | None, wander: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Phase x [s] and fractional frequency y at the (non-decreasing) times t_s.

    With ``wander`` false (or an ideal oscillator) the clock is exactly x0 + y0 (t - t[0]).
    """
    t = np.asarray(t_s, dtype=float)
    x = np.empty_like(t)
    y = np.empty_like(t)
    x[0], y[0] = x0_s, y0
    q1, q2 = osc.h0 / 2.0, 2.0 * math.pi**2 * osc.h_2
    noisy = wander and rng is not None and (q1 > 0.0 or q2 > 0.0)
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        x[k] = x[k - 1] + y[k - 1] * dt
        y[k] = y[k - 1]
        if noisy and dt > 0.0:
            qxx = q1 * dt + q2 * dt**3 / 3.0
            qxy = q2 * dt**2 / 2.0
            qyy = q2 * dt
            # Cholesky of the 2x2 Q, written out
            lxx = math.sqrt(qxx)
            lyx = qxy / lxx if lxx > 0.0 else 0.0
            lyy = math.sqrt(max(qyy - lyx * lyx, 0.0))
            n1, n2 = rng.standard_normal(2)
            x[k] += lxx * n1
            y[k] += lyx * n1 + lyy * n2
    return x, y


def bias_drift_m(x_s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clock bias [m] and drift [m/s] from phase and fractional frequency."""
    return C_MPS * x_s, C_MPS * y


def overlapping_adev(x_s: np.ndarray, dt_s: float, m: int) -> float:
    """Overlapping Allan deviation at tau = m dt from phase samples x (IEEE 1139)."""
    x = np.asarray(x_s, dtype=float)
    d = x[2 * m:] - 2.0 * x[m:-m] + x[: -2 * m]
    tau = m * dt_s
    return float(np.sqrt(np.mean(d * d) / (2.0 * tau * tau)))


def clock_prior_q(osc: Oscillator) -> dict:
    """The solver's clock-model settings for oscillator ``osc``: its white-FM and random-walk-FM
    densities in metres (c^2 h0 / 2 [m^2/s], c^2 2 pi^2 h-2 [m^2/s^3]), the q1 and q2 of the
    two-state model above."""
    return densities(osc.h0, osc.h_2)
