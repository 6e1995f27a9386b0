"""Settings check and the preparation every solve starts with: sigmas per row, the pass table's
pinned flags, the active state size and the observation counts."""

import math

import numba
import numpy as np

from .. import status as st_codes
from ..settings import BOUNDS, SHORT_PASS_PIN_DRIFT, SOLVER_GN, WEIGHT_CN0
from ..workspace import EXCL_PR, EXCL_RR, HAS_CN0, HAS_DOPP, HAS_PR, UNPAIRED
from .ephemeris import row_sv
from .ionosphere import FREQ_L1_HZ, iono_estimated
from .models import chip_rate_for, dll_variance_coefficients, fll_variance_coefficients, iono_free_gains

PASS_MIN_EXTRA_OBS = 3      # a pass must carry this many observations beyond its own clock unknowns:
                            # as many as the position has, so that it says something about the position
                            # and cannot fit itself exactly (one row in a pass of its own fits exactly
                            # whatever the position, and freed the rest to move 433 km in a test); and
                            # a one-satellite pass must span settings.pass_min_span_s


@numba.njit(cache=True, error_model="numpy")
def _in(v, bounds):
    """low <= v <= high (False for NaN)."""
    return bounds[0] <= v <= bounds[1]


@numba.njit(cache=True, error_model="numpy")
def settings_check(st, max_iter_slots):
    """Every field of the settings record inside settings.RANGES (read from settings.BOUNDS, so
    the ranges are written once; a test sets each field out of range in turn), and the ordered
    pairs in order. A record built by hand or received over CAN gets the same check."""
    b = BOUNDS
    ok = (_in(st.solver, b.solver) and _in(st.max_iter, b.max_iter) and st.max_iter <= max_iter_slots
          and _in(st.use_tropo, b.use_tropo) and _in(st.weight_mode, b.weight_mode)
          and _in(st.step_tol_m, b.step_tol_m) and _in(st.sigma_pr_m, b.sigma_pr_m)
          and _in(st.sigma_rr_mps, b.sigma_rr_mps) and _in(st.lm_mu_init, b.lm_mu_init)
          and _in(st.lm_mu_max, b.lm_mu_max) and _in(st.pivot_rel_tol, b.pivot_rel_tol)
          and _in(st.max_radius_m, b.max_radius_m) and _in(st.dll_bw_hz, b.dll_bw_hz)
          and _in(st.dll_spacing_chip, b.dll_spacing_chip) and _in(st.t_coh_s, b.t_coh_s)
          and _in(st.fll_bw_hz, b.fll_bw_hz) and _in(st.ambiguity_dchi2, b.ambiguity_dchi2)
          and _in(st.ambiguity_min_sep_m, b.ambiguity_min_sep_m) and _in(st.fde, b.fde)
          and _in(st.fde_k, b.fde_k) and _in(st.fde_max_rounds, b.fde_max_rounds)
          and _in(st.fde_max_fraction, b.fde_max_fraction) and _in(st.reweight, b.reweight)
          and _in(st.reweight_ratio, b.reweight_ratio) and _in(st.use_height_aid, b.use_height_aid)
          and _in(st.height_aid_m, b.height_aid_m) and _in(st.height_aid_sigma_m, b.height_aid_sigma_m)
          and _in(st.freq_min_hz, b.freq_min_hz) and _in(st.freq_max_hz, b.freq_max_hz)
          and _in(st.pass_min_span_s, b.pass_min_span_s) and _in(st.short_pass, b.short_pass)
          and _in(st.height_min_m, b.height_min_m) and _in(st.height_max_m, b.height_max_m)
          and _in(st.init_fallback, b.init_fallback) and _in(st.clock_prior, b.clock_prior)
          and _in(st.clock_q_white_m2ps, b.clock_q_white_m2ps) and _in(st.clock_q_rw_m2ps3, b.clock_q_rw_m2ps3)
          and _in(st.clock_step_m, b.clock_step_m) and _in(st.iono_model, b.iono_model)
          and _in(st.iono_alpha0, b.iono_alpha0) and _in(st.iono_alpha1, b.iono_alpha1)
          and _in(st.iono_alpha2, b.iono_alpha2) and _in(st.iono_alpha3, b.iono_alpha3)
          and _in(st.iono_beta0, b.iono_beta0) and _in(st.iono_beta1, b.iono_beta1)
          and _in(st.iono_beta2, b.iono_beta2) and _in(st.iono_beta3, b.iono_beta3)
          and _in(st.iono_tod0_s, b.iono_tod0_s) and _in(st.iono_free, b.iono_free)
          and _in(st.iono_estimate, b.iono_estimate) and _in(st.iono_scale_sigma, b.iono_scale_sigma)
          and _in(st.consider_tropo_rel, b.consider_tropo_rel) and _in(st.consider_iono_rel, b.consider_iono_rel)
          and _in(st.consider_clock, b.consider_clock) and _in(st.consider_eph_m, b.consider_eph_m)
          and _in(st.consider_iono_shape_rel, b.consider_iono_shape_rel)
          and _in(st.consider_iono_shape_tc_s, b.consider_iono_shape_tc_s) and _in(st.cn0_min_dbhz, b.cn0_min_dbhz)
          and _in(st.clock_process, b.clock_process)
          and st.freq_min_hz < st.freq_max_hz and st.height_min_m < st.height_max_m
          and not (st.clock_prior and st.solver == SOLVER_GN)
          and not (st.clock_process and (st.solver == SOLVER_GN or st.consider_clock)))
    return st_codes.CONVERGED if ok else st_codes.INVALID_SETTINGS


