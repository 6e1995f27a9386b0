"""The vcan VM's run of tests/vcan (tests/test_vcan_vm.py), started in a background thread as soon
as collection shows that test selected (tests/conftest.py).

The guest runs on QEMU's emulated CPU for 10-16 minutes, mostly on one host core, while the rest of
the suite is one single-threaded pytest process: started at collection, the VM uses the core the
suite leaves idle, and the test near the end of the run only collects its result. One boot for
all of tests/vcan, as before; the session's end kills a VM still running (by its own process group).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from hil import vcan_vm

ROOT = Path(__file__).resolve().parents[1]
TEST_NAME = "test_socketcan_tests_pass_in_a_vm_with_vcan0"
# boot to exit; measured 516-968 s alone on these machines, and the suite runs beside it
VM_TIMEOUT_S = 2700


def runnable() -> bool:
    """Whether the VM is the way to run tests/vcan here (the test skips or fails otherwise)."""
    return not Path("/sys/class/net/vcan0").exists() and not vcan_vm.missing_prerequisites()


class VcanVmRun:
    """Build the C port's node, warm the generic-CPU numba cache, boot the VM on tests/vcan."""

    def __init__(self):
        self.out_dir = Path(tempfile.mkdtemp(prefix="ssp-vcan-run-"))
        self.c_node = self.out_dir / "c_build" / "ssp_node"
        self.figures = self.out_dir / "figures.jsonl"
        self.junit = self.out_dir / "vcan.xml"
        self.result: vcan_vm.VmResult | None = None
        self.error: BaseException | None = None
        self._vm: vcan_vm.VmRun | None = None
        self._cancelled = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vcan-vm", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            # the C port's SocketCAN node (tests/vcan/test_c_node_vcan.py), built on the host: under
            # QEMU's emulated CPU the compiler would take minutes
            make = subprocess.run(["make", "-C", str(ROOT / "ports" / "c"), f"BUILD={self.c_node.parent}",
                                   str(self.c_node)], capture_output=True, text=True)
            if make.returncode != 0:
                raise RuntimeError("building the C port's ssp_node failed:\n"
                                   + make.stdout[-2000:] + make.stderr[-2000:])
            cache = vcan_vm.generic_cache_dir()
            vcan_vm.warm_cache(cache)
            if self._cancelled.is_set():
                return
            command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
                       "tests/vcan", f"--junitxml={self.junit}"]
            self._vm = vcan_vm.start_vm(command, cwd=ROOT, out_dir=self.out_dir, cache_dir=cache,
                                        env={"SSP_VCAN_FIGURES": str(self.figures),
                                             "SSP_BUDGET_TABLE": "iov-outdoor-vm", "SSP_C_NODE": str(self.c_node),
                                             "CI": os.environ.get("CI", "")})
            if self._cancelled.is_set():
                self._vm.kill()
                return
            self.result = self._vm.wait(VM_TIMEOUT_S)
        except BaseException as exc:   # handed to the test, which reports it
            self.error = exc

    def outcome(self) -> vcan_vm.VmResult:
        """The VM's result once it has exited; what went wrong before it could, raised."""
        self._thread.join()
        if self.error is not None:
            raise self.error
        return self.result

    def cancel(self) -> None:
        self._cancelled.set()
        if self._vm is not None:
            self._vm.kill()
        shutil.rmtree(self.out_dir, ignore_errors=True)


_run: VcanVmRun | None = None


def start_if_selected(items) -> None:
    global _run
    if _run is None and any(item.name == TEST_NAME for item in items) and runnable():
        _run = VcanVmRun()


def current() -> VcanVmRun:
    """The background run (started now when collection did not start one)."""
    global _run
    if _run is None:
        _run = VcanVmRun()
    return _run


def end_session() -> None:
    if _run is not None:
        _run.cancel()
