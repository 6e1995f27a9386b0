"""Solver settings: a C-layout record with named defaults, validated at the edge.

The kernels read the record; ``make_settings`` builds it from keyword overrides and ``validate``
names the first field outside its range (the kernels check the same ranges and return
``INVALID_SETTINGS`` rather than trusting the caller).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from . import sizes

SOLVER_GN = 0   # unweighted Gauss-Newton (paper eq. 9)
SOLVER_LM = 1   # weighted Levenberg-Marquardt with adaptive damping (paper eq. 10)

WEIGHT_FIXED = 0  # every row uses sigma_pr_m / sigma_rr_mps
WEIGHT_CN0 = 1    # rows with C/N0 use the DLL/FLL tracking-noise formulas, others the fixed sigmas

# A pass is clock-determinable when its observations exceed its own clock unknowns (bias if it has
# pseudoranges, drift) by at least PASS_MIN_EXTRA_OBS (3, the position's unknowns) and, when one
# satellite made all its rows, it spans at least pass_min_span_s (solver.prepare). Otherwise:
SHORT_PASS_REFUSE = 0     # the solve returns PASS_UNDETERMINED
SHORT_PASS_PIN_DRIFT = 1  # the pass's drift is held at 0 (its bias, if any, is still estimated)

IONO_NONE = 0       # no ionosphere model
IONO_KLOBUCHAR = 1  # the broadcast Klobuchar set (kernels/ionosphere.py), scaled below the satellite

SETTINGS_DTYPE = np.dtype([
    ("solver", np.int64),
    ("max_iter", np.int64),
    ("use_tropo", np.int64),
    ("weight_mode", np.int64),
    ("step_tol_m", np.float64),       # converged when the largest step component is below this
    ("sigma_pr_m", np.float64),       # fixed pseudorange sigma
    ("sigma_rr_mps", np.float64),     # fixed range-rate sigma
    ("lm_mu_init", np.float64),       # initial damping, relative to the largest diagonal
    ("lm_mu_max", np.float64),        # damping ceiling (relative): above it the solve stops
    ("pivot_rel_tol", np.float64),    # Cholesky pivot / original diagonal below this -> SINGULAR
    ("max_radius_m", np.float64),     # |r| beyond this -> DIVERGED
    ("dll_bw_hz", np.float64),        # DLL noise bandwidth
    ("dll_spacing_chip", np.float64),  # early-late correlator spacing
    ("t_coh_s", np.float64),          # coherent integration time (DLL squaring loss, FLL)
    ("fll_bw_hz", np.float64),        # FLL noise bandwidth
    ("ambiguity_dchi2", np.float64),  # cold start: a distinct fit within this chi-square of the best
                                      # makes the result AMBIGUOUS (25: five sigma)
    ("ambiguity_min_sep_m", np.float64),  # fits closer than max(this, 5 sigma_h) are the same fit
    ("fde", np.int64),                # fault detection and exclusion after convergence (0 / 1)
    ("fde_k", np.float64),            # exclude |res / sigma| above fde_k times the robust scale
    ("fde_max_rounds", np.int64),     # exclusion rounds at most (each re-solves from the estimate)
    ("fde_max_fraction", np.float64),  # never exclude more than this share of the observations
    ("reweight", np.int64),           # per-pass variance scaling after convergence (0 / 1)
    ("reweight_ratio", np.float64),   # scale a pass's sigmas when its robust scale exceeds this
    ("use_height_aid", np.int64),     # add a height pseudo-measurement (0 / 1; off unless asked)
    ("height_aid_m", np.float64),     # ellipsoidal height of the user
    ("height_aid_sigma_m", np.float64),
    ("freq_min_hz", np.float64),      # carriers outside [freq_min_hz, freq_max_hz] are refused at push
    ("freq_max_hz", np.float64),      # time (the navigation band: 1-2 GHz by default)
    ("pass_min_span_s", np.float64),  # a one-satellite pass shorter than this cannot separate its clock
                                      # from the position
    ("short_pass", np.int64),         # a pass that cannot determine its clock: 0 refuse, 1 pin its drift
    ("height_min_m", np.float64),     # an estimate outside [height_min_m, height_max_m] is no estimate:
    ("height_max_m", np.float64),     # nobody can be there (status DIVERGED)
    ("init_fallback", np.int64),      # a given start whose fit fails the chi-square test: try the cold
                                      # start too and keep the better fit (0 / 1)
    ("clock_prior", np.int64),        # one oscillator across passes (0 / 1, LM only): consecutive passes'
                                      # bias and drift linked by the two-state random walk over the gap
    ("clock_q_white_m2ps", np.float64),  # its white-FM density c^2 h0 / 2 [m^2/s] (bias random walk)
    ("clock_q_rw_m2ps3", np.float64),    # its random-walk-FM density c^2 2 pi^2 h-2 [m^2/s^3] (drift random walk)
    ("clock_step_m", np.float64),     # the receiver steps its clock by whole multiples of this between passes
                                      # (c x 1 ms: it keeps its bias within a millisecond); 0: it never steps
    ("iono_model", np.int64),         # the ionosphere: IONO_NONE, or IONO_KLOBUCHAR with the broadcast set below
    ("iono_alpha0", np.float64),      # Klobuchar amplitude terms [s, s/sc, s/sc^2, s/sc^3] (sc: semicircle)
    ("iono_alpha1", np.float64),
    ("iono_alpha2", np.float64),
    ("iono_alpha3", np.float64),
    ("iono_beta0", np.float64),       # Klobuchar period terms [s, s/sc, s/sc^2, s/sc^3]
    ("iono_beta1", np.float64),
    ("iono_beta2", np.float64),
    ("iono_beta3", np.float64),
    ("iono_tod0_s", np.float64),      # GPS seconds of day at receiver time 0 (the model's local time)
    ("iono_estimate", np.int64),      # 1: LM estimates a scale of the model ionosphere per pass (the broadcast
                                      # set's, or without one Klobuchar's constant night delay); GN does not
    ("iono_scale_sigma", np.float64), # its prior's 1-sigma about 1 with a broadcast set (the set as given),
                                      # 0 without one (weak by default: the rows decide)
    ("iono_free", np.int64),          # rows of one satellite and epoch on two carriers pushed while this is 1
                                      # are combined into one ionosphere-free row (kernels/buffer.py)
    # the consider covariance (kernels/consider.py): what the models leave out, as parameters the
    # solve does not estimate but whose uncertainty its covariance carries
    ("consider_tropo_rel", np.float64),  # 1-sigma relative error of the troposphere model's zenith delay
    ("consider_iono_rel", np.float64),   # 1-sigma relative error of the broadcast ionosphere on the rows it delays
    ("consider_clock", np.int64),        # 1: the clock's wander within each pass, the two-state random walk of
                                         # clock_q_white_m2ps, clock_q_rw_m2ps3 (the receiver's oscillator)
    ("consider_eph_m", np.float64),      # 1-sigma error per axis of the ephemeris's satellite position
    # the chi-square test's ionosphere shape (kernels/consider.py, "shape"): what neither the model nor
    # its estimated scale follows, a stationary process on the rows' relative delay, whitened out of
    # the residuals before the test
    ("consider_iono_shape_rel", np.float64),  # its 1-sigma, relative to the model's delay (0: off)
    ("consider_iono_shape_tc_s", np.float64), # its correlation time (a Matern-3/2 process's 1 / a)
    ("cn0_min_dbhz", np.float64),     # tracking threshold: a row with a C/N0 below it is refused at push time
                                      # (a missing C/N0 is NaN / HAS_CN0 = 0, never 0)
    ("clock_process", np.int64),      # 1: the estimator carries the clock's wander within each pass as the
                                      # two-state random walk of clock_q_white_m2ps, clock_q_rw_m2ps3
                                      # (generalized least squares, kernels/clockproc.py; LM only)
], align=True)

DEFAULTS = {
    "solver": SOLVER_LM,
    "max_iter": 50,
    "use_tropo": 1,
    "weight_mode": WEIGHT_CN0,
    "step_tol_m": 1e-4,
    "sigma_pr_m": 3.0,
    "sigma_rr_mps": 0.05,
    "lm_mu_init": 1e-6,
    "lm_mu_max": 1e12,
    "pivot_rel_tol": 1e-13,
    "max_radius_m": 5.0e7,
    "dll_bw_hz": 1.0,
    "dll_spacing_chip": 0.5,
    "t_coh_s": 0.02,
    "fll_bw_hz": 1.0,
    "ambiguity_dchi2": 25.0,
    "ambiguity_min_sep_m": 50.0,
    "fde": 1,
    "fde_k": 6.0,
    "fde_max_rounds": 5,
    "fde_max_fraction": 0.2,
    "reweight": 1,
    "reweight_ratio": 2.0,
    "use_height_aid": 0,
    "height_aid_m": 0.0,
    "height_aid_sigma_m": 10.0,
    "freq_min_hz": 1.0e9,
    "freq_max_hz": 2.0e9,
    "pass_min_span_s": 10.0,
    "short_pass": SHORT_PASS_REFUSE,
    "height_min_m": -1.0e4,   # a single pass fixes height poorly: fixes within 1 km horizontally
                              # reach 1.6 km below the ground (Table 3, 30 deg); the fit one
                              # relabelled row bought sat 43 km below
    "height_max_m": 1.0e5,
    "init_fallback": 1,
    "clock_prior": 0,
    "clock_q_white_m2ps": 3.6e-3,     # the "ocxo" class (h0 8e-20, h-2 4e-23): host_tools.clock, clock_prior_q()
    "clock_q_rw_m2ps3": 7.1e-5,
    "clock_step_m": 299792.458,       # c x 1 ms
    "iono_model": IONO_NONE,
    "iono_alpha0": 0.0, "iono_alpha1": 0.0, "iono_alpha2": 0.0, "iono_alpha3": 0.0,
    "iono_beta0": 0.0, "iono_beta1": 0.0, "iono_beta2": 0.0, "iono_beta3": 0.0,
    "iono_tod0_s": 0.0,
    "iono_estimate": 1,
    "iono_scale_sigma": 10.0,
    "iono_free": 1,
    # a standard atmosphere's zenith delay is good to ~2 % (5 cm of 2.3 m, the emulator's truth
    # scatter); a Klobuchar set removes about half of a day's delay (ssp-emu iono: 53-56 %)
    "consider_tropo_rel": 0.02,
    "consider_iono_rel": 0.5,
    "consider_clock": 0,
    "clock_process": 0,
    "consider_eph_m": 0.5,
    # the chi-square test's shape process, relative to the a-priori delay (ionosphere.iono_shape_ref:
    # the broadcast set's, or twice the zero set's night delay): a day's level may be several times
    # its set's, and the process is sized by the model, never by the estimated scale; the travelling
    # waves' narrow band needs the short time. How both were chosen: docs/solver.md, "The chi-square
    # test and the ionosphere's shape"
    "consider_iono_shape_rel": 0.2,
    "consider_iono_shape_tc_s": 5.0,
    # the DLL/FLL noise formulas hold while the loops track far from loss of lock; below it their
    # errors are the loops' nonlinear ones (slips) and no sigma the formulas give covers them, and a
    # C/N0 of 0 ("not reported" on some receivers) makes sigmas so wide that no test can fail
    "cn0_min_dbhz": 20.0,
}

# (low, high) inclusive ranges; the kernel check mirrors these.
RANGES = {
    "solver": (SOLVER_GN, SOLVER_LM),
    "max_iter": (1, sizes.MAX_ITER),
    "use_tropo": (0, 1),
    "weight_mode": (WEIGHT_FIXED, WEIGHT_CN0),
    "step_tol_m": (1e-9, 1e3),
    "sigma_pr_m": (1e-6, 1e7),
    "sigma_rr_mps": (1e-9, 1e5),
    "lm_mu_init": (1e-12, 1e6),
    "lm_mu_max": (1.0, 1e300),
    "pivot_rel_tol": (1e-16, 1e-3),
    "max_radius_m": (1e7, 1e12),    # above the Earth: a smaller limit refuses every receiver
    "dll_bw_hz": (1e-3, 1e3),
    "dll_spacing_chip": (1e-3, 1.0),
    "t_coh_s": (1e-4, 1.0),
    "fll_bw_hz": (1e-3, 1e3),
    "ambiguity_dchi2": (0.0, 1e15),
    "ambiguity_min_sep_m": (0.0, 1e7),
    "fde": (0, 1),
    "fde_k": (2.0, 1e6),
    "fde_max_rounds": (0, 20),
    "fde_max_fraction": (0.0, 0.5),
    "reweight": (0, 1),
    "reweight_ratio": (1.0, 1e6),
    "use_height_aid": (0, 1),
    "height_aid_m": (-1e4, 1e5),
    "height_aid_sigma_m": (1e-3, 1e6),
    "freq_min_hz": (1.0e6, 1.0e11),
    "freq_max_hz": (1.0e6, 1.0e11),
    "pass_min_span_s": (0.0, 1.0e5),
    "short_pass": (SHORT_PASS_REFUSE, SHORT_PASS_PIN_DRIFT),
    "height_min_m": (-1.0e6, 1.0e7),
    "height_max_m": (-1.0e6, 1.0e7),
    "init_fallback": (0, 1),
    "clock_prior": (0, 1),
    "clock_q_white_m2ps": (1e-12, 1e12),
    "clock_q_rw_m2ps3": (1e-20, 1e12),
    "clock_step_m": (0.0, 1e12),
    "iono_model": (IONO_NONE, IONO_KLOBUCHAR),
    # what the GPS navigation message can carry: 8-bit signed terms of scale 2^-30, 2^-27, 2^-24,
    # 2^-24 s (alpha) and 2^11, 2^14, 2^16, 2^16 s (beta), per power of the semicircle
    "iono_alpha0": (-2.0**-23, 2.0**-23), "iono_alpha1": (-2.0**-20, 2.0**-20),
    "iono_alpha2": (-2.0**-17, 2.0**-17), "iono_alpha3": (-2.0**-17, 2.0**-17),
    "iono_beta0": (-2.0**18, 2.0**18), "iono_beta1": (-2.0**21, 2.0**21),
    "iono_beta2": (-2.0**23, 2.0**23), "iono_beta3": (-2.0**23, 2.0**23),
    "iono_tod0_s": (0.0, 86400.0),
    "iono_estimate": (0, 1),
    "iono_scale_sigma": (1e-3, 1e3),
    "iono_free": (0, 1),
    "consider_tropo_rel": (0.0, 1.0),
    "consider_iono_rel": (0.0, 2.0),
    "consider_clock": (0, 1),
    "consider_eph_m": (0.0, 1e3),
    "consider_iono_shape_rel": (0.0, 1.0),
    "consider_iono_shape_tc_s": (0.1, 3600.0),
    "cn0_min_dbhz": (0.0, 80.0),
    "clock_process": (0, 1),
}
# pairs that must be ordered: (low key, high key)
ORDERED = (("freq_min_hz", "freq_max_hz"), ("height_min_m", "height_max_m"))

# The ranges as a named tuple of (low, high) pairs: the kernels' settings check reads them from here
# (numba freezes a global tuple into the compiled code), so the ranges are written down once.
BOUNDS = namedtuple("Bounds", list(RANGES))(**RANGES)


class SettingsError(ValueError):
    """A setting outside its documented range (the message names it)."""


def validate(values: dict) -> None:
    """Raise ``SettingsError`` naming the first unknown key, out-of-range value or misordered pair
    (the pair check needs both keys, as in a full settings record)."""
    for key, value in values.items():
        if key not in RANGES:
            raise SettingsError(f"unknown solver setting {key!r}; known: {', '.join(RANGES)}")
        low, high = RANGES[key]
        if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
            raise SettingsError(f"setting {key!r} must be a number, got {value!r}")
        if not math.isfinite(float(value)) or not (low <= value <= high):
            raise SettingsError(f"setting {key!r} = {value!r} is outside [{low}, {high}]")
        if SETTINGS_DTYPE[key].kind == "i" and float(value) != int(value):
            raise SettingsError(f"setting {key!r} must be an integer, got {value!r}")
    for lo_key, hi_key in ORDERED:
        if lo_key in values and hi_key in values and not values[lo_key] < values[hi_key]:
            raise SettingsError(f"setting {lo_key!r} = {values[lo_key]!r} must be below "
                                f"{hi_key!r} = {values[hi_key]!r}")
    if values.get("clock_prior") and values.get("solver") == SOLVER_GN:
        raise SettingsError("setting 'clock_prior' = 1 needs the weighted solver (solver = 1, LM): the "
                            "prior is a weighted pseudo-observation, which unweighted Gauss-Newton cannot weigh")
    if values.get("clock_process") and values.get("solver") == SOLVER_GN:
        raise SettingsError("setting 'clock_process' = 1 needs the weighted solver (solver = 1, LM): it weighs "
                            "the rows by the clock's covariance, which unweighted Gauss-Newton does not")
    if values.get("clock_process") and values.get("consider_clock"):
        raise SettingsError("settings 'clock_process' = 1 and 'consider_clock' = 1 are two models of one clock: "
                            "with the process in the estimator its wander is no longer a consider term; set one")


IONO_KEYS = ("iono_model", "iono_alpha0", "iono_alpha1", "iono_alpha2", "iono_alpha3", "iono_beta0", "iono_beta1",
             "iono_beta2", "iono_beta3", "iono_tod0_s")


def klobuchar_settings(alpha, beta, tod0_s: float) -> dict:
    """The settings that apply a broadcast Klobuchar set (alpha, beta: four terms each, as GPS
    broadcasts them) with receiver time 0 at GPS second of day tod0_s."""
    alpha, beta = [float(v) for v in alpha], [float(v) for v in beta]
    if len(alpha) != 4 or len(beta) != 4:
        raise SettingsError(f"a Klobuchar set has four alpha and four beta terms, got {len(alpha)} and {len(beta)}")
    return {"iono_model": IONO_KLOBUCHAR, **{f"iono_alpha{k}": v for k, v in enumerate(alpha)},
            **{f"iono_beta{k}": v for k, v in enumerate(beta)}, "iono_tod0_s": float(tod0_s) % 86400.0}


def make_settings(**overrides) -> np.record:
    """A settings record with the defaults, overridden by keyword (validated)."""
    values = dict(DEFAULTS)
    values.update(overrides)
    validate(values)
    rec = np.zeros(1, dtype=SETTINGS_DTYPE).view(np.recarray)[0]
    for key, value in values.items():
        rec[key] = value
    return rec


def as_dict(rec: np.record) -> dict:
    """The record's values as plain Python numbers (for reports and vector files)."""
    return {k: rec[k].item() for k in SETTINGS_DTYPE.names}
