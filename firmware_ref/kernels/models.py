"""Measurement models (docs/conventions.md): light time, Earth rotation, troposphere,
and the tracking-noise formulas that turn C/N0 into measurement sigmas.

Frames: the ephemeris gives the satellite state in the ECEF frame of its transmit time; it is
rotated into the ECEF frame of receive time by theta = omega_E * tau (tau the light time), where
the receiver is.
"""

import math

import numba

from ..constants import C_MPS, OMEGA_E_RADPS
from .ephemeris import eph_motion_at, eph_normalised_time
from .trig import ONE_SIXTH

# Standard atmosphere at sea level for the Saastamoinen model (RTKLIB's choice of values).
STD_PRESSURE_HPA = 1013.25
STD_TEMPERATURE_C = 15.0
STD_HUMIDITY = 0.7
# The model's height range. Above the tropopause (TROPO_MAX_HEIGHT_M) the delay falls off with a
# scale height (an exponential stratosphere) to nothing at TROPO_OFF_ABOVE_M; below the ellipsoid
# it is the sea-level value (the height clamped at 0) down to TROPO_MIN_HEIGHT_M, far below any
# plausible height (settings.height_min_m), and off further down (the Earth's centre, a cold-start
# candidate). A model switched off within the plausible band was a step in the cost, on which an
# iterate of a weakly determined fix (a TCXO's pass, sigma_h hundreds of metres to kilometres)
# stopped, with a lower chi-square than the truth's.
TROPO_MAX_HEIGHT_M = 1.0e4
TROPO_SCALE_HEIGHT_M = 6.5e3
TROPO_OFF_ABOVE_M = 1.0e5
TROPO_MIN_HEIGHT_M = -5.0e4
INV_C = 1.0 / C_MPS   # multiplications instead of divisions in the per-row model (an MCU's divide is slow)


@numba.njit(cache=True, error_model="numpy")
def tropo_zenith_m(lat, h):
    """Saastamoinen zenith delay [m] (hydrostatic + wet) with a standard atmosphere at height h
    (continuous over [TROPO_MIN_HEIGHT_M, TROPO_OFF_ABOVE_M], 0 outside)."""
    if h < TROPO_MIN_HEIGHT_M or h > TROPO_OFF_ABOVE_M:
        return 0.0
    hgt = min(max(h, 0.0), TROPO_MAX_HEIGHT_M)
    pres = STD_PRESSURE_HPA * (1.0 - 2.2557e-5 * hgt) ** 5.2568
    temp = STD_TEMPERATURE_C - 6.5e-3 * hgt + 273.16
    e = 6.108 * STD_HUMIDITY * math.exp((17.15 * temp - 4684.0) / (temp - 38.45))
    dry = 0.0022768 * pres / (1.0 - 0.00266 * math.cos(2.0 * lat) - 0.00028 * hgt / 1e3)
    wet = 0.002277 * (1255.0 / temp + 0.05) * e
    if h > TROPO_MAX_HEIGHT_M:
        return (dry + wet) * math.exp((TROPO_MAX_HEIGHT_M - h) / TROPO_SCALE_HEIGHT_M)
    return dry + wet


@numba.njit(cache=True, error_model="numpy", inline="always")
def tropo_mapping(sin_el):
    """Black-Eisner style mapping m = 1.001 / sqrt(0.002001 + sin^2 el) and its first and second
    derivatives with respect to sin(el).

    Finite down to 0 deg (about 22.4), unlike 1/sin(el), so a 0 deg mask is safe. Negative
    elevations are clamped to 0 (and the derivatives to 0), by selects, not branches: the row
    loop runs this for a block of rows at once.
    """
    above = 1.0 if sin_el > 0.0 else 0.0
    se = max(sin_el, 0.0)
    q = 0.002001 + se * se
    rq = 1.0 / math.sqrt(q)
    m = 1.001 * rq
    dm = -1.001 * se * rq * rq * rq
    d2m = -1.001 * (rq * rq * rq - 3.0 * se * se * rq * rq * rq * rq * rq) * above
    return m, dm, d2m


