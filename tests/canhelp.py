"""A reference node that already holds a session's ephemeris table, for tests that feed it
measurement frames by hand (the table arrives as the bus carries it, and the count starts after)."""

import can

from firmware_ref.can.node import Counters, ReferenceNode
from host_tools.canbus import segment_frames


def node_with_ephemeris(meas, fd: bool = True) -> ReferenceNode:
    node = ReferenceNode(None)
    for _t, frames in segment_frames(meas.ephemeris, float(meas.t_rx_s[0]), fd):
        for arb, data in frames:
            node.on_message_received(can.Message(arbitration_id=arb, data=data, is_fd=len(data) > 8,
                                                 is_extended_id=False))
    assert node.counters.segments_accepted == len(meas.ephemeris)
    node.counters = Counters()     # count from here
    return node
