"""The solver's fixed sizes and the state layout: the one place a port reads them from.

A firmware build picks ``N_MAX`` (measurement rows: one satellite at one epoch) and ``K_MAX``
(extra passes, each with its own clock bias and drift) at compile time; everything else follows.
The workspace (``workspace.py``) is allocated from these numbers once and never grows.
"""

N_MAX = 2048          # measurement rows the buffer holds
K_MAX = 4             # passes beyond the first (so up to K_MAX + 1 clock segments)
P_MAX = K_MAX + 1     # clock segments (passes)
N_STATE = 5 + 2 * K_MAX  # x, y, z, then (bias, drift) per pass
MAX_ITER = 50         # slots in the iteration record; settings.max_iter may not exceed it
MAX_CANDIDATES = 8    # cold-start candidates tried at most (see solver.cold_start_candidates)
# Fixed light-time iterations before the final evaluation. The first guess (no rotation) is off by
# ~5e-9 s; each iteration shrinks that by ~omega_E |s| / c ~ 2e-6, and the range depends on the light
# time only through the rotation (~500 m/s * error): after one iteration the range is exact to 1e-11 m.
LIGHT_TIME_ITER = 1

# State layout table: (name, first index, size). The C header generator and the Python indices
# are both derived from it; pass p's clock states sit at CLOCK0 + 2p (bias) and CLOCK0 + 2p + 1.
STATE_TABLE = (
    ("pos_ecef_m", 0, 3),
    ("clock_bias_m", 3, 1),      # pass 0; pass p at 3 + 2p
    ("clock_drift_mps", 4, 1),   # pass 0; pass p at 4 + 2p
)
POS = 0
CLOCK0 = 3


def bias_index(pass_idx: int) -> int:
    """State index of pass ``pass_idx``'s clock bias [m]."""
    return CLOCK0 + 2 * pass_idx


def drift_index(pass_idx: int) -> int:
    """State index of pass ``pass_idx``'s clock drift [m/s]."""
    return CLOCK0 + 2 * pass_idx + 1


def n_state(n_passes: int) -> int:
    """Active state size for ``n_passes`` clock segments: 3 + 2 * n_passes (= 5 + 2k)."""
    return 3 + 2 * n_passes
