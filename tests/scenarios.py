"""Exact test scenarios built with the inertial-frame generator (host_tools.observables), which
shares no model code with the solver."""

from __future__ import annotations

import math

import numpy as np

from firmware_ref.api import Measurements, lla_to_ecef
from firmware_ref.constants import C_MPS, FREQ_X1_HZ, WGS84_A_M
from firmware_ref.ephemeris import Ephemeris
from host_tools.ephemeris import fit_orbit
from host_tools.observables import Atmosphere, exact_observables
from host_tools.orbits import CircularOrbit

USER_LLA = (45.50, -73.57, 40.0)   # Montreal, where the paper's live passes were taken
USER_ECEF = lla_to_ecef(*USER_LLA)


def iov_orbit(node_offset_deg: float = 5.0, arg_lat_deg: float = 25.0) -> CircularOrbit:
    """A Pulsar-0-like orbit (520 km, 97 deg) whose first pass over USER is at t ~ 100-550 s."""
    return CircularOrbit(WGS84_A_M + 520e3, math.radians(97.0),
                         math.radians(USER_LLA[1] + node_offset_deg), math.radians(arg_lat_deg))


def visible_windows(orbit, user_ecef, t_end_s, mask_deg=10.0, step_s=10.0):
    """[(t_start, t_end)] intervals above the mask, found on a step_s grid."""
    t = np.arange(0.0, t_end_s, step_s)
    up = np.degrees(exact_observables(orbit, user_ecef, t).elevation_rad) > mask_deg
    out, start = [], None
    for ti, v in zip(t, up):
        if v and start is None:
            start = ti
        if not v and start is not None:
            out.append((start, ti - step_s))
            start = None
    return out


def exact_rows(orbit, user_ecef, t, sv=1, pass_id=0, bias_m=0.0, drift_mps=0.0, t0=None,
               with_pr=True, with_dopp=True, with_tropo=False, freq_hz=FREQ_X1_HZ, ionosphere=None):
    """Columns of exact measurements with a constant clock (bias + drift (t - t0)), and the
    ephemeris table fitted to the orbit over the rows' span (key ``ephemeris``); with an
    ``ionosphere`` (host_tools.observables.Atmosphere's), its delay on code and advance on carrier."""
    t = np.asarray(t, dtype=float)
    atm = Atmosphere(tropo_scale=1.0 if with_tropo else 0.0, freq_hz=freq_hz, ionosphere=ionosphere,
                     sat_altitude_m=getattr(orbit, "a_m", WGS84_A_M + 520e3) - 6371e3)
    ob = exact_observables(orbit, user_ecef, t, atm)
    t0 = t[0] if t0 is None else t0
    rng = ob.range_m + ob.tropo_m + ob.iono_m
    rate = ob.range_rate_mps + ob.tropo_rate_mps - ob.iono_rate_mps
    pr = rng + bias_m + drift_mps * (t - t0) if with_pr else np.full(t.shape, np.nan)
    dopp = -(rate + drift_mps) * freq_hz / C_MPS if with_dopp else np.full(t.shape, np.nan)
    n = t.shape[0]
    return dict(t_rx_s=t, sv=np.full(n, sv), pass_id=np.full(n, pass_id), sat_pos_m=ob.sat_pos_m,
                sat_vel_mps=ob.sat_vel_mps, pr_m=pr, dopp_hz=dopp, freq_hz=np.full(n, freq_hz),
                cn0_dbhz=np.full(n, np.nan), ephemeris=fit_orbit(sv, orbit, float(t.min()), float(t.max())))


def stack(*parts) -> Measurements:
    """Rows of several exact_rows() dicts merged in time order (stable)."""
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "ephemeris"}
    order = np.argsort(cols["t_rx_s"], kind="stable")
    cols = {k: v[order] for k, v in cols.items()}
    return Measurements.from_columns(**cols, ephemeris=Ephemeris.concat([p["ephemeris"] for p in parts]))


# three visible windows of iov_orbit() over USER_ECEF, hours apart (the multi-pass tests' passes)
THREE_PASS_TIMES = (np.arange(100.0, 540.0, 2.0), np.arange(41620.0, 41820.0, 2.0), np.arange(47180.0, 47600.0, 2.0))
CLOCK_STEP_M = C_MPS * 1e-3   # one whole millisecond of receiver clock


def one_clock_passes(report_steps: bool, b0_m: float = 1523.4, drift_mps: float = -41.2, step_ms: int = 10):
    """THREE_PASS_TIMES' exact rows from one receiver clock (one drift, the bias running on
    between passes) that the receiver stepped forward by step_ms whole milliseconds a pass, which
    keeps the pseudoranges positive; with report_steps each pass's rows carry the adjustment it
    reports (clk_adj_ms = -step_ms k: stepped back by minus that). (rows dicts for stack(), the
    truth's (bias, drift) per pass)."""
    parts, truth = [], []
    for k, t in enumerate(THREE_PASS_TIMES):
        bias = b0_m + drift_mps * (t[0] - THREE_PASS_TIMES[0][0]) + step_ms * k * CLOCK_STEP_M
        rows = exact_rows(iov_orbit(), USER_ECEF, t, pass_id=k, bias_m=bias, drift_mps=drift_mps)
        parts.append({**rows, "clk_adj_ms": np.full(t.size, -float(step_ms * k))} if report_steps else rows)
        truth.append((bias, drift_mps))
    return parts, truth
