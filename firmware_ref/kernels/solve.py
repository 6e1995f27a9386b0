"""Solve from a given start: preparation, clock initialisation, the estimator, the robust
stages, covariance and the plausibility check."""

import numba

from .. import status as st_codes
from .covariance import _covariance
from .estimators import _iterate, _record, init_clocks
from .geometry import geodetic_from_ecef
from .prepare import prepare
from .robust import _clear_exclusions, _fault_exclusion, _reweight_passes


@numba.njit(cache=True, error_model="numpy")
def solve_from(ws, st):
    """Solve from the position in ws.x[0:3] (clocks initialised from the data).

    Returns the status, also stored in ws.status; on status >= 0 ws.x, ws.cov and the outputs
    hold the estimate.
    """
    _clear_exclusions(ws)
    s = prepare(ws, st)
    if s != st_codes.CONVERGED:
        ws.status = s
        ws.iterations = 0
        return s
    for k in range(ws.iter_cost.shape[0]):
        _record(ws, k, 0.0, 0.0, 0.0, False)
    ws.record_len = 0
    for a in range(ws.n_state, ws.x.shape[0]):
        ws.x[a] = 0.0
    init_clocks(ws, st)
    s = _iterate(ws, st)
    # the covariance's pass leaves every row's residual at the estimate: the robust stages start
    # from those (one pass over the rows less each), and the covariance is formed again only when
    # they moved the estimate or its weights
    c = _covariance(ws, st) if s >= 0 else st_codes.CONVERGED
    current = True   # the rows' residuals and the covariance are those at ws.x
    if s >= 0 and st.reweight:
        s, changed = _reweight_passes(ws, st, s)
        current = not changed
    if s >= 0 and st.fde:
        s, changed = _fault_exclusion(ws, st, s, current)
        current = current and not changed
    if s >= 0 and not current:
        c = _covariance(ws, st)
    if s >= 0 and c != st_codes.CONVERGED:
        s = c
    if s >= 0 and not _plausible(ws, st):
        s = st_codes.DIVERGED
    ws.status = s
    return s


@numba.njit(cache=True, error_model="numpy")
def _plausible(ws, st):
    """The estimate is somewhere a receiver can be: its height in [height_min_m, height_max_m]."""
    _lat, _lon, h = geodetic_from_ecef(ws.x[0], ws.x[1], ws.x[2])
    return st.height_min_m <= h <= st.height_max_m
