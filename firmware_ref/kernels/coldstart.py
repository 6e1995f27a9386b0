"""The cold start (no prior position): candidates from the Doppler fly-by geometry, each solved,
the best kept and the ambiguity across the ground track reported; and the solve from a given
start that falls back to the cold start when its fit fails."""

import math

import numba

from .. import status as st_codes
from ..constants import WGS84_A_M, WGS84_E2
from ..workspace import HAS_DOPP, HAS_PR
from .covariance import FLAG_CHI2_FAILED
from .ephemeris import eph_state, row_sv
from .estimators import COST_REL_EPS
from .passclocks import (
    N_PR,
    PR_STRIDE,
    RR_STRIDE,
    W_PR,
    W_RR,
    WDT,
    WDTT,
    WR_PR,
    WR_RR,
    WRDT,
    WRR_PR,
    WRR_RR,
    clock_sums,
    pass_clocks,
)
from .prepare import prepare
from .robust import _clear_exclusions
from .solve import solve_from

EARTH_RADIUS_M = 6371.0e3   # mean radius, for cold-start candidates only
SCAN_LINES = 1                            # parallel scan lines along track (odd; 3 measured no better
                                          # once the scan points sit on the ellipsoid)
SCAN_LINE_RAD = 0.15 * math.pi / 180.0    # ~17 km apart on the ground (2-3 s of flight)
SCAN_HORIZON_MARGIN_RAD = 0.5 * math.pi / 180.0   # a negative mask, refraction, the ellipsoid
SCAN_STEPS = 110                          # per side, out to the satellite's horizon: steps of 0.2 deg
                                          # (~22 km) at Pulsar-0's 520 km, 0.3 deg at the FOC's 1200 km
SCAN_ROWS = 32                            # rows a scan point evaluates at least (every n-th row of the
                                          # buffer): the scan ranks points tens of km apart, which the
                                          # fly-by's Doppler curve tells apart from a few dozen rows
                                          # (measured over the 260 passes of the cold-start tests: 16,
                                          # 32, 64 and all rows all 100 % right; 55 steps per side
                                          # instead of 110 put one of the 220 on the wrong side)


@numba.njit(cache=True, error_model="numpy")
def _passes_test(ws):
    return (ws.integrity_flags & FLAG_CHI2_FAILED) == 0


@numba.njit(cache=True, error_model="numpy")
def solve_init(ws, st):
    """Solve from the given start in ws.x[0:3]. When that iteration fails (SINGULAR, DIVERGED) or
    its fit fails the chi-square test, and st.init_fallback is set, run the cold start as well and
    keep its fit when the start had none, or when the cold fit is a distinct one (farther than
    max(5 sigma_h, ambiguity_min_sep_m)) with a lower chi-square: then ws.init_rejected = 1.
    Otherwise the start's own fit is solved again and kept (a failed test on it then stands in its
    flags). Bounded: at most two solves from the start and one cold start."""
    x0, y0, z0 = ws.x[0], ws.x[1], ws.x[2]
    ws.init_rejected = 0
    ws.n_candidates = 0
    s = solve_from(ws, st)
    ws.total_iterations = ws.iterations
    # another start helps only an iteration that went wrong, not input the cold start would refuse too
    start_failed = s == st_codes.SINGULAR or s == st_codes.DIVERGED
    if not st.init_fallback or (s >= 0 and _passes_test(ws)) or (s < 0 and not start_failed):
        return s
    have_init = s >= 0
    init_chi2 = ws.chi2
    ix, iy, iz = ws.x[0], ws.x[1], ws.x[2]
    sep = max(5.0 * ws.sigma_h_m, st.ambiguity_min_sep_m)
    used = ws.iterations
    sc = solve_cold(ws, st)
    used += ws.total_iterations
    if sc >= 0 or not have_init:
        d = math.sqrt((ws.x[0] - ix) ** 2 + (ws.x[1] - iy) ** 2 + (ws.x[2] - iz) ** 2)
        if not have_init or (d > sep and ws.chi2 < init_chi2):
            ws.init_rejected = 1
            ws.total_iterations = used
            return sc
    ws.x[0], ws.x[1], ws.x[2] = x0, y0, z0
    s = solve_from(ws, st)
    ws.n_candidates = 0
    ws.total_iterations = used + ws.iterations
    return s


