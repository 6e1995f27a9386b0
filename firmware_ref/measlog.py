"""Measurement log v1 (CSV, one row per satellite and epoch, columns in ``COLUMNS``): reader and writer.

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
from .solver import SV_MAX

REQUIRED = ("t_rx_s", "sv", "sat_x_m", "sat_y_m", "sat_z_m", "sat_vx_mps", "sat_vy_mps",
            "sat_vz_mps", "pr_m", "dopp_hz")
OPTIONAL = ("pass", "cn0_dbhz", "freq_hz", "clk_adj_ms")
COLUMNS = ("t_rx_s", "sv", "pass", "sat_x_m", "sat_y_m", "sat_z_m", "sat_vx_mps", "sat_vy_mps",
           "sat_vz_mps", "pr_m", "dopp_hz", "cn0_dbhz", "freq_hz", "clk_adj_ms")
EPOCH_KEY = "epoch_utc"   # '# epoch_utc: 2008-09-20T12:25:40.104Z': the UTC instant of t_rx_s = 0
IONO_KEY = "iono_klobuchar"  # '# iono_klobuchar: a0 a1 a2 a3 b0 b1 b2 b3 tod0_s': the broadcast ionosphere
PASS_GAP_S = 300.0  # without a pass column, a gap longer than this starts a new pass
EMPTY_ALLOWED = ("pr_m", "dopp_hz", "cn0_dbhz", "freq_hz", "pass", "clk_adj_ms")


# plausible magnitudes per column: anything beyond is a defect of the file, not a measurement (the
# solver's push checks what is physically impossible; these bound what could overflow on the way)
LIMITS = {"t_rx_s": 1e10, "sat_x_m": 1e9, "sat_y_m": 1e9, "sat_z_m": 1e9, "sat_vx_mps": 1e6, "sat_vy_mps": 1e6,
          "sat_vz_mps": 1e6, "pr_m": 1e10, "dopp_hz": 1e8, "cn0_dbhz": 1e3, "freq_hz": 1e12,
          "clk_adj_ms": 1e9}
PASS_ID_MAX = 2**31 - 1  # any integer a 32-bit receiver can count


class LogError(ValueError):
    """A defect in a measurement log; str() is 'FILE:LINE: column NAME: what'."""


def _parse_float(text: str, where: str, name: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise LogError(f"{where}: column {name!r}: cannot parse {text!r} as a number") from None
    if not math.isfinite(v):
        raise LogError(f"{where}: column {name!r}: non-finite value {text!r}")
    limit = LIMITS.get(name)
    if limit is not None and abs(v) > limit:
        raise LogError(f"{where}: column {name!r}: {text!r} is beyond any plausible value (|v| <= {limit:g})")
    return v


def _parse_int(text: str, where: str, name: str, low: int, high: int) -> int:
    v = _parse_float(text, where, name)
    if v != int(v):
        raise LogError(f"{where}: column {name!r}: {text!r} is not an integer")
    if not low <= v <= high:
        raise LogError(f"{where}: column {name!r}: {text!r} outside [{low}, {high}]")
    return int(v)


def _fields(line: str, where: str) -> list[str]:
    """One CSV line's fields. A quote left open at the end of the line is an error: log rows are
    single lines (a newline inside quotes would hide the rows after it)."""
    try:
        return next(csv.reader([line], strict=True))
    except csv.Error as exc:
        head = line[: line.find('"')] if '"' in line else line
        raise LogError(f"{where}: column {head.count(',') + 1}: malformed CSV ({exc}; a quoted field may "
                       "not span lines)") from None


def _lines(path: Path):
    """(line number, text) of the file, read lazily (a huge log is refused at its N_MAX + 1st row,
    not after it is all in memory); a UTF-8 byte-order mark is dropped."""
    try:
        fh = path.open("r", encoding="utf-8-sig", newline="")
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogError(f"{path}: is a directory, not a log") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    lineno = 0
    with fh:
        try:
            for lineno, line in enumerate(fh, 1):
                yield lineno, line.rstrip("\r\n")
        except UnicodeDecodeError as exc:
            raise LogError(f"{path}:{lineno + 1}: not UTF-8 text ({exc.reason})") from None
        except OSError as exc:
            raise LogError(f"{path}: cannot read: {exc.strerror}") from None


def epoch_datetime(text: str):
    """The datetime of an ISO 8601 instant as the log writes it; a leap second (23:59:60) is the
    instant after 23:59:59 (the log's time tags count SI seconds from it). ValueError if none."""
    import re
    from datetime import datetime, timedelta

    leap = re.match(r"^(.*T\d\d:\d\d:)60(\.\d+)?(Z|[+-]\d\d:\d\d)?$", text)
    if leap:
        head, frac, zone = leap.group(1), leap.group(2) or "", leap.group(3) or ""
        return datetime.fromisoformat((head + "59" + frac + zone).replace("Z", "+00:00")) + timedelta(seconds=1)
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def parse_epoch_utc(text: str, where: str) -> str:
    """An ISO 8601 UTC instant (ending in Z or +00:00; a leap second's 23:59:60 too), returned as
    written; LogError otherwise."""
    from datetime import timedelta

    try:
        when = epoch_datetime(text)
    except ValueError:
        raise LogError(f"{where}: {EPOCH_KEY} {text!r} is not an ISO 8601 time (2008-09-20T12:25:40Z)") from None
    if when.utcoffset() != timedelta(0):
        raise LogError(f"{where}: {EPOCH_KEY} {text!r} must be UTC (end it in Z)")
    return text


def parse_iono_klobuchar(text: str, where: str) -> tuple[float, ...]:
    """Nine numbers: the Klobuchar set's alpha0..3 and beta0..3 and the GPS second of day at
    t_rx_s = 0, each within what the GPS navigation message can carry; LogError otherwise."""
    from .settings import SettingsError, klobuchar_settings, validate

    parts = text.split()
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        raise LogError(f"{where}: {IONO_KEY} must be nine numbers (alpha0..3 beta0..3 tod0_s), got {text!r}") from None
    if len(values) != 9 or not all(math.isfinite(v) for v in values):
        raise LogError(f"{where}: {IONO_KEY} must be nine finite numbers (alpha0..3 beta0..3 tod0_s), "
                       f"got {len(values)}: {text!r}")
    if not 0.0 <= values[8] < 86400.0:
        raise LogError(f"{where}: {IONO_KEY}: tod0_s {values[8]!r} is not a second of day in [0, 86400)")
    try:
        validate(klobuchar_settings(values[:4], values[4:8], values[8]))
    except SettingsError as exc:
        raise LogError(f"{where}: {IONO_KEY}: {exc}") from None
    return values


def read_log(path: str | Path, max_rows: int | None = None, max_passes: int | None = None) -> Measurements:
    """Read a v1 log into ``Measurements`` (row labels 'FILE:LINE'). With ``max_rows`` (the
    solver's N_MAX) or ``max_passes`` (K_MAX + 1), a log beyond either is refused at the row that
    goes beyond, naming the file."""
    path = Path(path)
    header = None
    rows: dict[str, list] = {name: [] for name in COLUMNS}
    labels: list[str] = []
    passes: set[int] = set()
    prev_t = -math.inf
    header_parsers = {EPOCH_KEY: parse_epoch_utc, IONO_KEY: parse_iono_klobuchar}
    headers: dict[str, tuple] = {}   # header key -> (its value, its first line)
    for lineno, line in _lines(path):
        if line.lstrip().startswith("#"):
            key, _, value = line.lstrip()[1:].partition(":")
            key = key.strip()
            if key in header_parsers:
                parsed = header_parsers[key](value.strip(), f"{path}:{lineno}")
                if key in headers and parsed != headers[key][0]:
                    raise LogError(f"{path}:{lineno}: a second '# {key}:' line that differs from line "
                                   f"{headers[key][1]}'s: which one holds is not for the reader to guess")
                headers.setdefault(key, (parsed, lineno))
            continue
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        if header is None:
            header = [h.strip() for h in _fields(line, where)]
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise LogError(f"{where}: missing required column(s) {', '.join(missing)}")
            dup = sorted({h for h in header if header.count(h) > 1 and h in COLUMNS})
            if dup:
                raise LogError(f"{where}: column(s) {', '.join(dup)} appear more than once")
            col = {name: header.index(name) for name in COLUMNS if name in header}
            header_where = where
            continue
        if max_rows is not None and len(labels) >= max_rows:
            raise LogError(f"{where}: more than {max_rows} measurement rows, the solver's buffer (N_MAX); "
                           "split the log or build with a larger N_MAX")
        fields = _fields(line, where)
        if len(fields) != len(header):
            raise LogError(f"{where}: {len(fields)} fields, the header has {len(header)}")
        values = {}
        for name, k in col.items():
            raw = fields[k].strip()
            if raw == "":
                if name not in EMPTY_ALLOWED:
                    raise LogError(f"{where}: column {name!r}: empty value")
                values[name] = math.nan
            elif name == "sv":
                values[name] = _parse_int(raw, where, name, 0, SV_MAX)
            elif name == "pass":
                values[name] = _parse_int(raw, where, name, -PASS_ID_MAX, PASS_ID_MAX)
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
        if "pass" in col:
            if math.isnan(values["pass"]):
                raise LogError(f"{where}: column 'pass': empty value (the column is present)")
            passes.add(values["pass"])
            if max_passes is not None and len(passes) > max_passes:
                raise LogError(f"{where}: column 'pass': pass {values['pass']} is pass number {len(passes)}, "
                               f"more than the solver's {max_passes} (K_MAX + 1)")
        prev_t = values["t_rx_s"]
        for name in COLUMNS:
            rows[name].append(values.get(name, math.nan))
        labels.append(where)
    if header is None:
        raise LogError(f"{path}:1: empty log: no header row")
    if not labels:
        raise LogError(f"{header_where}: empty log: a header but no measurement rows")

    t = np.array(rows["t_rx_s"])
    if "pass" in col:
        pass_id = np.array(rows["pass"], dtype=np.int64)
    else:
        pass_id = np.concatenate([[0], np.cumsum(np.diff(t) > PASS_GAP_S)]).astype(np.int64)
        if max_passes is not None and pass_id[-1] + 1 > max_passes:
            k = int(np.flatnonzero(pass_id == max_passes)[0])
            raise LogError(f"{labels[k]}: a gap over {PASS_GAP_S:g} s starts pass number {max_passes + 1}, "
                           f"more than the solver's {max_passes} (K_MAX + 1)")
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
        epoch_utc=headers.get(EPOCH_KEY, (None,))[0],
        iono_klobuchar=headers.get(IONO_KEY, (None,))[0],
        clk_adj_ms=np.array(rows["clk_adj_ms"]) if "clk_adj_ms" in col else None,
    )


