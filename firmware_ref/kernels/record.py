"""A host's handle on a record: the record itself, or a 1-element array holding it.

numba types a record argument (the workspace, the settings) from Python through its dtype at every
call, ~15 us for the workspace's 79 fields (measured), where an array's type comes from a cached
fingerprint in ~1 us. A host that calls a kernel once per solve passes the 1-element arrays the
records live in (``workspace.handle``); the entry points take either (solver.py).
"""

import numpy as np
from numba import types
from numba.extending import overload


def as_record(x):
    """The record ``x`` is, or element 0 of the 1-element array ``x`` (compiled: the overload
    below; with the JIT disabled, this body, as an np.record for its attribute access)."""
    return x.view(np.recarray)[0] if isinstance(x, np.ndarray) else x


@overload(as_record, inline="always")
def _as_record(x):
    if isinstance(x, types.Array):
        return lambda x: x[0]
    return lambda x: x
