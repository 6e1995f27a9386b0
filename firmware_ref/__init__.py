"""Pulsar SSP firmware reference: what a receiver runs.

Kernels (numba, allocation-free, status codes): ``geometry``, ``models``, ``solver``.
Sizes and layout: ``sizes``, ``workspace``, ``settings``, ``status``.
Python edge: ``api`` (SspSolver, Measurements, Solution), ``measlog`` (log v1), ``cli`` (ssp-solve).
"""

import hashlib
import os
from pathlib import Path

import numba

__version__ = "0.1.0"


# what the jitted kernels are compiled from: their own modules and those whose globals they read
KERNEL_SOURCES = ("constants.py", "sizes.py", "settings.py", "status.py", "geometry.py", "models.py", "solver.py",
                  "nrt.py")


def _kernel_cache_dir() -> str:
    """numba's on-disk cache, keyed by a hash of every kernel source in this package.

    numba invalidates a cached function only when its own file changes, not when a kernel it
    calls in another module does (a stale ``solver`` would keep an old ``models.predict``
    inlined). Keying the folder by the kernel sources makes any kernel edit a clean recompile.
    """
    digest = hashlib.sha1(numba.__version__.encode())
    for name in KERNEL_SOURCES:
        digest.update((Path(__file__).parent / name).read_bytes())
    return str(cache_base() / f"firmware_ref-{digest.hexdigest()[:16]}")


def cache_base() -> Path:
    """Where numba's caches for this project live: $NUMBA_CACHE_DIR, else ~/.cache/pulsar-ssp-numba."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or Path.home() / ".cache" / "pulsar-ssp-numba")


numba.config.CACHE_DIR = _kernel_cache_dir()