@numba.njit(cache=True, error_model="numpy")
def prepare(ws, st):
    """The carriers' tracking-noise models, the pass table's pinned flags, the active state size; checks counts: too
    few observations for the unknowns, and the pass rule (PASS_UNDETERMINED, or with short_pass = 1
    the pass's drift pinned; see PASS_MIN_EXTRA_OBS)."""
    s = settings_check(st, ws.iter_cost.shape[0])
    if s != st_codes.CONVERGED:
        return s
    pairs = False
    for k in range(ws.n_carrier):
        _carrier_model(ws, st, k)
        pairs = pairs or ws.carrier_pair_hz[k] > 0.0
    if pairs and st.iono_free:
        _leave_out_unpaired(ws)
    n_obs = 0
    for i in range(ws.n_meas):
        flags = ws.meas_flags[i]
        if flags & HAS_PR and not flags & EXCL_PR:
            n_obs += 1
        if flags & HAS_DOPP and not flags & EXCL_RR:
            n_obs += 1
    estimate = iono_estimated(st)
    ws.n_state = 3 + (3 if estimate else 2) * ws.n_pass
    n_unknown = 3
    undetermined = False
    for p in range(ws.n_pass):
        n_p = ws.pass_n_pr[p] + ws.pass_n_rr[p]
        ws.pass_bias_pinned[p] = 1 if ws.pass_n_pr[p] == 0 else 0
        ws.pass_drift_pinned[p] = 1 if n_p == 0 else 0
        # int(): the flags are uint8, and numpy's promotion would carry that type into the counts
        # (NUMBA_DISABLE_JIT then overflowed at 256 observations)
        clock_unknowns = 2 - int(ws.pass_bias_pinned[p]) - int(ws.pass_drift_pinned[p])
        if n_p > 0 and (n_p < clock_unknowns + PASS_MIN_EXTRA_OBS
                        or _single_satellite_span(ws, p) < st.pass_min_span_s):
            if st.short_pass == SHORT_PASS_PIN_DRIFT:
                ws.pass_drift_pinned[p] = 1
                clock_unknowns -= 1
            else:
                undetermined = True
        n_unknown += clock_unknowns
    n_obs += 1 if st.use_height_aid else 0
    n_obs += 2 * clock_prior_links(ws, st)
    if estimate:
        # one scale per pass and its prior, one pseudo-observation: the degrees of freedom stay
        n_unknown += ws.n_pass
        n_obs += ws.n_pass
    ws.dof = n_obs - n_unknown
    if ws.n_meas == 0 or n_obs < n_unknown:
        return st_codes.TOO_FEW_MEASUREMENTS
    if undetermined:
        return st_codes.PASS_UNDETERMINED
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def _leave_out_unpaired(ws):
    """Single-carrier rows of an ephemeris segment (a satellite) that also has ionosphere-free rows
    lose their observables (flag UNPAIRED; pass counters adjusted): their partner never came (a
    lost frame, the other signal below its threshold), and the whole slant delay they carry, or
    the broadcast model's half of it, would bias a fix whose other rows have none (measured through
    the bus with every fault on, 5 % of the groups lost: median 20 m kept against 6.1 m left out),
    as RTKLIB leaves out a satellite without both signals. Satellites without any pair keep their
    rows. Idempotent."""
    for g in range(ws.n_seg):
        paired = False
        for i in range(ws.n_meas):
            if ws.meas_seg[i] == g and ws.carrier_pair_hz[ws.meas_carrier[i]] > 0.0:
                paired = True
                break
        if not paired:
            continue
        for i in range(ws.n_meas):
            f = ws.meas_flags[i]
            if ws.meas_seg[i] == g and ws.carrier_pair_hz[ws.meas_carrier[i]] == 0.0 and f & (HAS_PR | HAS_DOPP):
                p = ws.meas_pass[i]
                if f & HAS_PR:
                    ws.pass_n_pr[p] -= 1
                if f & HAS_DOPP:
                    ws.pass_n_rr[p] -= 1
                ws.meas_flags[i] = (f & ~(HAS_PR | HAS_DOPP | EXCL_PR | EXCL_RR) & 0xFF) | UNPAIRED


