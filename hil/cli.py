"""``ssp-hil``: drive a device under test over CAN and enforce budgets.

Exit 0 when every budget holds, 1 when one is exceeded, 2 on unusable input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from firmware_ref.cli_args import guarded, parse_args

EPILOG = """\
examples:
  ssp-hil run --scenario iov-outdoor --budgets hil/budgets.toml              # reference node, virtual bus
  ssp-hil run --scenario iov-outdoor --budgets hil/budgets.toml --dut process --fd
  ssp-hil run --scenario iov-outdoor --budgets hil/budgets.toml --faults drop=0.02,dup=0.02,corrupt=0.02
  ssp-hil run --log out/iov.csv --budgets my.toml --dut external --interface socketcan --channel can0 --fd
  ssp-hil run --scenario iov-outdoor --budgets hil/budgets.toml --dut process --interface socketcan --channel vcan0
  ssp-hil run --scenario iov-outdoor --budgets hil/budgets.toml --report out/r.json --junit out/r.xml --plot out/r.png
  ssp-hil run --scenario iov-outdoor --budgets hil/budgets.toml --dut command \
      --dut-cmd "ports/c/build/ssp_node {channel}" --interface socketcan --channel vcan0   # the C port

--faults takes drop=P,dup=P,reorder=P,corrupt=P,delay=MS,burst=N (P per measurement group).
With --log, the budget table is named after the log's file stem (or --budget-table).
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ssp-hil",
        description="Drive a device under test over CAN and enforce budgets "
                    "(exit 0 pass, 1 fail, 2 unusable input).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND")
    r = sub.add_parser("run", help="run one scenario through a device and check the budgets",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help="named scenario (see 'ssp-emu list')")
    src.add_argument("--log", type=Path, help="a measurement log (truth from LOG.truth.json if present)")
    r.add_argument("--budgets", type=Path, required=True, help="budget file (TOML), e.g. hil/budgets.toml")
    r.add_argument("--budget-table", help="table to use (default: the scenario name or the log's stem)")
    r.add_argument("--dut", choices=("reference", "process", "external", "command"), default="reference",
                   help="the device: the in-process reference node (default), ssp-node as a process, an external "
                        "device on --interface/--channel, or a program the harness starts (--dut-cmd)")
    r.add_argument("--dut-cmd", metavar="\"PROGRAM ARGS\"",
                   help="--dut command: the device program and its arguments; {channel} is replaced by "
                        "--channel; it is ready when it answers CTRL_SOLVE and is stopped after the run")
    r.add_argument("--interface", help="python-can interface of an external device (default virtual) or of a "
                                       "process device (default: a python-can-remote server on 127.0.0.1)")
    r.add_argument("--channel", help="python-can channel (external default ssp; socketcan: vcan0, can0)")
    r.add_argument("--fd", action="store_true", help="CAN FD measurement frames")
    r.add_argument("--start-timeout", type=float, metavar="S",
                   help="seconds a starting device may take: until a --dut process node says it listens "
                        "(default 120) or a --dut command program answers CTRL_SOLVE (default 30); raise "
                        "it under an emulated CPU, where the node's imports alone can take minutes")
    r.add_argument("--faults", help="fault injection spec (see below)")
    r.add_argument("--seed", type=int, default=1, help="scenario and fault seed (default 1)")
    r.add_argument("--report", type=Path, help="write the JSON report here")
    r.add_argument("--junit", type=Path, help="write a JUnit XML report here")
    r.add_argument("--plot", type=Path, help="write a PNG of the east/north error and the 1-sigma ellipse")
    r.add_argument("--json", action="store_true", help="print the JSON report on stdout instead of the table")
    return p


def _unwritable(path: Path) -> str | None:
    """Why a report cannot be written to ``path`` (its directory made if missing), checked before the
    run so that a run is never lost to a bad path; None if it can."""
    if path.is_dir():
        return "is a directory"
    above = path.parent
    while not above.exists() and above != above.parent:
        above = above.parent
    if not above.is_dir():
        return f"{above} is not a directory"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot make its directory ({exc.strerror or exc})"
    if not os.access(path.parent, os.W_OK):
        return "its directory is not writable"
    return None


