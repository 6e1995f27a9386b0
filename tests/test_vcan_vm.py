"""Issues 7 and 17: the SocketCAN tests (tests/vcan) on a real kernel vcan0, in one QEMU boot
(hil.vcan_vm): the reference node as a process, and the C port's node (built on the host first).
The boot starts at collection and runs beside the rest of the suite (tests/vcan_vm_background.py).

Skipped, with what is missing, where the VM cannot run; ``SSP_REQUIRE_VCAN_VM=1`` (set by
.ci/run) turns that skip into a failure, so CI cannot pass without having run them. Skipped too
where this host has vcan0 itself: tests/vcan then run directly in the same session.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import vcan_vm_background

from hil import vcan_vm

ROOT = Path(__file__).resolve().parents[1]


def test_socketcan_tests_pass_in_a_vm_with_vcan0():
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("this host has vcan0: tests/vcan ran directly")
    missing = vcan_vm.missing_prerequisites()
    if missing:
        reason = "vcan VM cannot run here: missing " + "; ".join(missing)
        if os.environ.get("SSP_REQUIRE_VCAN_VM") == "1":
            pytest.fail(reason + " (SSP_REQUIRE_VCAN_VM=1)")
        pytest.skip(reason)
    # booted at collection (tests/vcan_vm_background.py): the guest ran beside the suite
    run = vcan_vm_background.current()
    r = run.outcome()
    tail = (r.stdout + r.stderr)[-6000:]
    assert r.returncode == 0, f"tests/vcan failed inside the VM ({r.kernel}, {r.seconds:.0f} s):\n{tail}"
    xml = run.junit.read_text()
    assert 'skipped="0"' in xml and 'failures="0"' in xml and 'errors="0"' in xml, xml[:2000]
    lines = [json.loads(x) for x in run.figures.read_text().splitlines()]
    assert {f["test"] for f in lines} >= {"stream_vs_offline", "hil_classic", "hil_fd", "faults",
                                          "c_node_iov-outdoor_classic", "c_node_iov-outdoor_fd",
                                          "c_node_iov-outdoor-3pass_classic", "c_node_faults"}
    # pytest -s shows what the VM measured (CI time, solution difference against the virtual bus)
    print(f"\nvcan VM: {r.kernel}, {r.seconds:.0f} s boot to exit")
    print("\n".join(line for line in r.stdout.splitlines() if " call " in line or "slowest" in line))
    for f in lines:
        print("  " + json.dumps(f))


def test_runner_reports_what_is_missing(monkeypatch):
    monkeypatch.setattr(vcan_vm.shutil, "which", lambda name: None)
    monkeypatch.setattr(vcan_vm, "_vng", lambda: None)
    missing = vcan_vm.missing_prerequisites()
    assert any("qemu-system-x86_64" in m for m in missing) and any("virtme-ng" in m for m in missing)
    with pytest.raises(vcan_vm.VmUnavailable, match="apt-get install qemu-system-x86"):
        vcan_vm.check_available()
    p = subprocess.run([sys.executable, "-m", "hil.vcan_vm", "--help"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0 and "vcan0" in p.stdout


def test_guest_script_brings_up_vcan_then_runs_the_command_in_the_project():
    s = vcan_vm.guest_script(["python", "-m", "pytest", "a b"], {"X": "1 2"}, "/work/x y")
    lines = s.splitlines()
    assert lines[0] == "set -e" and "ip link set vcan0 mtu 72" in lines[1] and lines[2] == "set +e"
    assert "cd '/work/x y'" in s and "export X='1 2'" in s and lines[-1] == "python -m pytest 'a b'"


def test_a_vm_run_is_waited_for_or_killed_by_its_own_process_group(tmp_path):
    """VmRun on stand-in processes (no VM): wait returns the result and a later kill is a no-op;
    a run past its time is killed with its group and raises; a kill ends a running one."""
    def start(cmd):
        d = tmp_path / f"script{len(list(tmp_path.iterdir()))}"
        d.mkdir()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        return vcan_vm.VmRun(proc, cmd, "stand-in", str(d)), d

    run, d = start(["sh", "-c", "echo up; exit 3"])
    r = run.wait(30)
    assert (r.returncode, r.stdout, r.kernel) == (3, "up\n", "stand-in") and not d.exists()
    assert run.kill() == ("", "")
    run, _ = start(["sh", "-c", "sleep 60 & wait"])
    with pytest.raises(subprocess.TimeoutExpired):
        run.wait(0.5)
    assert run.proc.poll() is not None
    run, _ = start(["sleep", "60"])
    run.kill()
    assert run.proc.returncode == -9
