"""The measurement buffer: rows as a receiver's tracking loops report them (time, satellite,
pass, pseudorange, Doppler, C/N0, carrier), each tied to the ephemeris segment that covers it."""

import math

import numba
import numpy as np

from .. import status as st_codes
from ..constants import C_MPS
from ..workspace import HAS_CN0, HAS_DOPP, HAS_PR
from .ephemeris import SV_MAX, _finite, eph_find, eph_push, eph_reset, row_sv
from .models import iono_free_gains, n0_per_c_s

CN0_MAX_DBHZ = 80.0


@numba.njit(cache=True, error_model="numpy")
def buffer_reset(ws):
    """Empty the measurement buffer, the pass table, the carrier table and the ephemeris table."""
    ws.n_meas = 0
    ws.n_pass = 0
    ws.n_carrier = 0
    for p in range(ws.pass_t0_s.shape[0]):
        ws.pass_t0_s[p] = 0.0
        ws.pass_n_pr[p] = 0
        ws.pass_n_rr[p] = 0
        ws.pass_scale_pr[p] = 1.0
        ws.pass_scale_rr[p] = 1.0
        ws.pass_clock_adj_m[p] = math.nan
    return eph_reset(ws)


@numba.njit(cache=True, error_model="numpy")
def buffer_clock_adjust(ws, pass_idx, adj_m):
    """The receiver reports the clock adjustment it applied for pass pass_idx [m]: how far it has
    stepped its clock back since it started (c x its whole-millisecond steps). With it on both
    passes of a link the clock prior's bias link holds exactly instead of modulo a step. Returns 0,
    PASS_OUT_OF_RANGE or INVALID_INPUT (not finite)."""
    if pass_idx < 0 or pass_idx >= ws.pass_t0_s.shape[0]:
        return st_codes.PASS_OUT_OF_RANGE
    if not _finite(adj_m):
        return st_codes.INVALID_INPUT
    ws.pass_clock_adj_m[pass_idx] = adj_m
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def buffer_push(ws, st, t_s, sv, pass_idx, pr_m, has_pr, dopp_hz, has_dopp, cn0_dbhz, has_cn0, freq_hz):
    """Append one measurement row; returns 0 or an input-error status (row not stored). The
    C/N0, when given, must lie in [cn0_min_dbhz, CN0_MAX_DBHZ] (the tracking threshold: below it the
    tracking-noise sigmas describe nothing). The carrier must lie in the settings' band [freq_min_hz,
    freq_max_hz]: a wrong frequency scales the
    range-rate (-c / f * Doppler, formed here in double precision) and would pass as a measurement
    of something else. A segment of the row's satellite must cover its time tag (NO_EPHEMERIS);
    its carrier joins the carrier table unless held there already (CARRIER_TABLE_FULL beyond
    MAX_CARRIERS distinct frequencies; a combined pair takes an entry of its own).

    With settings.iono_free, a row of a satellite already measured at this epoch on another
    carrier (of the same pass, with the same observables, IONO_FREE_MIN_SEPARATION apart) does not
    become a row: the two become one ionosphere-free row in the first's place (_combine). Rows
    without a partner stay single-carrier rows."""
    n = ws.n_meas
    if pass_idx < 0 or pass_idx >= ws.pass_t0_s.shape[0]:
        return st_codes.PASS_OUT_OF_RANGE
    if not (has_pr or has_dopp):
        return st_codes.INVALID_INPUT
    if not (_finite(t_s) and _finite(freq_hz)):
        return st_codes.INVALID_INPUT
    if (has_pr and not _finite(pr_m)) or (has_dopp and not _finite(dopp_hz)):
        return st_codes.INVALID_INPUT
    if has_cn0 and not (_finite(cn0_dbhz) and st.cn0_min_dbhz <= cn0_dbhz <= CN0_MAX_DBHZ):
        return st_codes.INVALID_INPUT
    if not (st.freq_min_hz <= freq_hz <= st.freq_max_hz) or (has_pr and pr_m <= 0.0):
        return st_codes.INVALID_INPUT
    if sv < 0 or sv > SV_MAX:
        return st_codes.INVALID_INPUT
    if n > 0 and t_s < ws.meas_t_s[n - 1]:
        return st_codes.TIME_NOT_MONOTONIC
    # rows of one epoch are adjacent (time order): one satellite measured twice at once on one
    # carrier is a repeat (a re-sent stream), and would count its information twice (two carriers
    # of one satellite are two measurements, or with iono_free one combined row)
    partner = -1
    j = n - 1
    while j >= 0 and ws.meas_t_s[j] == t_s:
        if row_sv(ws, j) == sv:
            k = ws.meas_carrier[j]
            if ws.carrier_hz[k] == freq_hz or ws.carrier_pair_hz[k] == freq_hz:
                return st_codes.DUPLICATE_ROW
            if partner < 0 and ws.carrier_pair_hz[k] == 0.0:
                partner = j
        j -= 1
    seg = eph_find(ws, sv, t_s)
    if seg < 0:
        return st_codes.NO_EPHEMERIS
    rr_mps = -C_MPS / freq_hz * dopp_hz if has_dopp else 0.0
    u = n0_per_c_s(cn0_dbhz) if has_cn0 else 0.0
    if st.iono_free and partner >= 0:
        f = ws.meas_flags[partner]
        if (ws.meas_pass[partner] == pass_idx and (f & HAS_PR != 0) == has_pr and (f & HAS_DOPP != 0) == has_dopp
                and iono_free_separable(ws.carrier_hz[ws.meas_carrier[partner]], freq_hz)):
            return _combine(ws, partner, pr_m, rr_mps, u, has_cn0, freq_hz)
    if n >= ws.meas_t_s.shape[0]:
        return st_codes.BUFFER_FULL
    carrier = _carrier_index(ws, freq_hz, 0.0)
    if carrier < 0:
        return st_codes.CARRIER_TABLE_FULL
    if ws.pass_n_pr[pass_idx] + ws.pass_n_rr[pass_idx] == 0:
        ws.pass_t0_s[pass_idx] = t_s
    ws.meas_t_s[n] = t_s
    ws.meas_pass[n] = pass_idx
    ws.meas_seg[n] = seg
    ws.meas_pr_m[n] = pr_m if has_pr else 0.0
    ws.meas_rr_mps[n] = rr_mps
    ws.meas_n0_per_c_s[n] = u
    ws.meas_carrier[n] = carrier
    ws.meas_flags[n] = (HAS_PR if has_pr else 0) | (HAS_DOPP if has_dopp else 0) | (HAS_CN0 if has_cn0 else 0)
    if has_pr:
        ws.pass_n_pr[pass_idx] += 1
    if has_dopp:
        ws.pass_n_rr[pass_idx] += 1
    if pass_idx + 1 > ws.n_pass:
        ws.n_pass = pass_idx + 1
    ws.n_meas = n + 1
    return st_codes.CONVERGED


