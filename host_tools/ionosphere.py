"""The emulator's truth ionosphere and the broadcast coefficients a receiver gets for it.

Truth (``TruthIonosphere``): the vertical total electron content at the ionospheric pierce point
(thin shell at 350 km), a climatology of the day level (``LEVELS``: a daytime bump in local time
over a night floor, shaped in geomagnetic latitude with the equatorial-anomaly crests) times the
day's weather drawn per seed: a level factor, a shift of the daytime peak, a horizontal gradient
and two travelling waves. A LEO pass moves the pierce point by more than 1,000 km, through the
gradient and the waves, so the delay's variation over a pass is not the obliquity alone. Only the
part below the satellite delays its signal (``observables.iono_fraction_below``).

Broadcast (``broadcast_coefficients``): the 8-term Klobuchar set (alpha, beta, as GPS broadcasts
them, IS-GPS-200 20.3.3.5.2.5) fitted to the level's climatology over latitudes and local times:
what a control segment can know. The day's weather is what it cannot. Pulsar's own ionosphere
message is not public; the Klobuchar form stands in for it. ``klobuchar_delay_s`` evaluates the
set as a receiver does (its geomagnetic latitude, its pierce-point approximation), independently
of the truth's geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from firmware_ref.constants import C_MPS
from firmware_ref.kernels.ionosphere import EARTH_RADIUS_M, FREQ_L1_HZ, IONO_SHELL_M

IONO_K = 40.3                 # group delay = 40.3 TEC / f^2 [m, TEC in electrons / m^2]
TECU = 1e16                   # electrons / m^2
# the geomagnetic dipole of the truth (IGRF-13, 2020: 80.65 N, 72.68 W); Klobuchar's own
# approximation uses 78.3 N, 291.0 E and a flat-Earth pierce point
DIPOLE_LAT_DEG, DIPOLE_LON_DEG = 80.65, -72.68


@dataclass(frozen=True)
class Level:
    """A named day level: vertical TEC at the anomaly crests at the daytime peak, and the night
    floor, both in TECU, to the top of the ionosphere (a GPS satellite sees all of it)."""

    name: str
    day_tecu: float
    night_tecu: float
    description: str


LEVELS = {
    "quiet": Level("quiet", 12.0, 3.0, "solar minimum, a quiet day"),
    "typical": Level("typical", 30.0, 6.0, "moderate solar activity"),
    "active": Level("active", 70.0, 12.0, "solar maximum, an active day"),
}
PEAK_LT_H = 14.0              # local time of the daytime maximum
DAY_WIDTH_H = 3.5             # its Gaussian width in local time
CREST_LAT_DEG = 15.0          # equatorial-anomaly crests, geomagnetic latitude
CREST_WIDTH_DEG = 8.0
# the day's weather, per seed
WEATHER_LEVEL_SIGMA = 0.35    # lognormal day-level factor (the broadcast set is a climatology)
WEATHER_PEAK_SHIFT_H = 1.5    # the daytime peak earlier or later
WEATHER_GRADIENT_PER_1000KM = 0.20   # relative horizontal gradient, per axis
WEATHER_WAVE_AMPLITUDE = 0.04        # two travelling waves of this relative amplitude
WEATHER_WAVELENGTH_KM = (300.0, 1000.0)
WEATHER_WAVE_PERIOD_S = (900.0, 3600.0)


def _wrap_h(dh):
    return (np.asarray(dh) + 12.0) % 24.0 - 12.0


def climatology_tecu(level: Level, geomag_lat_deg, local_time_h):
    """The level's mean vertical TEC [TECU] at a geomagnetic latitude and local time."""
    phi = np.radians(geomag_lat_deg)
    day = np.exp(-0.5 * (_wrap_h(np.asarray(local_time_h) - PEAK_LT_H) / DAY_WIDTH_H) ** 2)
    crests = (np.exp(-((np.asarray(geomag_lat_deg) - CREST_LAT_DEG) / CREST_WIDTH_DEG) ** 2)
              + np.exp(-((np.asarray(geomag_lat_deg) + CREST_LAT_DEG) / CREST_WIDTH_DEG) ** 2))
    shape = (0.35 + 0.65 * np.cos(phi) ** 2) * (0.75 + 0.25 * crests)
    return level.night_tecu + (level.day_tecu - level.night_tecu) * day * shape