@numba.njit(cache=True, error_model="numpy", inline="always")
def small_angle_cos_sin(th):
    """cos and sin of the Earth-rotation angle over a light time, by Taylor series.

    theta = omega_E tau stays below 1e-5 rad for any satellite up to GEO, so the dropped terms
    (theta^4 / 24, theta^5 / 120) are below 1e-21: the series is exact in double precision and
    spares an MCU two transcendental calls per light-time iteration.
    """
    t2 = th * th
    return 1.0 - 0.5 * t2, th * (1.0 - t2 * ONE_SIXTH)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _back(f, df, half_d2f, sixth_d3f, tau):
    """f(t - tau) from f and its first three derivatives at t (the cubic Taylor polynomial), the
    second and third given halved and divided by six (once a row, not once an iteration)."""
    return f - tau * (df - tau * (half_d2f - tau * sixth_d3f))



@numba.njit(cache=True, error_model="numpy")
def predict(poly, seg, t0, t1, t_rx, rx, ry, rz):
    """Geometric range [m] and range-rate [m/s] of the satellite of ephemeris segment ``seg`` (of a
    table of power series, ws.eph_poly) seen
    at receive time t_rx from receiver r (ECEF, receive-time frame), and partials: predict_motion
    on the segment's motion at t_rx (ephemeris.eph_motion_at)."""
    u_rx, du_dt = eph_normalised_time(t0, t1, t_rx)
    px, py, pz, qvx, qvy, qvz, ax, ay, az, jx, jy, jz = eph_motion_at(poly, seg, u_rx, du_dt)
    return predict_motion(px, py, pz, qvx, qvy, qvz, ax, ay, az, jx, jy, jz, rx, ry, rz)


