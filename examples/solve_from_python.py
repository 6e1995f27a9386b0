"""The solver from Python: numpy columns to a fix in a few lines, then the way a receiver feeds it,
row by row, with the fix and its sigma tightening as the pass goes on.

    python examples/solve_from_python.py
"""

import numpy as np

from firmware_ref.api import Measurements, SspSolver, enu_error
from firmware_ref.status import Status
from host_tools.emulator import emulate
from host_tools.scenarios import scenario

# An emulated Pulsar-0 pass over Montreal (any log v1 file read with firmware_ref.measlog.read_log
# gives the same Measurements). Its columns are plain numpy arrays:
session = emulate(scenario("iov-outdoor"), seed=1)
m = session.meas
print(f"{len(m)} rows: t_rx_s {m.t_rx_s[0]:.0f}..{m.t_rx_s[-1]:.0f} s, satellites {sorted(set(m.sv.tolist()))}")

# 1. All at once: columns in, solution out. Without an ephemeris the solver fits one from the
#    rows' satellite states (the emulator hands its broadcast ephemeris along as m.ephemeris).
columns = Measurements.from_columns(t_rx_s=m.t_rx_s, sv=m.sv, pass_id=m.pass_id, pr_m=m.pr_m, dopp_hz=m.dopp_hz,
                                    cn0_dbhz=m.cn0_dbhz, freq_hz=m.freq_hz, ephemeris=m.ephemeris)
solver = SspSolver()
solver.load(columns)
fix = solver.solve()                      # cold start: no prior position
e, n, u = enu_error(fix.ecef_m, session.user_ecef)
print(f"batch: {fix.status.name}, lat {fix.lla[0]:.5f} lon {fix.lla[1]:.5f}, "
      f"error {np.hypot(e, n):.1f} m horizontal (sigma_h {fix.sigma_h_m:.1f} m formal)")

# 2. As a receiver runs it: the ephemeris segments first, then each measurement as tracking
#    reports it; a solve every two minutes of data, each from the previous fix.
live = SspSolver()
eph = m.ephemeris
for j in range(len(eph)):
    live.push_segment(int(eph.sv[j]), float(eph.t0_s[j]), float(eph.t1_s[j]), eph.coef[j])
prior = None
next_solve = m.t_rx_s[0] + 120.0
for i in range(len(m)):
    status = live.push(m.t_rx_s[i], m.sv[i], m.pass_id[i], m.pr_m[i], m.dopp_hz[i], m.cn0_dbhz[i], m.freq_hz[i])
    if status.value < 0:
        print(f"row {i} refused: {live.last_refusal}")
    if m.t_rx_s[i] >= next_solve or i == len(m) - 1:
        sol = live.solve(prior)
        if sol.status.has_estimate:
            prior = sol.ecef_m if sol.status == Status.CONVERGED else prior   # a capped fit is no prior
            e, n, u = enu_error(sol.ecef_m, session.user_ecef)
            print(f"after {m.t_rx_s[i] - m.t_rx_s[0]:4.0f} s ({i + 1:3d} rows): {sol.status.name:9s} "
                  f"error {np.hypot(e, n):7.1f} m, sigma_h {sol.sigma_h_m:7.1f} m")
        else:
            print(f"after {m.t_rx_s[i] - m.t_rx_s[0]:4.0f} s ({i + 1:3d} rows): {sol.status.name} (no estimate yet)")
        next_solve += 120.0
