"""Error budget of a scenario: the solver's error with each error source alone, then all together.

What a navigation engineer reads before trusting a figure: which source dominates. Each source
alone runs over the same seeds (the sources draw from independent streams, so 'alone' and 'all'
see the same draws); the solver models the troposphere only when the troposphere is on.
"""

from __future__ import annotations

from dataclasses import replace

from .emulator import ERROR_SOURCES, Errors, Scenario, only_source
from .progress import progress_line


def budget_variants(sc: Scenario) -> list[tuple[str, Errors]]:
    """(source, errors) for each source alone with the scenario's own sizes, then ("all", the
    scenario's errors). Until 2026-12-20 'alone' started from the default sizes, so a typical
    day's budget showed the constant residual's ionosphere row."""
    return [(src, replace(sc.errors, **only_source(src))) for src in ERROR_SOURCES] + [("all", sc.errors)]


def error_budget(sc: Scenario, seeds, progress=None) -> list[dict]:
    """Rows {source, h50_m, h68_m, h95_m, up68_m, sigma_h_m, n} for each source alone and 'all'.
    A solve without an estimate counts as an infinite error (the percentiles see it; null in JSON)."""
    from .campaign.cases import solve_seeds
    from .campaign.definitions import json_safe, pct

    rows = []
    variants = budget_variants(sc)
    for k, (src, err) in enumerate(variants):
        recs = solve_seeds(replace(sc, errors=err), seeds)
        h = [r["h_m"] for r in recs]
        rows.append(json_safe({"source": src, "n": len(recs), "h50_m": pct(h, 50), "h68_m": pct(h, 68),
                               "h95_m": pct(h, 95), "up68_m": pct([abs(r["up_m"]) for r in recs], 68),
                               "sigma_h_m": pct([r["sigma_h_m"] for r in recs], 50)}))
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
    progress_line(f"  {done}/{total} sources", final=done == total)
