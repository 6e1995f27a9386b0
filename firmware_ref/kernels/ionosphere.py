"""The broadcast ionosphere model: the Klobuchar set (alpha, beta) a receiver is given, applied to
each row's code (a delay) and carrier (an advance: minus the delay's rate), scaled to the part of the
ionosphere below a LEO satellite and to the row's carrier.

The model is IS-GPS-200's (20.3.3.5.2.5): angles in semicircles, the pierce point at 350 km by its
flat approximation, the geomagnetic latitude of the 78.3 N / 291 E dipole, the obliquity
F = 1 + 16 (0.53 - E)^3, and the vertical delay 5 ns + AMP (1 - x^2/2 + x^4/24) by day (|x| < 1.57),
5 ns by night; it gives the L1 delay of the whole ionosphere. For a row on carrier f from a
satellite at altitude h it is scaled by (f_L1 / f)^2 and by the share of a Chapman layer (peak
350 km, topside scale height 100 km) below h: 83 % at 520 km.

Its rate and its gradient with respect to the receiver position follow by the chain rule through
the elevation and azimuth (their rates from the line of sight's, their gradients from
d u / d r = -(I - u u^T) / rho) and, for the rate, the local time at the pierce point. The line of
sight is the row model's range gradient (parallel to -u, up to the troposphere's share of it,
which tilts the line by ~2e-5 rad: ~0.1 mm of delay), its rate the model's (normal.model_block).
"""

import math

import numba

from ..constants import C_MPS
from ..settings import IONO_KLOBUCHAR, SOLVER_GN
from .trig import ONE_SIXTH, asin, sin_cos

FREQ_L1_HZ = 1575.42e6        # the model's delay is for GPS L1
IONO_SHELL_M = 350e3          # the layer's peak (and the thin shell of the truth's pierce point)
IONO_TOPSIDE_SCALE_M = 100e3  # Chapman scale height of the topside
EARTH_RADIUS_M = 6371e3       # mean radius: satellite altitude for the share below it
NIGHT_S = 5e-9                # the model's constant night delay
PER_MIN_S = 72000.0           # the shortest period of the daytime cosine
PHI_I_MAX_SC = 0.416          # the pierce point's latitude is clipped to +-75 deg
DAY_X_MAX = 1.57              # |x| below this: daytime
DAY_S = 86400.0
INV_DAY_S = 1.0 / DAY_S
INV_PI = 1.0 / math.pi
ONE_24TH = 1.0 / 24.0
# The chi-square test's shape process is sized by the a-priori delay: the broadcast set's delay, or
# without a set, the zero set's night delay times this (Klobuchar's 5 ns constant is the night's
# 1.5 m vertical at L1; a mid-latitude day's is two to four times that).
ZERO_SET_SHAPE_REF = 2.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_estimated(st):
    """Each pass's scale of the model ionosphere is a state (iono_estimate, with LM: Gauss-Newton
    cannot weigh the scale's prior and solves without it)."""
    return st.iono_estimate == 1 and st.solver != SOLVER_GN


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_modelled(st):
    """The rows carry the model ionosphere: a broadcast set (iono_model), or without one, when its
    scale is estimated, the zero set's constant night delay (klobuchar: no amplitude)."""
    return st.iono_model == IONO_KLOBUCHAR or iono_estimated(st)


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_scale_prior(st):
    """Where each pass's scale starts and what its prior holds it to: 1 with a broadcast set (the
    set as given), 0 without one (no ionosphere known; the zero set's night delay is its shape)."""
    return 1.0 if st.iono_model == IONO_KLOBUCHAR else 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_shape_ref(st):
    """What the model's delay is multiplied by to size the chi-square test's shape process (the
    a-priori delay): 1 with a broadcast set, ZERO_SET_SHAPE_REF on the zero set. Never the
    estimated scale: a fault that drives the scale far off would widen the very process that
    whitens it, and pass the test (docs/solver.md, "Sized by the model, never by the estimate")."""
    return 1.0 if st.iono_model == IONO_KLOBUCHAR else ZERO_SET_SHAPE_REF


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_scale_pinned(ws, p):
    """Pass p's scale is held at its prior (iono_scale_prior): only code and Doppler together observe
    it (their divergence); from one of them alone it trades with the position (measured on exact
    rows without an ionosphere, a prior of 1 +- 10 free: a code-only fix 18 m off, a Doppler-only
    one 4 m)."""
    return ws.pass_n_pr[p] == 0 or ws.pass_n_rr[p] == 0


