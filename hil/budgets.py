"""Budgets: a TOML file with one table per scenario; every key a limit on one measured figure.

    [iov-outdoor]
    horizontal_error_m = 80.0      # measured h95 56 m over 20 seeds: 40 % margin

Every limit is a maximum; ``availability_s`` is the time a solution may take to arrive; the flag
``allow_integrity_fail = true`` lets a run pass whose device reports a failed chi-square test
(it fails otherwise). A table may start from another and change some limits (a slower CPU, the
same accuracy):

    [iov-outdoor-vm]
    based_on = "iov-outdoor"
    solve_latency_ms = 2000
"""

from __future__ import annotations

import math
from pathlib import Path

from firmware_ref.cli_args import UnreadableFile, read_text

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

# key -> (stat it limits, unit, integer?)
LIMITS = {
    "workspace_bytes": ("workspace_bytes", "B", True),
    "nrt_allocations_per_solve": ("nrt_allocations_per_solve", "", False),
    "iterations": ("iterations", "", True),
    "total_iterations": ("total_iterations", "", True),
    "solve_latency_ms": ("solve_latency_ms", "ms", False),
    "horizontal_error_m": ("horizontal_error_m", "m", False),
    "vertical_error_m": ("vertical_error_m", "m", False),
    "error_3d_m": ("error_3d_m", "m", False),
    "horizontal_error_sigmas": ("horizontal_error_sigmas", "sigma", False),
    "availability_s": ("time_to_solution_s", "s", False),
    # a device other than the in-process reference: the distance from the reference node's fix on
    # the same frames of the same run (the harness runs one beside the bus)
    "reference_agreement_m": ("reference_agreement_m", "m", False),
}


# key -> what it allows (booleans, not limits)
FLAGS = {"allow_integrity_fail": "a failed chi-square test reported by the device does not fail the run",
         "allow_not_converged": "an estimate that is not a converged fix (iteration cap, ambiguous, damping "
                                "limit) does not fail the run"}
# limits measured against the truth (a scenario's, or a log's LOG.truth.json)
TRUTH_KEYS = ("horizontal_error_m", "vertical_error_m", "error_3d_m", "horizontal_error_sigmas")
# a table must hold the device to its answer: at least one of these (else any answer passes)
ACCURACY_KEYS = (*TRUTH_KEYS, "reference_agreement_m")


AVAILABILITY_MAX_S = 86400.0   # a day: the harness's waits are timers, and a timer has a range


class BudgetError(ValueError):
    """An unusable budget file (the message names the file, table and key)."""


def load_budgets(path: str | Path, scenario: str) -> dict[str, float]:
    path = Path(path)
    try:
        data = tomllib.loads(read_text(path, "budget file"))
    except UnreadableFile as exc:
        raise BudgetError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise BudgetError(f"{path}: not valid TOML: {exc}") from None
    stray = [k for k, v in data.items() if not isinstance(v, dict)]
    if stray:
        raise BudgetError(f"{path}: {stray[0]} = {data[stray[0]]!r} is outside any table (every limit belongs "
                          "to a [scenario] table)")
    out = _table(path, data, scenario, ())
    if not any(k in out for k in ACCURACY_KEYS):
        raise BudgetError(f"{path}: [{scenario}] has no accuracy limit (one of {', '.join(ACCURACY_KEYS)}): "
                          "a device answering anything would pass")
    return out


def _table(path: Path, data: dict, scenario: str, seen: tuple[str, ...]) -> dict[str, float]:
    if scenario not in data:
        raise BudgetError(f"{path}: no [{scenario}] table (tables: {', '.join(data) or 'none'})")
    table = data[scenario]
    if not isinstance(table, dict) or not table:
        raise BudgetError(f"{path}: [{scenario}] must be a table of limits")
    out = {}
    if "based_on" in table:
        base = table["based_on"]
        if not isinstance(base, str):
            raise BudgetError(f"{path}: [{scenario}] based_on = {base!r} must name a table")
        if base in seen + (scenario,):
            raise BudgetError(f"{path}: [{scenario}] based_on makes a cycle: {' -> '.join(seen + (scenario, base))}")
        out.update(_table(path, data, base, seen + (scenario,)))
    for key, value in table.items():
        if key == "based_on":
            continue
        if key in FLAGS:
            if not isinstance(value, bool):
                raise BudgetError(f"{path}: [{scenario}] {key} = {value!r} must be true or false")
            out[key] = value
            continue
        if key not in LIMITS:
            raise BudgetError(f"{path}: [{scenario}] unknown budget key {key!r}; known: "
                              f"{', '.join([*LIMITS, *FLAGS])}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise BudgetError(f"{path}: [{scenario}] {key} = {value!r} is not a finite number")
        if value < 0 or (key == "availability_s" and value == 0):
            raise BudgetError(f"{path}: [{scenario}] {key} = {value!r} is impossible (must be "
                              f"{'positive' if key == 'availability_s' else 'at least 0'})")
        if key == "availability_s" and value > AVAILABILITY_MAX_S:
            raise BudgetError(f"{path}: [{scenario}] availability_s = {value!r} is longer than any run waits "
                              f"(at most {AVAILABILITY_MAX_S:g} s)")
        if LIMITS[key][2] and value != int(value):
            raise BudgetError(f"{path}: [{scenario}] {key} = {value!r} must be a whole number")
        out[key] = float(value)
    return out
