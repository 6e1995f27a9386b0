"""Issue 4: the message set, the emulator on the bus, the reference node."""

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
from canhelp import node_with_ephemeris, virtual_node
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_ref.api import SspSolver
from firmware_ref.can import codec
from firmware_ref.can.bus import open_bus
from firmware_ref.can.node import ReferenceNode
from host_tools.canbus import (
    bus_load,
    group_frames,
    record_to,
    replay,
    segment_frames,
    send_control,
)
from host_tools.canbus import stream as stream_rows
from host_tools.emulator import emulate
from host_tools.scenarios import scenario

# quantisation steps as the DBC defines them, and the smallest noise each must stay 10x under
STEPS = {"PR": (1e-4, 0.10), "DOPP": (5e-5, None), "T_RX": (1e-8, None), "CN0": (0.01, None)}


def wait_for(cond, timeout=20.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


def run_virtual(meas, fd, channel, transform=None, on_sent=None):
    """Stream meas to a reference node on a virtual bus and ask for a solution; returns the node,
    the collector, the stream statistics and the answer to the request (SOLVE_ID 1)."""
    with virtual_node(channel, fd) as (node, host_bus, col):
        stats = stream_rows(host_bus, meas, fd=fd, speed=0.0, transform=transform, on_sent=on_sent)
        send_control(host_bus, "CTRL_SOLVE", {"SOLVE_ID": 1})
        answer = col.expect(1, 20.0)
        assert answer is not None, node.counters.as_dict()
    return node, col, stats, answer


def test_dbc_is_the_single_source_and_fits():
    """A receiver's measurement is small now (the satellite's state comes from the ephemeris): at
    most 32 bytes on FD and 4 classic frames; a segment is 4 FD or 36 classic frames."""
    db = codec.database()
    fd = db.get_message_by_name("MEAS_FD")
    classic = db.get_message_by_name("MEAS_C")
    assert fd.is_fd and fd.length == 32 and not classic.is_fd and classic.length == 8
    assert max(s.start + s.length for s in fd.signals) <= 32 * 8
    # every classic frame's signals fit its 8 bytes and each group signal appears exactly once
    names = [s.name for s in classic.signals if s.multiplexer_ids]
    assert sorted(names) == sorted(codec.GROUP_FIELDS + ("CRC",))
    assert all(s.start + s.length <= 64 for s in classic.signals)
    assert codec.CLASSIC_FRAMES_PER_GROUP == 1 + max(max(s.multiplexer_ids) for s in classic.signals
                                                     if s.multiplexer_ids) == 4
    eph_fd, eph_c = db.get_message_by_name("EPH_FD"), db.get_message_by_name("EPH_C")
    assert eph_fd.is_fd and eph_fd.length == 64 and max(s.start + s.length for s in eph_fd.signals) <= 512
    assert all(s.start + s.length <= 64 for s in eph_c.signals)
    for msg, count in ((eph_fd, codec.FD_FRAMES_PER_SEGMENT), (eph_c, codec.CLASSIC_FRAMES_PER_SEGMENT)):
        names = [s.name for s in msg.signals if s.multiplexer_ids]
        assert sorted(names) == sorted(codec.COEF_NAMES + ("SV", "T0", "T1", "CRC"))
        assert 1 + max(max(s.multiplexer_ids) for s in msg.signals if s.multiplexer_ids) == count


def test_quantisation_budget_and_ranges():
    """Each step's quantisation sigma (step / sqrt 12) is under a tenth of the smallest noise it
    carries, and LEO (and GPS) values are all in range."""
    fd = codec.message("MEAS_FD")
    sig = {s.name: s for s in fd.signals}
    # measurement noise floor: pseudorange 0.15 m at 63 dB-Hz; range-rate 2 mm/s; the spec's own
    # steps for satellite position (1 cm) and velocity (0.1 mm/s) bound the state terms
    lam_x1 = 299792458.0 / 1593.3225e6
    assert sig["PR"].scale / math.sqrt(12) < 0.15 / 10
    assert sig["DOPP"].scale * lam_x1 / math.sqrt(12) < 2e-3 / 10
    assert sig["PR"].scale <= 0.01
    assert sig["DOPP"].scale * lam_x1 <= 1e-3
    # the time tag places the satellite on its ephemeris: 10 ns is 0.08 mm of LEO flight
    assert sig["T_RX"].scale * 7.6e3 < 1e-4
    # ranges: LEO at 0 deg plus a millisecond of clock, GPS ranges; Doppler 37.7 kHz plus 2 ppm
    assert sig["PR"].minimum <= -3e5 and sig["PR"].maximum >= 2.6e7 + 3e5
    assert sig["DOPP"].maximum >= 37752 + 2e-6 * 1593.3225e6
    assert sig["T_RX"].maximum >= 7 * 86400
    # coefficients: 0.1 mm steps, a GPS orbit's constant term in range
    eph = {s.name: s for s in codec.message("EPH_FD").signals}
    assert eph["C_X0"].scale == codec.COEF_STEP_M and eph["C_X0"].maximum >= 2.66e7 and eph["T0"].scale == 1e-8


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_scenario_over_virtual_bus_arrives_whole(session, offline, fd):
    node, col, stats, answer = run_virtual(session.meas, fd, f"whole-{fd}")
    n = len(session.meas)
    n_seg = len(session.meas.ephemeris)
    assert stats.groups_sent == n and stats.segments_sent == n_seg
    assert stats.frames_sent == n * (1 if fd else 4) + n_seg * (4 if fd else 36) + 1   # and CTRL_RESET
    c = node.counters
    assert c.groups_accepted == n and c.groups_corrupt == c.groups_missing == c.groups_rejected == 0
    assert c.segments_accepted == n_seg == node.solver.ws.n_seg and c.groups_no_ephemeris == 0
    ws = node.solver.ws
    m = session.meas
    t_rel = m.t_rx_s - m.t_rx_s[0]
    assert np.all(np.abs(ws.meas_t_s[:n] - t_rel) <= 0.5e-8 + 1e-9)
    assert np.all(np.abs(ws.meas_pr_m[:n] - m.pr_m) <= 0.5e-4 + 1e-7)
    rr = -299792458.0 / m.freq_hz * m.dopp_hz
    assert np.all(np.abs(ws.meas_rr_mps[:n] - rr) <= 0.5 * 5e-5 * 0.19 + 1e-9)
    sol = node.solutions[-1]
    assert sol.status == offline.status
    assert np.linalg.norm(np.array(sol.ecef_m) - offline.ecef_m) < 0.01
    got = answer.values
    assert abs(got["POS_X"] - offline.ecef_m[0]) < 0.01 and got["STATUS"] == 0
    assert got["GROUPS_ACCEPTED"] == n and got["WORKSPACE_BYTES"] == node.solver.workspace_bytes
    assert got["SEGMENTS_ACCEPTED"] == got["SEGMENTS_HELD"] == n_seg and got["GROUPS_NO_EPHEMERIS"] == 0


def test_node_solves_at_pass_end_with_per_pass_clocks():
    ses = emulate(scenario("iov-outdoor-3pass", "none"), 2)
    node, col, _, answer = run_virtual(ses.meas, True, "passes")
    # a solve when pass 1 began, one when pass 2 began (SOLVE_ID 0, the node's own), and the
    # answer to CTRL_SOLVE, which the collector picks by its id
    assert len(node.solutions) == 3
    assert [len(s.clocks) for s in node.solutions] == [1, 2, 3]
    assert [s.solve_id for s in node.solutions] == [0, 0, 1]
    assert len(answer.clocks) == 3 and answer.solve_id == 1
    assert [s.solve_id for s in col.received()] == [0, 0]


def test_idle_solves_come_after_the_stated_quiet_and_never_with_0(session):
    """A node solves on its own once the bus has been quiet idle_solve_s with new data; with 0 it
    never does (a process stopping after its first answer then answers the request, not a pause)."""
    for idle, expect_own in ((0.05, True), (0.0, False)):
        with virtual_node(f"idle-{idle}") as (node, host_bus, collector):
            node.idle_solve_s = idle
            stream_rows(host_bus, session.meas.select(np.arange(60)), fd=True, speed=0.0)
            assert wait_for(lambda: node.counters.groups_accepted + len(node.pending) == 60, 20.0)
            time.sleep(0.2)
            node.poll()
            assert [s.solve_id for s in node.solutions] == ([0] if expect_own else [])
            send_control(host_bus, "CTRL_SOLVE", {"SOLVE_ID": 7})
            assert collector.expect(7, 20.0) is not None
    from firmware_ref.can import cli as node_cli
    for bad in ("-1", "nan"):
        assert node_cli.main(["--idle-solve", bad]) == 2


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def remote_server():
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "remote-test",
                             "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    url = f"ws://127.0.0.1:{port}/"
    try:
        def up():
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0
        assert wait_for(up, 20.0), "python-can-remote server did not start"
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_two_processes_over_remote(tmp_path, remote_server, offline, session):
    """ssp-emu stream and ssp-node as two processes on a python-can-remote bus (127.0.0.1)."""
    from firmware_ref.measlog import write_log

    log = tmp_path / "s.csv"
    write_log(log, session.meas)
    node = subprocess.Popen([sys.executable, "-m", "firmware_ref.can.cli", "--interface", "remote",
                             "--channel", remote_server, "--stop-after", "1", "--idle-solve", "0"],
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)   # the node connects (and loads its compiled kernels)
        proc = subprocess.run([sys.executable, "-m", "host_tools.cli", "stream", "--log", str(log),
                               "--interface", "remote", "--channel", remote_server, "--speed", "0",
                               "--wait", "60"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        import json

        got = json.loads(proc.stdout.strip().splitlines()[-1])["frames"]
        out, err = node.communicate(timeout=60)
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGTERM)
            node.wait(10)
    assert node.returncode == 0, err
    assert got["GROUPS_ACCEPTED"] == len(session.meas)
    pos = np.array([got["POS_X"], got["POS_Y"], got["POS_Z"]])
    assert np.linalg.norm(pos - offline.ecef_m) < 0.01


def test_record_then_replay_gives_the_same_solution(tmp_path, session):
    path = tmp_path / "rec.blf"
    rec = record_to(path)

    def tee(frames):      # everything the host sends: the reset, the segments and the groups
        for arb, data in frames:
            rec.on_message_received(can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                                                is_fd=len(data) > 8, timestamp=time.time()))

    live, _, _, _ = run_virtual(session.meas, True, "rec", on_sent=tee)
    rec.stop()
    node_bus, host_bus = open_bus("virtual", "replay", fd=True), open_bus("virtual", "replay", fd=True)
    node = ReferenceNode(node_bus, fd=True)
    nt = can.Notifier(node_bus, [node])
    try:
        st_ = replay(host_bus, path)
        send_control(host_bus, "CTRL_SOLVE", {"SOLVE_ID": 2})
        assert wait_for(lambda: len(node.solutions) >= 1)
    finally:
        nt.stop()
        node_bus.shutdown()
        host_bus.shutdown()
    assert st_.frames_sent == 1 + len(session.meas) + 4 * len(session.meas.ephemeris)   # reset, groups, segments
    assert node.solutions[-1].ecef_m == live.solutions[-1].ecef_m


def test_bad_frames_are_counted_not_fatal(session):
    node = node_with_ephemeris(session.meas)
    good = group_frames(session.meas, fd=True)[0][1][0][1]
    frames = [(0x101, good[:20]), (0x7FF, bytes(8)), (0x100, bytes(3)), (0x101, good),
              (0x110, bytes([0x3F] + [0] * 7))]   # EPH_C multiplexer 63: no such frame
    for arb, data in frames:
        node.on_message_received(can.Message(arbitration_id=arb, data=data, is_fd=len(data) > 8,
                                             is_extended_id=False))
    c = node.counters
    assert c.frames_received == 5 and c.frames_bad_length == 2 and c.frames_unknown_id == 1
    assert c.frames_undecodable == 1 and c.frames_measurement == 1
    node._flush(all_of_it=True)
    assert c.groups_accepted == 1


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=64)), max_size=30))
def test_fuzz_random_frames_never_crash_and_are_counted(frames):
    node = ReferenceNode(None)
    for arb, data in frames:
        node.on_message_received(can.Message(arbitration_id=arb, data=data, is_fd=len(data) > 8,
                                             is_extended_id=False))
    node._flush(all_of_it=True)
    c = node.counters
    resets = [k for k, (arb, data) in enumerate(frames) if arb == codec.ID_CTRL_RESET and data == b"\xa5"]
    # counted since the last reset (the reset frame itself included)
    assert c.frames_received == (len(frames) - resets[-1] if resets else len(frames))
    # every frame lands in exactly one bin
    assert c.frames_received == c.frames_accounted
    assert c.groups_accepted <= c.frames_measurement


