"""The CAN message set's codec: everything is read from ``ssp.dbc`` (the single source of truth).

A measurement group is what a receiver's tracking reports for one satellite at one epoch: time,
pass, pseudorange, Doppler, C/N0, carrier. It travels as one 32-byte CAN FD frame (MEAS_FD) or as
four classic frames (MEAS_C, multiplexed by MUX, sharing SEQ). Its CRC is CRC-16/CCITT-FALSE over
the MEAS_FD encoding of the group with CRC = 0, whichever transport carried it, so both variants
are checked alike.

An ephemeris segment (one satellite over [T0, T1], 3 x 11 Chebyshev coefficients) travels as four
multiplexed FD frames (EPH_FD) or 36 classic frames (EPH_C), with a sequence counter of its own and
a CRC over its four EPH_FD frames (CRC = 0) concatenated. Times are in 10 ns steps, coefficients
in 10 um (T_0..T_3) and 10 nm steps (the rest): ``quantise_time`` / ``quantise_coef`` give what the
bus will carry, so a host fits to exactly those bounds.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import cantools
import numpy as np

from ..sizes import EPH_NCOEF

DBC_PATH = Path(__file__).with_name("ssp.dbc")

ID_CTRL_RESET = 0x080
ID_CTRL_SOLVE = 0x081
ID_CTRL_SET_INIT = 0x082
ID_CTRL_SETTINGS = 0x083
ID_CTRL_ION = 0x084
ID_CTRL_CLOCK = 0x085
ID_CTRL_CLK_ADJ = 0x086
ID_CTRL_CONSIDER = 0x087
ID_CTRL_FIRST, ID_CTRL_LAST = ID_CTRL_RESET, ID_CTRL_CONSIDER   # the configuration frames' id range
ID_MEAS_C = 0x100
ID_MEAS_FD = 0x101
ID_EPH_C = 0x110
ID_EPH_FD = 0x111
ID_SOL_X, ID_SOL_Y, ID_SOL_Z, ID_SOL_CLOCK, ID_SOL_INFO, ID_SOL_COUNT_A, ID_SOL_COUNT_B, ID_SOL_INTEGRITY, \
    ID_SOL_EPH = range(0x200, 0x209)
ID_SOL_FIRST, ID_SOL_LAST = ID_SOL_X, ID_SOL_EPH   # the solution frames' id range
CLASSIC_FRAMES_PER_GROUP = 4
CLASSIC_FRAMES_PER_SEGMENT = 36
FD_FRAMES_PER_SEGMENT = 4
RESET_MAGIC = 0xA5
TIME_STEP_S = 1e-8         # T_RX, T0, T1
COEF_FINE_FROM = 4          # Chebyshev coefficients k < 4 in COEF_STEP_M steps, the others in COEF_FINE_STEP_M
COEF_STEP_M = 1e-5
COEF_FINE_STEP_M = 1e-8

# the group's fields, as the DBC names them (MUX and SEQ aside)
GROUP_FIELDS = ("T_RX", "PASS", "HAS_PR", "HAS_DOPP", "HAS_CN0", "SV", "PR", "DOPP", "CN0", "FREQ")
COEF_NAMES = tuple(f"C_{axis}{k}" for axis in "XYZ" for k in range(EPH_NCOEF))


class FrameError(ValueError):
    """A frame that cannot be decoded (the message says why)."""


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH))


def message(name_or_id):
    db = database()
    return db.get_message_by_name(name_or_id) if isinstance(name_or_id, str) else db.get_message_by_frame_id(name_or_id)


def signal_range(message_name: str, signal_name: str) -> tuple[float, float]:
    """(minimum, maximum) of a signal as the DBC declares them (what a frame can carry)."""
    sig = database().get_message_by_name(message_name).get_signal_by_name(signal_name)
    return sig.minimum, sig.maximum


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def group_crc(values: dict) -> int:
    """CRC of a group: over its MEAS_FD encoding with CRC = 0 (SEQ included). FrameError when a
    value is outside its signal's range (a pseudorange of a 1 s clock bias, ~1e8 m, does not fit PR's
    40 bits): nothing is clipped into a valid-looking group."""
    try:
        data = message("MEAS_FD").encode({**values, "CRC": 0}, scaling=True, strict=True)
    except (cantools.database.EncodeError, OverflowError, ValueError) as exc:
        raise FrameError(f"measurement group seq {values.get('SEQ')}: cannot encode: {exc}") from None
    return crc16_ccitt(bytes(data))


def group_values(t_rx_s, sv, pass_idx, pr_m, dopp_hz, cn0_dbhz, freq_hz, seq) -> dict:
    """DBC signal values of one measurement row (NaN observables become has_* = 0)."""
    has_pr, has_dopp, has_cn0 = not math.isnan(pr_m), not math.isnan(dopp_hz), not math.isnan(cn0_dbhz)
    v = {"SEQ": seq & 0xFF, "T_RX": float(t_rx_s), "PASS": int(pass_idx), "HAS_PR": int(has_pr),
         "HAS_DOPP": int(has_dopp), "HAS_CN0": int(has_cn0), "SV": int(sv),
         "PR": float(pr_m) if has_pr else 0.0, "DOPP": float(dopp_hz) if has_dopp else 0.0,
         "CN0": float(cn0_dbhz) if has_cn0 else 0.0, "FREQ": int(round(freq_hz))}
    v["CRC"] = group_crc(v)
    return v


def quantise_time(t_s: float) -> float:
    """A time as the bus carries it (10 ns steps), the same double the decoder gives."""
    return round(float(t_s) / TIME_STEP_S) * TIME_STEP_S


def quantise_coef(coef) -> np.ndarray:
    """Coefficients as the bus carries them (k < COEF_FINE_FROM in 10 um steps, the rest in
    10 nm steps), the same doubles the decoder gives."""
    c = np.asarray(coef, float)
    step = np.where(np.arange(c.shape[-1]) < COEF_FINE_FROM, COEF_STEP_M, COEF_FINE_STEP_M)
    return np.round(c / step) * step


def _segment_frames_fd(values: dict) -> list[dict]:
    """The four EPH_FD frames' signal dicts of one segment."""
    head = {"MUX": 0, "SEQ": values["SEQ"], "SV": values["SV"], "T0": values["T0"], "T1": values["T1"],
            "CRC": values["CRC"]}
    axes = [{"MUX": 1 + a, "SEQ": values["SEQ"],
             **{n: values[n] for n in COEF_NAMES[a * EPH_NCOEF:(a + 1) * EPH_NCOEF]}} for a in range(3)]
    return [head] + axes