# Two carriers closer than this (f_b^2 / f_a^2 above 1 - IONO_FREE_MIN_SEPARATION) stay two rows:
# the combination's gains 1 / (1 - f_b^2 / f_a^2) would multiply the noise past any use
# (X1 / X5: 0.44, gains 2.26 and 1.26).
IONO_FREE_MIN_SEPARATION = 0.1


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_free_separable(f_1, f_2):
    """The two carriers are far enough apart to combine (IONO_FREE_MIN_SEPARATION)."""
    lo, hi = min(f_1, f_2), max(f_1, f_2)
    return lo * lo <= (1.0 - IONO_FREE_MIN_SEPARATION) * hi * hi


@numba.njit(cache=True, error_model="numpy")
def _combine(ws, j, pr_m, rr_mps, u, has_cn0, freq_hz):
    """Row j and a new measurement of its satellite at its epoch on another carrier become one
    ionosphere-free row in j's place: its observables the combination of the two, its carrier the
    pair's table entry (higher frequency first), its N0 / C the higher frequency's. The pair's
    N0 / C ratio joins the entry's mean (the combination's noise model, prepare). The pass
    counters are unchanged: still one row of the same observables."""
    k_j = ws.meas_carrier[j]
    f_j = ws.carrier_hz[k_j]
    u_j = np.float64(ws.meas_n0_per_c_s[j])
    j_first = f_j > freq_hz
    f_a, f_b = (f_j, freq_hz) if j_first else (freq_hz, f_j)
    carrier = _carrier_index(ws, f_a, f_b)
    if carrier < 0:
        return st_codes.CARRIER_TABLE_FULL
    g_a, g_b = iono_free_gains(f_a, f_b)
    pr_a, pr_b = (ws.meas_pr_m[j], pr_m) if j_first else (pr_m, ws.meas_pr_m[j])
    rr_a, rr_b = (ws.meas_rr_mps[j], rr_mps) if j_first else (rr_mps, ws.meas_rr_mps[j])
    u_a, u_b = (u_j, u) if j_first else (u, u_j)
    both_cn0 = has_cn0 and ws.meas_flags[j] & HAS_CN0
    flags = ws.meas_flags[j]
    if flags & HAS_PR:
        ws.meas_pr_m[j] = g_a * pr_a - g_b * pr_b
    if flags & HAS_DOPP:
        ws.meas_rr_mps[j] = g_a * rr_a - g_b * rr_b
    ws.meas_carrier[j] = carrier
    if both_cn0:
        ws.meas_n0_per_c_s[j] = u_a
        n_pairs = ws.carrier_pair_count[carrier]
        ws.carrier_pair_u_ratio[carrier] = (ws.carrier_pair_u_ratio[carrier] * n_pairs + u_b / u_a) / (n_pairs + 1.0)
        ws.carrier_pair_count[carrier] = n_pairs + 1.0
    else:
        ws.meas_n0_per_c_s[j] = 0.0
        ws.meas_flags[j] = flags & ~HAS_CN0
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def _carrier_index(ws, freq_hz, pair_hz):
    """The carrier table's entry of freq_hz (with pair_hz, the ionosphere-free pair's; 0 for a
    single carrier), added when new; -1 when the table is full."""
    for k in range(ws.n_carrier):
        if ws.carrier_hz[k] == freq_hz and ws.carrier_pair_hz[k] == pair_hz:
            return k
    k = ws.n_carrier
    if k >= ws.carrier_hz.shape[0]:
        return -1
    ws.carrier_hz[k] = freq_hz
    ws.carrier_pair_hz[k] = pair_hz
    ws.carrier_pair_u_ratio[k] = 0.0
    ws.carrier_pair_count[k] = 0.0
    ws.n_carrier = k + 1
    return k