@pytest.fixture(scope="module")
def good_groups(session):
    return [(k, g) for k, g in group_frames(session.meas, fd=True)[:20]]


@FUZZ
@given(data=st.data())
def test_fuzz_corrupted_group_is_never_used(session, good_groups, data):
    """Flip 1-3 bits of one FD group among good ones: it is rejected, or what is accepted equals
    the original (a flip in padding); CRC-16 catches every 1-3 bit error at this length."""
    node = node_with_ephemeris(session.meas)
    k = data.draw(st.integers(0, len(good_groups) - 1))
    n_bits = data.draw(st.integers(1, 3))
    bits = data.draw(st.lists(st.integers(0, 32 * 8 - 1), min_size=n_bits, max_size=n_bits, unique=True))
    original = {}
    for i, (_t, frames) in enumerate(good_groups):
        arb, payload = frames[0]
        original[i] = codec.decode(arb, payload)
        if i == k:
            b = bytearray(payload)
            for bit in bits:
                b[bit // 8] ^= 1 << (bit % 8)
            payload = bytes(b)
        node.on_message_received(can.Message(arbitration_id=arb, data=payload, is_fd=True, is_extended_id=False))
    node._flush(all_of_it=True)
    ws = node.solver.ws
    accepted = {(float(ws.meas_t_s[i]), float(ws.meas_pr_m[i]), int(ws.eph_sv[ws.meas_seg[i]]),
                 float(ws.meas_rr_mps[i])) for i in range(ws.n_meas)}
    sent = {(v["T_RX"], v["PR"], int(v["SV"]), -299792458.0 / v["FREQ"] * v["DOPP"]) for v in original.values()}
    assert accepted <= sent                          # nothing altered ever reaches the solver
    assert ws.n_meas >= len(good_groups) - 1         # and only the damaged group may be missing


def test_duplicates_reorders_and_gaps_are_detected(session):
    groups = [g for _t, g in group_frames(session.meas, fd=True)[:40]]
    order = list(range(40))
    order[10], order[11] = order[11], order[10]     # one swap
    del order[20]                                    # one lost
    order.insert(30, 29)                             # one duplicate
    node = node_with_ephemeris(session.meas)
    for i in order:
        arb, payload = groups[i][0]
        node.on_message_received(can.Message(arbitration_id=arb, data=payload, is_fd=True, is_extended_id=False))
    node._flush(all_of_it=True)
    c = node.counters
    assert (c.groups_accepted, c.groups_duplicate, c.groups_out_of_order, c.groups_missing) == (39, 1, 1, 1)
    t = node.solver.ws.meas_t_s[:39]
    assert np.all(np.diff(t) > 0)     # time order restored


def test_bus_load_figures():
    """1 Hz, three satellites: 4 classic frames a measurement (10 when the frames carried the
    satellite's state), one 32-byte FD frame; a segment (36 classic frames) once a pass."""
    classic = bus_load(3 * codec.CLASSIC_FRAMES_PER_GROUP)
    before = bus_load(3 * 10)
    fd = bus_load(0, 3, fd_payload_bytes=32)
    assert 0.002 < classic < 0.01 and classic < 0.5 * before and fd < classic
    # a segment per satellite every 10 minutes adds under 2 % of the measurement load
    assert bus_load(3 * codec.CLASSIC_FRAMES_PER_SEGMENT / 600.0) < 0.02 * classic * 10


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_generated_c_source_packs_like_python(tmp_path, session):
    subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", "--use-round", str(codec.DBC_PATH),
                    "-o", str(tmp_path)], check=True, capture_output=True)
    cases = []
    eph, t_first = session.meas.ephemeris, float(session.meas.t_rx_s[0])
    for _t, frames in (group_frames(session.meas, fd=True)[:3] + group_frames(session.meas, fd=False)[:1]
                       + segment_frames(eph, t_first, True)[:1] + segment_frames(eph, t_first, False)[:1]):
        for arb, payload in frames:
            cases.append((arb, payload, codec.decode(arb, payload)))
    lines = ['#include <stdio.h>', '#include <stdint.h>', '#include "ssp.h"', "",
             "static void dump(const uint8_t *b, int n) { for (int i = 0; i < n; i++) printf(\"%02x\", b[i]); "
             "printf(\"\\n\"); }", "", "int main(void) {", "    uint8_t buf[64];", "    int n;"]
    for arb, _payload, values in cases:
        name = codec.message(arb).name.lower()
        lines.append("    {")
        lines.append(f"        struct ssp_{name}_t m;")
        lines.append(f"        ssp_{name}_init(&m);")
        for sig, val in values.items():
            lines.append(f"        m.{sig.lower()} = ssp_{name}_{sig.lower()}_encode({float(val)!r});")
        lines.append(f"        n = ssp_{name}_pack(buf, &m, sizeof(buf));")
        lines.append("        if (n < 0) return 1;")
        lines.append("        dump(buf, n);")
        lines.append("    }")
    lines += ["    return 0;", "}"]
    (tmp_path / "main.c").write_text("\n".join(lines) + "\n")
    exe = tmp_path / "pack"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(tmp_path / "main.c"),
                    str(tmp_path / "ssp.c"), "-I", str(tmp_path), "-lm"], check=True, capture_output=True,
                   env=dict(os.environ))
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    assert len(out) == len(cases)
    for (arb, payload, _v), hexed in zip(cases, out):
        assert bytes.fromhex(hexed) == payload, hex(arb)


