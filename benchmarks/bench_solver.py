"""Benchmark: the reference solver against scipy.optimize.least_squares(method="lm").

Same problem, same start, same residual model, measured in the same run (the solver's robust
stages, exclusion and per-pass reweighting, and the ionosphere's scale are switched off: scipy has
none), with two baselines:
  numpy  - the residuals written the way a Python user would: vectorised numpy, the same model
           (light time, Earth rotation, light-time factor, troposphere and its rate);
  kernel - scipy driving the solver's own jitted residual kernel: the strictest comparison, it
           measures the estimator alone (scipy then pays mostly for its finite-difference Jacobian).
Prints time per solve, the ratios and the solution differences; then the cold start's time and
the Python edge of SspSolver.solve(). Not a test: machines are shared and noisy; run it on a
quiet machine and read the ratios, not the absolute times.

    python benchmarks/bench_solver.py [--repeat N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numba
import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenarios import USER_ECEF, exact_rows, iov_orbit, stack  # noqa: E402

from firmware_ref import solver as kern  # noqa: E402
from firmware_ref import workspace as wsp  # noqa: E402
from firmware_ref.api import SspSolver  # noqa: E402
from firmware_ref.constants import C_MPS, FREQ_X1_HZ, OMEGA_E_RADPS  # noqa: E402
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef  # noqa: E402
from firmware_ref.kernels.models import tropo_zenith_m  # noqa: E402
from firmware_ref.kernels.normal import ACC_CONSIDER, ACC_COST, ACC_WEIGHTED, accumulate  # noqa: E402
from firmware_ref.oscillators import class_densities  # noqa: E402

START_OFFSET_M = np.array([2000.0, -1500.0, 800.0])
# a baseline whose fix lands farther than this from ours did not solve the same problem to the end
# (scipy+kernel's finite differences see the kernel's single-precision residuals: 0.1-0.2 m apart)
SAME_FIX_M = 1.0


def noisy(cols, rng, sigma_pr=1.0, sigma_rr=0.02):
    c = dict(cols)
    c["pr_m"] = cols["pr_m"] + rng.normal(0, sigma_pr, cols["pr_m"].shape)
    c["dopp_hz"] = cols["dopp_hz"] - rng.normal(0, sigma_rr, cols["pr_m"].shape) * FREQ_X1_HZ / C_MPS
    c["cn0_dbhz"] = np.full(cols["pr_m"].shape, 45.0)
    return c


def cases(rng):
    single = noisy(exact_rows(iov_orbit(), USER_ECEF, np.linspace(100.0, 540.0, 600), bias_m=800.0,
                              drift_mps=-30.0, with_tropo=True), rng)
    windows = [(100.0, 540.0), (41620.0, 41820.0), (47180.0, 47600.0)]
    parts = [noisy(exact_rows(iov_orbit(), USER_ECEF, np.arange(a, b, 2.0), pass_id=k,
                              bias_m=100.0 * (k + 1), drift_mps=5.0 - 3.0 * k, with_tropo=True), rng)
             for k, (a, b) in enumerate(windows)]
    return {"single pass, 600 epochs": stack(single), "three passes, 430 epochs": stack(*parts)}


def interleaved_best(calls: dict, rounds: int = 5) -> dict:
    """Seconds per call of each entry of ``calls`` (name -> (fn, repeat)): the best of ``rounds``
    batches, the least disturbed estimate on a shared machine (every solver timed the same way).
    Within a round the entries' batches are taken in turn, so that a slow stretch of the machine
    touches all of them alike and their ratio holds (timed one solver after the other, the ratio
    moved 38x -> 70x between runs a minute apart: scipy's own time 23 -> 43 ms)."""
    best = {name: float("inf") for name in calls}
    for _ in range(rounds):
        for name, (fn, repeat) in calls.items():
            t0 = time.perf_counter()
            for _ in range(repeat):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / repeat)
    return best


def ours_once(s: SspSolver):
    """One warm solve of ours from the benchmark's start, as a callable: called with the records'
    handles, as SspSolver calls it (workspace.handle; the records themselves add ~25 us of numba's
    argument typing to every call)."""
    start = USER_ECEF + START_OFFSET_M
    ws, handles = s.ws, (wsp.handle(s.ws), wsp.handle(s.st))

    def once():
        ws.x[:3] = start
        return kern.solve_from(*handles)

    return once