def write_log(path: str | Path, meas: Measurements, comments: list[str] | None = None) -> None:
    """Write a v1 log with every column, floats as repr (exact round trip)."""

    if meas.sat_pos_m is None or meas.sat_vel_mps is None:
        raise ValueError("a log v1 file carries per-row satellite states, and these rows have none (only an "
                         "ephemeris table)")

    def fmt(v: float) -> str:
        return "" if math.isnan(v) else repr(float(v))

    with Path(path).open("w", encoding="utf-8", newline="") as fh:
        if meas.epoch_utc is not None:
            fh.write(f"# {EPOCH_KEY}: {meas.epoch_utc}\n")
        if meas.iono_klobuchar is not None:
            fh.write(f"# {IONO_KEY}: {' '.join(repr(float(v)) for v in meas.iono_klobuchar)}\n")
        for c in comments or []:
            fh.write(f"# {c}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for i in range(len(meas)):
            w.writerow([
                fmt(meas.t_rx_s[i]), int(meas.sv[i]), int(meas.pass_id[i]),
                *(fmt(v) for v in meas.sat_pos_m[i]), *(fmt(v) for v in meas.sat_vel_mps[i]),
                fmt(meas.pr_m[i]), fmt(meas.dopp_hz[i]), fmt(meas.cn0_dbhz[i]), fmt(meas.freq_hz[i]),
                "" if meas.clk_adj_ms is None else fmt(meas.clk_adj_ms[i]),
            ])


def truth_path(log: str | Path) -> Path | None:
    """The truth sidecar the emulator writes beside LOG.csv: LOG.truth.json (None for other names)."""
    log = Path(log)
    return log.with_name(log.name[:-4] + ".truth.json") if log.name.endswith(".csv") else None


def read_truth(log: str | Path) -> dict | None:
    """The truth sidecar beside ``log`` (None when there is none), its user position ``ecef_m``
    checked: three finite numbers. A file that is there but unreadable, not JSON or without a usable
    ``ecef_m`` is a LogError naming it, never ignored."""
    path = truth_path(log)
    if path is None or not path.exists():
        return None
    import json

    from .cli_args import UnreadableFile, read_text
    try:
        truth = json.loads(read_text(path, "truth sidecar"))
    except UnreadableFile as exc:
        raise LogError(str(exc)) from None
    except ValueError as exc:
        raise LogError(f"{path}: the truth sidecar is not JSON ({exc})") from None
    if not isinstance(truth, dict) or "ecef_m" not in truth:
        raise LogError(f"{path}: the truth sidecar has no 'ecef_m' (the user's ECEF position, metres)")
    ecef = truth["ecef_m"]
    if (not isinstance(ecef, list) or len(ecef) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in ecef)):
        raise LogError(f"{path}: the truth sidecar's 'ecef_m' must be three finite numbers, got {ecef!r:.80}")
    return truth
