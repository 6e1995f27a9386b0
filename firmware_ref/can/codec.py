"""The CAN message set's codec: everything is read from ``ssp.dbc`` (the single source of truth).

A measurement group is one row of the measurement log (one satellite at one epoch). It travels as
one CAN FD frame (MEAS_FD) or as ten classic frames (MEAS_C, multiplexed by MUX, sharing SEQ).
Its CRC is CRC-16/CCITT-FALSE over the MEAS_FD encoding of the group with CRC = 0, whichever
transport carried it, so both variants are checked alike.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import cantools

DBC_PATH = Path(__file__).with_name("ssp.dbc")

ID_CTRL_RESET = 0x080
ID_CTRL_SOLVE = 0x081
ID_CTRL_SET_INIT = 0x082
ID_CTRL_SETTINGS = 0x083
ID_MEAS_C = 0x100
ID_MEAS_FD = 0x101
ID_SOL_X, ID_SOL_Y, ID_SOL_Z, ID_SOL_CLOCK, ID_SOL_INFO, ID_SOL_COUNT_A, ID_SOL_COUNT_B, ID_SOL_INTEGRITY = \
    range(0x200, 0x208)
ID_SOL_FIRST, ID_SOL_LAST = ID_SOL_X, ID_SOL_INTEGRITY   # the solution frames' id range
CLASSIC_FRAMES_PER_GROUP = 10
RESET_MAGIC = 0xA5

# the group's fields, as the DBC names them (MUX and SEQ aside)
GROUP_FIELDS = ("T_RX", "PASS", "HAS_PR", "HAS_DOPP", "HAS_CN0", "SV", "PR", "DOPP", "CN0", "SAT_X", "SAT_Y",
                "SAT_Z", "SAT_VX", "SAT_VY", "SAT_VZ", "FREQ")


class FrameError(ValueError):
    """A frame that cannot be decoded (the message says why)."""


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH))


def message(name_or_id):
    db = database()
    return db.get_message_by_name(name_or_id) if isinstance(name_or_id, str) else db.get_message_by_frame_id(name_or_id)


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def group_crc(values: dict) -> int:
    """CRC of a group: over its MEAS_FD encoding with CRC = 0 (SEQ included)."""
    data = message("MEAS_FD").encode({**values, "CRC": 0}, scaling=True, strict=False)
    return crc16_ccitt(bytes(data))


def group_values(t_rx_s, sv, pass_idx, pr_m, dopp_hz, cn0_dbhz, freq_hz, sat_pos_m, sat_vel_mps, seq) -> dict:
    """DBC signal values of one measurement row (NaN observables become has_* = 0)."""
    has_pr, has_dopp, has_cn0 = not math.isnan(pr_m), not math.isnan(dopp_hz), not math.isnan(cn0_dbhz)
    v = {"SEQ": seq & 0xFF, "T_RX": float(t_rx_s), "PASS": int(pass_idx), "HAS_PR": int(has_pr),
         "HAS_DOPP": int(has_dopp), "HAS_CN0": int(has_cn0), "SV": int(sv),
         "PR": float(pr_m) if has_pr else 0.0, "DOPP": float(dopp_hz) if has_dopp else 0.0,
         "CN0": float(cn0_dbhz) if has_cn0 else 0.0, "FREQ": int(round(freq_hz)),
         "SAT_X": float(sat_pos_m[0]), "SAT_Y": float(sat_pos_m[1]), "SAT_Z": float(sat_pos_m[2]),
         "SAT_VX": float(sat_vel_mps[0]), "SAT_VY": float(sat_vel_mps[1]), "SAT_VZ": float(sat_vel_mps[2])}
    v["CRC"] = group_crc(v)
    return v


def encode_group(values: dict, fd: bool) -> list[tuple[int, bytes]]:
    """(arbitration id, payload) frames of one group: one FD frame or ten classic ones.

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
