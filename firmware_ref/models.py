"""Measurement models (DESIGN.md, physics conventions): light time, Earth rotation, troposphere,
and the tracking-noise formulas that turn C/N0 into measurement sigmas.

Frames: the satellite state comes in the ECEF frame of its transmit time; it is rotated into the
ECEF frame of receive time by theta = omega_E * tau (tau the light time), where the receiver is.
"""

import math

import numba

from .constants import C_MPS, OMEGA_E_RADPS
from .sizes import LIGHT_TIME_ITER

# Standard atmosphere at sea level for the Saastamoinen model (RTKLIB's choice of values).
STD_PRESSURE_HPA = 1013.25
STD_TEMPERATURE_C = 15.0
STD_HUMIDITY = 0.7
TROPO_MAX_HEIGHT_M = 1.0e4   # model switched off above this (and below TROPO_MIN_HEIGHT_M)
TROPO_MIN_HEIGHT_M = -1.0e3
INV_C = 1.0 / C_MPS   # multiplications instead of divisions in the per-row model (an MCU's divide is slow)


@numba.njit(cache=True, error_model="numpy")
def tropo_zenith_m(lat, h):
    """Saastamoinen zenith delay [m] (hydrostatic + wet) with a standard atmosphere at height h."""
    if h < TROPO_MIN_HEIGHT_M or h > TROPO_MAX_HEIGHT_M:
        return 0.0
    hgt = max(h, 0.0)
    pres = STD_PRESSURE_HPA * (1.0 - 2.2557e-5 * hgt) ** 5.2568
    temp = STD_TEMPERATURE_C - 6.5e-3 * hgt + 273.16
    e = 6.108 * STD_HUMIDITY * math.exp((17.15 * temp - 4684.0) / (temp - 38.45))
    dry = 0.0022768 * pres / (1.0 - 0.00266 * math.cos(2.0 * lat) - 0.00028 * hgt / 1e3)
    wet = 0.002277 * (1255.0 / temp + 0.05) * e
    return dry + wet


@numba.njit(cache=True, error_model="numpy")
def tropo_mapping(sin_el):
    """Black-Eisner style mapping m = 1.001 / sqrt(0.002001 + sin^2 el) and its first and second
    derivatives with respect to sin(el).

    Finite down to 0 deg (about 22.4), unlike 1/sin(el), so a 0 deg mask is safe. Negative
    elevations are clamped to 0 (and the derivatives to 0).
    """
    if sin_el <= 0.0:
        return 1.001 / math.sqrt(0.002001), 0.0, 0.0
    q = 0.002001 + sin_el * sin_el
    rq = 1.0 / math.sqrt(q)
    m = 1.001 * rq
    dm = -1.001 * sin_el * rq * rq * rq
    d2m = -1.001 * (rq * rq * rq - 3.0 * sin_el * sin_el * rq * rq * rq * rq * rq)
    return m, dm, d2m


@numba.njit(cache=True, error_model="numpy")
def small_angle_cos_sin(th):
    """cos and sin of the Earth-rotation angle over a light time, by Taylor series.

    theta = omega_E tau stays below 1e-5 rad for any satellite up to GEO, so the dropped terms
    (theta^4 / 24, theta^5 / 120) are below 1e-21: the series is exact in double precision and
    spares an MCU two transcendental calls per light-time iteration.
    """
    t2 = th * th
    return 1.0 - 0.5 * t2, th * (1.0 - t2 / 6.0)


