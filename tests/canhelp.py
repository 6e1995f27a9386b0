"""CAN test helpers: a reference node and a host on python-can's in-process virtual bus, and a node
that already holds a session's ephemeris table, for tests that feed it measurement frames by hand
(the table arrives as the bus carries it, and the count starts after)."""

from contextlib import contextmanager

import can

from firmware_ref.can.bus import open_bus
from firmware_ref.can.node import Counters, ReferenceNode
from host_tools.canbus import SolutionCollector, segment_frames


@contextmanager
def virtual_node(channel: str, fd: bool = True):
    """(node, host_bus, collector): a reference node listening on a virtual bus, the host's end of
    it and a solution collector on that end; everything stopped and shut down afterwards."""
    node_bus, host_bus = open_bus("virtual", channel, fd=fd), open_bus("virtual", channel, fd=fd)
    node, collector = ReferenceNode(node_bus, fd=fd), SolutionCollector()
    notifiers = [can.Notifier(node_bus, [node]), can.Notifier(host_bus, [collector])]
    try:
        yield node, host_bus, collector
    finally:
        for n in notifiers:
            n.stop()
        node_bus.shutdown()
        host_bus.shutdown()


def node_with_ephemeris(meas, fd: bool = True) -> ReferenceNode:
    node = ReferenceNode(None)
    for _t, frames in segment_frames(meas.ephemeris, float(meas.t_rx_s[0]), fd):
        for arb, data in frames:
            node.on_message_received(can.Message(arbitration_id=arb, data=data, is_fd=len(data) > 8,
                                                 is_extended_id=False))
    assert node.counters.segments_accepted == len(meas.ephemeris)
    node.counters = Counters()     # count from here
    return node
