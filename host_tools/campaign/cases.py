"""The work inside a campaign chunk: emulate, solve, measure. Every function here is a chunk
function (module level, JSON arguments, a list of flat records back) or a helper of one.

A record is one solve: what was solved (latitude, satellite, passes, seed, the varied setting)
and what came out (status, east/north/up error against the truth, horizontal and 3D error, the
solver's formal horizontal sigma, iterations, rows). A solve without an estimate has infinite
errors, so percentiles count it as the worst case, as the paper's "> 1000 m" does.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from firmware_ref.api import SspSolver, enu_error, lla_to_ecef
from firmware_ref.kernels.geometry import enu_basis, geodetic_from_ecef

from ..clock import clock_prior_q
from ..clock import oscillator as clock_oscillator
from ..emulator import Errors, Scenario, emulate, emulate_passes
from ..orbits import constellation, find_passes
from ..scenarios import scenario

INF = math.inf


def solve_record(solver: SspSolver, meas, truth_ecef, init_ecef=None) -> dict:
    """Solve the rows and measure the fix against the truth."""
    solver.load(meas)
    sol = solver.solve(init_ecef)
    if sol.ecef_m is None:
        return no_estimate(sol.status.name.lower(), len(meas), sol.iterations, sol.total_iterations)
    rec = {"status": sol.status.name.lower(), "rows": len(meas), "iterations": sol.iterations,
           "total_iterations": sol.total_iterations}
    e = enu_error(sol.ecef_m, truth_ecef)
    rec.update(east_m=float(e[0]), north_m=float(e[1]), up_m=float(e[2]), h_m=float(math.hypot(e[0], e[1])),
               err3d_m=float(np.linalg.norm(e)),
               sigma_h_m=float(sol.sigma_h_m) if sol.sigma_h_m is not None else INF,
               # the integrity outputs: the chi-square test's verdict, the horizontal error bound
               chi2_pass=bool(sol.chi2_test_passed),
               bound_m=float(sol.horizontal_error_bound_m) if sol.horizontal_error_bound_m is not None else INF)
    return rec


def no_estimate(status: str, rows: int, iterations: int = 0, total_iterations: int = 0) -> dict:
    """The record of a solve that gave no position: infinite errors, the worst case."""
    return {"status": status, "rows": rows, "iterations": iterations, "total_iterations": total_iterations,
            "east_m": INF, "north_m": INF, "up_m": INF, "h_m": INF, "err3d_m": INF, "sigma_h_m": INF}


def offset_init(truth_ecef, offset_m: float, rng: np.random.Generator) -> np.ndarray:
    """A prior ``offset_m`` from the truth in a random horizontal direction (the paper's "initial
    state close to the user")."""
    lat, lon, _ = geodetic_from_ecef(*truth_ecef)
    b = np.array(enu_basis(lat, lon)).reshape(3, 3)
    az = rng.uniform(0.0, 2.0 * math.pi)
    return np.asarray(truth_ecef) + offset_m * (math.sin(az) * b[0] + math.cos(az) * b[1])


def satellite_passes_chunk(lat_deg: float, svs: list[int], days: float, seed: int, rate_hz: float,
                           oscillator: str, oscillator_scale: float = 1.0, mask_deg: float = 0.0,
                           max_passes: int = 3, label: str = "", errors: str = "default",
                           clock_prior: bool = False, iono_estimate: int = 1, clk_adj: bool = True) -> list[dict]:
    """Table 3's unit of work: every whole pass of each satellite over a user at (lat, 0, 0) in
    ``days``, solved alone and with the next one and two passes (per-pass clock states), from a
    cold start. One receiver clock runs through each satellite's passes. ``errors="none"``: exact
    data (a constant clock, no atmosphere, no noise), for checking the campaign itself. Without
    ``clk_adj`` the solver is not told the receiver's clock adjustments (its steps)."""
    orbits = dict(constellation("pulsar-foc"))
    user_lla = (float(lat_deg), 0.0, 0.0)
    user = lla_to_ecef(*user_lla)
    sc = Scenario(f"table3-lat{lat_deg:g}", "campaign", "pulsar-foc", user_lla, rate_hz=rate_hz,
                  mask_deg=mask_deg, oscillator=oscillator, oscillator_scale=oscillator_scale,
                  errors=Errors() if errors == "default" else Errors.none())
    # clock_prior: the solver knows the receiver's oscillator class (its h0 and h-2) and links each
    # solve's consecutive passes by its random walk
    prior = ({"clock_prior": 1, **clock_prior_q(clock_oscillator(oscillator).scaled(oscillator_scale))}
             if clock_prior else {})
    solver = SspSolver(use_tropo=1 if sc.errors.troposphere else 0, iono_estimate=int(iono_estimate), **prior)
    out = []
    for sv in svs:
        orbit = orbits[sv]
        passes = find_passes(orbit, user, 0.0, days * 86400.0, mask_deg)
        if not passes:
            continue
        # a seed per (campaign seed, latitude, satellite): chunks are independent and reproducible
        ses = emulate_passes(sc, seed * 1_000_000 + int(lat_deg + 90) * 1000 + sv,
                             [(sv, orbit, p) for p in passes])
        pass_of_row = ses.meas.pass_id
        for j, p in enumerate(passes):
            for n in range(1, max_passes + 1):
                if j + n > len(passes):
                    break
                rows = (pass_of_row >= j) & (pass_of_row < j + n)
                base = {"label": label, "lat_deg": lat_deg, "sv": sv, "first_pass": j, "n_passes": n,
                        "max_el_deg": float(p.max_elevation_deg), "duration_s": float(p.duration_s),
                        "gap_h": float((passes[j + n - 1].t_rise_s - p.t_set_s) / 3600.0) if n > 1 else 0.0}
                if rows.sum() < 8:
                    out.append({**base, **no_estimate("too_few_measurements", int(rows.sum()))})
                    continue
                meas = ses.meas.select(rows)
                if not clk_adj:
                    meas = replace(meas, clk_adj_ms=None)
                out.append({**base, **solve_record(solver, meas, user)})
    return out


def _with_overrides(name: str, overrides: dict, error_overrides: dict) -> Scenario:
    sc = scenario(name)
    if error_overrides:
        sc = replace(sc, errors=replace(sc.errors, **error_overrides))
    return replace(sc, **overrides)


def seeds_chunk(scenario_name: str, seeds: list[int], init: str = "cold", init_offset_m: float = 0.0,
                overrides: dict | None = None, error_overrides: dict | None = None,
                solver_settings: dict | None = None, label: str = "", x: float | None = None) -> list[dict]:
    """A named scenario (with setting overrides) over seeds: Tables 4 and 5, the sensitivities.
    ``init`` is "cold" or "offset" (``init_offset_m`` from the truth); ``x`` is the value a
    sensitivity plots against."""
    sc = _with_overrides(scenario_name, overrides or {}, error_overrides or {})
    return [{"label": label, "scenario": scenario_name, "x": x, **r}
            for r in solve_seeds(sc, seeds, init, init_offset_m, solver_settings)]


def solve_seeds(sc: Scenario, seeds, init: str = "cold", init_offset_m: float = 0.0,
                solver_settings: dict | None = None) -> list[dict]:
    """One record per seed of the scenario: emulate, solve (the troposphere modelled exactly when
    the scenario has one), measure."""
    settings = dict(solver_settings or {})
    if not sc.errors.troposphere:
        settings.setdefault("use_tropo", 0)
    solver = SspSolver(**settings)
    out = []
    for seed in seeds:
        ses = emulate(sc, seed)
        prior = None
        if init == "offset":
            prior = offset_init(ses.user_ecef, init_offset_m, np.random.default_rng([seed, 7]))
        rec = {"seed": seed, "max_el_deg": float(max(p.max_elevation_deg for p in ses.passes)),
               "median_sigma_rr_mps": float(np.median(ses.sigma_rr_mps)) if ses.sigma_rr_mps.size else INF}
        rec.update(solve_record(solver, ses.meas, ses.user_ecef, prior))
        out.append(rec)
    return out


def error_config(sc: Scenario, init: str) -> dict:
    """The emulator's error budget of a campaign's scenario, as the tables print it beside results."""
    from ..clock import oscillator

    osc = oscillator(sc.oscillator).scaled(sc.oscillator_scale)
    err: Errors = sc.errors
    return {
        "oscillator": f"{osc.name} (ADEV {osc.allan_deviation(1.0):.1e} at 1 s, {osc.allan_deviation(100.0):.1e} "
                      f"at 100 s; white + random-walk FM)",
        "noise model": f"DLL/FLL thermal noise from C/N0 (FLL {sc.fll_bw_hz:g} Hz); the solver weights with the same",
        "atmosphere": f"troposphere: standard model x (1 + N(0, {err.tropo_scale_sigma:g})), solver models it; "
                      + (f"ionosphere: {err.vtec_tecu:g} TECU residual, no broadcast set; the solver estimates its "
                         "scale per pass (a constant vertical delay's)" if err.iono_level == "residual"
                         else f"ionosphere: the {err.iono_level} day's truth (ssp-emu iono), "
                              + ("X1 + X5 pairs combined by the solver (ionosphere-free), the broadcast Klobuchar set "
                                 "on rows without a partner" if sc.signal == "X1+X5"
                                 else "its broadcast Klobuchar set applied by the solver, its scale estimated per "
                                      "pass"))
                      if err.ionosphere else "troposphere modelled; no ionosphere",
        "ephemeris": f"{err.eph_pos_sigma_m:g} m per axis (constant + once per revolution), "
                     f"sat clock {err.sat_clock_sigma_m:g} m" if err.ephemeris else "exact",
        "environment": f"{sc.environment} (multipath/NLOS {'on' if err.multipath else 'off'})",
        "mask": f"{sc.mask_deg:g} deg",
        "rate": f"{sc.rate_hz:g} Hz" + (f", window {sc.max_window_s:g} s" if sc.max_window_s else ", whole pass"),
        "signal": sc.signal,
        "initialisation": init,
    }
