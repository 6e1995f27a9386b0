"""``ssp-node``: the reference device on a CAN bus, until SIGINT / SIGTERM.

It consumes measurement frames, solves at the end of each pass, on CTRL_SOLVE, and when the bus
falls idle, and answers with solution frames (SOLVE_ID: the request's, 0 for its own solves);
each solution is also printed as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading

import can

from ..cli_args import guarded, parse_args

EPILOG = """\
examples:
  ssp-node --interface socketcan --channel vcan0 --fd      # a Linux host with SocketCAN
  python -m can_remote -i virtual -c ssp -H 127.0.0.1 -p 54701 &   # a bus across processes
  ssp-node --interface remote --channel ws://127.0.0.1:54701/
  ssp-node --interface socketcan --channel vcan0 --solve-every 60   # a fix every 60 groups, as a pass goes on
Setting up vcan0 on Linux (root):  modprobe vcan; ip link add dev vcan0 type vcan;
  ip link set vcan0 mtu 72 (for CAN FD); ip link set up vcan0
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ssp-node",
        description="The reference SSP device on a CAN bus, until SIGINT or SIGTERM: consumes measurement "
                    "frames, solves, answers with solution frames.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--interface", default="virtual", help="python-can interface (default virtual)")
    p.add_argument("--channel", default="ssp", help="python-can channel (default ssp)")
    p.add_argument("--fd", action="store_true", help="open the bus in CAN FD mode (MEAS_FD frames)")
    p.add_argument("--idle-solve", type=float, default=0.5, metavar="S",
                   help="solve when no frame came for this long and new data is in (default 0.5 s; 0: "
                        "never, only on CTRL_SOLVE, at a pass's end or with --solve-every)")
    p.add_argument("--solver", choices=("gn", "lm"), default="lm",
                   help="the estimator: lm (weighted Levenberg-Marquardt, the default; estimates each pass's "
                        "ionosphere scale) or gn (unweighted Gauss-Newton)")
    p.add_argument("--no-tropo", action="store_true",
                   help="no troposphere model (rows already corrected for it)")
    p.add_argument("--solve-every", type=int, default=0, metavar="N",
                   help="also solve after every N accepted measurement groups, and print each fix, so that it "
                        "tightens as a pass goes on (0: off, the default; a host sets the same with "
                        "CTRL_SETTINGS.SOLVE_EVERY)")
    p.add_argument("--stop-after", type=int, default=0, metavar="N",
                   help="exit after N solutions (0: run until stopped)")
    return p


@guarded("ssp-node")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(build_parser(), argv)
    from .codec import signal_range
    if not (math.isfinite(args.idle_solve) and args.idle_solve >= 0):
        print(f"ssp-node: error: --idle-solve takes seconds >= 0 (0: never), got {args.idle_solve:g}", file=sys.stderr)
        return 2
    low, high = signal_range("CTRL_SETTINGS", "SOLVE_EVERY")
    if not low <= args.solve_every <= high:
        print(f"ssp-node: error: --solve-every {args.solve_every} outside {low:g}..{high:g} (the CTRL_SETTINGS "
              "field)", file=sys.stderr)
        return 2
    from ..settings import SOLVER_GN, SOLVER_LM
    from .bus import BusError, open_bus, receive_queue_bytes
    from .node import ReferenceNode

    try:
        bus = open_bus(args.interface, args.channel, fd=args.fd)
    except BusError as exc:
        print(f"ssp-node: error: {exc}", file=sys.stderr)
        return 2
    node = ReferenceNode(bus, fd=args.fd, idle_solve_s=args.idle_solve,
                         solver=SOLVER_GN if args.solver == "gn" else SOLVER_LM, use_tropo=0 if args.no_tropo else 1)
    node.solve_every = args.solve_every
    from .. import compile_note
    note = compile_note()
    if note:
        print(f"ssp-node: {note}", file=sys.stderr, flush=True)
    node.warm_up()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    notifier = can.Notifier(bus, [node])
    rx_queue = receive_queue_bytes(bus)
    print(f"ssp-node: listening on {args.interface} {args.channel} ({'FD' if args.fd else 'classic'}), "
          f"workspace {node.solver.workspace_bytes} bytes"
          + (f", kernel receive queue {rx_queue} bytes" if rx_queue else ""), file=sys.stderr, flush=True)
    printed = 0
    try:
        while not stop.is_set():
            node.poll()
            while printed < len(node.solutions):
                s = node.solutions[printed]
                print(json.dumps({**s.to_json_dict(), "counters": node.counters.as_dict()}), flush=True)
                printed += 1
            if args.stop_after and printed >= args.stop_after:
                break
            stop.wait(0.02)
    finally:
        notifier.stop()
        bus.shutdown()
        print(f"ssp-node: stopped; counters {json.dumps(node.counters.as_dict())}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