@numba.njit(cache=True, error_model="numpy")
def _carrier_model(ws, st, k):
    """Carrier k's tracking-noise polynomials and ionosphere scale. An ionosphere-free pair's
    (f_a, f_b: buffer._combine) variance is g_a^2 V_a(u) + g_b^2 V_b(kappa u), kappa the pair's
    mean N0 / C ratio (carrier_pair_u_ratio): a polynomial of the same form in the row's u, so the
    row loop treats it as one carrier. Its ionosphere scale is 0: the combination has none to
    first order."""
    f = ws.carrier_hz[k]
    f_b = ws.carrier_pair_hz[k]
    pr_lin, pr_quad = dll_variance_coefficients(chip_rate_for(f), st.dll_bw_hz, st.dll_spacing_chip, st.t_coh_s)
    rr_lin, rr_quad = fll_variance_coefficients(f, st.fll_bw_hz, st.t_coh_s)
    if f_b > 0.0:
        g_a, g_b = iono_free_gains(f, f_b)
        kappa = ws.carrier_pair_u_ratio[k] if ws.carrier_pair_count[k] > 0.0 else 1.0
        b_lin, b_quad = dll_variance_coefficients(chip_rate_for(f_b), st.dll_bw_hz, st.dll_spacing_chip, st.t_coh_s)
        pr_lin, pr_quad = _pair_polynomial(g_a, g_b, kappa, pr_lin, pr_quad, b_lin, b_quad)
        b_lin, b_quad = fll_variance_coefficients(f_b, st.fll_bw_hz, st.t_coh_s)
        rr_lin, rr_quad = _pair_polynomial(g_a, g_b, kappa, rr_lin, rr_quad, b_lin, b_quad)
        ws.carrier_iono_scale[k] = 0.0
        ws.carrier_var_gain[k] = g_a * g_a + g_b * g_b
    else:
        ws.carrier_iono_scale[k] = (FREQ_L1_HZ / f) ** 2
        ws.carrier_var_gain[k] = 1.0
    ws.carrier_pr_lin_m2hz[k] = pr_lin
    ws.carrier_pr_quad_hz[k] = pr_quad
    ws.carrier_rr_lin_m2ps2hz[k] = rr_lin
    ws.carrier_rr_quad_hz[k] = rr_quad


@numba.njit(cache=True, error_model="numpy")
def _pair_polynomial(g_a, g_b, kappa, a_lin, a_quad, b_lin, b_quad):
    """(lin, quad) of g_a^2 a_lin u (1 + a_quad u) + g_b^2 b_lin kappa u (1 + b_quad kappa u)."""
    lin = g_a * g_a * a_lin + g_b * g_b * b_lin * kappa
    quad = (g_a * g_a * a_lin * a_quad + g_b * g_b * b_lin * b_quad * kappa * kappa) / lin
    return lin, quad


@numba.njit(cache=True, error_model="numpy", inline="always")
def _row_variance(ws, st, i, pass_scale, lin, quad, sigma):
    """Row i's variance of one observable: its carrier's tracking noise at its C/N0, lin u
    (1 + quad u) with u = N0 / C (weight_mode WEIGHT_CN0, when the row has a C/N0) or the fixed
    sigma squared (times the carrier's variance gain: an ionosphere-free pair's g_a^2 + g_b^2),
    times its pass's scale squared."""
    s = pass_scale[ws.meas_pass[i]]
    if st.weight_mode == WEIGHT_CN0 and ws.meas_flags[i] & HAS_CN0:
        k = ws.meas_carrier[i]
        u = np.float64(ws.meas_n0_per_c_s[i])
        v = lin[k] * u * (1.0 + quad[k] * u)
    else:
        v = sigma * sigma * ws.carrier_var_gain[ws.meas_carrier[i]]
    return v * (s * s)


