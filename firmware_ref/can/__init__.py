"""The receiver's CAN interface: the message set (ssp.dbc), its codec, and the reference node."""
