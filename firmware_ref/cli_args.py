"""Command-line parsing shared by every tool: ``--version``, ``-v/--verbose`` and ``-q/--quiet``
(through ``logging``: ``ssp-node -vv`` shows why each rejected frame was rejected), and values that
start with a minus sign.

argparse takes ``--init -33.9,18.4,10`` for two options (``-33.9,18.4,10`` looks like a flag, since
only a plain negative number is recognised as a value), so coordinates south or west of zero could
not be typed the way users type them. ``parse_args`` joins such a value to the option before it.
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import re
import sys
import traceback

# every tool's exit codes (docs/exit-codes.md): a verdict is never a crash's code
EXIT_OK = 0          # the job done: a usable fix, budgets met, every case matches
EXIT_VERDICT = 1     # a verdict: a fix without a usable estimate or a failed test, a budget exceeded,
                     # a mismatch, no answer on the bus
EXIT_UNUSABLE = 2    # unusable input: a file, frame, setting or option named in one line on stderr
EXIT_INTERNAL = 3    # a bug: an exception the tool did not expect (SSP_TRACEBACK=1 prints where)


class UnreadableFile(ValueError):
    """A file a tool was given that cannot be read as text (the message names it and why)."""


def read_text(path, what: str) -> str:
    """The UTF-8 text of ``path``, a ``what`` ('budget file', 'results file'); UnreadableFile naming
    the path when it is missing, a directory, unreadable or not UTF-8 (every tool's one-line error)."""
    from pathlib import Path
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UnreadableFile(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise UnreadableFile(f"{path}: is a directory, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise UnreadableFile(f"{path}: the {what} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise UnreadableFile(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


def guarded(prog: str):
    """A tool's main(argv) whose unexpected exception exits EXIT_INTERNAL with one line on stderr
    (Python's own exit for an uncaught exception is 1, a verdict's code)."""
    def wrap(main):
        @functools.wraps(main)
        def run(argv: list[str] | None = None) -> int:
            try:
                return main(argv)
            except KeyboardInterrupt:
                return 130
            except Exception as exc:   # noqa: BLE001 -- the point: no bug leaves as a verdict's code
                print(f"{prog}: internal error (a bug, not your input): {type(exc).__name__}: {exc} "
                      "(SSP_TRACEBACK=1 prints where)", file=sys.stderr)
                if os.environ.get("SSP_TRACEBACK"):
                    traceback.print_exc()
                return EXIT_INTERNAL
        return run
    return wrap

# a comma-separated list of numbers whose first item is negative: -33.9,18.4,10  -20,5
_NEGATIVE_LIST = re.compile(r"-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)+")


def join_negative_lists(argv: list[str]) -> list[str]:
    """``['--init', '-33.9,18.4,10']`` -> ``['--init=-33.9,18.4,10']`` (for options only)."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.fullmatch(tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def add_version(parser: argparse.ArgumentParser) -> None:
    """``--version``: the tool, the package and the numba and numpy it runs on (what a bug report
    needs: numba's code generation depends on both)."""
    import numba
    import numpy

    from . import __version__
    if _has(parser, "--version"):
        return
    parser.add_argument("--version", action="version",
                        version=f"{parser.prog} (pulsar-ssp-ref) {__version__}; numba {numba.__version__}, "
                                f"numpy {numpy.__version__}, Python {sys.version.split()[0]}")


def _has(parser: argparse.ArgumentParser, option: str) -> bool:
    return any(option in a.option_strings for a in parser._actions)


def add_verbosity(parser: argparse.ArgumentParser, top: bool = True) -> None:
    """-v (repeatable: INFO, then DEBUG) and -q (errors only) on the parser and on each of its
    subcommands, so that they may follow the subcommand too. A tool with its own --quiet keeps it
    (and it quietens the log as well)."""
    suppress = {} if top else {"default": argparse.SUPPRESS}   # a subcommand must not reset the top's value
    if not _has(parser, "--verbose"):
        parser.add_argument("-v", "--verbose", action="count", help="more log output (-vv: debug)",
                            **({"default": 0} if top else suppress))
    if not _has(parser, "--quiet"):
        parser.add_argument("-q", "--quiet", action="store_true", help="errors only",
                            **({"default": False} if top else suppress))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                add_verbosity(sub, top=False)


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever sys.stderr is at the time of the record (a tool's main() may run inside a
    test that captures stderr), one line a record."""

    def __init__(self):
        super().__init__()
        self.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


def configure_logging(args: argparse.Namespace) -> None:
    """The root logger at WARNING, INFO (-v), DEBUG (-vv) or ERROR (-q), with one stderr handler
    (added once; handlers others attached are left alone)."""
    verbose, quiet = getattr(args, "verbose", 0) or 0, getattr(args, "quiet", False)
    root = logging.getLogger()
    root.setLevel(logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)])
    if not any(isinstance(h, _StderrHandler) for h in root.handlers):
        root.addHandler(_StderrHandler())


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    add_version(parser)
    add_verbosity(parser)
    args = parser.parse_args(join_negative_lists(sys.argv[1:] if argv is None else list(argv)))
    configure_logging(args)
    return args