@numba.njit(cache=True, error_model="numpy")
def _ellipsoid_radius(sin_geocentric_lat):
    """WGS-84 radius at a geocentric latitude: a b / sqrt((b cos)^2 + (a sin)^2)."""
    b = WGS84_A_M * math.sqrt(1.0 - WGS84_E2)
    s = sin_geocentric_lat
    c2 = max(1.0 - s * s, 0.0)
    return WGS84_A_M * b / math.sqrt(b * b * c2 + WGS84_A_M * WGS84_A_M * s * s)


@numba.njit(cache=True, error_model="numpy")
def _add_candidate(ws, n, px, py, pz):
    if n < ws.cand_pos_m.shape[0]:
        ws.cand_pos_m[n, 0] = px
        ws.cand_pos_m[n, 1] = py
        ws.cand_pos_m[n, 2] = pz
        return n + 1
    return n


@numba.njit(cache=True, error_model="numpy")
def _sv_seen_before(ws, i):
    for j in range(i):
        if row_sv(ws, j) == row_sv(ws, i):
            return True
    return False


@numba.njit(cache=True, error_model="numpy")
def _longest_doppler_pass(ws, sv):
    """The pass (clock segment) in which satellite ``sv`` has the most Doppler rows: its fly-by
    geometry is read there. Passes have their own clock drift, and a short pass near the horizon
    has a flat, misleading range-rate curve; mixing passes found the wrong closest approach."""
    best_p, best_count = 0, -1
    for p in range(ws.n_pass):
        count = 0
        for j in range(ws.n_meas):
            if row_sv(ws, j) == sv and ws.meas_pass[j] == p and ws.meas_flags[j] & HAS_DOPP:
                count += 1
        if count > best_count:
            best_p, best_count = p, count
    return best_p


@numba.njit(cache=True, error_model="numpy")
def scan_chi2(ws, st, rx, ry, rz, stride):
    """chi-square at receiver position r over every stride-th row, each pass's clocks by
    init_clocks' rule (passclocks: one model pass, chi-square from the per-pass sums)."""
    pr_sums, rr_sums, h = clock_sums(ws, st, rx, ry, rz, stride)
    chi2 = ((st.height_aid_m - h) / st.height_aid_sigma_m) ** 2 if st.use_height_aid else 0.0
    for p in range(ws.n_pass):
        q, r = p * PR_STRIDE, p * RR_STRIDE
        _bias, drift, b_c, d_c = pass_clocks(ws, pr_sums, rr_sums, p)
        # chi2_rr = sum w (res_c - d_c)^2 over the centred residuals
        chi2 += rr_sums[r + WRR_RR] - 2.0 * d_c * rr_sums[r + WR_RR] + d_c * d_c * rr_sums[r + W_RR]
        if pr_sums[q + N_PR] > 0.0:
            # chi2_pr = sum w (res_c - b_c - drift dt)^2
            chi2 += (pr_sums[q + WRR_PR] + b_c * b_c * pr_sums[q + W_PR] + drift * drift * pr_sums[q + WDTT]
                     - 2.0 * b_c * pr_sums[q + WR_PR] - 2.0 * drift * pr_sums[q + WRDT]
                     + 2.0 * b_c * drift * pr_sums[q + WDT])
    return chi2