def geomagnetic_lat_deg(lat_deg, lon_deg):
    """Latitude in the tilted dipole's frame."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    pa, po = math.radians(DIPOLE_LAT_DEG), math.radians(DIPOLE_LON_DEG)
    s = np.sin(la) * math.sin(pa) + np.cos(la) * math.cos(pa) * np.cos(lo - po)
    return np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))


def pierce_point(lat_deg: float, lon_deg: float, az_rad, el_rad, shell_m: float = IONO_SHELL_M):
    """(latitude, longitude) [deg] where the line of sight crosses the shell, on a spherical Earth,
    and the obliquity factor 1 / cos(zenith angle at the shell)."""
    el = np.asarray(el_rad, float)
    az = np.asarray(az_rad, float)
    ratio = EARTH_RADIUS_M / (EARTH_RADIUS_M + shell_m)
    zen_shell = np.arcsin(ratio * np.cos(el))
    psi = 0.5 * np.pi - el - zen_shell                  # Earth-centred angle receiver to pierce point
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    lat_i = np.arcsin(np.sin(la) * np.cos(psi) + np.cos(la) * np.sin(psi) * np.cos(az))
    lon_i = lo + np.arctan2(np.sin(psi) * np.sin(az) * np.cos(la), np.cos(psi) - np.sin(la) * np.sin(lat_i))
    return np.degrees(lat_i), np.degrees(lon_i), 1.0 / np.cos(zen_shell)


@dataclass(frozen=True)
class TruthIonosphere:
    """One day's ionosphere: a level and that day's weather (``draw``). ``utc0_s``: UTC seconds
    of day at the emulator's t = 0."""

    level: Level
    utc0_s: float = 0.0
    level_factor: float = 1.0
    peak_shift_h: float = 0.0
    gradient_per_m: tuple[float, float] = (0.0, 0.0)     # (north, east) relative, per metre
    waves: tuple[tuple[float, float, float, float, float], ...] = ()  # (amp, k_north, k_east, omega, phase)
    ref_lat_deg: float = 0.0                              # where the gradient is zero (the receiver)
    ref_lon_deg: float = 0.0

    @classmethod
    def draw(cls, level: str, rng: np.random.Generator, ref_lat_deg: float, ref_lon_deg: float,
             utc0_s: float = 0.0) -> TruthIonosphere:
        """The day's weather for ``level`` from ``rng``."""
        if level not in LEVELS:
            raise ValueError(f"unknown ionosphere level {level!r}; known: {', '.join(LEVELS)}")
        g = rng.normal(0.0, WEATHER_GRADIENT_PER_1000KM, 2) / 1e6
        waves = []
        for _ in range(2):
            lam = rng.uniform(*WEATHER_WAVELENGTH_KM) * 1e3
            heading = rng.uniform(0.0, 2.0 * math.pi)
            period = rng.uniform(*WEATHER_WAVE_PERIOD_S)
            k = 2.0 * math.pi / lam
            waves.append((WEATHER_WAVE_AMPLITUDE, k * math.cos(heading), k * math.sin(heading),
                          2.0 * math.pi / period, rng.uniform(0.0, 2.0 * math.pi)))
        return cls(LEVELS[level], utc0_s, float(math.exp(rng.normal(0.0, WEATHER_LEVEL_SIGMA))),
                   float(rng.normal(0.0, WEATHER_PEAK_SHIFT_H)), (float(g[0]), float(g[1])), tuple(waves),
                   ref_lat_deg, ref_lon_deg)

    def vtec_tecu(self, lat_deg, lon_deg, t_s):
        """Vertical TEC [TECU] at shell points (lat, lon) at emulator time t."""
        lat_deg, lon_deg, t_s = np.broadcast_arrays(np.asarray(lat_deg, float), np.asarray(lon_deg, float),
                                                    np.asarray(t_s, float))
        lt = (self.utc0_s + t_s) / 3600.0 + lon_deg / 15.0 - self.peak_shift_h
        base = climatology_tecu(self.level, geomagnetic_lat_deg(lat_deg, lon_deg), lt)
        north = np.radians(lat_deg - self.ref_lat_deg) * EARTH_RADIUS_M
        east = np.radians(_wrap_deg(lon_deg - self.ref_lon_deg)) * EARTH_RADIUS_M * math.cos(
            math.radians(self.ref_lat_deg))
        rel = 1.0 + self.gradient_per_m[0] * north + self.gradient_per_m[1] * east
        for amp, kn, ke, om, ph in self.waves:
            rel = rel + amp * np.sin(kn * north + ke * east - om * t_s + ph)
        return self.level_factor * base * np.maximum(rel, 0.2)

    def slant_delay_m(self, lat_deg: float, lon_deg: float, az_rad, el_rad, t_s, freq_hz: float,
                      fraction_below: float = 1.0):
        """Slant group delay [m] on a line of sight from the receiver at (lat, lon)."""
        plat, plon, obliq = pierce_point(lat_deg, lon_deg, az_rad, el_rad)
        tec = self.vtec_tecu(plat, plon, t_s) * TECU * fraction_below
        return IONO_K * tec / freq_hz**2 * obliq


