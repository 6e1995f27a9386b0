"""Error budget of a scenario: the solver's error with each error source alone, then all together.

What a navigation engineer reads before trusting a figure: which source dominates. Each source
alone runs over the same seeds (the sources draw from independent streams, so 'alone' and 'all'
see the same draws); the solver models the troposphere only when the troposphere is on.
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

from firmware_ref.api import SspSolver, enu_error

from .emulator import ERROR_SOURCES, Errors, Scenario, emulate


def error_budget(sc: Scenario, seeds: range, progress=None) -> list[dict]:
    """Rows {source, h50_m, h68_m, h95_m, up68_m, sigma_h_m, n} for each source alone and 'all'."""
    rows = []
    variants = [(src, replace(Errors.none(), **{src: True})) for src in ERROR_SOURCES]
    variants.append(("all", sc.errors))
    for k, (src, err) in enumerate(variants):
        h, up, sig = [], [], []
        for seed in seeds:
            ses = emulate(replace(sc, errors=err), seed)
            s = SspSolver(use_tropo=1 if err.troposphere else 0)
            s.load(ses.meas)
            sol = s.solve()
            if sol.ecef_m is None:
                continue
            e = enu_error(sol.ecef_m, ses.user_ecef)
            h.append(float(np.hypot(e[0], e[1])))
            up.append(abs(float(e[2])))
            sig.append(sol.sigma_h_m)
        rows.append({"source": src, "n": len(h),
                     "h50_m": float(np.median(h)) if h else None,
                     "h68_m": float(np.percentile(h, 68)) if h else None,
                     "h95_m": float(np.percentile(h, 95)) if h else None,
                     "up68_m": float(np.percentile(up, 68)) if up else None,
                     "sigma_h_m": float(np.median(sig)) if sig else None})
        if progress:
            progress(k + 1, len(variants))
    return rows


def format_budget(name: str, rows: list[dict]) -> str:
    lines = [f"error budget of {name}: horizontal error [m] with each source alone, then all "
             "(solver: LM, C/N0 weights, cold start)",
             f"{'source':16s} {'h50':>9s} {'h68':>9s} {'h95':>9s} {'up68':>9s} {'sigma_h':>8s} {'runs':>5s}"]
    for r in rows:
        def f(v):
            return f"{v:9.2f}" if v is not None else "      n/a"
        lines.append(f"{r['source']:16s} {f(r['h50_m'])} {f(r['h68_m'])} {f(r['h95_m'])} {f(r['up68_m'])} "
                     f"{f(r['sigma_h_m'])[1:]} {r['n']:5d}")
    return "\n".join(lines)


def stderr_progress(done: int, total: int) -> None:
    print(f"\r  {done}/{total} sources", end="\n" if done == total else "", file=sys.stderr, flush=True)
