"""Issue 17: firmware in the loop. The C port's SocketCAN node (ports/c/build/ssp_node) is the
device under test on vcan0, started by the harness (``--dut command``) with the reference node
beside it on the same frames: the shipped budgets hold for it (iov-outdoor classic and FD, three
passes, the fault scenario) with the same accounting, and its fix is the reference node's to 1 mm.

``SSP_C_NODE`` names the program (tests/test_vcan_vm.py builds it on the host before the VM
boots: compiling under QEMU's emulated CPU would take minutes); without it these skip.
"""

import json
import os
from pathlib import Path

import pytest
from hil_checks import ALL_FAULTS, assert_fault_accounting

from hil.budgets import load_budgets
from hil.dut import CommandDut
from hil.faults import FaultSpec
from hil.harness import format_report, run

ROOT = Path(__file__).resolve().parents[2]
BUDGETS = ROOT / "hil" / "budgets.toml"
CHANNEL = os.environ.get("SSP_VCAN_CHANNEL", "vcan0")
VM = os.environ.get("SSP_BUDGET_TABLE", "iov-outdoor").endswith("-vm")
C_NODE = os.environ.get("SSP_C_NODE", "")

_sysfs = Path("/sys/class/net") / CHANNEL
pytestmark = [pytest.mark.skipif(not _sysfs.exists(), reason=f"no SocketCAN interface {CHANNEL} on this host"),
              pytest.mark.skipif(not (C_NODE and Path(C_NODE).exists()),
                                 reason="SSP_C_NODE does not name a built ports/c ssp_node")]


def record(name: str, report) -> None:
    """Both devices' figures of the run, one JSON line (tests/test_vcan_vm.py prints them)."""
    path = os.environ.get("SSP_VCAN_FIGURES")
    if not path:
        return
    s = report.stats
    keys = ("status", "iterations", "total_iterations", "solve_latency_ms", "workspace_bytes", "horizontal_error_m")
    with open(path, "a") as f:
        f.write(json.dumps({"test": name, "c_node": {k: s.get(k) for k in keys},
                            "reference_node": {k: s["reference"].get(k) for k in keys},
                            "fix_difference_m": s.get("reference_agreement_m"),
                            "verdict": report.verdict}) + "\n")


def c_node(fd: bool) -> CommandDut:
    return CommandDut(f"{C_NODE} {{channel}}" + (" --fd" if fd else ""), "socketcan", CHANNEL, fd=fd)


def table(name: str) -> str:
    return f"{name}-vm" if VM else name


@pytest.mark.parametrize("scenario,fd", [("iov-outdoor", False), ("iov-outdoor", True),
                                         ("iov-outdoor-3pass", False)])
def test_c_node_meets_the_shipped_budgets(scenario, fd):
    budgets = load_budgets(BUDGETS, table(scenario))
    r = run(c_node(fd), budgets, scenario=scenario, seed=1, fd=fd)
    assert r.verdict == "pass", format_report(r)
    assert r.stats["reference_agreement_m"] <= 1e-3
    assert r.stats["workspace_bytes"] == r.stats["reference"]["workspace_bytes"]
    record(f"c_node_{scenario}_{'fd' if fd else 'classic'}", r)


def test_c_node_accounts_for_faults_like_the_reference():
    budgets = load_budgets(BUDGETS, table("iov-outdoor"))
    r = run(c_node(True), budgets, scenario="iov-outdoor", seed=4, fd=True, faults=FaultSpec.parse(ALL_FAULTS))
    assert r.verdict == "pass", format_report(r)
    assert_fault_accounting(r.stats)
    assert r.stats["reference_agreement_m"] <= 1e-3
    record("c_node_faults", r)
