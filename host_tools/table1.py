"""Table 1 of the paper, computed from the orbit models: closed forms and sampled maxima.

The paper's printed figures follow from a spherical Earth of 6371 km and mu = 3.986005e14:
    period = 2 pi sqrt(a^3 / mu), v = sqrt(mu / a),
    max ECEF speed = sqrt(v^2 + (omega a)^2 - 2 omega a v cos i)   (at the equator crossing:
        |v - omega x r|^2 = v^2 + omega^2 a^2 cos^2(lat) - 2 omega (r x v) . z and (r x v) . z = a v cos i),
    max speed relative to a static user = max ECEF speed * R / a   (at the horizon, where the line
        of sight makes asin(R / a) with the nadir and the velocity is horizontal),
    max Doppler = that speed / wavelength (Pulsar X1/X5; GPS L1/L5 for the GPS row).
The sampled maxima propagate the same circular orbits and search the ECEF speed over a
revolution and the range-rate seen by static users under the ground track, light time included.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_ref.constants import C_MPS, FREQ_X1_HZ, FREQ_X5_HZ, OMEGA_E_RADPS

from .observables import exact_observables
from .orbits import CircularOrbit, eci_to_ecef

R_SPHERE_M = 6371e3
MU_TABLE = 3.986005e14
GPS_L1_HZ = 1575.42e6
GPS_L5_HZ = 1176.45e6

ROWS = {
    # name: (altitude [m], inclination [deg], L1-band carrier, L5-band carrier)
    "iov": (520e3, 97.0, FREQ_X1_HZ, FREQ_X5_HZ),
    "foc_polar": (1080e3, 97.0, FREQ_X1_HZ, FREQ_X5_HZ),
    "foc_inclined": (1080e3, 53.0, FREQ_X1_HZ, FREQ_X5_HZ),
    "gps": (20180e3, 55.0, GPS_L1_HZ, GPS_L5_HZ),
}

PAPER = {
    "iov": {"period_min": 95, "orbital_speed_mps": 7606, "max_ecef_speed_mps": 7683,
            "max_relative_speed_mps": 7103, "max_l1_doppler_hz": 37752, "max_l5_doppler_hz": 28208},
    "foc_polar": {"period_min": 107, "orbital_speed_mps": 7314, "max_ecef_speed_mps": 7400,
                  "max_relative_speed_mps": 6327, "max_l1_doppler_hz": 33629, "max_l5_doppler_hz": 25127},
    "foc_inclined": {"period_min": 107, "orbital_speed_mps": 7314, "max_ecef_speed_mps": 7001,
                     "max_relative_speed_mps": 5986, "max_l1_doppler_hz": 31813, "max_l5_doppler_hz": 23771},
    "gps": {"period_min": 718, "orbital_speed_mps": 3875, "max_ecef_speed_mps": 3187,
            "max_relative_speed_mps": 765, "max_l1_doppler_hz": 4018, "max_l5_doppler_hz": 3001},
}
FIELDS = ("period_min", "orbital_speed_mps", "max_ecef_speed_mps", "max_relative_speed_mps",
          "max_l1_doppler_hz", "max_l5_doppler_hz")


def closed_form(name: str) -> dict:
    alt, inc, f1, f5 = ROWS[name]
    a = R_SPHERE_M + alt
    v = math.sqrt(MU_TABLE / a)
    wa = OMEGA_E_RADPS * a
    v_ecef = math.sqrt(v * v + wa * wa - 2.0 * wa * v * math.cos(math.radians(inc)))
    v_rel = v_ecef * R_SPHERE_M / a
    return {
        "period_min": 2.0 * math.pi * math.sqrt(a**3 / MU_TABLE) / 60.0,
        "orbital_speed_mps": v,
        "max_ecef_speed_mps": v_ecef,
        "max_relative_speed_mps": v_rel,
        "max_l1_doppler_hz": v_rel * f1 / C_MPS,
        "max_l5_doppler_hz": v_rel * f5 / C_MPS,
    }


def sampled(name: str, n_users: int = 21) -> dict:
    """Maxima by propagation: ECEF speed over a revolution; range-rate over passes seen by users on
    the sphere under the ground track around the equator crossing, elevation >= 0."""
    alt, inc, f1, f5 = ROWS[name]
    orbit = CircularOrbit(R_SPHERE_M + alt, math.radians(inc), 0.0, 0.0, j2=False, mu=MU_TABLE)
    n = math.sqrt(MU_TABLE / orbit.a_m**3)
    period = 2.0 * math.pi / n
    t = np.linspace(0.0, period, 20001)
    pos, vel = eci_to_ecef(*orbit.eci(t), t)
    v_ecef = float(np.max(np.linalg.norm(vel, axis=1)))
    # users under the track within a horizon half-angle of the crossing at t = 0
    half = math.acos(R_SPHERE_M / orbit.a_m) / n
    best = 0.0
    for tc in np.linspace(-half, half, n_users):
        p, _ = eci_to_ecef(*orbit.eci(np.array([tc])), np.array([tc]))
        user = R_SPHERE_M * p[0] / np.linalg.norm(p[0])
        ts = np.arange(tc - 1.1 * half, tc + 1.1 * half, period / 6000.0)
        ob = exact_observables(orbit, user, ts)
        vis = ob.elevation_rad >= 0.0
        if vis.any():
            best = max(best, float(np.max(np.abs(ob.range_rate_mps[vis]))))
    return {
        "period_min": period / 60.0,
        "orbital_speed_mps": float(np.max(np.linalg.norm(orbit.eci(t)[1], axis=1))),
        "max_ecef_speed_mps": v_ecef,
        "max_relative_speed_mps": best,
        "max_l1_doppler_hz": best * f1 / C_MPS,
        "max_l5_doppler_hz": best * f5 / C_MPS,
    }


def table1(with_sampling: bool = True) -> dict:
    """{"rows": {row: closed forms}, "sampled": {...}, "paper": {...}}."""
    out = {"rows": {k: closed_form(k) for k in ROWS}, "paper": PAPER}
    if with_sampling:
        out["sampled"] = {k: sampled(k) for k in ROWS}
    return out


def format_table(t: dict) -> str:
    """Text table: for each figure, paper | closed form | sampled per row."""
    heads = {"iov": "Pulsar IOV", "foc_polar": "FOC polar", "foc_inclined": "FOC inclined", "gps": "GPS"}
    units = {"period_min": "period [min]", "orbital_speed_mps": "orbital speed [m/s]",
             "max_ecef_speed_mps": "max ECEF speed [m/s]", "max_relative_speed_mps": "max rel. speed [m/s]",
             "max_l1_doppler_hz": "max L1-band Doppler [Hz]", "max_l5_doppler_hz": "max L5-band Doppler [Hz]"}
    lines = ["Table 1 (R = 6371 km, mu = 3.986005e14): paper / closed form / sampled from the propagated orbits",
             f"{'':26s}" + "".join(f"{heads[k]:>28s}" for k in ROWS)]
    for f in FIELDS:
        cells = []
        for k in ROWS:
            c = t["rows"][k][f]
            s = t.get("sampled", {}).get(k, {}).get(f)
            cells.append(f"{PAPER[k][f]:>8} / {c:8.1f} / " + (f"{s:8.1f}" if s is not None else "     n/a"))
        lines.append(f"{units[f]:26s}" + "".join(f"{c:>28s}" for c in cells))
    lines.append("The relative speed and Doppler are sampled for users under the ground track near the "
                 "equator crossing (light time included); the closed form assumes the maximum ECEF speed at "
                 "the horizon, so it bounds the sample from above.")
    return "\n".join(lines)
