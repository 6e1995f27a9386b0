"""ssp-solve --plot: the fix and its error ellipses on the local east/north plane (about the truth
when the log has a sidecar, about the fix otherwise), and the residuals of both observables over
the pass. matplotlib is imported here only, so the solver never needs it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .api import Solution, enu_error
from .kernels.geometry import enu_basis, geodetic_from_ecef

CHI2_2DOF_95 = 5.991   # 95 % of a 2-D Gaussian lies inside sqrt(5.991) = 2.45 sigma


def _en_covariance(sol: Solution) -> np.ndarray:
    lat, lon, _h = geodetic_from_ecef(*map(float, sol.ecef_m))
    e = np.array(enu_basis(lat, lon)).reshape(3, 3)[:2]
    return e @ sol.cov_ecef_m2 @ e.T


def _ellipse(cov: np.ndarray, scale: float) -> np.ndarray:
    w, v = np.linalg.eigh(cov)
    a = np.linspace(0.0, 2.0 * math.pi, 200)
    return (v @ (np.sqrt(np.maximum(w, 0.0))[:, None] * np.vstack([np.cos(a), np.sin(a)]))).T * scale


def solution_plot(sol: Solution, residuals: dict, path: Path, title: str, truth_ecef=None) -> None:
    """Write the figure to path (PNG); sol must have an estimate."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 4.6))
    ax = fig.add_subplot(1, 3, 1)
    centre = np.zeros(2)
    if truth_ecef is not None:
        centre = enu_error(sol.ecef_m, truth_ecef)[:2]
        ax.plot([0.0], [0.0], "k+", ms=14, mew=1.5, label="truth")
    cov = _en_covariance(sol)
    for scale, style, name in ((1.0, "-", "1 sigma (formal)"), (math.sqrt(CHI2_2DOF_95), "--", "95 %")):
        pts = centre + _ellipse(cov, scale)
        ax.plot(pts[:, 0], pts[:, 1], style, color="C0", lw=1, label=name)
    ax.plot([centre[0]], [centre[1]], "o", color="C3", label="fix")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title("fix" + (" about the truth" if truth_ecef is not None else "") + f": {sol.status.name.lower()}")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    t = residuals["t_rx_s"] - residuals["t_rx_s"][0]
    for k, (key, excl, unit, name) in enumerate((("res_pr_m", "excluded_pr", "m", "pseudorange"),
                                                ("res_rr_mps", "excluded_rr", "m/s", "range-rate"))):
        ax = fig.add_subplot(1, 3, 2 + k)
        res, out = residuals[key], residuals[excl]
        ax.plot(t[~out], res[~out], ".", ms=3, label="used")
        if out.any():
            ax.plot(t[out], res[out], "x", color="C3", ms=5, label="excluded")
        ax.set_xlabel("time since the first row [s]")
        ax.set_ylabel(f"{name} residual [{unit}]")
        ax.set_title(f"{name} residuals")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
