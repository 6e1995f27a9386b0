"""Measurement log v1 (``../shared/spec/measurement-log-v1.md``): reader and writer.

The log is the offline form of what a receiver's measurement engine hands the solver, so its
reader sits at the firmware reference's edge (``ssp-solve`` reads it); the emulator writes it with
``write_log``. Every defect is a ``LogError`` naming file, line and column; nothing is dropped.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .api import Measurements
from .constants import FREQ_X1_HZ

REQUIRED = ("t_rx_s", "sv", "sat_x_m", "sat_y_m", "sat_z_m", "sat_vx_mps", "sat_vy_mps",
            "sat_vz_mps", "pr_m", "dopp_hz")
OPTIONAL = ("pass", "cn0_dbhz", "freq_hz")
COLUMNS = ("t_rx_s", "sv", "pass", "sat_x_m", "sat_y_m", "sat_z_m", "sat_vx_mps", "sat_vy_mps",
           "sat_vz_mps", "pr_m", "dopp_hz", "cn0_dbhz", "freq_hz")
PASS_GAP_S = 300.0  # without a pass column, a gap longer than this starts a new pass
EMPTY_ALLOWED = ("pr_m", "dopp_hz", "cn0_dbhz", "freq_hz", "pass")


class LogError(ValueError):
    """A defect in a measurement log; str() is 'FILE:LINE: column NAME: what'."""


def _parse_float(text: str, where: str, name: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise LogError(f"{where}: column {name!r}: cannot parse {text!r} as a number") from None
    if not math.isfinite(v):
        raise LogError(f"{where}: column {name!r}: non-finite value {text!r}")
    return v


def _parse_int(text: str, where: str, name: str) -> int:
    v = _parse_float(text, where, name)
    if v != int(v):
        raise LogError(f"{where}: column {name!r}: {text!r} is not an integer")
    return int(v)


def read_log(path: str | Path) -> Measurements:
    """Read a v1 log into ``Measurements`` (row labels 'FILE:LINE')."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    lines = [(k + 1, line) for k, line in enumerate(text.splitlines())
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise LogError(f"{path}:1: empty log: no header row")
    header_line, header_text = lines[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise LogError(f"{path}:{header_line}: missing required column(s) {', '.join(missing)}")
    dup = sorted({h for h in header if header.count(h) > 1 and h in COLUMNS})
    if dup:
        raise LogError(f"{path}:{header_line}: column(s) {', '.join(dup)} appear more than once")
    col = {name: header.index(name) for name in COLUMNS if name in header}
    if len(lines) == 1:
        raise LogError(f"{path}:{header_line}: empty log: a header but no measurement rows")

    rows: dict[str, list] = {name: [] for name in COLUMNS}
    labels: list[str] = []
    prev_t = -math.inf
    for (lineno, _text), fields in zip(lines[1:], csv.reader(text for _, text in lines[1:]), strict=True):
        where = f"{path}:{lineno}"
        if len(fields) != len(header):
            raise LogError(f"{where}: {len(fields)} fields, the header has {len(header)}")
        values = {}
        for name, k in col.items():
            raw = fields[k].strip()
            if raw == "":
                if name not in EMPTY_ALLOWED:
                    raise LogError(f"{where}: column {name!r}: empty value")
                values[name] = math.nan
            elif name in ("sv", "pass"):
                values[name] = _parse_int(raw, where, name)
            else:
                values[name] = _parse_float(raw, where, name)
        if math.isnan(values["pr_m"]) and math.isnan(values["dopp_hz"]):
            raise LogError(f"{where}: columns 'pr_m' and 'dopp_hz' are both empty: nothing to use")
        if values["t_rx_s"] < prev_t:
            raise LogError(f"{where}: column 't_rx_s': time goes backwards "
                           f"({values['t_rx_s']!r} after {prev_t!r})")
        freq = values.get("freq_hz", math.nan)
        if not math.isnan(freq) and freq <= 0.0:
            raise LogError(f"{where}: column 'freq_hz': carrier frequency must be positive")
        prev_t = values["t_rx_s"]
        for name in COLUMNS:
            rows[name].append(values.get(name, math.nan))
        labels.append(where)

    t = np.array(rows["t_rx_s"])
    if "pass" in col:
        if any(math.isnan(p) for p in rows["pass"]):
            k = next(i for i, p in enumerate(rows["pass"]) if math.isnan(p))
            raise LogError(f"{labels[k]}: column 'pass': empty value (the column is present)")
        pass_id = np.array(rows["pass"], dtype=np.int64)
    else:
        pass_id = np.concatenate([[0], np.cumsum(np.diff(t) > PASS_GAP_S)]).astype(np.int64)
    freq = np.array(rows["freq_hz"])
    freq[np.isnan(freq)] = FREQ_X1_HZ
    return Measurements(
        t_rx_s=t,
        sv=np.array(rows["sv"], dtype=np.int64),
        pass_id=pass_id,
        sat_pos_m=np.column_stack([rows["sat_x_m"], rows["sat_y_m"], rows["sat_z_m"]]),
        sat_vel_mps=np.column_stack([rows["sat_vx_mps"], rows["sat_vy_mps"], rows["sat_vz_mps"]]),
        pr_m=np.array(rows["pr_m"]),
        dopp_hz=np.array(rows["dopp_hz"]),
        cn0_dbhz=np.array(rows["cn0_dbhz"]),
        freq_hz=freq,
        row_labels=labels,
    )


def write_log(path: str | Path, meas: Measurements, comments: list[str] | None = None) -> None:
    """Write a v1 log with every column, floats as repr (exact round trip)."""

    def fmt(v: float) -> str:
        return "" if math.isnan(v) else repr(float(v))

    with Path(path).open("w", encoding="utf-8", newline="") as fh:
        for c in comments or []:
            fh.write(f"# {c}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for i in range(len(meas)):
            w.writerow([
                fmt(meas.t_rx_s[i]), int(meas.sv[i]), int(meas.pass_id[i]),
                *(fmt(v) for v in meas.sat_pos_m[i]), *(fmt(v) for v in meas.sat_vel_mps[i]),
                fmt(meas.pr_m[i]), fmt(meas.dopp_hz[i]), fmt(meas.cn0_dbhz[i]), fmt(meas.freq_hz[i]),
            ])