@numba.njit(cache=True, error_model="numpy")
def predict(sx, sy, sz, vx, vy, vz, rx, ry, rz):
    """Geometric range [m] and range-rate [m/s] of one satellite seen from receiver r, and partials.

    Inputs: satellite ECEF position/velocity at transmit time in the ECEF frame of transmit time;
    receiver ECEF position (receive-time frame). Steps:
      1. light time tau from |R(omega tau) s - r| = c tau (fixed iterations);
      2. rotate s and the inertial velocity v + omega x s by theta = omega tau;
      3. range-rate u . (v_I - omega x r) / (1 + u . v_I / c);
      4. exact partials with respect to r, the light time's own dependence on r included
         (d theta / d r = omega / c * d rho / d r turns s and v_I: ~1e-4 of the range-rate
         gradient, enough to make LM's cost test disagree with its step near the optimum).
    Returns (rho, rho_dot, grx, gry, grz, hx, hy, hz, ux, uy, uz, vrx, vry, vrz): d rho / d r,
    d rho_dot / d r, the unit line of sight u (receiver to satellite) and the satellite's velocity
    relative to the receiver in the rotating receive-time frame (for the troposphere rate).
    """
    # 1. light time
    dx, dy, dz = sx - rx, sy - ry, sz - rz
    rho = math.sqrt(dx * dx + dy * dy + dz * dz)
    tau = rho * INV_C
    for _ in range(LIGHT_TIME_ITER):
        c, s = small_angle_cos_sin(OMEGA_E_RADPS * tau)
        dx = sx * c + sy * s - rx
        dy = sy * c - sx * s - ry
        dz = sz - rz
        rho = math.sqrt(dx * dx + dy * dy + dz * dz)
        tau = rho * INV_C
    # 2. rotation with the converged tau
    c, s = small_angle_cos_sin(OMEGA_E_RADPS * tau)
    spx, spy = sx * c + sy * s, sy * c - sx * s       # rotated satellite position s'
    dx, dy, dz = spx - rx, spy - ry, sz - rz
    rho = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv_rho = 1.0 / rho
    ux, uy, uz = dx * inv_rho, dy * inv_rho, dz * inv_rho
    vix = vx - OMEGA_E_RADPS * sy   # inertial velocity v + omega x s, transmit-time axes
    viy = vy + OMEGA_E_RADPS * sx
    vix, viy = vix * c + viy * s, viy * c - vix * s
    viz = vz
    # 3. range-rate with the receiver's own inertial velocity omega x r and the light-time factor
    wx = vix + OMEGA_E_RADPS * ry
    wy = viy - OMEGA_E_RADPS * rx
    wz = viz
    num = ux * wx + uy * wy + uz * wz
    uv = ux * vix + uy * viy + uz * viz
    den = 1.0 + uv * INV_C
    inv_den = 1.0 / den
    rr = num * inv_den
    # 4. partials. d s' / d theta = (s'_y, -s'_x, 0), likewise for v_I'.
    dsx, dsy = spy, -spx
    dvx, dvy = viy, -vix
    kappa = 1.0 / (1.0 - OMEGA_E_RADPS * INV_C * (ux * dsx + uy * dsy))
    grx, gry, grz = -ux * kappa, -uy * kappa, -uz * kappa          # d rho / d r
    q = OMEGA_E_RADPS * INV_C                                       # d theta / d rho
    qx, qy, qz = q * grx, q * gry, q * grz                           # d theta / d r
    pwx, pwy, pwz = wx - num * ux, wy - num * uy, wz - num * uz       # (I - u u^T) w
    pvx, pvy, pvz = vix - uv * ux, viy - uv * uy, viz - uv * uz       # (I - u u^T) v_I'
    s_pw = dsx * pwx + dsy * pwy
    s_pv = dsx * pvx + dsy * pvy
    vu = dvx * ux + dvy * uy
    # d num / d r = (q (ds'.Pw) - Pw) / rho + q (dv'.u) + (-omega u_y, omega u_x, 0)
    gnx = (qx * s_pw - pwx) * inv_rho + qx * vu - OMEGA_E_RADPS * uy
    gny = (qy * s_pw - pwy) * inv_rho + qy * vu + OMEGA_E_RADPS * ux
    gnz = (qz * s_pw - pwz) * inv_rho + qz * vu
    # d den / d r = ((q (ds'.Pv) - Pv) / rho + q (dv'.u)) / c
    gdx = ((qx * s_pv - pvx) * inv_rho + qx * vu) * INV_C
    gdy = ((qy * s_pv - pvy) * inv_rho + qy * vu) * INV_C
    gdz = ((qz * s_pv - pvz) * inv_rho + qz * vu) * INV_C
    rr_d = rr * inv_den                     # d(num/den) = (d num - rr d den) / den
    hx = gnx * inv_den - rr_d * gdx
    hy = gny * inv_den - rr_d * gdy
    hz = gnz * inv_den - rr_d * gdz
    # satellite velocity relative to the static receiver in the rotating frame: R(theta) v
    vrx = vx * c + vy * s
    vry = vy * c - vx * s
    return rho, rr, grx, gry, grz, hx, hy, hz, ux, uy, uz, vrx, vry, vz


