"""The SSP solver's entry points: what a host (the Python edge, the CAN node, a port's test
runner) calls. The kernels live in ``kernels/``, one module per concern (and per C file of a port):

    ephemeris    Chebyshev segments per satellite: push, find, evaluate (position and velocity)
    buffer       measurement rows: push (tied to the segment covering each), reset
    models       light time, Earth rotation, range-rate, troposphere, tracking-noise sigmas
    geometry     WGS-84 frame conversions
    prepare      settings check, sigmas per row, pass table, observation counts
    normal       residuals and normal equations, block by block
    linalg       Cholesky factor, solve, inverse (fixed size, pivot-checked)
    estimators   clock initialisation, Gauss-Newton, Levenberg-Marquardt
    robust       per-pass reweighting, fault detection and exclusion
    covariance   covariance, residual statistics, integrity outputs
    solve        one solve from a given start
    coldstart    cold-start candidates, solve_cold, solve_init (a start with a cold fallback)

Every kernel takes the workspace record ``ws`` (workspace.py) and the settings record ``st``
(settings.py), returns an integer status (status.py) and never allocates or raises (numba's
"numpy" error model: a division by zero gives inf or nan, as in C). The solves (solve_from,
solve_init, solve_cold) take either record or the 1-element array it lives in (workspace.handle):
numba dispatches the array from Python in ~1 us, the workspace record in ~15 us (kernels/record.py).
State layout (sizes.py): x[0:3] receiver ECEF position [m], then per pass p: x[3 + 2p] clock bias
[m] and x[4 + 2p] clock drift [m/s]. Only the leading ``ws.n_state`` entries are active.
"""

import numba

from .kernels import coldstart as _coldstart
from .kernels import solve as _solve
from .kernels.buffer import (
    CN0_MAX_DBHZ,
    buffer_clock_adjust,
    buffer_push,
    buffer_push_rows,
    buffer_reset,
    eph_push_table,
)
from .kernels.coldstart import cold_start_candidates
from .kernels.covariance import FLAG_CHI2_FAILED, FLAG_WEAK_GEOMETRY
from .kernels.ephemeris import (
    SAT_RADIUS_MAX_M,
    SAT_RADIUS_MIN_M,
    SAT_SPEED_MAX_MPS,
    SV_MAX,
    eph_find,
    eph_push,
    eph_reset,
    eph_state,
)
from .kernels.estimators import init_clocks
from .kernels.linalg import cholesky, cholesky_inverse, cholesky_solve
from .kernels.normal import ACC_COST, ACC_SANDWICH, ACC_UNWEIGHTED, ACC_WEIGHTED, accumulate
from .kernels.prepare import prepare, row_sigmas, settings_check
from .kernels.record import as_record


@numba.njit(cache=True, error_model="numpy")
def solve_from(ws, st):
    """kernels.solve.solve_from, on records or their handles."""
    return _solve.solve_from(as_record(ws), as_record(st))


@numba.njit(cache=True, error_model="numpy")
def solve_init(ws, st):
    """kernels.coldstart.solve_init, on records or their handles."""
    return _coldstart.solve_init(as_record(ws), as_record(st))


@numba.njit(cache=True, error_model="numpy")
def solve_cold(ws, st):
    """kernels.coldstart.solve_cold, on records or their handles."""
    return _coldstart.solve_cold(as_record(ws), as_record(st))


__all__ = [
    "ACC_COST", "ACC_SANDWICH", "ACC_UNWEIGHTED", "ACC_WEIGHTED", "CN0_MAX_DBHZ", "FLAG_CHI2_FAILED",
    "FLAG_WEAK_GEOMETRY", "SAT_RADIUS_MAX_M", "SAT_RADIUS_MIN_M", "SAT_SPEED_MAX_MPS", "SV_MAX", "accumulate",
    "buffer_clock_adjust", "buffer_push", "buffer_push_rows", "buffer_reset", "cholesky", "cholesky_inverse",
    "cholesky_solve",
    "cold_start_candidates", "eph_find", "eph_push", "eph_push_table", "eph_reset", "eph_state", "init_clocks",
    "prepare", "row_sigmas", "settings_check", "solve_cold", "solve_from", "solve_init",
]
