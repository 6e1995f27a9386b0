"""Receiver oscillator classes by their Allan parameters, and the clock model's densities for each.

The solver's clock model is the two-state random walk (phase and fractional frequency) of white FM
(h0) and random-walk FM (h-2): densities q1 = c^2 h0 / 2 [m^2/s] on the bias and q2 = c^2 2 pi^2 h-2
[m^2/s^3] on the drift (settings clock_q_white_m2ps, clock_q_rw_m2ps3); its Allan variance is
sigma_y^2(tau) = h0 / (2 tau) + (2 pi^2 / 3) h-2 tau. Brown & Hwang (Introduction to Random Signals
and Applied Kalman Filtering, table 9.1) give h0, h-2 for a compensated crystal (TCXO), an ovenized
one (OCXO) and rubidium; "ocxo-good" is a premium double-oven part (sigma_y 2e-12 at 1 s, 5e-12 at
100 s). Allan deviations at 1 / 100 / 1000 s:
    tcxo 4.8e-10 / 3.6e-9 / 1.1e-8;  ocxo 2.0e-10 / 1.6e-10 / 5.1e-10;
    ocxo-good 2.1e-12 / 5.1e-12 / 1.6e-11;  rubidium 1.0e-10 / 1.0e-11 / 3.2e-12.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .constants import C_MPS


class OscillatorClass(NamedTuple):
    h0: float            # white FM [s]
    h_2: float           # random-walk FM [1/s]
    description: str


CLASSES = {
    "tcxo": OscillatorClass(2e-19, 2e-20, "temperature-compensated crystal (typical receiver)"),
    "ocxo": OscillatorClass(8e-20, 4e-23, "oven-controlled crystal"),
    "ocxo-good": OscillatorClass(8e-24, 4e-26, "premium double-oven crystal"),
    "rubidium": OscillatorClass(2e-20, 4e-29, "rubidium standard"),
}


def densities(h0: float, h_2: float) -> dict:
    """The solver's clock-model settings for Allan parameters h0, h-2: c^2 h0 / 2 and c^2 2 pi^2 h-2."""
    c2 = C_MPS * C_MPS
    return {"clock_q_white_m2ps": c2 * h0 / 2.0, "clock_q_rw_m2ps3": c2 * 2.0 * math.pi ** 2 * h_2}


def class_densities(name: str) -> dict:
    """densities() of the named class; ValueError naming the known ones otherwise."""
    if name not in CLASSES:
        raise ValueError(f"unknown oscillator class {name!r}; known: {', '.join(CLASSES)}")
    c = CLASSES[name]
    return densities(c.h0, c.h_2)
