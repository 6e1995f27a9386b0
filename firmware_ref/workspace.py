"""The solver workspace: one C-layout record holding every buffer, allocated once.

The workspace is a numpy structured scalar (``np.record``) with ``align=True``, so its field order,
padding and total size are exactly those of the C struct a port declares. Kernels receive it as
one argument and only index into it: nothing in the solve path allocates. Its size is a formula of
``N_MAX`` (rows) and ``K_MAX`` (extra passes): ``footprint_formula()``; ``footprint()`` gives
every buffer.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from . import sizes

# Row flag bits (meas_flags): what a row carries and what fault detection excluded.
HAS_PR = 1
HAS_DOPP = 2
HAS_CN0 = 4
EXCL_PR = 8      # excluded by fault detection (reported, not used)
EXCL_RR = 16
UNPAIRED = 32    # a single-carrier row of a satellite whose other rows are ionosphere-free pairs: its
                 # observables left out (prepare, with iono_free), the row kept and counted


# the largest workspace a record holds: numpy's record types must fit a C int of bytes (~2 GB), and
# the state's dense matrices grow as (6 + 3 k)^2
N_MAX_LIMIT = 1 << 20
K_MAX_LIMIT = 64


def workspace_dtype(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX, max_segments: int | None = None) -> np.dtype:
    """C-layout record type of the workspace for ``n_max`` rows and ``k_max`` extra passes.

    A row holds what a receiver's tracking loops report and nothing derived from it that is
    cheap to derive again: its satellite is its ephemeris segment's, its carrier an index into
    a table of MAX_CARRIERS, and its sigmas are computed where they are used from N0 / C (a few
    multiplications: the tracking-noise variances are polynomials in it). Single precision
    wherever that moves the exact-data fix by well under a millimetre (residuals, N0 / C); time,
    pseudorange and range-rate stay double: a float's 24 bits would round a 2,000 km range to
    0.1 m and a 7 km/s range-rate to 0.5 mm/s."""
    if n_max < 1 or k_max < 0:
        raise ValueError(f"workspace sizes must be n_max >= 1 and k_max >= 0, got {n_max}, {k_max}")
    if n_max > N_MAX_LIMIT or k_max > K_MAX_LIMIT:
        raise ValueError(f"workspace sizes must be n_max <= {N_MAX_LIMIT:,} and k_max <= {K_MAX_LIMIT} (a record numpy "
                         f"and a receiver can hold), got {n_max:,}, {k_max:,}")
    p_max = k_max + 1
    ns = sizes.max_state(k_max)
    n_seg = sizes.max_segments(k_max) if max_segments is None else max_segments
    if n_seg < 1:
        raise ValueError(f"the ephemeris table needs at least one segment, got max_segments = {n_seg}")
    it = sizes.MAX_ITER
    nc = sizes.MAX_CANDIDATES
    f8, f4, i4, u2, u1 = np.float64, np.float32, np.int32, np.uint16, np.uint8
    fields = [
        # -- counters and outcome
        ("n_meas", i4),            # rows in the buffer
        ("n_pass", i4),            # clock segments in use (highest pass index + 1)
        ("n_state", i4),           # active state size 3 + 2 n_pass (+ n_pass ionosphere scales)
        ("status", i4),            # last solve's status code (status.py)
        ("iterations", i4),        # iterations of the last solve (all its rounds)
        ("record_len", i4),        # valid slots of the iteration record (its last round)
        ("total_iterations", i4),  # iterations summed over cold-start candidates
        ("n_candidates", i4),      # cold-start candidates tried
        ("n_pr", i4),              # pseudoranges used
        ("n_rr", i4),              # range-rates used
        ("n_excluded", i4),        # observations excluded by fault detection
        ("n_seg", i4),             # ephemeris segments in the table
        ("dof", i4),               # observations used minus unknowns
        ("integrity_flags", i4),   # bit 0: chi-square test failed; bit 1: weak geometry
        ("init_rejected", i4),     # solve_init: the given start's fit was replaced by the cold start's
        ("n_carrier", i4),         # carriers in the carrier table
        # -- measurement buffer (one row = one satellite at one epoch; its satellite is its
        #    segment's, eph_sv[meas_seg])
        ("meas_t_s", f8, (n_max,)),          # receive time tag, receiver time scale
        ("meas_pr_m", f8, (n_max,)),         # pseudorange (0 when absent)
        ("meas_rr_mps", f8, (n_max,)),       # observed range-rate -c / f * Doppler (0 when absent)
        ("meas_n0_per_c_s", f4, (n_max,)),   # N0 / C = 10^(-C/N0 [dB-Hz] / 10), 0 when unknown: the
                                             # tracking-noise variances are polynomials in it
        ("meas_res_pr_m", f4, (n_max,)),     # observed minus predicted at the solution
        ("meas_res_rr_mps", f4, (n_max,)),
        ("meas_pass", u1, (n_max,)),
        ("meas_seg", u1, (n_max,)),          # the ephemeris segment covering the row's time tag
        ("meas_carrier", u1, (n_max,)),      # index into the carrier table
        ("meas_flags", u1, (n_max,)),        # HAS_PR | HAS_DOPP | HAS_CN0 | EXCL_PR | EXCL_RR | UNPAIRED
        # -- carrier table: each carrier's frequency as pushed, its tracking-noise model from the
        #    settings (prepare): variance = lin u (1 + quad u) with u = N0 / C, and its ionosphere
        #    scale. An entry with a second frequency holds the ionosphere-free combination of the two
        #    (settings.iono_free; kernels/buffer.py), its rows' u the first frequency's.
        ("carrier_hz", f8, (sizes.MAX_CARRIERS,)),
        ("carrier_pair_hz", f8, (sizes.MAX_CARRIERS,)),      # the combination's second frequency (0: none)
        ("carrier_pair_u_ratio", f8, (sizes.MAX_CARRIERS,)),  # mean N0 / C of the second over the first
        ("carrier_pair_count", f8, (sizes.MAX_CARRIERS,)),   # pairs with both C/N0s that made that mean
        ("carrier_var_gain", f8, (sizes.MAX_CARRIERS,)),     # fixed sigmas' variance factor (1, or ga^2 + gb^2)
        ("carrier_pr_lin_m2hz", f8, (sizes.MAX_CARRIERS,)),
        ("carrier_pr_quad_hz", f8, (sizes.MAX_CARRIERS,)),
        ("carrier_rr_lin_m2ps2hz", f8, (sizes.MAX_CARRIERS,)),
        ("carrier_rr_quad_hz", f8, (sizes.MAX_CARRIERS,)),
        ("carrier_iono_scale", f8, (sizes.MAX_CARRIERS,)),   # (f_L1 / f)^2: the model's L1 delay on it
        # -- ephemeris table: per segment, ECEF position = sum_k c[axis, k] T_k(u) over [t0, t1],
        #    kept as sum_j a[axis, j] u^j (eph_push converts; kernels/ephemeris.py says why)
        ("eph_t0_s", f8, (n_seg,)),
        ("eph_t1_s", f8, (n_seg,)),
        ("eph_poly", f8, (n_seg, 3, sizes.EPH_NCOEF)),
        ("eph_iono_share", f8, (n_seg,)),     # share of the ionosphere below the satellite (eph_push)
        ("eph_sv", u2, (n_seg,)),
        # -- the row loop's block scratch (normal.model_block): BLOCK_COLS columns of BLOCK_ROWS
        # (its lanes hold the clock process's filters instead when that is on: kernels/clockproc.py)
        ("block_scratch", f8, (sizes.block_scratch_len(k_max),)),
        # -- per pass
        ("pass_t0_s", f8, (p_max,)),       # clock epoch: first measurement of the pass
        ("pass_scale_pr", f8, (p_max,)),   # per-pass sigma scale found by reweighting (1 = as given)
        ("pass_scale_rr", f8, (p_max,)),
        ("pass_n_pr", i4, (p_max,)),
        ("pass_n_rr", i4, (p_max,)),
        ("pass_bias_pinned", u1, (p_max,)),   # no pseudorange: bias unobservable, held at 0
        ("pass_drift_pinned", u1, (p_max,)),  # no measurement at all in the pass
        # the receiver's own clock adjustment at the pass [m]: its bias is its free-running clock's
        # less this (whole-millisecond steps at acquisition); NaN when not reported (the clock
        # prior's bias link then holds modulo settings.clock_step_m)
        ("pass_clock_adj_m", f8, (p_max,)),
        # -- state and normal equations (n_state x n_state, leading block active)
        ("x", f8, (ns,)),
        ("x_trial", f8, (ns,)),
        ("dx", f8, (ns,)),
        ("rhs", f8, (ns,)),
        ("rhs_trial", f8, (ns,)),
        ("diag_scale", f8, (ns,)),
        ("normal", f8, (ns, ns)),
        ("normal_trial", f8, (ns, ns)),  # LM: normal equations at the trial point; GN: J^T Sigma J
        ("chol", f8, (ns, ns)),
        ("cov", f8, (ns, ns)),
        # -- outputs
        ("cost", f8),              # weighted cost 0.5 * sum((res/sigma)^2) (LM) at the solution
        ("chi2", f8),              # sum((res/sigma)^2) at the solution
        ("chi2_test", f8),         # what the chi-square test compares: chi2 with the ionosphere's shape
                                   # whitened out of the rows (kernels/consider.py; chi2 when that is off)
        ("rms_pr_m", f8),
        ("rms_rr_mps", f8),
        ("sigma_h_m", f8),
        ("sigma_v_m", f8),
        ("chi2_threshold", f8),    # chi-square test threshold (false-alarm probability 1e-3)
        ("hor_error_bound_m", f8),  # K_MD * sigma_major * max(1, sqrt(chi2 / dof))
        # -- iteration record (SymForce-style)
        ("iter_cost", f8, (it,)),
        ("iter_step_norm", f8, (it,)),   # double: the reference vectors compare them at 1e-9
        ("iter_mu", f8, (it,)),
        ("iter_accepted", u1, (it,)),
        # -- cold start
        ("cand_pos_m", f8, (nc, 3)),
        ("cand_chi2", f8, (nc,)),
        ("cand_final_pos_m", f8, (nc, 3)),  # where each candidate converged
        ("cand_status", i4, (nc,)),
        ("alt_pos_m", f8, (3,)),            # AMBIGUOUS: the other fit
        ("alt_chi2", f8),
    ]
    return np.dtype(fields, align=True)


def allocate(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX, max_segments: int | None = None) -> np.record:
    """Allocate a zeroed workspace (pass sigma scales 1). Do this once; the solve path never
    allocates again."""
    return allocate_with_views(n_max, k_max, max_segments)[0]


def allocate_with_views(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX,
                        max_segments: int | None = None) -> tuple[np.record, SimpleNamespace]:
    """The workspace and a view of every field into it, made once: scalar fields as 1-element
    arrays (``views.chi2[0]``), array fields as themselves. A record's attribute builds a new
    numpy object at every read (~2 us, measured: 52 of them were most of a solve's Python edge);
    an element of a view held from before costs ~0.1 us."""
    base = np.zeros(1, dtype=workspace_dtype(n_max, k_max, max_segments)).view(np.recarray)
    ws = base[0]
    ws.pass_scale_pr[:] = 1.0
    ws.pass_scale_rr[:] = 1.0
    ws.pass_clock_adj_m[:] = np.nan
    views = SimpleNamespace(**{name: base[name] if base.dtype[name].shape == () else base[name][0]
                               for name in base.dtype.names})
    return ws, views


def handle(rec: np.record) -> np.ndarray:
    """The 1-element array a record (the workspace, the settings) lives in, as a plain ndarray:
    what a host passes to the solve entry points once per solve (solver.py; numba dispatches it in
    ~1 us, the record itself in ~15 us). It shares the record's memory: writes through either are
    seen by both."""
    base = rec.base
    if not (isinstance(base, np.ndarray) and base.shape == (1,) and base.dtype == rec.dtype):
        raise ValueError("not a record allocated by workspace.allocate or settings.make_settings")
    return base.view(np.ndarray)


def footprint(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX,
              max_segments: int | None = None) -> list[tuple[str, int, int]]:
    """(field, byte offset, bytes) for every workspace field, in C order."""
    dt = workspace_dtype(n_max, k_max, max_segments)
    rows = []
    for name in dt.names:
        sub, offset = dt.fields[name][:2]
        rows.append((name, offset, sub.itemsize))
    return rows


def footprint_bytes(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX, max_segments: int | None = None) -> int:
    """Total workspace bytes, padding included (= sizeof(ssp_workspace_t) in C)."""
    return workspace_dtype(n_max, k_max, max_segments).itemsize


# Unpadded bytes per unit of each size, read off the field list above.
BYTES_PER_ROW = 3 * 8 + 3 * 4 + 4 * 1                     # 3 doubles, 3 floats, 4 bytes
BYTES_PER_CARRIER = 10 * 8                                # frequencies, noise models, ionosphere scale, pairing
BYTES_PER_SEGMENT = 3 * 8 + 3 * sizes.EPH_NCOEF * 8 + 2   # span, coefficients, ionosphere share, satellite
BYTES_PER_STATE = 6 * 8                                   # state-sized vectors
BYTES_PER_STATE2 = 4 * 8                                  # state x state matrices
BYTES_PER_PASS = 4 * 8 + 2 * 4 + 2 * 1
BYTES_PER_ITER = 3 * 8 + 1
BYTES_PER_CANDIDATE = 6 * 8 + 8 + 4
BYTES_PER_BLOCK_CELL = 8                                  # the row loop's scratch: BLOCK_ROWS x BLOCK_COLS doubles
BYTES_FIXED = 16 * 4 + 9 * 8 + 4 * 8                      # counters, scalar outputs, the alternative fit


def footprint_estimate(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX, max_segments: int | None = None) -> int:
    """The footprint formula without alignment padding (the C struct adds a few bytes after runs
    of narrow fields)."""
    ns = sizes.max_state(k_max)
    n_seg = sizes.max_segments(k_max) if max_segments is None else max_segments
    return (BYTES_PER_ROW * n_max + BYTES_PER_SEGMENT * n_seg + BYTES_PER_STATE * ns
            + BYTES_PER_STATE2 * ns * ns + BYTES_PER_PASS * (k_max + 1) + BYTES_PER_ITER * sizes.MAX_ITER
            + BYTES_PER_CANDIDATE * sizes.MAX_CANDIDATES + BYTES_PER_BLOCK_CELL * sizes.block_scratch_len(k_max)
            + BYTES_PER_CARRIER * sizes.MAX_CARRIERS + BYTES_FIXED)


def footprint_formula() -> str:
    """The footprint as a formula in N_MAX and K_MAX (N_STATE = 6 + 3 K_MAX, MAX_SEGMENTS =
    2 (K_MAX + 1); BLOCK_ROWS and BLOCK_COLS from sizes.py; the block scratch's lanes grow past
    K_MAX 11 to hold the clock process's filters: sizes.block_scratch_len), padding aside."""
    return (f"bytes = {BYTES_PER_ROW} N_MAX + {BYTES_PER_SEGMENT} MAX_SEGMENTS + {BYTES_PER_STATE2} N_STATE^2"
            f" + {BYTES_PER_STATE} N_STATE + {BYTES_PER_PASS} (K_MAX + 1) + {BYTES_PER_ITER} MAX_ITER"
            f" + {BYTES_PER_CANDIDATE} MAX_CANDIDATES + {BYTES_PER_BLOCK_CELL} BLOCK_ROWS BLOCK_COLS"
            f" + {BYTES_PER_CARRIER} MAX_CARRIERS + {BYTES_FIXED}"
            "  (+ alignment padding)")


# footprint groups: a field belongs to the first group one of whose prefixes it starts with
GROUPS = (
    ("measurement buffer (N_MAX rows)", ("meas_",)),
    ("ephemeris table (MAX_SEGMENTS)", ("eph_",)),
    ("pass table (K_MAX + 1 passes)", ("pass_",)),
    ("normal equations, factor, covariance (N_STATE^2)", ("normal", "chol", "cov")),
    ("state vectors (N_STATE)", ("x", "dx", "rhs", "diag_scale")),
    ("iteration record (MAX_ITER)", ("iter_",)),
    ("cold-start candidates (MAX_CANDIDATES)", ("cand_",)),
    ("row-loop block scratch (BLOCK_ROWS x BLOCK_COLS)", ("block_",)),
    ("carrier table (MAX_CARRIERS)", ("carrier_",)),
)


def footprint_groups(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX,
                     max_segments: int | None = None) -> list[tuple[str, int]]:
    """Bytes per group of buffers (padding counted with the counters and outputs)."""
    rows = footprint(n_max, k_max, max_segments)
    out, used = [], set()
    for title, keys in GROUPS:
        names = [n for n, _o, _b in rows if n not in used and n.startswith(keys)]
        used.update(names)
        out.append((title, sum(b for n, _o, b in rows if n in names)))
    out.append(("counters, outputs, alignment padding",
                footprint_bytes(n_max, k_max, max_segments) - sum(b for _t, b in out)))
    return out


def footprint_table(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX, max_segments: int | None = None) -> str:
    """Human-readable footprint report (Markdown table)."""
    n_seg = sizes.max_segments(k_max) if max_segments is None else max_segments
    lines = [f"| buffer (N_MAX={n_max}, K_MAX={k_max}, MAX_SEGMENTS={n_seg}) | bytes |", "|---|---:|"]
    for title, nbytes in footprint_groups(n_max, k_max, max_segments):
        lines.append(f"| {title} | {nbytes} |")
    lines.append(f"| **total (aligned)** | **{footprint_bytes(n_max, k_max, max_segments)}** |")
    lines += ["", "| field | offset | bytes |", "|---|---:|---:|"]
    for name, offset, nbytes in footprint(n_max, k_max, max_segments):
        lines.append(f"| `{name}` | {offset} | {nbytes} |")
    return "\n".join(lines)