@numba.njit(cache=True, error_model="numpy")
def share_below(altitude_m):
    """Share of the vertical TEC below ``altitude_m`` for a Chapman layer: the cumulative of
    exp(1 - z - e^-z) is exp(-e^-z), z = (h - h_peak) / H."""
    return math.exp(-math.exp(-(altitude_m - IONO_SHELL_M) / IONO_TOPSIDE_SCALE_M))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _poly3(c0, c1, c2, c3, p):
    """c0 + c1 p + c2 p^2 + c3 p^3 and its derivative."""
    return c0 + p * (c1 + p * (c2 + p * c3)), c1 + p * (2.0 * c2 + p * 3.0 * c3)


@numba.njit(cache=True, error_model="numpy", inline="always")
def klobuchar_set(st):
    """The model's inputs from the settings, as values for the row loop's block (a load from the
    settings record inside it could alias the block's scratch): (alpha0..3, beta0..3, 1.0 with a
    set or 0.0 without, the time of day at t = 0)."""
    return (st.iono_alpha0, st.iono_alpha1, st.iono_alpha2, st.iono_alpha3,
            st.iono_beta0, st.iono_beta1, st.iono_beta2, st.iono_beta3,
            1.0 if st.iono_model == IONO_KLOBUCHAR else 0.0, st.iono_tod0_s)


@numba.njit(cache=True, error_model="numpy", inline="always")
def klobuchar(kc, lat_sc, lon_sc, s_el, ue, un, h, tod_s):
    """The L1 slant delay [m] for a line of sight with up, east and north components (s_el, ue,
    un; h = sqrt(ue^2 + un^2), the caller's), and its linear response to the line of sight:
    (D, K_E, K_A, K_T) with dD = K_E dE + K_A dA + K_T dt (E elevation, A azimuth, both in
    radians; t time [s]); kc from klobuchar_set. Branch-free (selects, trig's polynomials): it runs
    inside the row loop's vectorised block."""
    pos = h > 0.0
    hs = h if pos else 1.0
    cos_a = un / hs if pos else 1.0
    sin_a = ue / hs if pos else 0.0
    el = asin(s_el) * INV_PI
    # pierce point (semicircles); d(.) / dE_sc and d(.) / dA for the chain rule
    e11 = el + 0.11
    psi = 0.0137 / e11 - 0.022
    dpsi_de = -0.0137 / (e11 * e11)
    phi_free = lat_sc + psi * cos_a
    clipped = phi_free > PHI_I_MAX_SC or phi_free < -PHI_I_MAX_SC
    phi_i = (PHI_I_MAX_SC if phi_free > 0.0 else -PHI_I_MAX_SC) if clipped else phi_free
    dphi_de = 0.0 if clipped else dpsi_de * cos_a
    dphi_da = 0.0 if clipped else -psi * sin_a
    s_phi, c_phi = sin_cos(phi_i * math.pi)
    inv_c_phi = 1.0 / c_phi
    lam_i = lon_sc + psi * sin_a * inv_c_phi
    k_lam = psi * sin_a * math.pi * s_phi * (inv_c_phi * inv_c_phi)     # d lam_i / d phi_i
    dlam_de = dpsi_de * sin_a * inv_c_phi + k_lam * dphi_de
    dlam_da = psi * cos_a * inv_c_phi + k_lam * dphi_da
    s_arg, c_arg = sin_cos((lam_i - 1.617) * math.pi)
    phi_m = phi_i + 0.064 * c_arg
    k_m = -0.064 * math.pi * s_arg                                       # d phi_m / d lam_i
    dm_de, dm_da = dphi_de + k_m * dlam_de, dphi_da + k_m * dlam_da
    t_day = 4.32e4 * lam_i + tod_s
    t = t_day - DAY_S * math.floor(t_day * INV_DAY_S)   # local time, modulo a day
    # amplitude and period of the daytime term, each clipped (a clipped term has no slope); no
    # set (iono_estimated): the night delay alone, whatever the terms hold
    amp, damp = _poly3(kc[0], kc[1], kc[2], kc[3], phi_m)
    amp_kept = kc[8] > 0.0 and amp >= 0.0
    amp, damp = (amp, damp) if amp_kept else (0.0, 0.0)
    per, dper = _poly3(kc[4], kc[5], kc[6], kc[7], phi_m)
    short = per < PER_MIN_S
    per, dper = (PER_MIN_S, 0.0) if short else (per, dper)
    inv_per = 1.0 / per
    x = 2.0 * math.pi * (t - 50400.0) * inv_per
    # d x / d phi_m and d x / d lam_i (through the local time t)
    dx_dm = -x * dper * inv_per
    dx_dlam = 2.0 * math.pi * 4.32e4 * inv_per
    day = abs(x) < DAY_X_MAX
    x2 = x * x
    g = 1.0 - 0.5 * x2 + x2 * x2 * ONE_24TH
    v = NIGHT_S + amp * g if day else NIGHT_S
    dv_dm = damp * g if day else 0.0
    dv_dx = amp * (-x + x * x2 * ONE_SIXTH) if day else 0.0
    q = 0.53 - el
    f = 1.0 + 16.0 * (q * q * q)
    df_de = -48.0 * (q * q)
    dv_de = dv_dm * dm_de + dv_dx * (dx_dm * dm_de + dx_dlam * dlam_de)
    dv_da = dv_dm * dm_da + dv_dx * (dx_dm * dm_da + dx_dlam * dlam_da)
    dv_dt = dv_dx * 2.0 * math.pi * inv_per
    d = C_MPS * f * v
    # E in radians = pi E_sc
    k_e = C_MPS * (df_de * v + f * dv_de) * INV_PI
    k_a = C_MPS * f * dv_da
    return d, k_e, k_a, C_MPS * f * dv_dt