@numba.njit(cache=True, error_model="numpy")
def cold_start_candidates(ws, st):
    """Fill ws.cand_pos_m with start positions that need no prior; returns how many.

    1. Pseudoranges from 4 or more satellites: the Earth's centre (the classic GNSS start).
    2. For each satellite with Doppler (in order of appearance), the closest-approach geometry of
       a straight fly-by, read off its longest pass: the row with the smallest |range-rate| and the
       local slope of the range-rate curve there: rho_dot = v sin(a), slope = v^2 cos(a)^2 / rho,
       so closest approach comes (rho sin(a) / v) later, and the sub-satellite point then follows.
       Along the cross-track great circle through it, on the WGS-84 ellipsoid, chi-square
       (scan_chi2: clocks by init_clocks' rule, every n-th row, at least SCAN_ROWS rows) is scanned
       on each side out to the satellite's horizon (its central angle plus 0.5 deg: 23 deg at
       520 km, 34 deg at 1200 km) in SCAN_STEPS steps; the best point of each side is a candidate
       (a single pass cannot tell the two sides apart by geometry alone, and the cross-track
       distance the Doppler slope implies is too rough near an overhead pass). Works without a
       zero crossing (a < 90 deg). Bounded: 2 * SCAN_LINES * SCAN_STEPS passes over at most
       2 SCAN_ROWS rows per satellite.
    3. Nothing usable: the sub-satellite point of the first row.
    The receiver clock drift shifts the zero crossing by drift / slope (seconds for a TCXO), and
    the fly-by is not straight: candidates are starts, not fixes. Needs prepare() first (noise models).
    """
    n = 0
    n_sv_pr = 0
    for i in range(ws.n_meas):
        if ws.meas_flags[i] & HAS_PR and not _sv_seen_before(ws, i):
            n_sv_pr += 1
    if n_sv_pr >= 4:
        n = _add_candidate(ws, n, 0.0, 0.0, 0.0)
    stride = max(1, ws.n_meas // SCAN_ROWS)
    for i in range(ws.n_meas):
        if n + 2 > ws.cand_pos_m.shape[0]:
            break
        if _sv_seen_before(ws, i):
            continue
        sv = row_sv(ws, i)
        p = _longest_doppler_pass(ws, sv)
        # row of this satellite in that pass with the smallest |range-rate|
        best = -1
        best_rr = math.inf
        for j in range(i, ws.n_meas):
            if row_sv(ws, j) == sv and ws.meas_pass[j] == p and ws.meas_flags[j] & HAS_DOPP:
                rr = ws.meas_rr_mps[j]
                if abs(rr) < best_rr:
                    best_rr = abs(rr)
                    best = j
        if best < 0:
            continue
        prev, nxt = -1, -1
        for j in range(best - 1, -1, -1):
            if (row_sv(ws, j) == sv and ws.meas_pass[j] == p and ws.meas_flags[j] & HAS_DOPP
                    and ws.meas_t_s[j] < ws.meas_t_s[best]):
                prev = j
                break
        for j in range(best + 1, ws.n_meas):
            if (row_sv(ws, j) == sv and ws.meas_pass[j] == p and ws.meas_flags[j] & HAS_DOPP
                    and ws.meas_t_s[j] > ws.meas_t_s[best]):
                nxt = j
                break
        a = prev if prev >= 0 else best
        b = nxt if nxt >= 0 else best
        if a == b:
            continue
        slope = (ws.meas_rr_mps[b] - ws.meas_rr_mps[a]) / (ws.meas_t_s[b] - ws.meas_t_s[a])
        if not slope > 0.0:
            continue
        # the satellite at the row's time tag (a candidate needs no light time)
        g = ws.meas_seg[best]
        px, py, pz, vx, vy, vz = eph_state(ws.eph_poly, g, ws.eph_t0_s[g], ws.eph_t1_s[g], ws.meas_t_s[best])
        v = math.sqrt(vx * vx + vy * vy + vz * vz)
        rr = ws.meas_rr_mps[best]
        sin_a = max(-0.99, min(0.99, rr / v))
        cos_a = math.sqrt(1.0 - sin_a * sin_a)
        rho = v * v * cos_a * cos_a / slope
        dt_ca = -rho * sin_a / v   # closest approach is this much after the row
        sx = px + vx * dt_ca
        sy = py + vy * dt_ca
        sz = pz + vz * dt_ca
        rs = math.sqrt(sx * sx + sy * sy + sz * sz)
        # orbit normal (cross-track direction)
        nx, ny, nz = sy * vz - sz * vy, sz * vx - sx * vz, sx * vy - sy * vx
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn == 0.0:
            continue
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        # scan the cross-track great circle through the closest-approach sub-satellite point; the
        # lowest chi-square on each side of the ground track is a candidate
        # along-track unit vector (in the orbit plane, ahead of the satellite)
        ax_, ay_, az_ = ny * sz / rs - nz * sy / rs, nz * sx / rs - nx * sz / rs, nx * sy / rs - ny * sx / rs
        # the user sees the satellite, so it lies within the horizon's central angle of the track
        step_rad = (math.acos(min(1.0, EARTH_RADIUS_M / rs)) + SCAN_HORIZON_MARGIN_RAD) / SCAN_STEPS
        for side in (1.0, -1.0):
            best_chi2 = math.inf
            best_x, best_y, best_z = 0.0, 0.0, 0.0
            for line in range(SCAN_LINES):
                # parallel lines a few seconds of flight apart: the closest-approach time read off
                # the Doppler is off by drift / slope, and a wrong line can miss the true minimum
                phi = (line - (SCAN_LINES - 1) // 2) * SCAN_LINE_RAD
                cx = math.cos(phi) * sx / rs + math.sin(phi) * ax_
                cy = math.cos(phi) * sy / rs + math.sin(phi) * ay_
                cz = math.cos(phi) * sz / rs + math.sin(phi) * az_
                for j in range(SCAN_STEPS):
                    theta = side * (j + 0.5) * step_rad
                    dx_ = math.cos(theta) * cx + math.sin(theta) * nx
                    dy_ = math.cos(theta) * cy + math.sin(theta) * ny
                    dz_ = math.cos(theta) * cz + math.sin(theta) * nz
                    # on the ellipsoid, not a sphere: 20 km of radius between equator and pole
                    # would otherwise outweigh the cross-track signal being scanned for
                    r_e = _ellipsoid_radius(dz_)
                    px_, py_, pz_ = r_e * dx_, r_e * dy_, r_e * dz_
                    chi2 = scan_chi2(ws, st, px_, py_, pz_, stride)
                    if chi2 < best_chi2:
                        best_chi2 = chi2
                        best_x, best_y, best_z = px_, py_, pz_
            n = _add_candidate(ws, n, best_x, best_y, best_z)
    if n == 0 and ws.n_meas > 0:
        g = ws.meas_seg[0]
        sx, sy, sz, _vx, _vy, _vz = eph_state(ws.eph_poly, g, ws.eph_t0_s[g], ws.eph_t1_s[g], ws.meas_t_s[0])
        rs = math.sqrt(sx * sx + sy * sy + sz * sz)
        n = _add_candidate(ws, n, EARTH_RADIUS_M * sx / rs, EARTH_RADIUS_M * sy / rs,
                           EARTH_RADIUS_M * sz / rs)
    return n


@numba.njit(cache=True, error_model="numpy")
def solve_cold(ws, st):
    """Solve without a prior: every cold-start candidate is solved, and the one with the lowest
    chi-square among those that converged (else among those with an estimate) is solved again so
    the workspace holds its full result. Iterations over all candidates are in
    ws.total_iterations; bounded by (MAX_CANDIDATES + 1) * max_iter."""
    _clear_exclusions(ws)
    s = prepare(ws, st)
    if s != st_codes.CONVERGED:
        ws.status = s
        ws.iterations = 0
        ws.total_iterations = 0
        ws.n_candidates = 0
        return s
    nc = cold_start_candidates(ws, st)
    ws.n_candidates = nc
    total = 0
    best = -1
    first_fail = st_codes.SINGULAR
    for c in range(nc):
        ws.x[0] = ws.cand_pos_m[c, 0]
        ws.x[1] = ws.cand_pos_m[c, 1]
        ws.x[2] = ws.cand_pos_m[c, 2]
        s = solve_from(ws, st)
        total += ws.iterations
        ws.cand_status[c] = s
        ws.cand_chi2[c] = ws.chi2 if s >= 0 else math.inf
        for a in range(3):
            ws.cand_final_pos_m[c, a] = ws.x[a]
        if s < 0:
            if c == 0:
                first_fail = s
            continue
        if best < 0:
            best = c
        elif ws.cand_status[c] < ws.cand_status[best] or (
                ws.cand_status[c] == ws.cand_status[best] and ws.cand_chi2[c] < ws.cand_chi2[best]):
            best = c
    if best < 0:
        ws.status = first_fail
        ws.total_iterations = total
        return first_fail
    if best != nc - 1 and _same_fit(ws, st, best, nc - 1):
        best = nc - 1
    if best == nc - 1:
        # the last candidate solved is the best: the workspace holds its full result already
        s = ws.cand_status[best]
        ws.total_iterations = total
    else:
        ws.x[0] = ws.cand_pos_m[best, 0]
        ws.x[1] = ws.cand_pos_m[best, 1]
        ws.x[2] = ws.cand_pos_m[best, 2]
        s = solve_from(ws, st)
        ws.total_iterations = total + ws.iterations
    if s == st_codes.CONVERGED:
        s = _ambiguity(ws, st, best, nc)
        ws.status = s
    return s


@numba.njit(cache=True, error_model="numpy")
def _same_fit(ws, st, c, d):
    """Candidates c and d converged to one optimum, told apart only by rounding: the same status,
    fixes within step_tol_m and chi-squares within COST_REL_EPS of each other. The last one solved
    then stands for the best, whose solve would be repeated only to be held in the workspace
    (measured: two mirror candidates of a three-pass solve 1e-8 m and 3e-10 of chi-square apart,
    the best chosen by that rounding and solved again, 6 iterations of 15)."""
    if ws.cand_status[c] != ws.cand_status[d]:
        return False
    dist2 = 0.0
    for a in range(3):
        e = ws.cand_final_pos_m[c, a] - ws.cand_final_pos_m[d, a]
        dist2 += e * e
    chi2_c, chi2_d = ws.cand_chi2[c], ws.cand_chi2[d]
    return dist2 <= st.step_tol_m * st.step_tol_m and abs(chi2_c - chi2_d) <= COST_REL_EPS * max(chi2_c, chi2_d)


@numba.njit(cache=True, error_model="numpy")
def _ambiguity(ws, st, best, nc):
    """AMBIGUOUS when a candidate converged to a distinct fit (farther than max(5 sigma_h, the
    minimum separation)) whose chi-square is within ambiguity_dchi2 of the best's; that fit is
    kept in ws.alt_pos_m / ws.alt_chi2 (alt_chi2 = inf when there is none)."""
    sep = max(5.0 * ws.sigma_h_m, st.ambiguity_min_sep_m)
    alt = -1
    for c in range(nc):
        if c == best or ws.cand_status[c] < 0:
            continue
        d = 0.0
        for a in range(3):
            d += (ws.cand_final_pos_m[c, a] - ws.x[a]) ** 2
        if math.sqrt(d) > sep and (alt < 0 or ws.cand_chi2[c] < ws.cand_chi2[alt]):
            alt = c
    ws.alt_chi2 = math.inf
    if alt < 0:
        return st_codes.CONVERGED
    ws.alt_chi2 = ws.cand_chi2[alt]
    for a in range(3):
        ws.alt_pos_m[a] = ws.cand_final_pos_m[alt, a]
    if ws.cand_chi2[alt] - ws.chi2 < st.ambiguity_dchi2:
        return st_codes.AMBIGUOUS
    return st_codes.CONVERGED
