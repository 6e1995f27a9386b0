"""Issue 7: host emulation over a kernel SocketCAN bus. The emulator, the node and the harness run as
separate processes on ``vcan0`` through python-can's ``socketcan`` interface.

These run wherever ``vcan0`` exists: directly on a Linux host that has set it up (README, "SocketCAN: vcan0 on a
Linux host"), or anywhere through the VM, ``python -m hil.vcan_vm -- python -m pytest -q tests/vcan``,
which ``tests/test_vcan_vm.py`` does in the default run. ``SSP_VCAN_CHANNEL`` picks another
interface (``can0`` on a board's bus); ``SSP_BUDGET_TABLE`` the budget table (the VM uses
``iov-outdoor-vm``: its emulated CPU is slower); ``SSP_VCAN_FIGURES`` a JSON-lines file for the figures.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from canhelp import virtual_node
from hil_checks import ALL_FAULTS, assert_fault_accounting

from firmware_ref import cli as ssp_solve
from firmware_ref.can.bus import open_bus
from firmware_ref.measlog import write_log
from hil.budgets import load_budgets
from hil.dut import DutError, ProcessDut, ReferenceDut, end_process, start_node_process
from hil.faults import FaultSpec
from hil.harness import run
from host_tools.canbus import send_control, stream
from host_tools.emulator import emulate
from host_tools.scenarios import scenario

ROOT = Path(__file__).resolve().parents[2]
BUDGETS = ROOT / "hil" / "budgets.toml"
CHANNEL = os.environ.get("SSP_VCAN_CHANNEL", "vcan0")
BUDGET_TABLE = os.environ.get("SSP_BUDGET_TABLE", "iov-outdoor")
SEED = 1
# under QEMU's emulated CPU a Python process takes 10-20 s to import numpy, numba and python-can, and
# beside the rest of the suite a node's start took over 120 s once in CI (2026-12-20): every start
# here, the harness's too (ssp-hil --start-timeout), waits this long
PROCESS_TIMEOUT_S = 600
# a solution's wait under the emulated CPU, beside the rest of the suite: generous (the 120 s
# that ran out in CI on 2026-12-19 was the idle-solve race of start_node, not the node's speed)
SOLUTION_WAIT_S = 480

_sysfs = Path("/sys/class/net") / CHANNEL
pytestmark = pytest.mark.skipif(not _sysfs.exists(), reason=f"no SocketCAN interface {CHANNEL} on this host "
                                "(tests/test_vcan_vm.py runs these in a VM)")


def fd_capable() -> bool:
    return int((_sysfs / "mtu").read_text()) >= 72


def record(name: str, **figures) -> None:
    """Measured figures for the closing note and CI's log, one JSON line per test."""
    path = os.environ.get("SSP_VCAN_FIGURES")
    if path:
        with open(path, "a") as f:
            f.write(json.dumps({"test": name, **figures}) + "\n")


@pytest.fixture(scope="module")
def session():
    return emulate(scenario("iov-outdoor"), SEED)


@pytest.fixture(scope="module")
def offline(session, tmp_path_factory):
    """ssp-solve's own entry point on the scenario's log."""
    log = tmp_path_factory.mktemp("offline") / "iov.csv"
    write_log(log, session.meas)
    out = tmp_path_factory.mktemp("offline") / "sol.json"
    with open(out, "w") as f:
        stdout, sys.stdout = sys.stdout, f
        try:
            # exit 0: a fix whose chi-square test passes (the ionosphere's scale estimated)
            assert ssp_solve.main([str(log), "--json"]) == 0
        finally:
            sys.stdout = stdout
    return np.array(json.loads(out.read_text())["ecef_m"])


def virtual_bus_solution(meas, fd: bool) -> np.ndarray:
    """The same stream through the reference node on python-can's in-process virtual bus."""
    with virtual_node("vcan-compare", fd) as (node, host_bus, collector):
        stream(host_bus, meas, fd=fd, speed=0.0)
        send_control(host_bus, "CTRL_SOLVE", {"SOLVE_ID": 1})
        answer = collector.expect(1, SOLUTION_WAIT_S)
        assert answer is not None, node.counters.as_dict()
    v = answer.values
    return np.array([v["POS_X"], v["POS_Y"], v["POS_Z"]])


def start_node(fd: bool, idle_solve_s: float) -> subprocess.Popen:
    """ssp-node on the kernel bus, returned once it listens; it exits after its first solution,
    so a test that wants the answer to its CTRL_SOLVE turns the idle solve off (under the emulated
    CPU the stream paused past 0.5 s: the node solved on its own, exited, and left the request
    unanswered, 2026-12-19 and 2026-12-20)."""
    try:
        return start_node_process("socketcan", CHANNEL, fd, PROCESS_TIMEOUT_S,
                                  ("--stop-after", "1", "--idle-solve", str(idle_solve_s)), stdout=subprocess.PIPE)
    except DutError as exc:
        pytest.fail(str(exc))


def test_the_kernel_bus_is_socketcan():
    bus = open_bus("socketcan", CHANNEL, fd=fd_capable())
    try:
        assert bus.channel_info.startswith("socketcan")
    finally:
        bus.shutdown()


