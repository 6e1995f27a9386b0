"""Run a command next to a real kernel ``vcan0``: a Debian kernel booted under QEMU on this
machine's own root filesystem (virtme-ng), for hosts whose kernel has no SocketCAN.

Inside the guest ``vcan0`` is set up for classic CAN and CAN FD (MTU 72), the command runs in the
current directory with the project's Python, and its exit status and output come back. The root
filesystem is the host's, read-only; ``/tmp`` is a writable in-memory overlay; ``out_dir`` (if
given) is shared read-write so the command can leave reports for the host.

numba's cache is keyed by CPU, and the guest's emulated CPU is not the host's: ``warm_cache``
compiles the kernels on the host for numba's ``generic`` CPU into a cache that the guest then
loads, so no guest process compiles under emulation (minutes instead of seconds).

    python -m hil.vcan_vm -- ip -details link show vcan0
    python -m hil.vcan_vm --timeout 900 -- python -m pytest -q tests/vcan

Exit status: the command's, or 3 when the VM cannot run here (the message says why), or 124 when
a wait timed out. Ends only the processes it started, by their id.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXIT_UNAVAILABLE = 3
EXIT_TIMEOUT = 124

INSTALL_HINT = ("on Debian/Ubuntu: apt-get install qemu-system-x86 linux-image-amd64 busybox-static; "
                "pip install virtme-ng")

# numba's portable target: the cache compiled on the host loads in the guest
GENERIC_CPU_ENV = {"NUMBA_CPU_NAME": "generic"}

# set up the kernel's virtual CAN bus; MTU 72 carries CAN FD frames (classic frames pass too)
VCAN_SETUP = ("modprobe vcan && modprobe can_raw && ip link add dev vcan0 type vcan && "
              "ip link set vcan0 mtu 72 && ip link set up vcan0")


class VmUnavailable(RuntimeError):
    """QEMU, a kernel with vcan, or virtme-ng is missing (the message says which, and how to get it)."""


@dataclasses.dataclass
class VmResult:
    returncode: int
    stdout: str
    stderr: str
    seconds: float
    kernel: str


def _vng() -> str | None:
    """virtme-ng's ``vng``, from PATH or beside this Python (a venv that was not activated)."""
    beside = Path(sys.executable).parent / "vng"
    return str(beside) if beside.exists() else shutil.which("vng")


def _kernel_has_vcan(vmlinuz: str) -> bool:
    version = Path(vmlinuz).name.removeprefix("vmlinuz-")
    return bool(glob.glob(f"/lib/modules/{version}/kernel/drivers/net/can/vcan.ko*"))


def find_kernel() -> str | None:
    """The newest /boot/vmlinuz-* whose modules include vcan (readable: Debian's are mode 0600)."""
    candidates = [k for k in glob.glob("/boot/vmlinuz-*") if os.access(k, os.R_OK) and _kernel_has_vcan(k)]

    def version_key(path: str):
        return [int(x) if x.isdigit() else x for x in re.split(r"[.-]", Path(path).name)]

    return max(candidates, key=version_key) if candidates else None


def missing_prerequisites() -> list[str]:
    """What stops the VM from booting here, one phrase each (empty: it can run)."""
    missing = []
    if sys.platform != "linux":
        return ["a Linux host"]
    if shutil.which("qemu-system-x86_64") is None:
        missing.append("qemu-system-x86_64 (Debian package qemu-system-x86)")
    if find_kernel() is None:
        missing.append("a readable /boot/vmlinuz-* with the vcan module (Debian package linux-image-amd64)")
    if shutil.which("busybox") is None:
        missing.append("a static busybox (Debian package busybox-static)")
    if _vng() is None:
        missing.append("virtme-ng's vng (pip install virtme-ng)")
    return missing


def check_available() -> None:
    missing = missing_prerequisites()
    if missing:
        raise VmUnavailable("the vcan VM cannot run here: missing " + "; ".join(missing) + f" ({INSTALL_HINT})")


def generic_cache_dir() -> Path:
    """The generic-CPU cache beside the project's own numba cache (``firmware_ref.cache_base``)."""
    from firmware_ref import cache_base

    return cache_base() / "generic"


def warm_cache(cache_dir: str | Path, timeout_s: float = 600.0) -> float:
    """Compile the solver kernels on the host for numba's generic CPU into ``cache_dir``; returns
    the seconds it took (well under one when the cache is already warm)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), **GENERIC_CPU_ENV)
    code = ("from firmware_ref.api import SspSolver, lla_to_ecef\n"
            "from host_tools.emulator import emulate\n"
            "from host_tools.scenarios import scenario\n"
            "s = SspSolver(); s.load(emulate(scenario('iov-outdoor'), 1).meas)\n"
            "s.solve(); s.solve(lla_to_ecef(0.0, 0.0, 0.0))\n")
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout_s)
    if p.returncode != 0:
        raise RuntimeError(f"warming the generic numba cache failed:\n{p.stderr[-2000:]}")
    return time.monotonic() - t0


def guest_script(command: list[str], env: dict[str, str], cwd: str) -> str:
    """The shell script the guest runs: vcan0 up, then the command with the project's environment."""
    lines = ["set -e", VCAN_SETUP, "set +e", f"cd {shlex.quote(cwd)}"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in sorted(env.items())]
    lines.append(f"export PATH={shlex.quote(str(Path(sys.executable).parent))}:\"$PATH\"")
    lines.append(shlex.join(command))
    return "\n".join(lines) + "\n"


