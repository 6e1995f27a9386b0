"""Opening a python-can bus the way every tool here does: any interface by name, but only buses
that stay on this machine or on a real CAN wire (the multicast interface would leave the host, and
remote servers are used on 127.0.0.1 only)."""

from __future__ import annotations

import can

# python-can interfaces that send frames over an IP network to other hosts
NETWORK_INTERFACES = ("udp_multicast",)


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
        return can.Bus(interface=interface, channel=channel, fd=fd, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open {interface} bus on {channel!r}: {exc}") from None