def _fail(msg: str) -> int:
    print(f"ssp-hil: error: {msg}", file=sys.stderr)
    return 2


@guarded("ssp-hil")
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(parser, argv)
    if args.cmd != "run":
        parser.print_help()
        return 2
    from firmware_ref.can.bus import BusError
    from firmware_ref.can.codec import FrameError
    from firmware_ref.measlog import LogError
    from host_tools.emulator import ScenarioError
    from host_tools.scenarios import scenario

    from .budgets import BudgetError, load_budgets
    from .dut import CommandDut, DutError, ExternalDut, ProcessDut, ReferenceDut
    from .faults import FaultSpec, FaultSpecError
    from .harness import format_report, junit_xml, plot_report, run

    if args.seed < 0:
        return _fail(f"--seed must be a whole number at least 0, not {args.seed}")
    for option, path in (("--report", args.report), ("--junit", args.junit), ("--plot", args.plot)):
        problem = _unwritable(path) if path is not None else None
        if problem:
            return _fail(f"{option} {path}: {problem}")
    try:
        faults = FaultSpec.parse(args.faults)
        if args.scenario:
            scenario(args.scenario)   # validates the name before anything starts
        elif not args.log.exists():
            return _fail(f"{args.log}: no such file")
        table = args.budget_table or args.scenario or args.log.stem
        budgets = load_budgets(args.budgets, table)
    except (FaultSpecError, BudgetError, ScenarioError) as exc:
        return _fail(str(exc))
    if args.dut == "reference" and (args.interface or args.channel):
        return _fail("--interface/--channel name the bus of a process or external device, not of the "
                     "in-process reference (use --dut process)")
    timeout = args.start_timeout
    if timeout is not None:
        if args.dut not in ("process", "command"):
            return _fail("--start-timeout is the start wait of --dut process or --dut command")
        if not (math.isfinite(timeout) and timeout > 0):
            return _fail(f"--start-timeout must be a positive number of seconds, not {timeout:g}")
    try:
        if args.dut_cmd and args.dut != "command":
            return _fail("--dut-cmd names the program of --dut command")
        if args.dut == "command" and not (args.interface and args.channel):
            return _fail("--dut command needs the bus it shares with the program: --interface and --channel "
                         "(e.g. socketcan vcan0)")
        wait = {} if timeout is None else {"start_timeout_s": timeout}
        dut = {"reference": lambda: ReferenceDut(args.fd),
               "process": lambda: ProcessDut(args.fd, args.interface, args.channel, **wait),
               "external": lambda: ExternalDut(args.interface or "virtual", args.channel or "ssp", args.fd),
               "command": lambda: CommandDut(args.dut_cmd or "", args.interface, args.channel, args.fd,
                                             **wait)}[args.dut]()
    except DutError as exc:
        return _fail(str(exc))
    from firmware_ref import compile_note
    note = compile_note()
    if note and args.dut == "reference":
        print(f"ssp-hil: {note}", file=sys.stderr, flush=True)
    try:
        report = run(dut, budgets, scenario=args.scenario, log=args.log, seed=args.seed, faults=faults, fd=args.fd)
    except (DutError, BusError, LogError, FrameError) as exc:
        return _fail(str(exc))
    print(json.dumps(report.as_dict(), indent=1) if args.json else format_report(report))
    try:
        if args.report:
            args.report.write_text(json.dumps(report.as_dict(), indent=1) + "\n")
        if args.junit:
            args.junit.write_text(junit_xml(report))
        if args.plot:
            plot_report(report, args.plot)
    except OSError as exc:
        return _fail(f"cannot write {exc.filename or 'a report'}: {exc.strerror or exc}")
    return 0 if report.verdict == "pass" else 1


if __name__ == "__main__":
    sys.exit(main())
