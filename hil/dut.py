"""Devices under test: the reference node in this process, the reference node as a separate
process over python-can-remote (127.0.0.1), an external board on any python-can interface, or a
program the harness starts itself (a firmware build for Linux, such as the C port's ssp_node).

Every wait here has a timeout; ``stop`` ends only the processes this module started, by their id.
"""

from __future__ import annotations

import itertools
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time

import can

from firmware_ref.can.bus import open_bus
from firmware_ref.can.node import ReferenceNode

_channels = itertools.count()


class DutError(RuntimeError):
    """The device could not be started or reached (the message says why)."""


class ReferenceDut:
    """The reference node in this process on its own virtual channel."""

    kind = "reference"

    def __init__(self, fd: bool = False):
        self.fd = fd
        self.channel = f"ssp-hil-{os.getpid()}-{next(_channels)}"
        self.node: ReferenceNode | None = None

    def start(self) -> can.BusABC:
        self._node_bus = open_bus("virtual", self.channel, fd=self.fd)
        self.node = ReferenceNode(self._node_bus, fd=self.fd)
        self.node.warm_up()
        self._notifier = can.Notifier(self._node_bus, [self.node])
        return open_bus("virtual", self.channel, fd=self.fd)

    def stop(self) -> None:
        self._notifier.stop()
        self._node_bus.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def _watch_stderr(proc: subprocess.Popen, said: list[str], ready: threading.Event | None = None,
                  ready_text: str = "") -> None:
    """A thread keeping the first 50 lines ``proc`` writes on stderr in ``said`` (for the error
    that names why it did not come up), and setting ``ready`` when a line holds ``ready_text``
    or the stream ends."""
    def watch():
        for line in proc.stderr:
            if len(said) < 50:
                said.append(line)
            if ready is not None and ready_text in line:
                ready.set()
        if ready is not None:
            ready.set()

    threading.Thread(target=watch, daemon=True).start()


def start_node_process(interface: str, channel: str, fd: bool, timeout_s: float, extra_args: tuple = (),
                       stdout=subprocess.DEVNULL) -> subprocess.Popen:
    """``ssp-node`` in its own process, returned once it listens (its stderr says so); DutError,
    with what it printed, when it exits or stays silent for ``timeout_s``."""
    cmd = [sys.executable, "-m", "firmware_ref.can.cli", "--interface", interface, "--channel", channel,
           *(["--fd"] if fd else []), *extra_args]
    proc = subprocess.Popen(cmd, stdout=stdout, stderr=subprocess.PIPE, text=True)
    ready, said = threading.Event(), []
    _watch_stderr(proc, said, ready, "listening on")
    if not ready.wait(timeout_s) or proc.poll() is not None:
        end_process(proc)
        raise DutError(f"ssp-node did not come up on {interface} {channel} within {timeout_s:.0f} s: "
                       + ("".join(said).strip() or "(nothing on stderr)"))
    return proc


def end_process(proc: subprocess.Popen, grace_s: float = 10.0, group: bool = False) -> None:
    """SIGTERM, then SIGKILL after ``grace_s``: for processes this code started, by their handle.
    ``group``: the process leads a session of its own (started with start_new_session) and its whole
    process group is ended, so a wrapper script's children do not outlive it."""
    def signal_it(sig):
        try:
            if group:
                os.killpg(proc.pid, sig)
            elif proc.poll() is None:
                proc.send_signal(sig)
        except ProcessLookupError:
            pass

    if proc.poll() is None or group:
        signal_it(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            signal_it(signal.SIGKILL)
            proc.wait(5)
        if group:
            signal_it(signal.SIGKILL)   # what the leader left behind when it went on SIGTERM


class ProcessDut:
    """ssp-node as a separate process. Without an interface the bus is a python-can-remote server
    on 127.0.0.1 that the harness starts and stops too; with one (``socketcan`` on ``vcan0``, say)
    node and harness both open that bus, which must be shared between processes."""

    kind = "process"

    def __init__(self, fd: bool = False, interface: str | None = None, channel: str | None = None,
                 start_timeout_s: float = 120.0):
        if (interface is None) != (channel is None):
            raise DutError("a process device takes both an interface and a channel, or neither")
        if interface == "virtual":
            raise DutError("the virtual interface does not cross processes: give no interface (a "
                           "python-can-remote server is started) or a shared one such as socketcan")
        self.fd = fd
        self.interface, self.channel = interface, channel
        self.start_timeout_s = start_timeout_s
        self.procs: list[subprocess.Popen] = []
        self.node_proc: subprocess.Popen | None = None

    def _start_remote_server(self) -> tuple[str, str]:
        port = _free_port()
        url = f"ws://127.0.0.1:{port}/"
        server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"hil-{port}",
                                   "-H", "127.0.0.1", "-p", str(port)] + (["--fd"] if self.fd else []),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.procs.append(server)
        if not _wait_port(port, 20.0):
            self.stop()
            raise DutError(f"python-can-remote server did not listen on 127.0.0.1:{port} within 20 s")
        return "remote", url

    def start(self) -> can.BusABC:
        interface, channel = (self.interface, self.channel) if self.interface else self._start_remote_server()
        try:
            self.node_proc = start_node_process(interface, channel, self.fd, self.start_timeout_s)
        except DutError:
            self.stop()
            raise
        self.procs.append(self.node_proc)
        return open_bus(interface, channel, fd=self.fd)

    def kill_node(self) -> None:
        """For tests: the device dies mid-run."""
        if self.node_proc is not None and self.node_proc.poll() is None:
            self.node_proc.kill()

    def stop(self) -> None:
        for p in reversed(self.procs):
            end_process(p)
        self.procs.clear()


