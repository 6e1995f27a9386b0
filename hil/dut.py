"""Devices under test: the reference node in this process, the reference node as a separate
process over python-can-remote (127.0.0.1), or an external board on any python-can interface.

Every wait here has a timeout; ``stop`` ends only the processes this module started, by their id.
"""

from __future__ import annotations

import itertools
import os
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


def start_node_process(interface: str, channel: str, fd: bool, timeout_s: float, extra_args: tuple = (),
                       stdout=subprocess.DEVNULL) -> subprocess.Popen:
    """``ssp-node`` in its own process, returned once it listens (its stderr says so); DutError,
    with what it printed, when it exits or stays silent for ``timeout_s``."""
    cmd = [sys.executable, "-m", "firmware_ref.can.cli", "--interface", interface, "--channel", channel,
           *(["--fd"] if fd else []), *extra_args]
    proc = subprocess.Popen(cmd, stdout=stdout, stderr=subprocess.PIPE, text=True)
    ready, said = threading.Event(), []

    def watch():
        for line in proc.stderr:
            if len(said) < 50:
                said.append(line)
            if "listening on" in line:
                ready.set()
        ready.set()

    threading.Thread(target=watch, daemon=True).start()
    if not ready.wait(timeout_s) or proc.poll() is not None:
        end_process(proc)
        raise DutError(f"ssp-node did not come up on {interface} {channel} within {timeout_s:.0f} s: "
                       + ("".join(said).strip() or "(nothing on stderr)"))
    return proc


def end_process(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``grace_s``: for processes this code started, by their handle."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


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


class ExternalDut:
    """A real board (or anything else) on a python-can interface: the harness only talks to it."""

    kind = "external"

    def __init__(self, interface: str, channel: str, fd: bool = False):
        self.interface, self.channel, self.fd = interface, channel, fd

    def start(self) -> can.BusABC:
        return open_bus(self.interface, self.channel, fd=self.fd)

    def stop(self) -> None:
        pass
