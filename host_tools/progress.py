"""Progress on long work: rewritten in place on a terminal, one line per update elsewhere (so that a
CI log or a file stays readable instead of holding one line of carriage returns)."""

from __future__ import annotations

import sys


def progress_line(text: str, stream=None, final: bool = False) -> None:
    """Show one progress update; ``final`` ends the line on a terminal."""
    stream = sys.stderr if stream is None else stream
    if _is_terminal(stream):
        stream.write("\r" + text + ("\n" if final else ""))
    else:
        stream.write(text.rstrip() + "\n")
    stream.flush()


def _is_terminal(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
