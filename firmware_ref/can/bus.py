"""Opening a python-can bus the way every tool here does: any interface by name, but only buses
that stay on this machine or on a real CAN wire (the multicast interface would leave the host, and
remote servers are used on 127.0.0.1 only)."""

from __future__ import annotations

import socket

import can

# python-can interfaces that send frames over an IP network to other hosts
NETWORK_INTERFACES = ("udp_multicast",)

# A SocketCAN socket's receive queue is where frames wait while the process is busy; at the default
# 208 KiB it holds about 200 frames, and vcan (no bitrate) delivers a whole pass faster than a slow
# receiver reads it: the rest would be dropped by the kernel. 8 MiB holds a pass of classic frames.
SOCKETCAN_RX_BUFFER_BYTES = 8 << 20
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)   # Linux: root may exceed net.core.rmem_max


class BusError(ValueError):
    """A bus that cannot or must not be opened (the message says why)."""


def open_bus(interface: str = "virtual", channel: str = "ssp", fd: bool = False, **kwargs) -> can.BusABC:
    """A python-can bus; ``remote`` channels are ws://127.0.0.1:PORT/ addresses."""
    if interface in NETWORK_INTERFACES:
        raise BusError(f"the {interface} interface leaves this machine: use virtual, remote or socketcan")
    if interface == "remote" and not str(channel).startswith(("ws://127.0.0.1", "ws://localhost")):
        raise BusError(f"remote channel {channel!r}: only servers on 127.0.0.1 are used here "
                       "(ws://127.0.0.1:PORT/)")
    try:
        bus = can.Bus(interface=interface, channel=channel, fd=fd, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open {interface} bus on {channel!r}: {exc}") from None
    if interface == "socketcan":
        enlarge_receive_queue(bus.socket, SOCKETCAN_RX_BUFFER_BYTES)
    return bus


def enlarge_receive_queue(sock: socket.socket, nbytes: int) -> int:
    """Ask for an ``nbytes`` receive queue (forced as root, else capped at net.core.rmem_max);
    returns what the kernel granted (it reports twice the request, bookkeeping included)."""
    for opt in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, nbytes)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def receive_queue_bytes(bus: can.BusABC) -> int | None:
    """The SocketCAN receive queue in bytes, None for other interfaces."""
    sock = getattr(bus, "socket", None)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) if isinstance(sock, socket.socket) else None
