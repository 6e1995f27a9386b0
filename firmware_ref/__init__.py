"""Pulsar SSP firmware reference: what a receiver runs.

Kernels (numba, allocation-free, status codes): ``kernels/`` (one module per C file of a port),
called through ``solver`` (the kernel entry points a host uses).
Sizes and layout: ``sizes``, ``workspace``, ``settings``, ``status``.
Python edge: ``api`` (SspSolver, Measurements, Solution), ``measlog`` (log v1), ``cli`` (ssp-solve).
"""

import hashlib
import os
import re
from pathlib import Path

import numba

__version__ = "0.1.0"


_IMPORT = re.compile(r"^from \.\.(\w+) import|^from \.\. import (\w+)", re.M)


def kernel_sources() -> list[Path]:
    """What the jitted kernels are compiled from: every module of ``kernels/`` (a glob) and every
    package module a kernel imports (read off their ``from ..x import`` lines), sorted by name."""
    here = Path(__file__).parent
    kernels = sorted((here / "kernels").glob("*.py"))
    deps = set()
    for path in kernels:
        for one, single in _IMPORT.findall(path.read_text()):
            deps.add(one or single)
    return kernels + sorted(here / f"{name}.py" for name in deps)


def source_digest(paths, seed: bytes = b"") -> str:
    """SHA-1 over ``seed`` and the bytes of ``paths`` in the order given (16 hex digits)."""
    digest = hashlib.sha1(seed)
    for path in paths:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def kernel_digest() -> str:
    """The code version of the compiled kernels: numba's version and every kernel source. The numba
    cache folder is named by it, and the campaign cache keys its chunks with it."""
    return source_digest(kernel_sources(), numba.__version__.encode())


def _kernel_cache_dir() -> str:
    """numba's on-disk cache, keyed by a hash of every kernel source in this package.

    numba invalidates a cached function only when its own file changes, not when a kernel it
    calls in another module does (a stale ``solver`` would keep an old ``models.predict``
    inlined). Keying the folder by the kernel sources makes any kernel edit a clean recompile.
    """
    return str(cache_base() / f"firmware_ref-{kernel_digest()}")


def cache_base() -> Path:
    """Where numba's caches for this project live: $NUMBA_CACHE_DIR, else ~/.cache/pulsar-ssp-numba."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or Path.home() / ".cache" / "pulsar-ssp-numba")


numba.config.CACHE_DIR = _kernel_cache_dir()


def compile_note(non_default_sizes: bool = False) -> str | None:
    """What a command says on stderr before its first solve when the kernels are not yet in numba's
    cache for this machine and these sources (None when they are): the compilation takes minutes,
    and a command that says nothing for that long looks hung. A workspace of other sizes (--n-max,
    --k-max) is compiled once more (its types differ), which the cache's files do not show."""
    cached = any(Path(numba.config.CACHE_DIR).glob("*/solver.solve_cold-*.nbi"))
    if cached and not non_default_sizes:
        return None
    what = ("compiling the solver's kernels for this machine" if not cached
            else "compiling the solver's kernels for these workspace sizes, unless done before")
    return f"{what} (once: about 2 minutes on two cores; cached in {numba.config.CACHE_DIR})"
