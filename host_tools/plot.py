"""``ssp-emu plot``: Doppler curve, C/N0 and elevation over the pass, and the ground track."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from firmware_ref.api import Measurements, SspSolver, ecef_to_lla
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef


def _user_position(meas: Measurements, truth: dict | None) -> tuple[np.ndarray, str]:
    if truth and "ecef_m" in truth:
        return np.asarray(truth["ecef_m"], float), "user from the truth sidecar"
    s = SspSolver()
    s.load(meas)
    res = s.solve()
    if not res.status.has_estimate:
        raise ValueError(f"no truth sidecar and the log does not solve ({res.status.name.lower()})")
    return res.ecef_m, "user from ssp-solve (no truth sidecar)"


def plot_log(meas: Measurements, truth: dict | None, out: Path, title: str = "") -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    user, where = _user_position(meas, truth)
    lat, lon, _ = geodetic_from_ecef(*user)
    up = np.array(enu_basis(lat, lon)[6:9])
    los = meas.sat_pos_m - user
    el = np.degrees(np.arcsin(los @ up / np.linalg.norm(los, axis=1)))
    t = meas.t_rx_s - meas.t_rx_s[0]
    sub = np.array([ecef_to_lla(p)[:2] for p in meas.sat_pos_m])
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    for sv in np.unique(meas.sv):
        for pid in np.unique(meas.pass_id):
            m = (meas.sv == sv) & (meas.pass_id == pid)
            if not m.any():
                continue
            label = f"sv {sv} pass {pid}"
            ax[0, 0].plot(t[m], meas.dopp_hz[m] / 1e3, ".", ms=2, label=label)
            ax[0, 1].plot(t[m], meas.cn0_dbhz[m], ".", ms=2, label=label)
            ax[1, 0].plot(t[m], el[m], ".", ms=2, label=label)
            ax[1, 1].plot(sub[m, 1], sub[m, 0], "-", lw=1.5, label=label)
    ax[0, 0].set(xlabel="time since first row [s]", ylabel="Doppler [kHz]", title="Doppler (positive: approaching)")
    ax[0, 1].set(xlabel="time since first row [s]", ylabel="C/N0 [dB-Hz]", title="C/N0")
    ax[1, 0].set(xlabel="time since first row [s]", ylabel="elevation [deg]", title="elevation")
    ax[1, 1].plot(math.degrees(lon), math.degrees(lat), "r*", ms=12, label="user")
    ax[1, 1].set(xlabel="longitude [deg]", ylabel="latitude [deg]", title="ground track")
    ax[1, 1].set_aspect(1.0 / max(math.cos(lat), 0.2), adjustable="datalim")
    for a in ax.flat:
        a.grid(alpha=0.3)
    ax[1, 1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{title}  ({where})")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return where
