"""The named campaigns: which chunks each runs and how its records become tables and plots.

Each campaign writes into its output folder: ``records.csv`` (one line a solve), ``summary.json``
(the table's numbers), ``table.md`` (the Markdown the results page quotes) and PNG plots.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..emulator import ERROR_SOURCES, Scenario, only_source
from ..orbits import constellation
from ..scenarios import scenario
from .cases import error_config
from .engine import Chunk

CASES = "host_tools.campaign.cases"
GROSS_M = 10_000.0          # a fix this far off is a gross error (Table 3 counts them)

# the paper's Table 3: (latitude, passes) -> (1-sigma, 2-sigma) horizontal error [m]; inf is "> 1000"
PAPER_TABLE3 = {(0, 1): (404, math.inf), (0, 2): (8, 72), (0, 3): (4.6, 6.3),
                (30, 1): (800, math.inf), (30, 2): (5.5, 18), (30, 3): (4.2, 4.6),
                (60, 1): (956, math.inf), (60, 2): (3.4, 7), (60, 3): (2.3, 3.2)}
# Table 4 (signed errors of one live pass each) and Table 5 (indoor logs, horizontal)
PAPER_TABLE4 = {"outdoor": {"east": 2.13, "north": 4.86, "up": 17.61, "h": 5.30, "3d": 18.39},
                "indoor": {"east": -3.82, "north": -38.51, "up": 93.31, "h": 38.70, "3d": 101.02}}
PAPER_TABLE5 = [("27 Sep 2025", "3rd Floor Window", 2.1), ("7 Nov 2025", "5th Floor Stairwell", 2.0),
                ("17 Nov 2025", "5th Floor Stairwell", 0.6), ("18 Nov 2025", "5th Floor Stairwell", 1.1),
                ("24 Nov 2025", "5th Floor Stairwell", 3.0)]

FOC_SATELLITES = [sv for sv, _ in constellation("pulsar-foc")]


def pct(values, q: float) -> float:
    """The q-th percentile as an order statistic (no interpolation, so failed solves, infinite,
    count as the worst case instead of turning the interpolation into NaN)."""
    v = np.asarray(values, dtype=float)
    return float(np.percentile(v, q, method="inverted_cdf")) if v.size else math.nan


def json_safe(v):
    """Summaries are strict JSON: an infinite or NaN figure (no estimate; the paper's "> 1000")
    becomes null."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_summary(summary: dict, out: Path) -> None:
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n")


def fmt_m(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if v > 1000:
        return "> 1000"
    return f"{v:.1f}" if v >= 10 else f"{v:.2f}"


def md_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def budget_md(sc: Scenario, init: str) -> str:
    cfg = error_config(sc, init)
    return "Error budget of the emulator for these cases:\n\n" + "\n".join(f"- {k}: {v}" for k, v in cfg.items())


def write_records(records: list[dict], path: Path) -> None:
    keys: list[str] = []
    for r in records:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(records)


@dataclass
class Campaign:
    name: str
    description: str
    chunks: Callable[[dict], list[Chunk]]
    report: Callable[[list[dict], dict, Path], str]     # writes files, returns the Markdown
    options: dict                                        # option -> (default, help)


# ---------------------------------------------------------------------------------------------
# Table 3 and Figure 1


def _table3_chunks(o: dict) -> list[Chunk]:
    svs = FOC_SATELLITES[: o["satellites"]] if o["satellites"] else FOC_SATELLITES
    per = max(1, int(o["chunk_satellites"]))
    out = []
    for lat in o["lats"]:
        for i in range(0, len(svs), per):
            group = svs[i:i + per]
            out.append(Chunk(f"lat{lat:g}-sv{group[0]}-{group[-1]}", f"{CASES}:satellite_passes_chunk",
                             dict(lat_deg=float(lat), svs=group, days=o["days"], seed=o["seed"],
                                  rate_hz=o["rate"], oscillator=o["oscillator"],
                                  oscillator_scale=o.get("oscillator_scale", 1.0), label=o.get("label", ""),
                                  clock_prior=bool(o.get("clock_prior", 0)),
                                  clk_adj=bool(o.get("clk_adj", 1)),
                                  iono_estimate=int(o.get("iono_estimate", 1)))))
    return out


def _cdf_plot(groups: dict, path: Path, title: str, xlabel: str = "horizontal error [m]") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lats = sorted({k[0] for k in groups})
    fig, axes = plt.subplots(1, len(lats), figsize=(4.2 * len(lats), 3.6), sharey=True, squeeze=False)
    for ax, lat in zip(axes[0], lats):
        for n in (1, 2, 3):
            h = np.sort(np.asarray(groups.get((lat, n), []), dtype=float))
            if not h.size:
                continue
            ax.step(np.clip(h, 0.1, 1e7), np.arange(1, h.size + 1) / h.size, where="post", label=f"{n}-pass")
        ax.set_xscale("log")
        ax.axhline(0.68, color="0.6", lw=0.6, ls="--")
        ax.axhline(0.95, color="0.6", lw=0.6, ls=":")
        for q, name in ((0.68, "68 %"), (0.95, "95 %")):
            ax.annotate(name, (0.01, q), xycoords=("axes fraction", "data"), va="bottom", fontsize=7, color="0.4")
        ax.set_title(f"latitude {lat:g} deg")
        ax.set_xlabel(xlabel)
        ax.grid(True, which="both", lw=0.3)
    axes[0][0].set_ylabel("cumulative fraction of solves")
    axes[0][0].legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table3_report(records: list[dict], o: dict, out: Path) -> str:
    groups, sigmas = {}, {}
    for r in records:
        groups.setdefault((r["lat_deg"], r["n_passes"]), []).append(r["h_m"])
        sigmas.setdefault((r["lat_deg"], r["n_passes"]), []).append(r["sigma_h_m"])
    rows, summary = [], {}
    for (lat, n) in sorted(groups):
        h = groups[(lat, n)]
        paper = PAPER_TABLE3.get((int(lat), n), (math.nan, math.nan))
        failed = sum(1 for v in h if not math.isfinite(v))
        gross = sum(1 for v in h if math.isfinite(v) and v > GROSS_M)
        s68, s95 = pct(h, 68), pct(h, 95)
        crb = pct(sigmas[(lat, n)], 50)
        summary[f"lat{lat:g}-{n}pass"] = {"solves": len(h), "no_estimate": failed, "gross": gross,
                                           "h68_m": s68, "h95_m": s95,
                                           "h50_m": pct(h, 50), "median_sigma_h_m": crb,
                                           "paper_h68_m": paper[0], "paper_h95_m": paper[1]}
        rows.append([f"{lat:g} deg" if n == 1 else "", f"{n}-pass", len(h), fmt_m(s68), fmt_m(paper[0]), fmt_m(s95),
                     fmt_m(paper[1]), fmt_m(crb), gross, failed])
    # elevation sensitivity from the same single-pass solves
    el_rows = []
    edges = [0, 15, 30, 45, 60, 90]
    one = [r for r in records if r["n_passes"] == 1]
    for a, b in zip(edges[:-1], edges[1:]):
        h = [r["h_m"] for r in one if a <= r["max_el_deg"] < b]
        if h:
            el_rows.append([f"{a}-{b} deg", len(h), fmt_m(pct(h, 50)), fmt_m(pct(h, 68)), fmt_m(pct(h, 95))])
    write_summary(summary, out)
    _cdf_plot(groups, out / "figure1_cdf.png",
              f"{len(records)} solves, FOC, {o['days']:g} days, {o['rate']:g} Hz, {o['oscillator']}, cold start"
              + (", clock prior" + ("" if o.get("clk_adj", 1) else " (clock steps not reported)")
                 if o.get("clock_prior") else "")
              + ("" if o.get("iono_estimate", 1) else ", ionosphere scale not estimated"))
    sc = Scenario("table3", "", "pulsar-foc", (0.0, 0.0, 0.0), rate_hz=o["rate"], mask_deg=0.0,
                  oscillator=o["oscillator"], oscillator_scale=o.get("oscillator_scale", 1.0))
    n_sats = o["satellites"] or len(FOC_SATELLITES)
    return "\n\n".join([
        f"### Table 3: horizontal error, FOC constellation ({n_sats} satellites, {o['days']:g} days)",
        md_table(["latitude", "configuration", "solves", "1-sigma (68 %) [m]", "paper", "2-sigma (95 %) [m]",
                  "paper", "formal sigma_h median [m]", "> 10 km", "no estimate"], rows),
        "The formal sigma_h is the solver's covariance: the C/N0 weights' Cramér-Rao bound of white "
        "tracking noise (tests/test_montecarlo.py checks it against the truth's bound) plus what the "
        "models leave out by default (the troposphere's 2 % and the ephemeris's 0.5 m, the consider "
        "covariance; the clock's wander is not considered, the oscillator not being stated); what the "
        "errors exceed it by is the rest of the budget below.",
        "Single-pass error against the pass's maximum elevation (all latitudes):\n\n"
        + md_table(["max elevation", "passes", "h50 [m]", "h68 [m]", "h95 [m]"], el_rows),
        budget_md(sc, "cold start (no prior): the two mirror-point candidates across the ground track from the "
                  "Doppler curve, best fit kept"),
        "![Figure 1](figure1_cdf.png)"])


TABLE3_OPTIONS = {"days": (3.0, "days of passes"), "lats": ([0.0, 30.0, 60.0], "user latitudes [deg]"),
                  "satellites": (0, "first N satellites of the 258 (0: all)"),
                  "rate": (0.2, "measurement rate [Hz]"), "oscillator": ("ocxo", "receiver oscillator class"),
                  "chunk_satellites": (6, "satellites per chunk"),
                  "clock_prior": (0, "1: the solver links consecutive passes' clocks by the receiver "
                                     "oscillator's random walk (settings clock_prior, from its h0 and h-2)"),
                  "clk_adj": (1, "1: the receiver reports its clock adjustments (whole-millisecond steps) "
                                 "with each pass, so the clock prior's bias link holds exactly; 0: not "
                                 "reported, the link holds modulo a millisecond"),
                  "iono_estimate": (1, "1 (the solver's default): it estimates a scale of its ionosphere model per "
                                       "pass (settings iono_estimate; without a broadcast set, a constant vertical "
                                       "delay); 0: no ionosphere model")}


# ---------------------------------------------------------------------------------------------
# Tables 4 and 5: Pulsar-0 over seeds


def _seed_chunks(prefix: str, name: str, seeds: list[int], per: int, **kw) -> list[Chunk]:
    return [Chunk(f"{prefix}-{i}", f"{CASES}:seeds_chunk", dict(scenario_name=name, seeds=seeds[i:i + per], **kw))
            for i in range(0, len(seeds), per)]


def _seeds(o: dict) -> list[int]:
    return list(range(o["seed"] * 10_000, o["seed"] * 10_000 + o["seeds"]))


# (case id, the paper's case, scenario, initialisation, prior offset, variant); the typical day's
# outdoor cases are the same pass with the whole truth ionosphere: X1 with its broadcast set as given,
# X1 with the set's scale estimated per pass (the default), and X1 + X5 combined; "no-ionosphere" is
# the outdoor pass with no ionosphere at all, which the solver is told: the fix no ionosphere model,
# and no second carrier, can beat (the reference for the X1 + X5 row)
TABLE4_CASES = [("outdoor", "outdoor", "iov-outdoor", "cold", 0.0, ""),
                ("typical-as-given", "outdoor", "iov-outdoor-typical", "cold", 0.0, "set-as-given"),
                ("typical", "outdoor", "iov-outdoor-typical", "cold", 0.0, ""),
                ("dual", "outdoor", "iov-outdoor-dual", "cold", 0.0, ""),
                ("no-ionosphere", "outdoor", "iov-outdoor", "cold", 0.0, "no-ionosphere"),
                ("indoor", "indoor", "iov-indoor", "cold", 0.0, ""),
                ("indoor-prior", "indoor", "iov-indoor", "offset", 1000.0, "")]
# each variant's solver settings and emulator error overrides
TABLE4_VARIANTS = {"": ({}, {}), "set-as-given": ({"iono_estimate": 0}, {}),
                   "no-ionosphere": ({"iono_estimate": 0}, {"ionosphere": False})}


def _table4_key(name: str, init: str, variant: str) -> str:
    return f"{name}|{init}" + (f"|{variant}" if variant else "")
TABLE4_BUDGETS = ("iov-outdoor", "iov-outdoor-typical", "iov-outdoor-dual")   # the outdoor cases' error budgets


def _table4_selected(o: dict) -> list[tuple]:
    """The cases option ("all", or case ids separated by commas) as TABLE4_CASES entries."""
    ids = [c[0] for c in TABLE4_CASES]
    if o["cases"] == "all":
        return list(TABLE4_CASES)
    want = [w.strip() for w in o["cases"].split(",") if w.strip()]
    unknown = [w for w in want if w not in ids]
    if unknown or not want:
        raise ValueError(f"--set cases={o['cases']!r}: unknown case {', '.join(unknown) or '(none given)'}; "
                         f"known: all or {', '.join(ids)}")
    return [c for c in TABLE4_CASES if c[0] in want]


def _table4_chunks(o: dict) -> list[Chunk]:
    out = []
    for _id, _label, name, init, off, variant in _table4_selected(o):
        solver_settings, errors = TABLE4_VARIANTS[variant]
        out += _seed_chunks(f"{name}-{init}" + (f"-{variant}" if variant else ""), name, _seeds(o), 10, init=init,
                            init_offset_m=off, solver_settings=solver_settings, error_overrides=errors,
                            label=_table4_key(name, init, variant))
    # error budgets of the outdoor cases: each source alone over the first seeds (the typical day's
    # ionosphere alone is its truth with the broadcast set applied)
    for name in TABLE4_BUDGETS:
        prefix = "budget" if name == "iov-outdoor" else f"budget-{name}"
        for src in ERROR_SOURCES:
            out += _seed_chunks(f"{prefix}-{src}", name, _seeds(o)[: o["budget_seeds"]], 10,
                                error_overrides=only_source(src), label=f"budget|{name}|{src}")
    return out


def _axis_stats(rs: list[dict]) -> dict:
    st = {}
    for k, key in (("east", "east_m"), ("north", "north_m"), ("up", "up_m"), ("h", "h_m"), ("3d", "err3d_m")):
        v = np.array([r[key] for r in rs], dtype=float)
        st[k] = {"mean": float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else math.nan,
                 "abs50": pct(np.abs(v), 50), "abs68": pct(np.abs(v), 68), "abs95": pct(np.abs(v), 95)}
    return st


def _integrity_counts(rs: list[dict]) -> tuple:
    """Of the solves with an estimate: how many failed their chi-square test, and how many were
    farther off horizontally than their error bound (records cached before these fields: n/a)."""
    est = [r for r in rs if math.isfinite(r["h_m"])]
    if any("chi2_pass" not in r for r in est):
        return "n/a", "n/a"
    return (sum(not r["chi2_pass"] for r in est), sum(r["h_m"] > r["bound_m"] for r in est))


def _table4_report(records: list[dict], o: dict, out: Path) -> str:
    by = {}
    for r in records:
        by.setdefault(r["label"], []).append(r)
    rows, summary = [], {}
    for _id, label, name, init, _off, variant in _table4_selected(o):
        key = _table4_key(name, init, variant)
        rs = by.get(key, [])
        st = _axis_stats(rs)
        summary[key] = {"runs": len(rs), **st, "median_sigma_h_m": pct([r["sigma_h_m"] for r in rs], 50)}
        paper = PAPER_TABLE4[label]
        init_txt = "cold start" if init == "cold" else f"prior {_off / 1000:g} km off"
        day = {"iov-outdoor-typical": ", typical day, X1 with the broadcast set",
               "iov-outdoor-dual": ", typical day, X1 + X5 ionosphere-free"}.get(name, "")
        if name == "iov-outdoor-typical":
            day += " as given" if variant == "set-as-given" else ", its scale estimated per pass"
        if variant == "no-ionosphere":
            day = ", no ionosphere at all (reference)"
        failed, missed = _integrity_counts(rs)
        summary[key].update(chi2_failed=failed, bound_missed=missed)
        rows.append([f"{label}{day} ({init_txt})", len(rs)]
                    + [f"{fmt_m(st[k]['abs50'])} / {fmt_m(st[k]['abs68'])} ({paper[k]:+.2f})"
                       for k in ("east", "north", "up", "h", "3d")]
                    + [fmt_m(summary[key]["median_sigma_h_m"]), failed, missed])
    budgets = []
    for name in TABLE4_BUDGETS if o["budget_seeds"] > 0 else ():
        brows = []
        for src in ERROR_SOURCES:
            rs = by.get(f"budget|{name}|{src}", [])
            if rs:
                h = [r["h_m"] for r in rs]
                brows.append([src, len(rs), fmt_m(pct(h, 50)), fmt_m(pct(h, 68)), fmt_m(pct(h, 95))])
        budgets += [f"Error budget of {name}, horizontal error [m] with each source alone ({o['budget_seeds']} seeds):",
                    md_table(["source alone", "runs", "h50", "h68", "h95"], brows),
                    budget_md(scenario(name), "cold start")]
    write_summary(summary, out)
    scatter = {lab: by[_table4_key(name, ini, var)] for _id, lab, name, ini, _, var in _table4_selected(o)
               if _id in ("outdoor", "indoor") and _table4_key(name, ini, var) in by}
    if scatter:
        _scatter_plot(scatter, out / "table4_scatter.png")
    return "\n\n".join([
        f"### Table 4: Pulsar-0, one pass over Montreal, {o['seeds']} seeds",
        "Each cell: median |error| / 68th percentile |error| [m] over the seeds (the paper's single signed "
        "value in brackets). The formal sigma_h carries the tracking noise, the ionosphere's scale (a state by "
        "default; with the set as given, considered) and what the models leave out by default (troposphere, "
        "ephemeris: the consider covariance), not the clock's wander (the oscillator is not stated to the "
        "solver here). Integrity: the solves whose chi-square test failed (it whitens the ionosphere's shape: "
        "docs/solver.md) and those farther off horizontally than their error bound (stated for a missed "
        "detection of 1e-7).",
        md_table(["case", "runs", "east", "north", "up", "horizontal", "3D", "formal sigma_h [m]", "test failed",
                  "bound missed"], rows),
        *budgets,
        *(["![Table 4 scatter](table4_scatter.png)"] if scatter else [])])


def _scatter_plot(cases: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 4), squeeze=False)
    for ax, (label, rs) in zip(axes[0], cases.items()):
        e = np.array([r["east_m"] for r in rs if math.isfinite(r["h_m"])])
        n = np.array([r["north_m"] for r in rs if math.isfinite(r["h_m"])])
        ax.plot(e, n, ".", ms=3, label=f"solves ({len(e)} seeds)")
        ax.plot([0.0], [0.0], "k+", ms=12, mew=1.5, label="truth")
        ax.plot([PAPER_TABLE4[label]["east"]], [PAPER_TABLE4[label]["north"]], "r*", ms=10, label="paper (one pass)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{label}: error of the fix")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


TABLE5_CASES = [("window", "iov-window"), ("stairwell", "iov-indoor")]


def _table5_chunks(o: dict) -> list[Chunk]:
    out = []
    for label, name in TABLE5_CASES:
        out += _seed_chunks(f"{name}", name, _seeds(o), 10, init="offset", init_offset_m=o["prior_m"], label=label)
    return out


def _table5_report(records: list[dict], o: dict, out: Path) -> str:
    rows, summary = [], {}
    for label, name in TABLE5_CASES:
        rs = [r for r in records if r["label"] == label]
        h = [r["h_m"] for r in rs]
        summary[name] = {"runs": len(rs), "h50_m": pct(h, 50), "h68_m": pct(h, 68), "h95_m": pct(h, 95),
                         "median_sigma_h_m": pct([r["sigma_h_m"] for r in rs], 50),
                         "median_rows": float(np.median([r["rows"] for r in rs])) if rs else math.nan}
        s = summary[name]
        rows.append([name, len(rs), fmt_m(s["h50_m"]), fmt_m(s["h68_m"]), fmt_m(s["h95_m"]),
                     fmt_m(s["median_sigma_h_m"]), f"{s['median_rows']:.0f}"])
    write_summary(summary, out)
    paper = md_table(["date", "site", "horizontal error [m]"], [list(p) for p in PAPER_TABLE5])
    return "\n\n".join([
        f"### Table 5: indoor Pulsar-0 passes, prior {o['prior_m']:g} m from the user, {o['seeds']} seeds",
        md_table(["scenario", "runs", "h50 [m]", "h68 [m]", "h95 [m]", "formal sigma_h [m]", "rows"], rows),
        "The paper's five indoor logs:\n\n" + paper,
        budget_md(scenario("iov-indoor"), f"prior {o['prior_m']:g} m from the truth, random direction")])


SEEDS_OPTIONS = {"seeds": (100, "seeds per case")}


# ---------------------------------------------------------------------------------------------
# Oscillator requirement


OSC_CLASSES = ["tcxo", "ocxo", "ocxo-good", "rubidium", "ideal"]
OSC_SWEEP = [0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0]     # x the standard OCXO's Allan deviation
REQUIREMENTS_M = (10.0, 50.0, 100.0)


def _osc_chunks(o: dict) -> list[Chunk]:
    svs = FOC_SATELLITES[:: o["every"]]
    out = []
    variants = [(c, 1.0) for c in OSC_CLASSES] + [("ocxo", s) for s in OSC_SWEEP if s != 1.0]
    for osc, scale in variants:
        for i in range(0, len(svs), o["chunk_satellites"]):
            group = svs[i:i + o["chunk_satellites"]]
            out.append(Chunk(f"{osc}x{scale:g}-lat{o['lat']:g}-sv{group[0]}", f"{CASES}:satellite_passes_chunk",
                             dict(lat_deg=float(o["lat"]), svs=group, days=o["days"], seed=o["seed"], rate_hz=o["rate"],
                                  oscillator=osc, oscillator_scale=scale, label=f"{osc}x{scale:g}")))
    return out


def _adev100(osc: str, scale: float) -> float:
    from ..clock import oscillator
    return float(oscillator(osc).scaled(scale).allan_deviation(100.0))


def required_adev(adev: np.ndarray, h68: np.ndarray, limit_m: float) -> float | None:
    """The largest ADEV(100 s) whose h68 stays within ``limit_m``, by log-log interpolation along
    the sweep (None when no point of the sweep meets it)."""
    order = np.argsort(adev)
    a, h = np.log10(adev[order]), np.log10(np.maximum(h68[order], 1e-3))
    ok = h <= math.log10(limit_m)
    if not ok.any():
        return None
    i = int(np.max(np.flatnonzero(ok)))
    if i == a.size - 1:
        return float(10 ** a[i])      # the whole sweep meets it
    frac = (math.log10(limit_m) - h[i]) / (h[i + 1] - h[i]) if h[i + 1] != h[i] else 0.0
    return float(10 ** (a[i] + frac * (a[i + 1] - a[i])))


def _osc_report(records: list[dict], o: dict, out: Path) -> str:
    by = {}
    for r in records:
        by.setdefault((r["label"], r["n_passes"]), []).append(r["h_m"])
    classes, sweep, summary = [], {1: [], 2: [], 3: []}, {}
    for label in sorted({k[0] for k in by}):
        osc, scale = label.rsplit("x", 1)
        scale = float(scale)
        ad = _adev100(osc, scale) if osc != "ideal" else 0.0
        h68 = {n: pct(by.get((label, n), []), 68) for n in (1, 2, 3)}
        summary[label] = {"adev_100s": ad, **{f"h68_{n}pass_m": h68[n] for n in (1, 2, 3)}}
        if osc == "ocxo":
            for n in (1, 2, 3):
                sweep[n].append((ad, h68[n]))
        if scale == 1.0:
            classes.append((ad, [osc, f"{ad:.1e}" if ad else "0"] + [fmt_m(h68[n]) for n in (1, 2, 3)]))
    classes = [row for _ad, row in sorted(classes, key=lambda c: c[0])]
    req_rows = []
    for n in (1, 2, 3):
        pts = np.array(sorted(sweep[n]))
        cells = []
        for lim in REQUIREMENTS_M:
            v = required_adev(pts[:, 0], pts[:, 1], lim) if pts.size else None
            cells.append("none in sweep" if v is None else f"{v:.1e}")
            summary.setdefault("requirement_adev_100s", {})[f"{n}pass_{lim:g}m"] = v
        req_rows.append([f"{n}-pass"] + cells)
    write_summary(summary, out)
    _osc_plot(sweep, summary, out / "oscillator.png")
    return "\n\n".join([
        f"### Oscillator requirement: FOC, latitude {o['lat']:g} deg, every {o['every']}th satellite, "
        f"{o['days']:g} day(s), cold start",
        "Horizontal error h68 [m] by oscillator class (ADEV at 100 s):",
        md_table(["oscillator", "ADEV(100 s)", "1-pass", "2-pass", "3-pass"], classes),
        "Largest Allan deviation at 100 s (OCXO-shaped, white + random-walk FM) that keeps h68 within:",
        md_table(["configuration"] + [f"h68 <= {lim:g} m" for lim in REQUIREMENTS_M], req_rows),
        budget_md(Scenario("osc", "", "pulsar-foc", (o["lat"], 0.0, 0.0), rate_hz=o["rate"], mask_deg=0.0,
                           oscillator="ocxo"), "cold start"),
        "![oscillator sweep](oscillator.png)"])


def _osc_plot(sweep: dict, summary: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for n in (1, 2, 3):
        pts = np.array(sorted(sweep[n]))
        if pts.size:
            ax.loglog(pts[:, 0], np.clip(pts[:, 1], 0.1, 1e7), "o-", label=f"{n}-pass (OCXO shape, scaled)")
    marked = set()
    for label, s in summary.items():
        if label.endswith("x1") and s.get("adev_100s"):
            ax.annotate(label[:-2], (s["adev_100s"], max(s["h68_1pass_m"], 0.1)), fontsize=8,
                        xytext=(3, 3), textcoords="offset points", annotation_clip=False)
            for n, m in ((1, "s"), (2, "^"), (3, "v")):
                ax.loglog([s["adev_100s"]], [max(s[f"h68_{n}pass_m"], 0.1)], m, color="k", ms=5,
                          label=None if n in marked else f"{n}-pass, named oscillator class")
                marked.add(n)
    for lim in REQUIREMENTS_M:
        ax.axhline(lim, color="0.6", lw=0.6, ls="--")
        ax.annotate(f"{lim:g} m", (1.0, lim), xycoords=("axes fraction", "data"), ha="right", va="bottom",
                    fontsize=7, color="0.4")
    ax.margins(x=0.08)
    ax.set_xlabel("oscillator Allan deviation at 100 s")
    ax.set_ylabel("horizontal error, 68th percentile [m]")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


OSC_OPTIONS = {"lat": (30.0, "user latitude [deg]"), "days": (1.0, "days of passes"),
               "every": (6, "take every Nth of the 258 satellites"), "rate": (0.2, "measurement rate [Hz]"),
               "chunk_satellites": (11, "satellites per chunk")}


# ---------------------------------------------------------------------------------------------
# Sensitivities (the paper's future work), one factor at a time around iov-outdoor

SENSITIVITIES = {
    # factor: (x label, [(x, scenario overrides, error overrides, solver settings, init, offset)])
    "pass elevation": ("iov ground-track offset [deg] (max elevation in the records)",
                       [(d, {"iov_node_offset_deg": d, "min_max_elevation_deg": 0.0}, {}, {}, "cold", 0.0)
                        for d in (1.0, 5.0, 10.0, 15.0, 20.0)]),
    "rate": ("measurement rate [Hz]", [(r, {"rate_hz": r}, {}, {}, "cold", 0.0) for r in (0.1, 0.2, 0.5, 1.0, 2.0)]),
    "window": ("window around culmination [s] (0: whole pass)",
               [(w, {"max_window_s": w}, {}, {}, "cold", 0.0) for w in (60.0, 120.0, 240.0, 480.0, 0.0)]),
    "initial error": ("prior offset [km] (0: cold start)",
                      [(0.0, {}, {}, {}, "cold", 0.0)]
                      + [(km, {}, {}, {}, "offset", km * 1e3) for km in (0.1, 1.0, 10.0, 100.0, 1000.0)]),
    "doppler noise": ("FLL bandwidth [Hz] (Doppler noise ~ sqrt)",
                      [(b, {"fll_bw_hz": b}, {}, {"fll_bw_hz": b}, "cold", 0.0) for b in (0.25, 1.0, 4.0, 16.0)]),
    "satellite velocity error": ("extra broadcast velocity error per axis [mm/s]",
                                 [(v, {}, {"eph_vel_sigma_mps": v * 1e-3}, {}, "cold", 0.0)
                                  for v in (0.0, 1.0, 5.0, 20.0, 100.0)]),
    "signal": ("signal (1: X1, 5: X5)", [(1.0, {"signal": "X1"}, {}, {}, "cold", 0.0),
                                        (5.0, {"signal": "X5"}, {}, {}, "cold", 0.0)]),
}


def _sens_chunks(o: dict) -> list[Chunk]:
    out = []
    for factor, (_xl, levels) in SENSITIVITIES.items():
        for x, ov, eov, solv, init, off in levels:
            out += _seed_chunks(f"{factor.replace(' ', '_')}-{x:g}", o["scenario"], _seeds(o), 10, init=init,
                                init_offset_m=off, overrides=ov, error_overrides=eov, solver_settings=solv,
                                label=factor, x=x)
    return out


def _sens_report(records: list[dict], o: dict, out: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [f"### Sensitivities around {o['scenario']} ({o['seeds']} seeds per point, one factor at a time)"]
    summary = {}
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    for ax, (factor, (xlabel, levels)) in zip(axes.flat, SENSITIVITIES.items()):
        rows, xs, h50, h68 = [], [], [], []
        for x, *_ in levels:
            rs = [r for r in records if r["label"] == factor and r["x"] == x]
            h = [r["h_m"] for r in rs]
            extra = ""
            if factor == "pass elevation":
                extra = f"{np.median([r['max_el_deg'] for r in rs]):.0f} deg"
            elif factor == "doppler noise":
                extra = f"{np.median([r['median_sigma_rr_mps'] for r in rs]) * 100:.2f} cm/s"
            rows.append([f"{x:g}", extra, len(rs), fmt_m(pct(h, 50)), fmt_m(pct(h, 68)), fmt_m(pct(h, 95)),
                         fmt_m(pct([r["sigma_h_m"] for r in rs], 50))])
            summary.setdefault(factor, {})[f"{x:g}"] = {"h50_m": pct(h, 50), "h68_m": pct(h, 68), "h95_m": pct(h, 95)}
            xs.append(x)
            h50.append(pct(h, 50))
            h68.append(pct(h, 68))
        extra_head = {"pass elevation": "max elevation", "doppler noise": "median sigma_rr"}.get(factor, "")
        parts.append(f"**{factor}** ({xlabel}):\n\n" + md_table(
            ["x", extra_head, "runs", "h50 [m]", "h68 [m]", "h95 [m]", "formal sigma_h [m]"], rows))
        ax.plot(range(len(xs)), np.clip(h50, 0.1, 1e7), "o-", label="h50")
        ax.plot(range(len(xs)), np.clip(h68, 0.1, 1e7), "s--", label="h68")
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_yscale("log")
        ax.set_title(factor, fontsize=10)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.grid(True, which="both", lw=0.3)
    axes.flat[0].set_ylabel("horizontal error [m]")
    axes.flat[0].legend()
    for ax in list(axes.flat)[len(SENSITIVITIES):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out / "sensitivity.png", dpi=100)
    plt.close(fig)
    write_summary(summary, out)
    parts += [budget_md(scenario(o["scenario"]), "cold start unless the factor says otherwise"),
              "![sensitivities](sensitivity.png)"]
    return "\n\n".join(parts)


CAMPAIGNS = {c.name: c for c in (
    Campaign("table3", "paper Table 3 and Figure 1: FOC, latitudes 0/30/60, every pass alone and with the "
             "next one and two", _table3_chunks, _table3_report, TABLE3_OPTIONS),
    Campaign("table4", "paper Table 4: Pulsar-0 outdoor and indoor over seeds, with the outdoor error budget",
             _table4_chunks, _table4_report,
             {**SEEDS_OPTIONS, "budget_seeds": (20, "seeds per budget source (0: no budgets)"),
              "cases": ("all", "the cases to run: all, or ids separated by commas ("
                        + ", ".join(c[0] for c in TABLE4_CASES) + ")")}),
    Campaign("table5", "paper Table 5: Pulsar-0 window and stairwell passes from a prior near the user",
             _table5_chunks, _table5_report, {**SEEDS_OPTIONS, "prior_m": (1000.0, "prior offset [m]")}),
    Campaign("oscillator", "horizontal error for 1/2/3 passes against the oscillator's Allan deviation, and "
             "the oscillator a 10/50/100 m fix needs", _osc_chunks, _osc_report, OSC_OPTIONS),
    Campaign("sensitivity", "one factor at a time around iov-outdoor: elevation, rate, window, initial error, "
             "Doppler noise, satellite velocity error, X1/X5", _sens_chunks, _sens_report,
             {"seeds": (50, "seeds per point"), "scenario": ("iov-outdoor", "base scenario")}),
)}
