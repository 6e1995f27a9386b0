"""Fault injection between the emulator and the device, seeded.

Spec: ``drop=P,dup=P,reorder=P,corrupt=P,delay=MS,burst=N`` (any subset). P is the probability
per measurement group, which is one frame in CAN FD and four frames in classic CAN (a group is
what the node accepts or rejects, so faults are drawn per group to keep the accounting exact):
  drop     removes the group;
  dup      sends it twice (never a corrupted one);
  reorder  swaps it with the next group;
  corrupt  flips 1-3 signal bits of one of its frames, length kept; never padding (which would
           leave the group intact) and, in classic frames, never MUX or SEQ (a flip there forges a
           frame of another group, which a real bus's CRC-15 stops anyway);
  delay    sleeps up to MS milliseconds (uniform jitter) before it;
  burst    drops N consecutive groups starting at a random one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

KINDS = ("drop", "dup", "reorder", "corrupt", "delay", "burst")


def _signal_bits(arb: int, data: bytes) -> np.ndarray:
    """Bit positions that carry a signal of this frame (never padding, which a flip would leave
    harmless; in MEAS_C never MUX or SEQ)."""
    from firmware_ref.can import codec

    msg = codec.message(arb)
    if arb == codec.ID_MEAS_C:
        mux = int(codec.decode(arb, data)["MUX"])
        sigs = [sg for sg in msg.signals if sg.multiplexer_ids and mux in sg.multiplexer_ids]
    else:
        sigs = msg.signals
    return np.array(sorted({b for sg in sigs for b in range(sg.start, sg.start + sg.length)}))


class FaultSpecError(ValueError):
    """An unusable --faults spec (the message names the part)."""


@dataclass
class FaultSpec:
    drop: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0
    burst: int = 0

    @classmethod
    def parse(cls, text: str | None) -> FaultSpec:
        spec = cls()
        if not text:
            return spec
        for part in text.split(","):
            if "=" not in part:
                raise FaultSpecError(f"--faults part {part!r}: expected KIND=VALUE with KIND one of {', '.join(KINDS)}")
            kind, value = (s.strip() for s in part.split("=", 1))
            if kind not in KINDS:
                raise FaultSpecError(f"--faults: unknown fault kind {kind!r}; known: {', '.join(KINDS)}")
            try:
                v = float(value)
            except ValueError:
                raise FaultSpecError(f"--faults {kind}={value!r}: not a number") from None
            if not math.isfinite(v) or v < 0:
                raise FaultSpecError(f"--faults {kind}={value!r}: must be a finite number >= 0")
            if kind in ("drop", "dup", "reorder", "corrupt") and v > 1:
                raise FaultSpecError(f"--faults {kind}={value!r}: a probability must be in [0, 1]")
            if kind == "burst" and v != int(v):
                raise FaultSpecError(f"--faults burst={value!r}: a whole number of groups")
            if kind == "delay" and v > 10_000:
                raise FaultSpecError(f"--faults delay={value!r}: at most 10000 ms")
            setattr(spec, "delay_ms" if kind == "delay" else kind, int(v) if kind == "burst" else v)
        return spec

    def __str__(self) -> str:
        parts = [f"{k}={getattr(self, k):g}" for k in ("drop", "dup", "reorder", "corrupt") if getattr(self, k)]
        if self.delay_ms:
            parts.append(f"delay={self.delay_ms:g}")
        if self.burst:
            parts.append(f"burst={self.burst}")
        return ",".join(parts) or "none"

    @property
    def any(self) -> bool:
        return any((self.drop, self.dup, self.reorder, self.corrupt, self.delay_ms, self.burst))


@dataclass
class Injector:
    """Stateful transform for host_tools.canbus.stream: called per group, returns frames to send."""

    spec: FaultSpec
    rng: np.random.Generator
    n_groups: int
    fd: bool
    injected: dict = field(default_factory=lambda: {k: 0 for k in KINDS})
    dropped_groups: int = 0
    _held: list | None = None
    _burst: tuple[int, int] = (0, 0)

    def __post_init__(self):
        if self.spec.burst:
            start = int(self.rng.integers(0, max(1, self.n_groups - self.spec.burst)))
            self._burst = (start, start + self.spec.burst)

    def __call__(self, k: int, frames: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
        s, r = self.spec, self.rng
        out: list[tuple[int, bytes]] = []
        if s.delay_ms:
            time.sleep(r.uniform(0.0, s.delay_ms) / 1e3)
            self.injected["delay"] += 1
        if self._burst[0] <= k < self._burst[1]:
            self.injected["burst"] += 1
            self.dropped_groups += 1
            frames = []
        elif s.drop and r.random() < s.drop:
            self.injected["drop"] += 1
            self.dropped_groups += 1
            frames = []
        corrupted = False
        if frames and s.corrupt and r.random() < s.corrupt:
            self.injected["corrupt"] += 1
            corrupted = True
            frames = list(frames)
            j = int(r.integers(0, len(frames)))
            arb, data = frames[j]
            b = bytearray(data)
            bits = _signal_bits(arb, data)
            for bit in r.choice(bits, size=int(r.integers(1, 4)), replace=False):
                b[bit // 8] ^= 1 << (bit % 8)
            frames[j] = (arb, bytes(b))
        if frames and not corrupted and s.dup and r.random() < s.dup:
            self.injected["dup"] += 1
            frames = list(frames) + list(frames)
        if self._held is not None:
            # the held group goes out after this one: a swap
            out = list(frames) + self._held
            self._held = None
            return out
        if frames and s.reorder and r.random() < s.reorder and k + 1 < self.n_groups:
            self.injected["reorder"] += 1
            self._held = list(frames)
            return []
        return list(frames)

    def flush(self) -> list[tuple[int, bytes]]:
        held, self._held = self._held or [], None
        return held