@numba.njit(cache=True, error_model="numpy")
def tropo_delay_and_rate(zenith_m, dzenith_dh, upx, upy, upz, ux, uy, uz, vrx, vry, vrz, rho, r_m):
    """Slant troposphere delay T [m] and its rate [m/s] along line of sight u, for the local up
    vector, and the gradients of both with respect to the receiver position.

    With s = sin(el) = up . u, P = I - u u^T and v the relative satellite velocity:
      T = Z m(s),  dT/dt = Z m'(s) ds/dt,  ds/dt = up . P v / rho;
      dT/dr = m Z' up + Z m' ds/dr,  ds/dr = -P up / rho + (u - s up) / r_m;
      d(dT/dt)/dr = Z' m' ds/dt up + Z (m'' ds/dt ds/dr + m' d(ds/dt)/dr),
      d(ds/dt)/dr = (s P v + (u.v) P up + (up . P v) u) / rho^2 + (P v - (up . P v) up) / (rho r_m).
    Z' = d Z / d h; the (u - s up) / r_m term is the up vector's turn as the receiver moves
    (spherical approximation, r_m = |r|); the latitude dependence of Z is left out (~1e-3 of Z').
    Returns (T, dT/dt, dT/dr [3], d(dT/dt)/dr [3]).
    """
    s = upx * ux + upy * uy + upz * uz
    m, dm, d2m = tropo_mapping(s)
    uv = ux * vrx + uy * vry + uz * vrz
    pvx, pvy, pvz = vrx - uv * ux, vry - uv * uy, vrz - uv * uz
    pux, puy, puz = upx - s * ux, upy - s * uy, upz - s * uz
    up_pv = upx * pvx + upy * pvy + upz * pvz
    ds_dt = up_pv / rho
    # d s / d r
    dsx = -pux / rho + (ux - s * upx) / r_m
    dsy = -puy / rho + (uy - s * upy) / r_m
    dsz = -puz / rho + (uz - s * upz) / r_m
    gx = m * dzenith_dh * upx + zenith_m * dm * dsx
    gy = m * dzenith_dh * upy + zenith_m * dm * dsy
    gz = m * dzenith_dh * upz + zenith_m * dm * dsz
    r2 = rho * rho
    rr_m = rho * r_m
    ddx = (s * pvx + uv * pux + up_pv * ux) / r2 + (pvx - up_pv * upx) / rr_m
    ddy = (s * pvy + uv * puy + up_pv * uy) / r2 + (pvy - up_pv * upy) / rr_m
    ddz = (s * pvz + uv * puz + up_pv * uz) / r2 + (pvz - up_pv * upz) / rr_m
    a = dzenith_dh * dm * ds_dt
    b = zenith_m * d2m * ds_dt
    c = zenith_m * dm
    hx = a * upx + b * dsx + c * ddx
    hy = a * upy + b * dsy + c * ddy
    hz = a * upz + b * dsz + c * ddz
    return zenith_m * m, zenith_m * dm * ds_dt, gx, gy, gz, hx, hy, hz


@numba.njit(cache=True, error_model="numpy")
def chip_rate_for(freq_hz):
    """Primary code chip rate [chip/s] by carrier: 10.23 Mchip/s below 1.3 GHz (X5, GPS L5),
    1.023 Mchip/s above (X1, GPS L1 C/A)."""
    return 10.23e6 if freq_hz < 1.3e9 else 1.023e6


@numba.njit(cache=True, error_model="numpy")
def dll_sigma_m(cn0_dbhz, chip_rate_cps, bw_hz, spacing_chip, t_coh_s):
    """Code tracking (non-coherent early-minus-late DLL) thermal noise, 1 sigma [m].

    sigma^2 = B d / (2 C/N0) * (1 + 2 / (T C/N0 (2 - d))) chip^2 (Kaplan & Hegarty, eq. 8.57).
    """
    cn0 = 10.0 ** (cn0_dbhz / 10.0)
    var_chip2 = bw_hz * spacing_chip / (2.0 * cn0) * (1.0 + 2.0 / (t_coh_s * cn0 * (2.0 - spacing_chip)))
    return C_MPS / chip_rate_cps * math.sqrt(var_chip2)


@numba.njit(cache=True, error_model="numpy")
def fll_sigma_mps(cn0_dbhz, freq_hz, bw_hz, t_coh_s):
    """Carrier frequency tracking (FLL) thermal noise as range-rate, 1 sigma [m/s].

    sigma_f = 1 / (2 pi T) sqrt(4 F B / C/N0 * (1 + 1 / (T C/N0))) Hz with F = 1 (high C/N0),
    times the wavelength.
    """
    cn0 = 10.0 ** (cn0_dbhz / 10.0)
    sigma_hz = math.sqrt(4.0 * bw_hz / cn0 * (1.0 + 1.0 / (t_coh_s * cn0))) / (2.0 * math.pi * t_coh_s)
    return sigma_hz * C_MPS / freq_hz