def test_stream_to_a_node_process_matches_offline_ssp_solve(session, offline):
    """ssp-emu stream and ssp-node as two processes on the kernel's vcan0; the node's solution is
    the offline solver's to 1 cm, and the in-process virtual bus's too."""
    node = start_node(fd=False, idle_solve_s=0)
    try:
        streamer = subprocess.run([sys.executable, "-m", "host_tools.cli", "stream", "iov-outdoor", "--seed",
                                   str(SEED), "--interface", "socketcan", "--channel", CHANNEL, "--speed", "0",
                                   "--wait", str(SOLUTION_WAIT_S)], capture_output=True, text=True,
                                  timeout=PROCESS_TIMEOUT_S)
        assert streamer.returncode == 0, streamer.stderr
        got = json.loads(streamer.stdout.strip().splitlines()[-1])["frames"]
        node_out, _ = node.communicate(timeout=SOLUTION_WAIT_S)
    finally:
        end_process(node, grace_s=20.0)
    assert node.returncode == 0
    assert got["GROUPS_ACCEPTED"] == len(session.meas) and got["GROUPS_REJECTED"] == 0
    on_vcan = np.array([got["POS_X"], got["POS_Y"], got["POS_Z"]])
    printed = np.array(json.loads(node_out.strip().splitlines()[-1])["ecef_m"])
    on_virtual = virtual_bus_solution(session.meas, fd=False)
    d_offline = float(np.linalg.norm(on_vcan - offline))
    d_virtual = float(np.linalg.norm(on_vcan - on_virtual))
    record("stream_vs_offline", rows=len(session.meas), vcan_minus_offline_m=d_offline,
           vcan_minus_virtual_m=d_virtual, node_printed_minus_frames_m=float(np.linalg.norm(printed - on_vcan)))
    assert d_offline < 0.01
    assert d_virtual < 0.01
    assert np.linalg.norm(printed - offline) < 0.01   # the node's own full-precision print


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_hil_run_with_the_shipped_budgets(tmp_path, fd):
    """ssp-hil run --dut process on vcan0: harness and node are separate processes on the kernel bus."""
    if fd and not fd_capable():
        pytest.skip(f"{CHANNEL} has MTU < 72: no CAN FD")
    report = tmp_path / "report.json"
    cmd = [sys.executable, "-m", "hil.cli", "run", "--scenario", "iov-outdoor", "--budgets", str(BUDGETS),
           "--budget-table", BUDGET_TABLE, "--dut", "process", "--interface", "socketcan", "--channel", CHANNEL,
           "--report", str(report), "--start-timeout", str(PROCESS_TIMEOUT_S)]
    p = subprocess.run(cmd + (["--fd"] if fd else []), capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert p.returncode == 0, p.stdout + p.stderr
    r = json.loads(report.read_text())
    assert r["verdict"] == "pass" and "verdict: PASS" in p.stdout
    s = r["stats"]
    record(f"hil_{'fd' if fd else 'classic'}", horizontal_error_m=s["horizontal_error_m"],
           solve_latency_ms=s["solve_latency_ms"], time_to_solution_s=s["time_to_solution_s"],
           frames_sent=s["frames_sent"], iterations=s["iterations"])
    assert s["measurements_accepted"] == s["measurements_sent"]


def test_fault_injection_over_vcan_accounts_like_the_virtual_bus():
    """The seeded fault scenario through a node process on vcan0 and through the in-process node on
    the virtual bus: the same faults injected, the same detected, the same measurements used."""
    fd = fd_capable()
    budgets = load_budgets(BUDGETS, BUDGET_TABLE)
    faults = FaultSpec.parse(ALL_FAULTS)
    on_vcan = run(ProcessDut(fd, "socketcan", CHANNEL, start_timeout_s=PROCESS_TIMEOUT_S), budgets,
                  scenario="iov-outdoor", seed=4, fd=fd, faults=faults)
    on_virtual = run(ReferenceDut(fd), budgets, scenario="iov-outdoor", seed=4, fd=fd, faults=faults)
    assert on_vcan.verdict == "pass", [c.as_dict() for c in on_vcan.checks if not c.passed]
    assert_fault_accounting(on_vcan.stats)
    keys = ("faults_injected", "faults_detected", "measurements_sent", "measurements_accepted",
            "measurements_rejected", "measurements_dropped")
    record("faults", **{k: on_vcan.stats[k] for k in keys},
           vcan_minus_virtual_horizontal_m=abs(on_vcan.stats["horizontal_error_m"]
                                               - on_virtual.stats["horizontal_error_m"]))
    for k in keys:
        assert on_vcan.stats[k] == on_virtual.stats[k], k


def _nodes_running() -> list[str]:
    """Command lines of ssp-node processes alive on this machine (the guest's own, in the VM)."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            args = cmdline.read_bytes().split(b"\0")
        except OSError:
            continue
        if b"firmware_ref.can.cli" in args or any(a.endswith(b"ssp-node") for a in args):
            found.append(b" ".join(args).decode(errors="replace"))
    return found


@pytest.fixture(autouse=True)
def quiet_bus():
    """The kernel bus is shared: a node left running by an earlier test would answer too."""
    assert not _nodes_running(), f"an ssp-node is already on {CHANNEL}: {_nodes_running()}"
    yield
