"""Benchmark: end-to-end replay speed, emulator -> virtual bus -> reference node -> solution frame.

A 10-minute 1 Hz pass (600 measurement groups, a Pulsar-0-like pass with a 0 deg mask) is encoded,
sent as fast as the bus takes it, decoded and checked by the node, solved on CTRL_SOLVE, and the
solution frames collected. Prints seconds and the real-time factor (pass duration / wall time),
classic and FD. Not a test: machines are shared and noisy.

    python benchmarks/bench_replay.py [--repeat N]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import can

from firmware_ref.can.bus import open_bus
from firmware_ref.can.node import ReferenceNode
from host_tools.canbus import SolutionCollector, group_frames, send_control, stream
from host_tools.emulator import emulate
from host_tools.scenarios import scenario


def ten_minute_pass():
    sc = replace(scenario("iov-outdoor"), mask_deg=0.0, max_window_s=600.0)
    meas = emulate(sc, 1).meas
    return meas


def once(meas, fd: bool, channel: str) -> tuple[float, float, float]:
    node_bus, host_bus = open_bus("virtual", channel, fd=fd), open_bus("virtual", channel, fd=fd)
    node = ReferenceNode(node_bus, fd=fd)
    col = SolutionCollector()
    nts = [can.Notifier(node_bus, [node]), can.Notifier(host_bus, [col])]
    t0 = time.perf_counter()
    stream(host_bus, meas, fd=fd, speed=0.0)
    t_sent = time.perf_counter()
    send_control(host_bus, "CTRL_SOLVE", {"SOLVE_ID": 1})
    answer = col.expect(1, 60.0)
    t_end = time.perf_counter()
    assert answer is not None, "no solution within 60 s"
    for n in nts:
        n.stop()
    node_bus.shutdown()
    host_bus.shutdown()
    return t_end - t0, t_sent - t0, node.solutions[-1].latency_ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="runs per variant; the best is reported")
    args = ap.parse_args(argv)
    meas = ten_minute_pass()
    duration = float(meas.t_rx_s[-1] - meas.t_rx_s[0])
    t = time.perf_counter()
    group_frames(meas, fd=True)
    encode_s = time.perf_counter() - t
    print(f"pass: {len(meas)} groups over {duration:.0f} s; encoding alone {encode_s * 1e3:.0f} ms (FD)")
    once(meas, True, "warm")   # load compiled kernels
    for fd in (False, True):
        runs = [once(meas, fd, f"bench{fd}{k}") for k in range(args.repeat)]
        total, sent, lat = min(runs)
        print(f"{'FD     ' if fd else 'classic'}: end to end {total:.3f} s (sending {sent:.3f} s, solve "
              f"{lat:.1f} ms) -> {duration / total:.0f}x real time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