@numba.njit(cache=True, error_model="numpy")
def buffer_push_rows(ws, st, t_s, sv, pass_idx, pr_m, dopp_hz, cn0_dbhz, freq_hz):
    """Append rows in order, NaN marking a missing observable (``buffer_push`` row by row, for a
    host that holds whole arrays); returns (-1, 0) when every row was stored, else the index of the
    first refused row and its status (the rows before it stay stored)."""
    for i in range(t_s.shape[0]):
        has_pr, has_dopp, has_cn0 = not math.isnan(pr_m[i]), not math.isnan(dopp_hz[i]), not math.isnan(cn0_dbhz[i])
        code = buffer_push(ws, st, t_s[i], sv[i], pass_idx[i], pr_m[i] if has_pr else 0.0, has_pr,
                           dopp_hz[i] if has_dopp else 0.0, has_dopp, cn0_dbhz[i] if has_cn0 else 0.0, has_cn0,
                           freq_hz[i])
        if code != 0:
            return i, code
    return -1, 0


@numba.njit(cache=True, error_model="numpy")
def eph_push_table(ws, sv, t0_s, t1_s, coef):
    """Add segments in order (arrays of a host's table: coef n x 3 x EPH_NCOEF); returns (-1, 0)
    when every segment was stored, else the index of the first refused one and its status."""
    for j in range(sv.shape[0]):
        code = eph_push(ws, sv[j], t0_s[j], t1_s[j], coef[j])
        if code != 0:
            return j, code
    return -1, 0