class VmRun:
    """A booted VM running one command (``start_vm``); ``wait`` for its result or ``kill`` it."""

    def __init__(self, proc: subprocess.Popen, args: list[str], kernel: str, script_dir: str):
        self.proc, self.args, self.kernel, self._script_dir = proc, args, kernel, script_dir
        self._t0 = time.monotonic()
        self._collected = False    # its output read to the end (by wait or kill)

    def wait(self, timeout_s: float) -> VmResult:
        """The command's result; subprocess.TimeoutExpired (the VM killed) when it runs past ``timeout_s``
        from the boot."""
        left = max(0.0, timeout_s - (time.monotonic() - self._t0))
        try:
            out, err = self.proc.communicate(timeout=left)
            self._collected = True
        except subprocess.TimeoutExpired:
            out, err = self.kill()
            raise subprocess.TimeoutExpired(self.args, timeout_s, output=out, stderr=err) from None
        finally:
            shutil.rmtree(self._script_dir, ignore_errors=True)
        return VmResult(self.proc.returncode, out, err, time.monotonic() - self._t0, self.kernel)

    def kill(self) -> tuple[str, str]:
        """End vng and the qemu it started (their own process group, nothing else); their output so
        far ("" once wait has read it)."""
        if self._collected:
            return "", ""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        out, err = self.proc.communicate(timeout=30)
        self._collected = True
        shutil.rmtree(self._script_dir, ignore_errors=True)
        return out, err


def start_vm(command: list[str], *, env: dict[str, str] | None = None, cwd: str | Path | None = None,
             out_dir: str | Path | None = None, cache_dir: str | Path | None = None,
             memory: str = "2G", cpus: int = 2) -> VmRun:
    """Boot the VM, bring up vcan0 and start ``command`` inside; returns at once (``VmRun.wait``).
    Raises VmUnavailable when it cannot boot here.

    ``env`` is exported inside (the guest starts with a bare environment); with ``cache_dir`` numba
    loads a generic-CPU cache from there (see ``warm_cache``).
    """
    check_available()
    kernel = find_kernel()
    cwd = str(Path(cwd or os.getcwd()).resolve())
    guest_env = dict(env or {})
    if cache_dir is not None:
        guest_env.update(NUMBA_CACHE_DIR=str(Path(cache_dir).resolve()), **GENERIC_CPU_ENV)
    # the guest script, in a temporary folder shared read-only at its own path
    script_dir = tempfile.mkdtemp(prefix="ssp-vcan-vm-")
    script = Path(script_dir) / "guest.sh"
    script.write_text(guest_script(command, guest_env, cwd))
    args = [_vng(), "--run", kernel, "--disable-kvm", "--memory", memory, "--cpus", str(cpus), "--cwd", cwd,
            "--rodir", script_dir]
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        args += ["--rwdir", str(Path(out_dir).resolve())]
    if cache_dir is not None:
        # numba opens its cache folder for writing even to load; the overlay keeps the host's copy as it was
        args += ["--overlay-rwdir", str(Path(cache_dir).resolve())]
    args += ["--exec", f"sh {shlex.quote(str(script))}"]
    host_env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}")
    # /dev/kvm exists on some of these machines but a KVM guest hangs in early boot (seen again
    # 2026-12-20: no output in 90 s): TCG only
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=host_env,
                            start_new_session=True)
    return VmRun(proc, args, kernel, script_dir)


def run_in_vm(command: list[str], *, timeout_s: float = 900.0, **options) -> VmResult:
    """``start_vm`` and wait: raises VmUnavailable when it cannot boot here and
    subprocess.TimeoutExpired when the whole run exceeds ``timeout_s``."""
    return start_vm(command, **options).wait(timeout_s)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m hil.vcan_vm",
        description="Boot a Debian kernel under QEMU (virtme-ng) on this machine's root filesystem, bring up "
                    "vcan0 (classic and FD), and run COMMAND inside in the current directory. Exit status: "
                    "COMMAND's, 3 when the VM cannot run here, 124 on timeout.",
        epilog="example:\n  python -m hil.vcan_vm -- python -m pytest -q tests/vcan\n"
               f"prerequisites: {INSTALL_HINT}",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--timeout", type=float, default=900.0, metavar="S", help="whole run, boot included (900 s)")
    p.add_argument("--memory", default="2G", help="guest memory (default 2G)")
    p.add_argument("--cpus", type=int, default=2, help="guest CPUs (default 2)")
    p.add_argument("--out", type=Path, help="a host folder the command may write to (shared read-write)")
    p.add_argument("--no-warm", action="store_true",
                   help="do not prepare a generic-CPU numba cache (the guest then compiles under emulation)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    from firmware_ref.cli_args import add_version
    add_version(p)
    args = p.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        p.error("give a command after --")
    try:
        check_available()
    except VmUnavailable as exc:
        print(f"vcan_vm: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    cache_dir = None
    if not args.no_warm:
        cache_dir = generic_cache_dir()
        print(f"vcan_vm: generic numba cache in {cache_dir} ...", file=sys.stderr, flush=True)
        print(f"vcan_vm: warmed in {warm_cache(cache_dir):.1f} s; booting {find_kernel()} under QEMU (TCG)",
              file=sys.stderr, flush=True)
    try:
        r = run_in_vm(command, timeout_s=args.timeout, out_dir=args.out, cache_dir=cache_dir,
                      memory=args.memory, cpus=args.cpus)
    except subprocess.TimeoutExpired as exc:
        sys.stdout.write(exc.output or "")
        print(f"vcan_vm: timed out after {args.timeout:.0f} s", file=sys.stderr)
        return EXIT_TIMEOUT
    sys.stdout.write(r.stdout)
    sys.stderr.write(r.stderr)
    print(f"vcan_vm: exit {r.returncode} after {r.seconds:.1f} s", file=sys.stderr)
    return r.returncode


if __name__ == "__main__":
    sys.exit(main())