class CommandDut:
    """Any program that is a device on a bus the harness can open (a firmware build for Linux on
    SocketCAN, say): started with ``cmd`` ("{channel}" in it replaced by the channel), ready once
    it answers a CTRL_SOLVE (an empty buffer is answered with TOO_FEW_MEASUREMENTS, as the message
    set asks of every device), stopped after the run (SIGTERM, then SIGKILL)."""

    kind = "command"
    PROBE_SOLVE_ID = 0x5B

    def __init__(self, cmd: str, interface: str, channel: str, fd: bool = False, start_timeout_s: float = 30.0):
        if not cmd or not cmd.strip():
            raise DutError("--dut command needs --dut-cmd \"PROGRAM ARGS\"")
        if interface == "virtual":
            raise DutError("the virtual interface does not cross processes: a command device needs a bus "
                           "shared between processes, such as socketcan")
        self.argv = shlex.split(cmd.replace("{channel}", channel))
        self.interface, self.channel, self.fd = interface, channel, fd
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen | None = None
        self.said: list[str] = []

    def start(self) -> can.BusABC:
        from host_tools.canbus import SolutionCollector, send_control

        try:
            # a session of its own: stop() ends its process group, a wrapper's children included
            self.proc = subprocess.Popen(self.argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                         start_new_session=True)
        except OSError as exc:
            raise DutError(f"cannot start {self.argv[0]!r}: {exc}") from None
        _watch_stderr(self.proc, self.said)
        try:
            bus = open_bus(self.interface, self.channel, fd=self.fd)
        except Exception:
            self.stop()   # the program must not outlive a run that could not start
            raise
        collector = SolutionCollector()
        notifier = can.Notifier(bus, [collector])
        try:
            end = time.monotonic() + self.start_timeout_s
            while time.monotonic() < end and self.proc.poll() is None:
                send_control(bus, "CTRL_SOLVE", {"SOLVE_ID": self.PROBE_SOLVE_ID})
                if collector.expect(self.PROBE_SOLVE_ID, 0.5) is not None:
                    return bus
        finally:
            notifier.stop()
        bus.shutdown()
        code = self.proc.poll()
        self.stop()
        what = (f"exited with {code}" if code is not None
                else f"did not answer CTRL_SOLVE within {self.start_timeout_s:g} s")
        raise DutError(f"{' '.join(self.argv)} {what}: " + ("".join(self.said).strip() or "(nothing on stderr)"))

    def stop(self) -> None:
        if self.proc is not None:
            end_process(self.proc, group=True)
            self.proc = None


class ExternalDut:
    """A real board (or anything else) on a python-can interface: the harness only talks to it."""

    kind = "external"

    def __init__(self, interface: str, channel: str, fd: bool = False):
        self.interface, self.channel, self.fd = interface, channel, fd

    def start(self) -> can.BusABC:
        return open_bus(self.interface, self.channel, fd=self.fd)

    def stop(self) -> None:
        pass