def test_stream_cli_refuses_multicast_and_bad_input(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "host_tools.cli", "stream", *args], capture_output=True,
                              text=True)
    p = run("iov-outdoor", "--interface", "udp_multicast")
    assert p.returncode == 2 and "udp_multicast" in p.stderr
    p = run("--log", str(tmp_path / "none.csv"))
    assert p.returncode == 2 and "no such file" in p.stderr
    p = run("iov-outdoor", "--speed", "0", "--record", str(tmp_path / "x.db"), "--no-solve")
    assert p.returncode == 2 and "sqlite" in p.stderr
    assert Path(tmp_path).exists()


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_broadcast_ionosphere_travels_in_ctrl_ion_and_the_node_applies_it(fd):
    """A typical day's session: the stream sends its Klobuchar set as two CTRL_ION frames (the
    terms on the navigation message's 8-bit steps, the time of day moved to the stream's time
    tags); the node applies it and answers as the offline solve of the same rows does; a lone half,
    a mismatched half and a time of day outside the day are not applied."""
    from dataclasses import replace

    sc = scenario("iov-outdoor", utc0_h=18.0)
    ses = emulate(replace(sc, errors=replace(sc.errors, iono_level="typical")), 4)
    offline = SspSolver()
    offline.load(ses.meas)
    want = offline.solve(None)
    assert offline.st["iono_model"] == 1
    node, _col, stats, answer = run_virtual(ses.meas, fd, f"ion-{fd}")
    st = node.solver.st
    ion = ses.meas.iono_klobuchar
    assert st["iono_model"] == 1 and [st[f"iono_alpha{k}"] for k in range(4)] == list(ion[:4])
    assert [st[f"iono_beta{k}"] for k in range(4)] == list(ion[4:8])
    assert st["iono_tod0_s"] == pytest.approx((ion[8] + ses.meas.t_rx_s[0]) % 86400.0, abs=5e-4)
    assert node.counters.frames_control == 4 and node.counters.frames_control_rejected == 0   # reset, 2 halves, solve
    sol = node.solutions[-1]
    assert sol.status == want.status and np.linalg.norm(np.array(sol.ecef_m) - want.ecef_m) < 0.05
    # halves that do not make a set
    lone = ReferenceNode(None)
    frames = codec.encode_iono(ion[:4], ion[4:8], 100.0, 3)
    other = codec.encode_iono(ion[:4], ion[4:8], 100.0, 4)
    for arb, data in (frames[0], other[1]):
        lone.on_message_received(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    assert lone.solver.st["iono_model"] == 0 and lone.counters.frames_control == 2
    bad = bytearray(frames[0][1])
    msg = codec.message("CTRL_ION")
    bad = msg.encode({**msg.decode(bytes(bad)), "TOD0": 90000.0})
    lone.on_message_received(can.Message(arbitration_id=codec.ID_CTRL_ION, data=bad, is_extended_id=False))
    assert lone.counters.frames_control_rejected == 1 and lone.solver.st["iono_model"] == 0
    with pytest.raises(codec.FrameError, match="ALPHA0 = 1e-06 does not fit"):
        codec.quantise_iono((1e-6, 0, 0, 0), (0, 0, 0, 0))
