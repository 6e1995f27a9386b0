"""Command-line parsing shared by every tool: ``--version``, and values that start with a minus sign.

argparse takes ``--init -33.9,18.4,10`` for two options (``-33.9,18.4,10`` looks like a flag, since
only a plain negative number is recognised as a value), so coordinates south or west of zero could
not be typed the way users type them. ``parse_args`` joins such a value to the option before it.
"""

from __future__ import annotations

import argparse
import re
import sys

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
    if any("--version" in a.option_strings for a in parser._actions):
        return
    parser.add_argument("--version", action="version",
                        version=f"{parser.prog} (pulsar-ssp-ref) {__version__}; numba {numba.__version__}, "
                                f"numpy {numpy.__version__}, Python {sys.version.split()[0]}")


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    add_version(parser)
    return parser.parse_args(join_negative_lists(sys.argv[1:] if argv is None else list(argv)))