def segment_crc(values: dict) -> int:
    """CRC of a segment: over its four EPH_FD frames with CRC = 0, concatenated (SEQ included)."""
    msg = message("EPH_FD")
    data = b"".join(bytes(msg.encode(f, scaling=True, strict=False))
                    for f in _segment_frames_fd({**values, "CRC": 0}))
    return crc16_ccitt(data)


def segment_values(sv, t0_s, t1_s, coef, seq) -> dict:
    """DBC signal values of one ephemeris segment (coef: 3 x EPH_NCOEF, metres)."""
    c = np.asarray(coef, float).reshape(3, EPH_NCOEF)
    v = {"SEQ": seq & 0xFF, "SV": int(sv), "T0": float(t0_s), "T1": float(t1_s),
         **{name: float(c[i // EPH_NCOEF, i % EPH_NCOEF]) for i, name in enumerate(COEF_NAMES)}}
    v["CRC"] = segment_crc(v)
    return v


def segment_coef(values: dict) -> np.ndarray:
    """The 3 x EPH_NCOEF coefficients of a decoded segment."""
    return np.array([float(values[n]) for n in COEF_NAMES]).reshape(3, EPH_NCOEF)


def encode_segment(values: dict, fd: bool) -> list[tuple[int, bytes]]:
    """(arbitration id, payload) frames of one segment: four FD frames or 36 classic ones; FrameError
    when a value is outside its signal's range."""
    try:
        if fd:
            msg = message("EPH_FD")
            return [(ID_EPH_FD, bytes(msg.encode(f, strict=True))) for f in _segment_frames_fd(values)]
        msg = message("EPH_C")
        frames = []
        for mux in range(CLASSIC_FRAMES_PER_SEGMENT):
            sub = {s.name: values[s.name] for s in msg.signals if s.multiplexer_ids and mux in s.multiplexer_ids}
            frames.append((ID_EPH_C, bytes(msg.encode({"MUX": mux, "SEQ": values["SEQ"], **sub}, strict=True))))
        return frames
    except (cantools.database.EncodeError, KeyError, ValueError) as exc:
        raise FrameError(f"ephemeris segment seq {values.get('SEQ')}: cannot encode: {exc}") from None


def encode_group(values: dict, fd: bool) -> list[tuple[int, bytes]]:
    """(arbitration id, payload) frames of one group: one FD frame or four classic ones.

    Raises FrameError when a value is outside its signal's range (cantools' strict check), so the
    sender learns of it rather than the bus carrying a clipped value.
    """
    try:
        if fd:
            return [(ID_MEAS_FD, bytes(message("MEAS_FD").encode(values, strict=True)))]
        msg = message("MEAS_C")
        frames = []
        for mux in range(CLASSIC_FRAMES_PER_GROUP):
            sub = {s.name: values[s.name] for s in msg.signals
                   if s.multiplexer_ids and mux in s.multiplexer_ids}
            frames.append((ID_MEAS_C, bytes(msg.encode({"MUX": mux, "SEQ": values["SEQ"], **sub}, strict=True))))
        return frames
    except (cantools.database.EncodeError, KeyError, ValueError) as exc:
        raise FrameError(f"measurement group seq {values.get('SEQ')}: cannot encode: {exc}") from None


ION_ALPHA = ("ALPHA0", "ALPHA1", "ALPHA2", "ALPHA3")
ION_BETA = ("BETA0", "BETA1", "BETA2", "BETA3")


def quantise_iono(alpha, beta) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A Klobuchar set as CTRL_ION carries it: each term rounded to its 8-bit step of the GPS
    navigation message (2^-30 ... 2^16; the DBC's scales), the same doubles the decoder gives;
    FrameError when a term does not fit."""
    msg = message("CTRL_ION")
    out = []
    for names, values in ((ION_ALPHA, alpha), (ION_BETA, beta)):
        terms = []
        for name, v in zip(names, values, strict=True):
            sig = msg.get_signal_by_name(name)
            raw = round(float(v) / sig.scale)
            if not -128 <= raw <= 127:
                raise FrameError(f"Klobuchar term {name} = {v!r} does not fit CTRL_ION's 8 bits of {sig.scale!r}")
            terms.append(raw * sig.scale)
        out.append(tuple(terms))
    return out[0], out[1]


def encode_iono(alpha, beta, tod0_s: float, seq: int) -> list[tuple[int, bytes]]:
    """The two CTRL_ION frames of a broadcast set (the terms already on their steps, quantise_iono)
    with time tag 0 at GPS second of day tod0_s; FrameError when a value does not fit."""
    msg = message("CTRL_ION")
    head = {"SEQ": seq & 0xF, "TOD0": round(float(tod0_s) % 86400.0, 3)}
    try:
        return [(ID_CTRL_ION, bytes(msg.encode({"MUX": mux, **head, **dict(zip(names, values, strict=True))},
                                                strict=True)))
                for mux, names, values in ((0, ION_ALPHA, alpha), (1, ION_BETA, beta))]
    except (cantools.database.EncodeError, KeyError, ValueError) as exc:
        raise FrameError(f"CTRL_ION seq {seq}: cannot encode: {exc}") from None


def decode(arbitration_id: int, data: bytes) -> dict:
    """Decode one frame by id; FrameError on an unknown id, a wrong length or undecodable bits."""
    try:
        msg = message(arbitration_id)
    except KeyError:
        raise FrameError(f"unknown frame id 0x{arbitration_id:03X}") from None
    if len(data) != msg.length:
        raise FrameError(f"frame {msg.name} (0x{arbitration_id:03X}): {len(data)} bytes, {msg.length} expected")
    try:
        return msg.decode(bytes(data), decode_choices=False)
    except Exception as exc:  # cantools raises a variety of errors on bad multiplexer ids
        raise FrameError(f"frame {msg.name} (0x{arbitration_id:03X}): cannot decode: {exc}") from None