def row_sigmas(ws, st):
    """Every loaded row's sigmas (pseudorange, range-rate) as the solve computes them."""
    n = int(ws.n_meas)
    sig_pr, sig_rr = np.zeros(n), np.zeros(n)
    kern.prepare(ws, st)
    kern.row_sigmas(ws, st, sig_pr, sig_rr)
    return sig_pr, sig_rr


def numpy_residuals(ws, st, meas):
    """The measurement model of docs/conventions.md in vectorised numpy, over the loaded rows, with the
    rows' own satellite states at transmit time (a log v1 file's): the baseline a Python user
    would write (it agrees with the kernel to ~1e-9 m)."""
    n = int(ws.n_meas)
    s_pos, s_vel = meas.sat_pos_m.copy(), meas.sat_vel_mps.copy()
    has_pr = (ws.meas_flags[:n] & wsp.HAS_PR) != 0
    has_rr = (ws.meas_flags[:n] & wsp.HAS_DOPP) != 0
    sig_pr, sig_rr = row_sigmas(ws, st)
    pr, sig_pr = ws.meas_pr_m[:n][has_pr], sig_pr[has_pr]
    rr_obs, sig_rr = ws.meas_rr_mps[:n][has_rr], sig_rr[has_rr]
    p = ws.meas_pass[:n]
    dt = ws.meas_t_s[:n] - ws.pass_t0_s[p]
    w = OMEGA_E_RADPS
    v_in = s_vel + w * np.column_stack([-s_pos[:, 1], s_pos[:, 0], np.zeros(n)])

    def rot(v, th):
        c, s = np.cos(th), np.sin(th)
        return np.column_stack([v[:, 0] * c + v[:, 1] * s, v[:, 1] * c - v[:, 0] * s, v[:, 2]])

    def residuals(x):
        r = x[:3]
        tau = np.linalg.norm(s_pos - r, axis=1) / C_MPS
        for _ in range(4):
            tau = np.linalg.norm(rot(s_pos, w * tau) - r, axis=1) / C_MPS
        th = w * tau
        d = rot(s_pos, th) - r
        rho = np.linalg.norm(d, axis=1)
        u = d / rho[:, None]
        vi = rot(v_in, th)
        wv = vi - w * np.array([-r[1], r[0], 0.0])
        rr = np.einsum("ij,ij->i", u, wv) / (1.0 + np.einsum("ij,ij->i", u, vi) / C_MPS)
        lat, lon, h = geodetic_from_ecef(*r)
        zen = tropo_zenith_m(lat, h) if st.use_tropo else 0.0
        up = np.array(enu_basis(lat, lon)[6:9])
        sin_el = np.clip(u @ up, 0.0, None)
        q = 0.002001 + sin_el**2
        vr = rot(s_vel, th)
        ds_dt = (vr - np.einsum("ij,ij->i", u, vr)[:, None] * u) @ up / rho
        trop = zen * 1.001 / np.sqrt(q)
        trop_rate = zen * (-1.001 * sin_el / q**1.5) * ds_dt
        bias, drift = x[3 + 2 * p], x[4 + 2 * p]
        r_pr = (pr - (rho + trop + bias + drift * dt)[has_pr]) / sig_pr
        r_rr = (rr_obs - (rr + trop_rate + drift)[has_rr]) / sig_rr
        return np.concatenate([r_pr, r_rr])

    return residuals


def kernel_residuals(ws, st, _meas):
    """scipy driving the solver's own residual kernel (ACC_COST mode; its residuals are stored in
    single precision, so scipy's finite differences use steps well above their rounding)."""
    n = int(ws.n_meas)
    has_pr = (ws.meas_flags[:n] & wsp.HAS_PR) != 0
    has_rr = (ws.meas_flags[:n] & wsp.HAS_DOPP) != 0
    full = np.zeros(ws.x.shape[0])
    sig_pr, sig_rr = row_sigmas(ws, st)
    sig_pr, sig_rr = sig_pr[has_pr], sig_rr[has_rr]

    def residuals(x):
        full[: x.size] = x
        kern.accumulate(ws, st, full, kern.ACC_COST, ws.normal, ws.rhs, ws.normal_trial)
        return np.concatenate([ws.meas_res_pr_m[:n][has_pr] / sig_pr,
                               ws.meas_res_rr_mps[:n][has_rr] / sig_rr]).astype(float)

    return residuals


