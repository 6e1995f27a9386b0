"""Allocation counting for the solve path: NRT allocations per solve, measured inside an njit
driver so the arguments' boxing is not counted (what the HIL harness reports for the reference
device, and what the tests assert is 0)."""

from __future__ import annotations

import numba
import numpy as np

from . import solver as kern


@numba.njit(cache=True, error_model="numpy")
def drive_cold(ws, st, n):
    """n cold-start solves in one compiled loop (the tests' allocation probe uses these too)."""
    s = 0
    for _ in range(n):
        s += kern.solve_cold(ws, st)
    return s


@numba.njit(cache=True, error_model="numpy")
def drive_from(ws, st, n, x0, y0, z0):
    s = 0
    for _ in range(n):
        ws.x[0], ws.x[1], ws.x[2] = x0, y0, z0
        s += kern.solve_from(ws, st)
    return s


def _stats_on() -> bool:
    """NUMBA_NRT_STATS=1 at start-up, or numba's runtime switch (not public API; None if absent)."""
    try:
        from numba.core.runtime import _nrt_python
    except ImportError:
        return False
    if not _nrt_python.memsys_stats_enabled():
        _nrt_python.memsys_enable_stats()
    return bool(_nrt_python.memsys_stats_enabled())


def allocations_per_solve(ws, st, init_ecef=None, n: int = 5) -> float | None:
    """NRT allocations per solve after warm-up (None when the counters cannot be switched on)."""
    if not _stats_on():
        return None
    from numba.core.runtime import rtsys

    if init_ecef is None:
        drive_cold(ws, st, 1)
        a = rtsys.get_allocation_stats()
        drive_cold(ws, st, n)
    else:
        x0, y0, z0 = map(float, np.asarray(init_ecef))
        drive_from(ws, st, 1, x0, y0, z0)
        a = rtsys.get_allocation_stats()
        drive_from(ws, st, n, x0, y0, z0)
    b = rtsys.get_allocation_stats()
    return (b.alloc - a.alloc) / n
