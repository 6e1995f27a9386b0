"""Ephemeris segments on the host side: the table a receiver holds, fitted from whatever gives the
orbit, with the fit error stated.

A segment is one satellite over [t0, t1] (at most EPH_MAX_SPAN_S): per ECEF axis the Chebyshev
coefficients of degree EPH_DEGREE of its position in the ECEF frame of each instant (the kernel,
``kernels/ephemeris.py``, evaluates position and velocity together). Fits are weighted least
squares on position (1 mm) and velocity (0.1 mm/s) samples, so both meet their targets:

- ``fit_function(sv, state_fn, t_start, t_end)``: from an orbit (a callable t -> ECEF position,
  velocity), sampled at Chebyshev nodes; a longer span is cut into equal segments.
- ``fit_rows(meas, receiver_ecef)``: from the per-row satellite states of a log v1 file. Those are
  states at each row's transmit time, which the log does not give: t_tx = t_rx - tau with tau the
  light time from ``receiver_ecef`` to the row's own state (exact when the receiver position is;
  1 km of error there moves t_tx by 3.3 us, ~25 mm along track), so the API refits from its fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import chebyshev as cheb

from .constants import C_MPS, OMEGA_E_RADPS, WGS84_A_M
from .kernels.ephemeris import power_series as kernel_power_series
from .sizes import EPH_DEGREE, EPH_MAX_SPAN_S, EPH_NCOEF

FIT_SIGMA_POS_M = 1e-3       # weights of the least-squares fit: the targets of the fit error
FIT_SIGMA_VEL_MPS = 1e-4
NODES_PER_COEF = 4           # samples per coefficient when fitting a function
ROW_FIT_RADIUS_M = 4.5e7     # row fits: the degree a span needs, for an orbit up to this radius...
ROW_FIT_RATE_RADPS = 1.2e-3  # ...and this angular rate (a 300 km LEO): the series' truncation term
ROW_FIT_TRUNCATION_M = 1e-5  # r (rate span / 2)^(d + 1) / (d + 1)! stays below this
ROW_FIT_MAX_ERROR_M = 10.0   # a log whose states miss their own fitted orbit by more is refused
ROW_SPEED_RATIO = (0.5, 2.0)  # the states' own motion over their time tags against their velocities
CHECK_POINTS = 401           # where the fit error of a function fit is measured, per segment


class EphemerisError(ValueError):
    """An orbit source that cannot be fitted (the message says which satellite and why)."""


@dataclass
class Ephemeris:
    """A table of segments, as the workspace holds it: ``sv`` (n,), ``t0_s``, ``t1_s`` (n,),
    ``coef`` (n, 3, EPH_NCOEF). ``fit_pos_m`` / ``fit_vel_mps`` are each segment's largest fit
    error against its source (NaN where the source cannot tell)."""

    sv: np.ndarray
    t0_s: np.ndarray
    t1_s: np.ndarray
    coef: np.ndarray
    fit_pos_m: np.ndarray = field(default=None)
    fit_vel_mps: np.ndarray = field(default=None)

    def __post_init__(self):
        n = len(self.sv)
        self.sv = np.asarray(self.sv, np.int64).reshape(n)
        self.t0_s = np.asarray(self.t0_s, float).reshape(n)
        self.t1_s = np.asarray(self.t1_s, float).reshape(n)
        self.coef = np.asarray(self.coef, float).reshape(n, 3, EPH_NCOEF)
        nan = np.full(n, np.nan)
        self.fit_pos_m = nan.copy() if self.fit_pos_m is None else np.asarray(self.fit_pos_m, float)
        self.fit_vel_mps = nan.copy() if self.fit_vel_mps is None else np.asarray(self.fit_vel_mps, float)

    def __len__(self) -> int:
        return int(self.sv.shape[0])

    @classmethod
    def empty(cls) -> Ephemeris:
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros((0, 3, EPH_NCOEF)))

    @classmethod
    def concat(cls, tables) -> Ephemeris:
        tables = [t for t in tables if len(t)]
        if not tables:
            return cls.empty()
        cat = {k: np.concatenate([getattr(t, k) for t in tables])
               for k in ("sv", "t0_s", "t1_s", "coef", "fit_pos_m", "fit_vel_mps")}
        order = np.lexsort((cat["t0_s"], cat["sv"]))
        return cls(**{k: v[order] for k, v in cat.items()})

    def covering(self, sv, t) -> Ephemeris:
        """The segments that cover at least one of the rows (sv[i], t[i]), in table order: what a
        subset of a session's rows needs (a day of passes has more segments than a workspace
        holds)."""
        sv, t = np.asarray(sv), np.asarray(t, float)
        keep = np.array([np.any((sv == s) & (t >= a) & (t <= b))
                         for s, a, b in zip(self.sv, self.t0_s, self.t1_s)], dtype=bool)
        return Ephemeris(self.sv[keep], self.t0_s[keep], self.t1_s[keep], self.coef[keep],
                         self.fit_pos_m[keep], self.fit_vel_mps[keep])

    def segment_of(self, sv: int, t: float) -> int:
        """Index of the segment of ``sv`` covering t, or -1 (the kernel's rule)."""
        hit = np.flatnonzero((self.sv == sv) & (self.t0_s <= t) & (t <= self.t1_s))
        return int(hit[0]) if hit.size else -1

    def state(self, sv: int, t) -> tuple[np.ndarray, np.ndarray]:
        """ECEF position [m] and velocity [m/s] of ``sv`` at times t (each inside a segment)."""
        t = np.atleast_1d(np.asarray(t, float))
        pos, vel = np.empty((t.size, 3)), np.empty((t.size, 3))
        for i, ti in enumerate(t):
            j = self.segment_of(sv, ti)
            if j < 0:
                raise EphemerisError(f"sv {sv}: no segment covers t = {ti!r} s")
            pos[i], vel[i] = _evaluate(self.coef[j], self.t0_s[j], self.t1_s[j], np.array([ti]))
        return pos, vel

    def power_series(self) -> np.ndarray:
        """The table's series as the workspace keeps them after eph_push (ws.eph_poly): (n, 3,
        EPH_NCOEF) coefficients of u^0 .. u^EPH_DEGREE, for a host calling the kernels' evaluation
        (eph_state, models.predict) on this table directly."""
        out = np.zeros_like(self.coef)
        for j in range(len(self)):
            c = np.ascontiguousarray(self.coef[j])
            for a in range(3):
                kernel_power_series(c, a, out[j, a])
        return out

    def summary(self) -> str:
        """One line: segments, satellites and the largest fit errors."""
        if not len(self):
            return "ephemeris: no segment"
        ep, ev = np.nanmax(self.fit_pos_m, initial=np.nan), np.nanmax(self.fit_vel_mps, initial=np.nan)
        fit = ("fit error not known" if math.isnan(ep)
               else f"largest fit error {ep * 1e3:.3g} mm, {ev * 1e3:.3g} mm/s")
        n, n_sv = len(self), len(set(self.sv.tolist()))
        return (f"ephemeris: {n} segment{'s' if n != 1 else ''} of {n_sv} satellite{'s' if n_sv != 1 else ''} "
                f"(Chebyshev degree {EPH_DEGREE}, at most {EPH_MAX_SPAN_S:g} s each); {fit}")


def _evaluate(coef3, t0, t1, t):
    """Position and velocity of one segment at times t (numpy; the kernel's arithmetic differs only
    in order)."""
    half = 0.5 * (t1 - t0)
    u = (t - 0.5 * (t0 + t1)) / half
    pos = np.stack([cheb.chebval(u, coef3[a]) for a in range(3)], axis=-1)
    vel = np.stack([cheb.chebval(u, cheb.chebder(coef3[a])) / half for a in range(3)], axis=-1)
    return pos, vel


def _design(u, half, degree):
    """Least-squares rows for position and velocity samples at normalised times u."""
    eye = np.eye(degree + 1)
    value = cheb.chebvander(u, degree)
    deriv = np.stack([cheb.chebval(u, cheb.chebder(eye[k])) for k in range(degree + 1)], axis=1) / half
    return np.vstack([value / FIT_SIGMA_POS_M, deriv / FIT_SIGMA_VEL_MPS])


def _fit(t, pos, vel, t0, t1, degree=EPH_DEGREE):
    """Coefficients (3, EPH_NCOEF) of the weighted fit of samples (t, pos, vel) over [t0, t1]."""
    half = 0.5 * (t1 - t0)
    u = (t - 0.5 * (t0 + t1)) / half
    a = _design(u, half, degree)
    coef = np.zeros((3, EPH_NCOEF))
    for axis in range(3):
        b = np.concatenate([pos[:, axis] / FIT_SIGMA_POS_M, vel[:, axis] / FIT_SIGMA_VEL_MPS])
        coef[axis, :degree + 1] = np.linalg.lstsq(a, b, rcond=None)[0]
    return coef


def _max_error(coef, t0, t1, t, pos, vel):
    p, v = _evaluate(coef, t0, t1, t)
    return float(np.max(np.abs(p - pos))), float(np.max(np.abs(v - vel)))


def _nodes(t0: float, t1: float) -> np.ndarray:
    """NODES_PER_COEF x EPH_NCOEF Chebyshev nodes (first kind) of [t0, t1]: where a series is sampled
    to be fitted."""
    n = NODES_PER_COEF * EPH_NCOEF
    return 0.5 * (t0 + t1) + 0.5 * (t1 - t0) * np.cos(np.pi * (np.arange(n) + 0.5) / n)


def fit_function(sv: int, state_fn, t_start: float, t_end: float) -> Ephemeris:
    """Segments of ``sv`` over [t_start, t_end] from ``state_fn(t) -> (pos (n, 3), vel (n, 3))``
    (ECEF, frame of t): equal segments of at most EPH_MAX_SPAN_S, each fitted at Chebyshev nodes
    and checked at CHECK_POINTS points (the fit error it reports)."""
    if not (math.isfinite(t_start) and math.isfinite(t_end) and t_end > t_start):
        raise EphemerisError(f"sv {sv}: empty or non-finite span [{t_start!r}, {t_end!r}] s")
    n_seg = max(1, math.ceil((t_end - t_start) / EPH_MAX_SPAN_S - 1e-9))
    edges = np.linspace(t_start, t_end, n_seg + 1)
    rows = []
    for t0, t1 in zip(edges[:-1], edges[1:]):
        t = _nodes(t0, t1)
        pos, vel = state_fn(t)
        coef = _fit(t, np.asarray(pos, float), np.asarray(vel, float), t0, t1)
        tc = np.linspace(t0, t1, CHECK_POINTS)
        pc, vc = state_fn(tc)
        ep, ev = _max_error(coef, t0, t1, tc, np.asarray(pc, float), np.asarray(vc, float))
        rows.append((sv, t0, t1, coef, ep, ev))
    return _table(rows)


def refit_segment(eph: Ephemeris, j: int, t0: float, t1: float) -> np.ndarray:
    """Segment j's series re-expanded over [t0, t1] (a transport's rounded bounds, nanoseconds
    off the fitted ones): fitted to its own values at Chebyshev nodes of the new span, so the
    satellite it describes is unchanged to the fit's precision (~1e-9 m)."""
    t = _nodes(t0, t1)
    pos, vel = _evaluate(eph.coef[j], eph.t0_s[j], eph.t1_s[j], t)
    return _fit(t, pos, vel, t0, t1)


def _table(rows) -> Ephemeris:
    if not rows:
        return Ephemeris.empty()
    sv, t0, t1, coef, ep, ev = zip(*rows)
    return Ephemeris(np.array(sv), np.array(t0), np.array(t1), np.array(coef), np.array(ep), np.array(ev))


def light_time_s(sat_pos_m, receiver_ecef) -> np.ndarray:
    """Light time from satellite states (ECEF frame of their transmit time) to a static receiver:
    tau = |R(omega tau) s - r| / c, iterated (the rotation is the only dependence on tau)."""
    s = np.asarray(sat_pos_m, float).reshape(-1, 3)
    r = np.asarray(receiver_ecef, float)
    tau = np.linalg.norm(s - r, axis=1) / C_MPS
    for _ in range(3):
        th = OMEGA_E_RADPS * tau
        c, sn = np.cos(th), np.sin(th)
        rot = np.column_stack([s[:, 0] * c + s[:, 1] * sn, s[:, 1] * c - s[:, 0] * sn, s[:, 2]])
        tau = np.linalg.norm(rot - r, axis=1) / C_MPS
    return tau


def rough_light_time_s(meas) -> np.ndarray:
    """A light time with no receiver position: the pseudorange over c where there is one (off by
    the receiver clock, up to ~1 ms), else the satellite's height over c (the shortest it can be)."""
    pos = np.asarray(meas.sat_pos_m, float)
    tau = (np.linalg.norm(pos, axis=1) - WGS84_A_M) / C_MPS
    pr = np.asarray(meas.pr_m, float)
    usable = np.isfinite(pr) & (pr > 0.0) & (pr < 0.1 * C_MPS)
    tau[usable] = pr[usable] / C_MPS
    return tau


def _check_motion(sv: int, t, pos, vel) -> None:
    """The states must move as fast as their velocities say over their time tags: a log whose
    tags are in another unit (a real Iridium log's are minutes written as seconds: its satellites
    move 60 times their speed) cannot be placed on an orbit, and its Doppler timing is wrong too."""
    span = float(t[-1] - t[0])
    if len(t) < 2 or span <= 0.0:
        return
    moved = float(np.linalg.norm(pos[-1] - pos[0])) / span
    speed = float(np.mean(np.linalg.norm(vel, axis=1)))
    # over a long span the chord is shorter than the arc: compare only where it is nearly straight
    if speed > 0.0 and span * speed < 0.2 * float(np.linalg.norm(pos[0])):
        ratio = moved / speed
        if not ROW_SPEED_RATIO[0] <= ratio <= ROW_SPEED_RATIO[1]:
            raise EphemerisError(f"sv {sv}: its satellite states move {ratio:.3g} times as fast as their own "
                                 f"velocities over the rows' time tags ({moved:.4g} m/s against {speed:.4g} m/s "
                                 f"over {span:.4g} s): are t_rx_s in seconds?")


def row_fit_degree(span_s: float, n_times: int) -> int:
    """The degree a log's rows get: the lowest whose truncation term for a LEO orbit stays under
    ROW_FIT_TRUNCATION_M over the span (a high degree through a few states a few seconds apart
    follows their rounding and makes up the rest: a real Iridium log's 4 rows over 7 s, fitted at
    degree 7, gave a series faster than 20 km/s), and no more than the 2 n - 1 that n sample times
    (position and velocity) determine."""
    x = ROW_FIT_RATE_RADPS * max(span_s, 0.0) / 2.0
    degree = 1
    while (degree < EPH_DEGREE
           and ROW_FIT_RADIUS_M * x ** (degree + 1) / math.factorial(degree + 1) > ROW_FIT_TRUNCATION_M):
        degree += 1
    return max(1, min(degree, 2 * n_times - 1))


def fit_rows(meas, receiver_ecef=None) -> Ephemeris:
    """Segments from the per-row satellite states of ``meas`` (a log v1 file's rows), placed at
    t_tx = t_rx - tau (``light_time_s`` from ``receiver_ecef``, or ``rough_light_time_s``).

    Per satellite, rows are cut into segments of at most EPH_MAX_SPAN_S (from the first transmit
    time to the last receive time, which the segment must cover); consecutive segments touch. A
    segment of few rows gets the degree its samples determine (2 n - 1 for n rows); the fit error
    is measured at the rows themselves."""
    t_rx = np.asarray(meas.t_rx_s, float)
    sv = np.asarray(meas.sv, np.int64)
    pos = np.asarray(meas.sat_pos_m, float).reshape(-1, 3)
    vel = np.asarray(meas.sat_vel_mps, float).reshape(-1, 3)
    tau = rough_light_time_s(meas) if receiver_ecef is None else light_time_s(pos, receiver_ecef)
    t_tx = t_rx - tau
    rows = []
    for s in np.unique(sv):
        idx = np.flatnonzero(sv == s)
        idx = idx[np.argsort(t_tx[idx], kind="stable")]
        start = 0
        prev_end = -math.inf
        while start < idx.size:
            t0 = max(t_tx[idx[start]], prev_end)
            stop = start + 1
            while stop < idx.size and t_rx[idx[stop]] - t0 <= EPH_MAX_SPAN_S:
                stop += 1
            part = idx[start:stop]
            t1 = max(float(t_rx[part].max()), t0 + 1e-3)
            _check_motion(int(s), t_tx[part], pos[part], vel[part])
            degree = row_fit_degree(t1 - t0, len(np.unique(t_tx[part])))
            coef = _fit(t_tx[part], pos[part], vel[part], t0, t1, degree)
            ep, ev = _max_error(coef, t0, t1, t_tx[part], pos[part], vel[part])
            if ep > ROW_FIT_MAX_ERROR_M:
                raise EphemerisError(f"sv {int(s)}: its satellite states do not lie on one smooth orbit over "
                                     f"[{t0:.6g}, {t1:.6g}] s: {ep:.3g} m from the best degree-{degree} fit")
            rows.append((int(s), t0, t1, coef, ep, ev))
            prev_end, start = t1, stop
    return _table(rows)