def scipy_once(s: SspSolver, make_residuals, meas):
    """One scipy least_squares solve of the same problem from the same start (the position offset,
    the clocks initialised the way the solver does it), as a callable."""
    ws, st = s.ws, s.st
    ws.x[:3] = USER_ECEF + START_OFFSET_M
    kern.prepare(ws, st)
    kern.init_clocks(ws, st)
    # rounded to the millimetre: scipy's path (its number of evaluations, 5 or 7 here) moves with
    # its start's last bits, which the clock initialisation's arithmetic (fused or not) sets
    x0 = np.round(ws.x[: int(ws.n_state)], 3)
    fun = make_residuals(ws, st, meas)

    def once():
        return least_squares(fun, x0, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12)

    return once


def time_cold_and_edge(meas, repeat: int):
    """A cold start (default settings: the scan, every candidate, the robust stages), a warm solve
    with the same settings from the benchmark's start (the robust stages on, as a user runs it), and the
    Python edge of SspSolver.solve(): everything but the kernel call, from the same start, with the
    benchmark's own noise as the fixed sigmas (so that the start's fit passes its chi-square test
    and no cold start follows)."""
    s = SspSolver(use_tropo=1)
    s.load(meas)
    handles = wsp.handle(s.ws), wsp.handle(s.st)
    kern.solve_cold(*handles)
    t_cold = interleaved_best({"cold": (lambda: kern.solve_cold(*handles), max(1, repeat // 4))})["cold"]
    warm = ours_once(s)
    warm()
    t_warm = interleaved_best({"warm": (warm, repeat)})["warm"]
    e = SspSolver(use_tropo=1, weight_mode=0, sigma_pr_m=1.0, sigma_rr_mps=0.02)
    e.load(meas)
    start = USER_ECEF + START_OFFSET_M

    def kernel_only():
        e.ws.x[:3] = start
        return kern.solve_init(e.ws, e.st)

    code = kernel_only()
    e.solve(start)
    # the edge alone: solve() with its kernel call answered by the kernel's last status (an
    # instance attribute shadows the method), so the figure is not the difference of two timings
    # ~1 ms each, whose noise here is larger than the edge
    e._solve_once = lambda _init: code
    try:
        t_edge = interleaved_best({"edge": (lambda: e.solve(start), repeat)})["edge"]
    finally:
        del e._solve_once
    return t_cold, t_warm, t_edge, int(s.ws.status)


@numba.njit(error_model="numpy")
def _passes(ws, st, mode, n):
    """n passes over the rows in one accumulation mode, inside compiled code (a call from Python
    would add its argument boxing to every pass)."""
    chi2 = 0.0
    for _ in range(n):
        c, _cost = accumulate(ws, st, ws.x, mode, ws.normal, ws.rhs, ws.normal_trial)
        chi2 += c
    return chi2


PASS_KINDS = (("cost", ACC_COST), ("weighted", ACC_WEIGHTED), ("weighted+consider", ACC_WEIGHTED | ACC_CONSIDER))


def ns_per_row(meas, repeat: int, **settings) -> list[float]:
    """Nanoseconds a row of each pass kind (PASS_KINDS) at the solution of ``meas``: the best of
    five batches of 10 x repeat passes."""
    s = SspSolver(use_tropo=1, fde=0, reweight=0, **settings)
    s.load(meas)
    s.ws.x[:3] = USER_ECEF + START_OFFSET_M
    kern.solve_from(s.ws, s.st)
    n = int(s.ws.n_meas)
    out = []
    for _name, mode in PASS_KINDS:
        _passes(s.ws, s.st, mode, 1)
        t = interleaved_best({"pass": (lambda m=mode: _passes(s.ws, s.st, m, 10 * repeat), 1)})["pass"]
        out.append(t / (10 * repeat) / n * 1e9)
    return out


def process_vs_white(meas, repeat: int) -> tuple[float, float, int, int]:
    """Warm solves (the robust stages off) of ``meas`` with bias and drift constant over each pass
    and with the clock as a process (a standard OCXO's densities), timed interleaved: (white ms,
    process ms, their iterations)."""
    solvers = {}
    for name, extra in (("white", {}), ("process", {"clock_process": 1, **class_densities("ocxo")})):
        s = SspSolver(use_tropo=1, fde=0, reweight=0, **extra)
        s.load(meas)
        once = ours_once(s)
        once()
        solvers[name] = (s, once)
    t = interleaved_best({k: (once, repeat) for k, (_s, once) in solvers.items()})
    return (t["white"] * 1e3, t["process"] * 1e3, int(solvers["white"][0].ws.iterations),
            int(solvers["process"][0].ws.iterations))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=20, help="solves timed per case (default 20)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(5)
    print(f"workspace: {wsp.footprint_bytes()} bytes (N_MAX 2048, K_MAX 4); "
          f"{wsp.footprint_bytes(1024, 4)} at N_MAX 1024")
    print(f"{'case':26s} {'ours':>9s} {'it':>3s} | {'scipy+numpy':>11s} {'ratio':>6s} {'|dpos|':>8s} {'nfev':>5s} "
          f"| {'scipy+kernel':>12s} {'ratio':>6s} {'|dpos|':>8s} {'nfev':>5s}   (times per solve, ms; |dpos| in m; "
          "nfev: scipy's residual evaluations, which move with its start's last bits)")
    for name, meas in cases(rng).items():
        # the plain estimator, as scipy runs it: no exclusion or reweighting rounds, and the numpy
        # baseline's model (no ionosphere: its scale, estimated by default, off)
        s = SspSolver(use_tropo=1, fde=0, reweight=0, iono_estimate=0)
        s.load(meas)
        baselines = {"scipy+numpy": scipy_once(s, numpy_residuals, meas),
                     "scipy+kernel": scipy_once(s, kernel_residuals, meas)}
        ours = ours_once(s)
        code = ours()                  # compiled (or loaded from the numba cache), caches warm
        x_ours, iters = s.ws.x[: s.ws.n_state].copy(), int(s.ws.iterations)
        fits = {label: once() for label, once in baselines.items()}
        calls = {"ours": (ours, args.repeat), **{k: (f, max(1, args.repeat // 4)) for k, f in baselines.items()}}
        t = interleaved_best(calls)
        row = f"{name:26s} {t['ours'] * 1e3:9.3f} {iters:3d}"
        apart = []
        for label in baselines:
            dpos = np.linalg.norm(x_ours[:3] - fits[label].x[:3])
            row += f" | {t[label] * 1e3:12.2f} {t[label] / t['ours']:5.0f}x {dpos:8.1e} {fits[label].nfev:5d}"
            if dpos > SAME_FIX_M:
                apart.append(label)
        print(row + f"   (status {code})")
        if apart:
            # a ratio against a solve that stopped elsewhere times a different amount of work
            print(f"  {name}: {' and '.join(apart)} stopped more than {SAME_FIX_M:g} m from this solver's fix: "
                  "that ratio does not compare the same solve")
    print(f"{'case':26s} {'cold start':>10s} {'warm':>7s} {'edge':>8s}   (default settings, the robust stages "
          "on: a cold start and a solve from the start above, in ms; SspSolver.solve() less the kernel, in us)")
    for name, meas in cases(np.random.default_rng(5)).items():
        t_cold, t_warm, t_edge, code = time_cold_and_edge(meas, args.repeat)
        print(f"{name:26s} {t_cold * 1e3:10.2f} {t_warm * 1e3:7.3f} {t_edge * 1e6:8.1f}   (status {code})")
    print(f"{'case':26s} {'scale':>9s} " + " ".join(f"{k:>18s}" for k, _m in PASS_KINDS)
          + "   (ns a row of each pass over the rows; scale: each pass's ionosphere scale estimated, the default)")
    for name, meas in cases(np.random.default_rng(5)).items():
        for est in (0, 1):
            t = ns_per_row(meas, args.repeat, iono_estimate=est)
            print(f"{name:26s} {'on' if est else 'off':>9s} " + " ".join(f"{v:18.1f}" for v in t))
        t = ns_per_row(meas, args.repeat, clock_process=1, **class_densities("ocxo"))
        print(f"{name:26s} {'process':>9s} " + " ".join(f"{v:18.1f}" for v in t) + "   (the clock as a process)")
    print(f"{'case':26s} {'white':>9s} {'process':>9s} {'ratio':>6s}   (warm solves in ms, the robust stages off, the "
          "scale on; process: the clock's wander in the estimator, a standard OCXO's densities; iterations)")
    for name, meas in cases(np.random.default_rng(5)).items():
        t_w, t_p, it_w, it_p = process_vs_white(meas, args.repeat)
        print(f"{name:26s} {t_w:9.3f} {t_p:9.3f} {t_p / t_w:5.2f}x   ({it_w} and {it_p} iterations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