@numba.njit(cache=True, error_model="numpy", inline="always")
def predict_motion(px, py, pz, qvx, qvy, qvz, ax, ay, az, jx, jy, jz, rx, ry, rz):
    """predict() from the satellite's position, velocity, acceleration and jerk at t_rx. No
    branches: the row loop runs it for a block of rows at once (normal.accumulate).

    Steps:
      1. light time tau from |R(omega tau) s(t_rx - tau) - r| = c tau, s moving along the cubic of
         the segment's position and three derivatives at t_rx (the next term is ~1e-14 m over
         15 ms): the first guess |s(t_rx) - r| / c, then one Newton step (step 5). The series
         is evaluated at t_rx, which does not depend on the receiver:
         evaluated at t_rx - tau, its rounding (and a double's 7e-12 s resolution at t ~ 5e4 s,
         5e-8 m of flight) jittered the range as the iterate moved, and LM's cost test rejected
         good steps;
      2. rotate s and the inertial velocity v + omega x s by theta = omega tau;
      3. range-rate u . (v_I - omega x r) / (1 + u . v_I / c);
      4. exact partials with respect to r, the light time's own dependence on r included: the
         signal leaves earlier from a farther receiver, so d s' / d tau = -v_I' and
         d v_I' / d tau = -a_I' (the inertial acceleration, from the segment's second derivative),
         with d tau / d r = (d rho / d r) / c;
      5. the Newton step: tau's error delta = (rho / c - tau) / (1 + u . v_I / c) (the fixed
         point's residual over its slope), and the range, the rate, the line of sight and the
         relative velocity moved along their derivatives in tau by delta. The first guess is off
         by up to |rho_dot| tau / c ~ 3e-7 s; what the step leaves is second order, d^2 rho / d tau^2
         delta^2 / 2 < 1e-11 m (the curvature < 130 m/s^2 at LEO). Measured on 20,000 random LEO
         geometries against the fixed point iterated six times: the range within 1.9e-9 m, the rate
         1.3e-11 m/s, the line of sight 2e-15, a few units in the last place of the satellite's
         coordinates (a 1e-16 s nudge of tau moves the range by 9e-10 m, the rate by 5e-12 m/s).
         The partials stay at the first guess, 5e-9 of themselves: the Jacobian's error alone,
         which moves an iterate, not the fixed point (the residual's).
    Returns (rho, rho_dot, grx, gry, grz, hx, hy, hz, ux, uy, uz, vrx, vry, vrz): d rho / d r,
    d rho_dot / d r, the unit line of sight u (receiver to satellite) and the satellite's velocity
    relative to the receiver in the rotating receive-time frame (for the troposphere rate).
    """
    # 1. the light time's first guess (step 5 takes its Newton step)
    dx, dy, dz = px - rx, py - ry, pz - rz
    tau = math.sqrt(dx * dx + dy * dy + dz * dz) * INV_C
    hax, hay, haz = 0.5 * ax, 0.5 * ay, 0.5 * az
    sjx, sjy, sjz = jx * ONE_SIXTH, jy * ONE_SIXTH, jz * ONE_SIXTH
    # the satellite at t_rx - tau: position, velocity and (for the partials) acceleration
    sx, sy, sz = _back(px, qvx, hax, sjx, tau), _back(py, qvy, hay, sjy, tau), _back(pz, qvz, haz, sjz, tau)
    vx, vy, vz = (_back(qvx, ax, 0.5 * jx, 0.0, tau), _back(qvy, ay, 0.5 * jy, 0.0, tau),
                  _back(qvz, az, 0.5 * jz, 0.0, tau))   # the velocity: its quadratic
    ax, ay, az = ax - jx * tau, ay - jy * tau, az - jz * tau
    # 2. rotation with the first guess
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
    # inertial acceleration a + 2 omega x v + omega x (omega x s), transmit-time axes, rotated
    w2 = OMEGA_E_RADPS * OMEGA_E_RADPS
    aix = ax - 2.0 * OMEGA_E_RADPS * vy - w2 * sx
    aiy = ay + 2.0 * OMEGA_E_RADPS * vx - w2 * sy
    aix, aiy = aix * c + aiy * s, aiy * c - aix * s
    aiz = az
    # 3. range-rate with the receiver's own inertial velocity omega x r and the light-time factor
    wx = vix + OMEGA_E_RADPS * ry
    wy = viy - OMEGA_E_RADPS * rx
    wz = viz
    num = ux * wx + uy * wy + uz * wz
    uv = ux * vix + uy * viy + uz * viz
    den = 1.0 + uv * INV_C
    inv_den = 1.0 / den
    rr = num * inv_den
    # 4. partials. rho = u . (s'(tau) - r), tau = rho / c: d rho (1 + u . v_I' / c) = -u . dr
    grx, gry, grz = -ux * inv_den, -uy * inv_den, -uz * inv_den    # d rho / d r
    qx, qy, qz = grx * INV_C, gry * INV_C, grz * INV_C              # d tau / d r
    pwx, pwy, pwz = wx - num * ux, wy - num * uy, wz - num * uz     # P w, P = I - u u^T
    pvx, pvy, pvz = vix - uv * ux, viy - uv * uy, viz - uv * uz     # P v_I'
    vpw = vix * pwx + viy * pwy + viz * pwz
    vpv = vix * pvx + viy * pvy + viz * pvz
    ua = ux * aix + uy * aiy + uz * aiz                              # u . a_I'
    # d u / d r = P (-I - v_I' (d tau / d r)) / rho;  d w / d r = -a_I' (d tau / d r) - [omega x]
    # d num / d r = -(P w + (v_I' . P w) d tau/d r) / rho - (u . a_I') d tau/d r + (-omega u_y, omega u_x, 0)
    gnx = -(pwx + vpw * qx) * inv_rho - ua * qx - OMEGA_E_RADPS * uy
    gny = -(pwy + vpw * qy) * inv_rho - ua * qy + OMEGA_E_RADPS * ux
    gnz = -(pwz + vpw * qz) * inv_rho - ua * qz
    # d den / d r = (-(P v_I' + (v_I' . P v_I') d tau/d r) / rho - (u . a_I') d tau/d r) / c
    gdx = (-(pvx + vpv * qx) * inv_rho - ua * qx) * INV_C
    gdy = (-(pvy + vpv * qy) * inv_rho - ua * qy) * INV_C
    gdz = (-(pvz + vpv * qz) * inv_rho - ua * qz) * INV_C
    rr_d = rr * inv_den                     # d(num/den) = (d num - rr d den) / den
    hx = gnx * inv_den - rr_d * gdx
    hy = gny * inv_den - rr_d * gdy
    hz = gnz * inv_den - rr_d * gdz
    # satellite velocity relative to the static receiver in the rotating frame: R(theta) v
    vrx = vx * c + vy * s
    vry = vy * c - vx * s
    # 5. the Newton step: tau + delta is the light time to second order in delta; the outputs move
    # by their derivatives: d rho / d tau = -u . v_I', d u / d tau = -P v_I' / rho,
    # d num / d tau = -(v_I' . P w) / rho - u . a_I', d den / d tau = (-(v_I' . P v_I') / rho - u . a_I') / c,
    # d (R v) / d tau = -R a + omega (R v)_y, -omega (R v)_x (R's own turn)
    delta = (rho * INV_C - tau) * inv_den
    dnum = -vpw * inv_rho - ua
    dden = (-vpv * inv_rho - ua) * INV_C
    rr = rr + delta * (dnum - rr * dden) * inv_den
    rho = rho - uv * delta
    k = delta * inv_rho
    ux, uy, uz = ux - k * pvx, uy - k * pvy, uz - k * pvz
    vrx, vry = (vrx - delta * (ax * c + ay * s - OMEGA_E_RADPS * vry),
                vry - delta * (ay * c - ax * s + OMEGA_E_RADPS * vrx))
    vz = vz - delta * az
    return rho, rr, grx, gry, grz, hx, hy, hz, ux, uy, uz, vrx, vry, vz


