"""Run in a subprocess with NUMBA_NRT_STATS=1 (it must be set before numba starts): counts NRT
allocations of N solves inside an njit driver, so argument boxing is not counted."""

import json
import sys
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from numba.core.runtime import rtsys  # noqa: E402
from scenarios import USER_ECEF, exact_rows, iov_orbit, stack  # noqa: E402

from firmware_ref.api import SspSolver  # noqa: E402
from firmware_ref.nrt import drive_cold, drive_from  # noqa: E402


@numba.njit
def allocates(n):
    s = 0.0
    for _ in range(n):
        s += np.empty(3)[0] * 0.0
    return s


def count(fn, *args):
    a0 = rtsys.get_allocation_stats()
    fn(*args)
    a1 = rtsys.get_allocation_stats()
    return a1.alloc - a0.alloc, a1.free - a0.free


allocates(1)
out = {"control_ten": count(allocates, 10)}   # proves the counters count
parts = [exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 1.0), pass_id=0, bias_m=10.0),
         exact_rows(iov_orbit(), USER_ECEF, np.arange(41620.0, 41820.0, 1.0), pass_id=1, drift_mps=3.0)]
# the broadcast ionosphere model on (the typical day's Klobuchar set) runs the same path too
IONO = {"iono_model": 1, "iono_alpha0": 8.9e-9, "iono_alpha2": -5.9e-8, "iono_beta0": 88204.0,
        "iono_beta2": -371889.0, "iono_tod0_s": 64800.0}
# the clock as a process (the standard OCXO's densities) and continued over the gap (the prior),
# with the ionosphere so the chi-square test's five-state filter runs too
PROCESS = {"clock_process": 1, "clock_prior": 1, "clock_q_white_m2ps": 3.6e-3, "clock_q_rw_m2ps3": 7.1e-5, **IONO}
for solver, extra in ((0, {}), (1, {}), ("1-iono", IONO), ("1-clock-process", PROCESS)):
    s = SspSolver(solver=0 if solver == 0 else 1, **extra)
    s.load(stack(*parts))
    drive_cold(s.ws, s.st, 1)               # compile + warm up
    x0, y0, z0 = USER_ECEF + 3000.0
    drive_from(s.ws, s.st, 1, x0, y0, z0)
    one = count(drive_cold, s.ws, s.st, 1)
    many = count(drive_cold, s.ws, s.st, 20)
    warm = count(drive_from, s.ws, s.st, 20, x0, y0, z0)
    out[str(solver)] = {"one": one, "twenty": many, "warm_twenty": warm, "status": int(s.ws.status)}
print(json.dumps(out))
