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


class ProcessDut:
    """ssp-node as a separate process; the bus is a python-can-remote server on 127.0.0.1 that the
    harness starts and stops too."""

    kind = "process"

    def __init__(self, fd: bool = False, start_timeout_s: float = 60.0):
        self.fd = fd
        self.start_timeout_s = start_timeout_s
        self.procs: list[subprocess.Popen] = []
        self.node_proc: subprocess.Popen | None = None

    def start(self) -> can.BusABC:
        port = _free_port()
        self.url = f"ws://127.0.0.1:{port}/"
        server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"hil-{port}",
                                   "-H", "127.0.0.1", "-p", str(port)] + (["--fd"] if self.fd else []),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.procs.append(server)
        if not _wait_port(port, 20.0):
            self.stop()
            raise DutError(f"python-can-remote server did not listen on 127.0.0.1:{port} within 20 s")
        cmd = [sys.executable, "-m", "firmware_ref.can.cli", "--interface", "remote", "--channel", self.url]
        if self.fd:
            cmd.append("--fd")
        self.node_proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.procs.append(self.node_proc)
        ready = threading.Event()

        def watch():
            for line in self.node_proc.stderr:
                if "listening on" in line:
                    ready.set()
            ready.set()

        threading.Thread(target=watch, daemon=True).start()
        if not ready.wait(self.start_timeout_s) or self.node_proc.poll() is not None:
            self.stop()
            raise DutError(f"ssp-node did not come up on {self.url} within {self.start_timeout_s:.0f} s")
        return open_bus("remote", self.url, fd=self.fd)

    def kill_node(self) -> None:
        """For tests: the device dies mid-run."""
        if self.node_proc is not None and self.node_proc.poll() is None:
            self.node_proc.kill()

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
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