@dataclass(frozen=True)
class KlobucharTruth:
    """A truth ionosphere that is the broadcast model itself (the host's independent evaluation,
    klobuchar_delay_s): for exact-data checks that the solver's model is right. ``scale`` times
    it: the model's shape, not its size (what the solver's iono_estimate recovers)."""

    alpha: tuple[float, ...]
    beta: tuple[float, ...]
    utc0_s: float = 0.0
    scale: float = 1.0

    def slant_delay_m(self, lat_deg: float, lon_deg: float, az_rad, el_rad, t_s, freq_hz: float,
                      fraction_below: float = 1.0):
        d = klobuchar_delay_s(self.alpha, self.beta, lat_deg, lon_deg, az_rad, el_rad, self.utc0_s + np.asarray(t_s))
        return self.scale * d * C_MPS * (FREQ_L1_HZ / freq_hz) ** 2 * fraction_below


def _wrap_deg(d):
    return (np.asarray(d) + 180.0) % 360.0 - 180.0


def klobuchar_delay_s(alpha, beta, lat_deg: float, lon_deg: float, az_rad, el_rad, gps_tod_s):
    """The Klobuchar model's L1 slant delay [s] (IS-GPS-200 20.3.3.5.2.5), as a receiver computes
    it: angles in semicircles, the flat pierce-point approximation, the 78.3 N / 291 E pole."""
    el = np.asarray(el_rad, float) / math.pi
    az = np.asarray(az_rad, float)
    phi_u, lam_u = lat_deg / 180.0, lon_deg / 180.0
    psi = 0.0137 / (el + 0.11) - 0.022
    phi_i = np.clip(phi_u + psi * np.cos(az), -0.416, 0.416)
    lam_i = lam_u + psi * np.sin(az) / np.cos(phi_i * math.pi)
    phi_m = phi_i + 0.064 * np.cos((lam_i - 1.617) * math.pi)
    t = np.mod(4.32e4 * lam_i + np.asarray(gps_tod_s, float), 86400.0)
    f = 1.0 + 16.0 * (0.53 - el) ** 3
    return f * klobuchar_vertical_s(alpha, beta, phi_m, t)


def klobuchar_vertical_s(alpha, beta, geomag_lat_semicircles, local_time_s):
    """The Klobuchar model's vertical L1 delay [s] at a pierce point's geomagnetic latitude and
    local time (its form without the geometry)."""
    phi_m = np.asarray(geomag_lat_semicircles, float)
    amp = np.maximum(sum(a * phi_m**n for n, a in enumerate(alpha)), 0.0)
    per = np.maximum(sum(b * phi_m**n for n, b in enumerate(beta)), 72000.0)
    x = 2.0 * math.pi * (np.asarray(local_time_s, float) - 50400.0) / per
    return 5e-9 + np.where(np.abs(x) < 1.57, amp * (1.0 - x**2 / 2.0 + x**4 / 24.0), 0.0)


# Starting point of the fit: a set broadcast on a moderate day (a RINEX navigation header's
# ION ALPHA / ION BETA), scaled to the level
_ALPHA0 = (1.1176e-08, 7.4506e-09, -5.9605e-08, -5.9605e-08)
_BETA0 = (90112.0, 16384.0, -196608.0, -65536.0)
FIT_LAT_DEG = np.linspace(-60.0, 60.0, 49)    # geomagnetic latitudes the fit sees (|phi_m| <= 0.33 sc)
FIT_LT_H = np.arange(0.0, 24.0, 0.25)