@numba.njit(cache=True, error_model="numpy", inline="always")
def tropo_delay_and_rate(zenith_m, dzenith_dh, upx, upy, upz, ux, uy, uz, vrx, vry, vrz, inv_rho, inv_r):
    """Slant troposphere delay T [m] and its rate [m/s] along line of sight u, for the local up
    vector, and the gradients of both with respect to the receiver position.

    With s = sin(el) = up . u, P = I - u u^T and v the relative satellite velocity:
      T = Z m(s),  dT/dt = Z m'(s) ds/dt,  ds/dt = up . P v / rho;
      dT/dr = m Z' up + Z m' ds/dr,  ds/dr = -P up / rho + (u - s up) / r_m;
      d(dT/dt)/dr = Z' m' ds/dt up + Z (m'' ds/dt ds/dr + m' d(ds/dt)/dr),
      d(ds/dt)/dr = (s P v + (u.v) P up + (up . P v) u) / rho^2 + (P v - (up . P v) up) / (rho r_m).
    Z' = d Z / d h; the (u - s up) / r_m term is the up vector's turn as the receiver moves
    (spherical approximation, r_m = |r|); the latitude dependence of Z is left out (~1e-3 of Z').
    Takes 1 / rho and 1 / r_m: multiplications where the formulas divide (14 divisions a row before).
    Returns (T, dT/dt, dT/dr [3], d(dT/dt)/dr [3]).
    """
    s = upx * ux + upy * uy + upz * uz
    m, dm, d2m = tropo_mapping(s)
    uv = ux * vrx + uy * vry + uz * vrz
    pvx, pvy, pvz = vrx - uv * ux, vry - uv * uy, vrz - uv * uz
    pux, puy, puz = upx - s * ux, upy - s * uy, upz - s * uz
    up_pv = upx * pvx + upy * pvy + upz * pvz
    ds_dt = up_pv * inv_rho
    # d s / d r
    dsx = -pux * inv_rho + (ux - s * upx) * inv_r
    dsy = -puy * inv_rho + (uy - s * upy) * inv_r
    dsz = -puz * inv_rho + (uz - s * upz) * inv_r
    gx = m * dzenith_dh * upx + zenith_m * dm * dsx
    gy = m * dzenith_dh * upy + zenith_m * dm * dsy
    gz = m * dzenith_dh * upz + zenith_m * dm * dsz
    inv_r2 = inv_rho * inv_rho
    inv_rr = inv_rho * inv_r
    ddx = (s * pvx + uv * pux + up_pv * ux) * inv_r2 + (pvx - up_pv * upx) * inv_rr
    ddy = (s * pvy + uv * puy + up_pv * uy) * inv_r2 + (pvy - up_pv * upy) * inv_rr
    ddz = (s * pvz + uv * puz + up_pv * uz) * inv_r2 + (pvz - up_pv * upz) * inv_rr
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
def dll_variance_coefficients(chip_rate_cps, bw_hz, spacing_chip, t_coh_s):
    """Code tracking (non-coherent early-minus-late DLL) thermal noise as a polynomial in
    u = N0 / C [s]: sigma^2 = lin u (1 + quad u) [m^2], from
    sigma^2 = B d / (2 C/N0) * (1 + 2 / (T C/N0 (2 - d))) chip^2 (Kaplan & Hegarty, eq. 8.57).
    Returns (lin [m^2 Hz], quad [Hz])."""
    chip_m = C_MPS / chip_rate_cps
    return chip_m * chip_m * bw_hz * spacing_chip / 2.0, 2.0 / (t_coh_s * (2.0 - spacing_chip))


