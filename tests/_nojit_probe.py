"""Solve one case and print status and state as JSON (run with and without NUMBA_DISABLE_JIT)."""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from scenarios import USER_ECEF, exact_rows, iov_orbit, stack  # noqa: E402

from firmware_ref.api import SspSolver  # noqa: E402

rng = np.random.default_rng(7)
# 147 epochs, 294 observations: more than a uint8 counts (numpy's promotion of the workspace's
# uint8 flags once overflowed the observation count here, and only without the JIT)
cols = exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 3.0), bias_m=20.0, drift_mps=-4.0,
                  with_tropo=True)
cols["pr_m"] = cols["pr_m"] + rng.normal(0.0, 2.0, cols["pr_m"].shape)
cols["dopp_hz"] = cols["dopp_hz"] + rng.normal(0.0, 0.1, cols["dopp_hz"].shape)
cols["cn0_dbhz"] = np.full(cols["pr_m"].shape, 44.0)
out = {}
# without the ionosphere scale (its int32 pass count would hide the uint8 overflow above), and with
# the broadcast ionosphere model on (a typical day's Klobuchar set) and its scale, the default
TYPICAL_DAY_SET = {"iono_model": 1, "iono_alpha0": 8.9e-9, "iono_alpha2": -5.9e-8, "iono_beta0": 88204.0,
                   "iono_beta2": -371889.0, "iono_tod0_s": 64800.0}
# and the clock as a process (a standard OCXO's densities) with the test's five-state filter
PROCESS = {"clock_process": 1, "clock_q_white_m2ps": 3.6e-3, "clock_q_rw_m2ps3": 7.1e-5, **TYPICAL_DAY_SET}
for name, extra in (("plain", {"iono_estimate": 0}), ("iono", TYPICAL_DAY_SET), ("clock-process", PROCESS)):
    s = SspSolver(**extra)
    s.load(stack(cols))
    sol = s.solve(USER_ECEF + np.array([2000.0, -1500.0, 800.0]))
    out[name] = {"status": int(sol.status), "iterations": sol.iterations, "state": s.ws.x[:5].tolist(),
                 "cov_diag": np.diag(sol.cov_state).tolist(), "chi2_test": sol.chi2_test}
print(json.dumps(out))