@cache
def broadcast_coefficients(level: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(alpha [s, s/sc, s/sc^2, s/sc^3], beta [s, s/sc, ...]) broadcast for the level: the
    Klobuchar set fitted to its climatology (fitted_coefficients), each term on its 8-bit step of
    the GPS navigation message, as CTRL_ION carries it (codec.quantise_iono)."""
    from firmware_ref.can.codec import quantise_iono

    return quantise_iono(*fitted_coefficients(level))


@cache
def fitted_coefficients(level: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(alpha, beta) of the Klobuchar set that fits the level's climatology in L1 vertical delay
    over FIT_LAT_DEG x FIT_LT_H, by Levenberg-Marquardt on the 8 terms (numpy, finite-difference
    Jacobian)."""
    lv = LEVELS[level]
    lat, lt = np.meshgrid(FIT_LAT_DEG, FIT_LT_H, indexing="ij")
    target = IONO_K * climatology_tecu(lv, lat, lt) * TECU / FREQ_L1_HZ**2 / C_MPS
    phi_m, t_s = lat / 180.0, lt * 3600.0
    scale = lv.day_tecu / 20.0
    p = np.array([a * scale for a in _ALPHA0] + list(_BETA0))
    # the terms span ten orders of magnitude: step in units of the starting set's own scale
    units = np.array([1e-8] * 4 + [1e4] * 4)

    def residual(q):
        return (klobuchar_vertical_s(q[:4], q[4:], phi_m, t_s) - target).ravel()

    r = residual(p)
    mu = 1e-3
    for _ in range(200):
        jac = np.empty((r.size, 8))
        for j in range(8):
            dq = np.zeros(8)
            dq[j] = 1e-6 * units[j]
            jac[:, j] = (residual(p + dq) - r) / 1e-6
        a = jac.T @ jac
        g = jac.T @ r
        step = -np.linalg.solve(a + mu * np.diag(np.diag(a) + 1e-30), g) * units
        trial = residual(p + step)
        if trial @ trial < r @ r:
            converged = (r @ r - trial @ trial) < 1e-12 * (r @ r)
            p, r, mu = p + step, trial, mu * 0.3
            if converged:
                break
        else:
            mu *= 10.0
    return tuple(float(v) for v in p[:4]), tuple(float(v) for v in p[4:])


DAY_STEP_S = 900.0
DAY_ELEVATIONS_DEG = (10.0, 20.0, 30.0, 45.0, 60.0, 90.0)
DAY_AZIMUTHS_DEG = tuple(range(0, 360, 45))


def broadcast_removal(level: str, lat_deg: float, lon_deg: float, seeds) -> dict:
    """How much of the truth's slant delay the level's broadcast set removes over a day at a
    site: lines of sight at DAY_ELEVATIONS_DEG x DAY_AZIMUTHS_DEG every DAY_STEP_S over 24 h, one
    day's weather per seed, the whole ionosphere at GPS L1 (a LEO's share below it scales truth
    and model alike). Returns {rms_m, rms_after_m, removed (fraction of the RMS), mean_after_m}."""
    alpha, beta = broadcast_coefficients(level)
    t, el, az = np.meshgrid(np.arange(0.0, 86400.0, DAY_STEP_S), np.radians(DAY_ELEVATIONS_DEG),
                            np.radians(DAY_AZIMUTHS_DEG), indexing="ij")
    model = klobuchar_delay_s(alpha, beta, lat_deg, lon_deg, az, el, t) * C_MPS
    truth = np.concatenate([TruthIonosphere.draw(level, np.random.default_rng(s), lat_deg, lon_deg)
                           .slant_delay_m(lat_deg, lon_deg, az, el, t, FREQ_L1_HZ).ravel() for s in seeds])
    after = truth - np.tile(model.ravel(), len(seeds))
    rms, rms_after = float(np.sqrt(np.mean(truth**2))), float(np.sqrt(np.mean(after**2)))
    return {"level": level, "lat_deg": lat_deg, "lon_deg": lon_deg, "seeds": len(seeds), "rms_m": rms,
            "rms_after_m": rms_after, "removed": 1.0 - rms_after / rms, "mean_after_m": float(np.mean(after))}