@numba.njit(cache=True, error_model="numpy", inline="always")
def row_iono(kc, lat_sc, lon_sc, ex, ey, ez, nx, ny, nz, upx, upy, upz, gx, gy, gz, udx, udy, udz, rho, t_s,
             scale):
    """A row's ionospheric code delay [m], its rate [m/s] and its gradient with respect to the
    receiver position, at the row's carrier and satellite altitude (scale = (f_L1 / f)^2 times the
    share below the satellite), from the row model's range gradient g (parallel to -u), the line
    of sight's rate du/dt and the range rho. East, north and up are the receiver's basis; kc from
    klobuchar_set. Branch-free, like klobuchar."""
    inv = 1.0 / math.sqrt(gx * gx + gy * gy + gz * gz)
    ux, uy, uz = -gx * inv, -gy * inv, -gz * inv
    s_el = ux * upx + uy * upy + uz * upz
    ue = ux * ex + uy * ey + uz * ez
    un = ux * nx + uy * ny + uz * nz
    h2 = ue * ue + un * un
    h = math.sqrt(h2)           # cos E: the azimuth's and the elevation rate's, computed once
    zenith = h2 <= 0.0          # straight up: no azimuth (its terms kept finite)
    h2 = 1e-30 if zenith else h2
    cos_el = 1e-15 if zenith else h
    d, k_e, k_a, k_t = klobuchar(kc, lat_sc, lon_sc, s_el, ue, un, h, kc[9] + t_s)
    ds_dt = udx * upx + udy * upy + udz * upz
    de_dt = udx * ex + udy * ey + udz * ez
    dn_dt = udx * nx + udy * ny + udz * nz
    el_rate = ds_dt / cos_el
    az_rate = (un * de_dt - ue * dn_dt) / h2
    rate = k_e * el_rate + k_a * az_rate + k_t
    # d E / d r = -(up - u s_el) / (rho cos E); d A / d r = -(un e - ue n) / (rho cos^2 E)
    inv_rho = 1.0 / rho
    a_e = -k_e * inv_rho / cos_el
    a_a = -k_a * inv_rho / h2
    dx = a_e * (upx - ux * s_el) + a_a * (un * ex - ue * nx)
    dy = a_e * (upy - uy * s_el) + a_a * (un * ey - ue * ny)
    dz = a_e * (upz - uz * s_el) + a_a * (un * ez - ue * nz)
    return scale * d, scale * rate, scale * dx, scale * dy, scale * dz