@numba.njit(cache=True, error_model="numpy", inline="always")
def pr_variance(ws, st, i):
    """Row i's pseudorange variance [m^2]: DLL noise or sigma_pr_m. The carrier's model is
    prepare()'s; a polynomial in N0 / C, so no power or root per row."""
    return _row_variance(ws, st, i, ws.pass_scale_pr, ws.carrier_pr_lin_m2hz, ws.carrier_pr_quad_hz, st.sigma_pr_m)


@numba.njit(cache=True, error_model="numpy", inline="always")
def rr_variance(ws, st, i):
    """Row i's range-rate variance [m^2/s^2]: FLL noise or sigma_rr_mps."""
    return _row_variance(ws, st, i, ws.pass_scale_rr, ws.carrier_rr_lin_m2ps2hz, ws.carrier_rr_quad_hz,
                         st.sigma_rr_mps)


@numba.njit(cache=True, error_model="numpy")
def row_sigmas(ws, st, sig_pr, sig_rr):
    """Every row's sigmas (pr_variance, rr_variance) into the caller's arrays, for a host that
    reports or compares them; the solve computes them where it uses them. Needs prepare()."""
    for i in range(ws.n_meas):
        sig_pr[i] = math.sqrt(pr_variance(ws, st, i))
        sig_rr[i] = math.sqrt(rr_variance(ws, st, i))


@numba.njit(cache=True, error_model="numpy")
def _single_satellite_span(ws, p):
    """Seconds from the first to the last row of pass p when one satellite made all its rows; inf
    when several did (satellites seen at one epoch separate the clock from the position, as every
    GNSS fix does; one satellite needs time: its geometry changes only as it moves)."""
    t_last = ws.pass_t0_s[p]
    sv = -1
    for i in range(ws.n_meas):
        if ws.meas_pass[i] == p:
            if sv >= 0 and row_sv(ws, i) != sv:
                return math.inf
            sv = row_sv(ws, i)
            t_last = ws.meas_t_s[i]
    return t_last - ws.pass_t0_s[p]


@numba.njit(cache=True, error_model="numpy")
def clock_link(ws, st, p):
    """Passes p and p + 1 are linked by the clock prior: it is on, both passes exist, p + 1 starts
    after p, and none of their four clock states is pinned (a pinned state has nothing to be linked
    to). Needs the pinned flags of prepare()."""
    return (st.clock_prior != 0 and p + 1 < ws.n_pass and ws.pass_t0_s[p + 1] > ws.pass_t0_s[p]
            and not ws.pass_bias_pinned[p] and not ws.pass_drift_pinned[p]
            and not ws.pass_bias_pinned[p + 1] and not ws.pass_drift_pinned[p + 1])


@numba.njit(cache=True, error_model="numpy")
def clock_prior_links(ws, st):
    """How many consecutive pass pairs the clock prior links (two pseudo-observations each)."""
    n = 0
    for p in range(ws.n_pass - 1):
        if clock_link(ws, st, p):
            n += 1
    return n


@numba.njit(cache=True, error_model="numpy", inline="always")
def link_steps(ws, st, p, e1):
    """The bias link's residual e1 between passes p and p + 1 with the receiver's clock steps taken
    out: the adjustments it reported for the two passes (pass_clock_adj_m, buffer_clock_adjust) or,
    where it did not, e1 modulo clock_step_m."""
    adj = ws.pass_clock_adj_m[p + 1] - ws.pass_clock_adj_m[p]
    if math.isfinite(adj):
        # the receiver reported the steps it made: the free-running clock's bias is b + adj
        return e1 - adj
    if st.clock_step_m > 0.0:
        # the receiver may have stepped its clock by whole clock_step_m between the passes (it
        # keeps its bias within a millisecond): the bias link holds modulo the step, which is
        # sound while the random walk's bias sigma over tau stays well below half a step
        return e1 - st.clock_step_m * math.floor(e1 / st.clock_step_m + 0.5)
    return e1
