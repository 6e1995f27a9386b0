"""Physical constants shared by the solver, the emulator and the logs (docs/conventions.md).

Everything here is a plain float so numba folds it into the kernels as a compile-time constant.
"""

C_MPS = 299792458.0                 # speed of light [m/s]
OMEGA_E_RADPS = 7.2921151467e-5     # WGS-84 Earth rotation rate [rad/s]
MU_M3PS2 = 3.986004418e14           # WGS-84 gravitational parameter [m^3/s^2]

WGS84_A_M = 6378137.0               # semi-major axis [m]
WGS84_F = 1.0 / 298.257223563       # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared

FREQ_X1_HZ = 1593.3225e6            # Pulsar X1 carrier
FREQ_X5_HZ = 1190.51625e6           # Pulsar X5 carrier
CHIP_RATE_X1_CPS = 1.023e6          # X1 primary code chip rate [chip/s] (paper Table 2)
CHIP_RATE_X5_CPS = 10.23e6          # X5 primary code chip rate [chip/s]