@numba.njit(cache=True, error_model="numpy")
def fll_variance_coefficients(freq_hz, bw_hz, t_coh_s):
    """Carrier frequency tracking (FLL) thermal noise as range-rate, a polynomial in u = N0 / C:
    sigma^2 = lin u (1 + quad u) [m^2/s^2], from sigma_f = 1 / (2 pi T) sqrt(4 F B / C/N0
    (1 + 1 / (T C/N0))) Hz with F = 1 (high C/N0), times the wavelength. Returns (lin, quad)."""
    lam_m = C_MPS / freq_hz
    k = lam_m / (2.0 * math.pi * t_coh_s)
    return 4.0 * bw_hz * k * k, 1.0 / t_coh_s


@numba.njit(cache=True, error_model="numpy")
def n0_per_c_s(cn0_dbhz):
    """N0 / C [s] of a C/N0 in dB-Hz."""
    return 10.0 ** (-cn0_dbhz / 10.0)


@numba.njit(cache=True, error_model="numpy")
def dll_sigma_m(cn0_dbhz, chip_rate_cps, bw_hz, spacing_chip, t_coh_s):
    """Code tracking thermal noise, 1 sigma [m] (dll_variance_coefficients)."""
    lin, quad = dll_variance_coefficients(chip_rate_cps, bw_hz, spacing_chip, t_coh_s)
    u = n0_per_c_s(cn0_dbhz)
    return math.sqrt(lin * u * (1.0 + quad * u))


@numba.njit(cache=True, error_model="numpy")
def fll_sigma_mps(cn0_dbhz, freq_hz, bw_hz, t_coh_s):
    """Carrier frequency tracking thermal noise as range-rate, 1 sigma [m/s]
    (fll_variance_coefficients)."""
    lin, quad = fll_variance_coefficients(freq_hz, bw_hz, t_coh_s)
    u = n0_per_c_s(cn0_dbhz)
    return math.sqrt(lin * u * (1.0 + quad * u))


@numba.njit(cache=True, error_model="numpy", inline="always")
def iono_free_gains(f_a, f_b):
    """(g_a, g_b) of the ionosphere-free combination g_a x_a - g_b x_b of one observable on
    carriers f_a and f_b: g_a - g_b = 1 keeps the geometry, the clocks and the troposphere, and
    g_a / f_a^2 = g_b / f_b^2 cancels the first-order ionosphere (its delay on code, its advance on
    the carrier's rate alike)."""
    a2, b2 = f_a * f_a, f_b * f_b
    d = a2 - b2
    return a2 / d, b2 / d
