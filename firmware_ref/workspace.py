"""The solver workspace: one C-layout record holding every buffer, allocated once.

The workspace is a numpy structured scalar (``np.record``) with ``align=True``, so its field order,
padding and total size are exactly those of the C struct a port declares. Kernels receive it as
one argument and only index into it: nothing in the solve path allocates. Its size is a formula of
``N_MAX`` (rows) and ``K_MAX`` (extra passes): ``footprint_formula()``; ``footprint()`` gives
every buffer.
"""

from __future__ import annotations

import numpy as np

from . import sizes


def workspace_dtype(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> np.dtype:
    """C-layout record type of the workspace for ``n_max`` rows and ``k_max`` extra passes."""
    if n_max < 1 or k_max < 0:
        raise ValueError(f"workspace sizes must be n_max >= 1 and k_max >= 0, got {n_max}, {k_max}")
    p_max = k_max + 1
    ns = 5 + 2 * k_max
    it = sizes.MAX_ITER
    nc = sizes.MAX_CANDIDATES
    f8, i8, i4, u1 = np.float64, np.int64, np.int32, np.uint8
    fields = [
        # -- counters and outcome
        ("n_meas", i8),            # rows in the buffer
        ("n_pass", i8),            # clock segments in use (highest pass index + 1)
        ("n_state", i8),           # active state size 3 + 2 * n_pass
        ("status", i8),            # last solve's status code (status.py)
        ("iterations", i8),        # iterations of the last solve (all its rounds)
        ("record_len", i8),        # valid slots of the iteration record (its last round)
        ("total_iterations", i8),  # iterations summed over cold-start candidates
        ("n_candidates", i8),      # cold-start candidates tried
        ("n_pr", i8),              # pseudoranges used
        ("n_rr", i8),              # range-rates used
        ("n_excluded", i8),        # observations excluded by fault detection
        # -- measurement buffer (one row = one satellite at one epoch)
        ("meas_t_s", f8, (n_max,)),          # receive time tag, receiver time scale
        ("meas_sat_pos_m", f8, (n_max, 3)),  # ECEF at transmit time, frame of transmit time
        ("meas_sat_vel_mps", f8, (n_max, 3)),
        ("meas_pr_m", f8, (n_max,)),
        ("meas_dopp_hz", f8, (n_max,)),
        ("meas_freq_hz", f8, (n_max,)),
        ("meas_cn0_dbhz", f8, (n_max,)),     # NaN-free; 0 when unknown
        ("meas_sigma_pr_m", f8, (n_max,)),   # filled by the solve from settings / C/N0
        ("meas_sigma_rr_mps", f8, (n_max,)),
        ("meas_res_pr_m", f8, (n_max,)),     # observed minus predicted at the solution
        ("meas_res_rr_mps", f8, (n_max,)),
        ("meas_sv", i4, (n_max,)),
        ("meas_pass", i4, (n_max,)),
        ("meas_has_pr", u1, (n_max,)),
        ("meas_has_dopp", u1, (n_max,)),
        ("meas_has_cn0", u1, (n_max,)),
        ("meas_excl_pr", u1, (n_max,)),     # excluded by fault detection (reported, not used)
        ("meas_excl_rr", u1, (n_max,)),
        ("meas_scratch", f8, (n_max,)),     # normalised residuals for the robust scale
        # -- per pass
        ("pass_t0_s", f8, (p_max,)),       # clock epoch: first measurement of the pass
        ("pass_scale_pr", f8, (p_max,)),   # per-pass sigma scale found by reweighting (1 = as given)
        ("pass_scale_rr", f8, (p_max,)),
        ("pass_n_pr", i8, (p_max,)),
        ("pass_n_rr", i8, (p_max,)),
        ("pass_bias_pinned", u1, (p_max,)),   # no pseudorange: bias unobservable, held at 0
        ("pass_drift_pinned", u1, (p_max,)),  # no measurement at all in the pass
        # -- state and normal equations (n_state x n_state, leading block active)
        ("x", f8, (ns,)),
        ("x_trial", f8, (ns,)),
        ("dx", f8, (ns,)),
        ("rhs", f8, (ns,)),
        ("rhs_trial", f8, (ns,)),
        ("diag_scale", f8, (ns,)),
        ("normal", f8, (ns, ns)),
        ("normal_trial", f8, (ns, ns)),  # LM: normal equations at the trial point
        ("normal_aux", f8, (ns, ns)),    # GN: J^T Sigma J for the sandwich covariance
        ("chol", f8, (ns, ns)),
        ("cov", f8, (ns, ns)),
        # -- outputs
        ("cost", f8),              # weighted cost 0.5 * sum((res/sigma)^2) (LM) at the solution
        ("chi2", f8),              # sum((res/sigma)^2) at the solution
        ("rms_pr_m", f8),
        ("rms_rr_mps", f8),
        ("sigma_h_m", f8),
        ("sigma_v_m", f8),
        ("dof", i8),               # observations used minus unknowns
        ("chi2_threshold", f8),    # chi-square test threshold (false-alarm probability 1e-3)
        ("integrity_flags", i8),   # bit 0: chi-square test failed; bit 1: weak geometry
        ("hor_error_bound_m", f8),  # K_MD * sigma_major * max(1, sqrt(chi2 / dof))
        ("init_rejected", i8),     # solve_init: the given start's fit was replaced by the cold start's
        # -- iteration record (SymForce-style)
        ("iter_cost", f8, (it,)),
        ("iter_step_norm", f8, (it,)),
        ("iter_mu", f8, (it,)),
        ("iter_accepted", u1, (it,)),
        # -- cold start
        ("cand_pos_m", f8, (nc, 3)),
        ("cand_chi2", f8, (nc,)),
        ("cand_status", i8, (nc,)),
        ("cand_final_pos_m", f8, (nc, 3)),  # where each candidate converged
        ("alt_pos_m", f8, (3,)),            # AMBIGUOUS: the other fit
        ("alt_chi2", f8),
    ]
    return np.dtype(fields, align=True)


def allocate(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> np.record:
    """Allocate a zeroed workspace (pass sigma scales 1). Do this once; the solve path never
    allocates again."""
    ws = np.zeros(1, dtype=workspace_dtype(n_max, k_max)).view(np.recarray)[0]
    ws.pass_scale_pr[:] = 1.0
    ws.pass_scale_rr[:] = 1.0
    return ws


def footprint(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> list[tuple[str, int, int]]:
    """(field, byte offset, bytes) for every workspace field, in C order."""
    dt = workspace_dtype(n_max, k_max)
    rows = []
    for name in dt.names:
        sub, offset = dt.fields[name][:2]
        rows.append((name, offset, sub.itemsize))
    return rows


def footprint_bytes(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> int:
    """Total workspace bytes, padding included (= sizeof(ssp_workspace_t) in C)."""
    return workspace_dtype(n_max, k_max).itemsize


# Unpadded bytes per unit of each size, read off the field list above.
BYTES_PER_ROW = 16 * 8 + 2 * 4 + 5 * 1          # 16 doubles, 2 int32, 5 flags
BYTES_PER_STATE = 6 * 8                          # state-sized vectors
BYTES_PER_STATE2 = 5 * 8                         # state x state matrices
BYTES_PER_PASS = 5 * 8 + 2 * 1
BYTES_PER_ITER = 3 * 8 + 1
BYTES_PER_CANDIDATE = 6 * 8 + 8 + 8
BYTES_FIXED = 11 * 8 + 11 * 8 + 4 * 8              # counters, scalar outputs, the alternative fit


def footprint_estimate(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> int:
    """The footprint formula without alignment padding (the C struct adds at most a few bytes
    after each run of uint8 arrays)."""
    ns = 5 + 2 * k_max
    return (BYTES_PER_ROW * n_max + BYTES_PER_STATE * ns + BYTES_PER_STATE2 * ns * ns
            + BYTES_PER_PASS * (k_max + 1) + BYTES_PER_ITER * sizes.MAX_ITER
            + BYTES_PER_CANDIDATE * sizes.MAX_CANDIDATES + BYTES_FIXED)


def footprint_formula() -> str:
    """The footprint as a formula in N_MAX and K_MAX (N_STATE = 5 + 2 K_MAX), padding aside."""
    return (f"bytes = {BYTES_PER_ROW} N_MAX + {BYTES_PER_STATE2} N_STATE^2 + {BYTES_PER_STATE} N_STATE"
            f" + {BYTES_PER_PASS} (K_MAX + 1) + {BYTES_PER_ITER} MAX_ITER"
            f" + {BYTES_PER_CANDIDATE} MAX_CANDIDATES + {BYTES_FIXED}  (+ alignment padding)")


# footprint groups: a field belongs to the first group one of whose prefixes it starts with
GROUPS = (
    ("measurement buffer (N_MAX rows)", ("meas_",)),
    ("pass table (K_MAX + 1 passes)", ("pass_",)),
    ("normal equations, factor, covariance (N_STATE^2)", ("normal", "chol", "cov")),
    ("state vectors (N_STATE)", ("x", "dx", "rhs", "diag_scale")),
    ("iteration record (MAX_ITER)", ("iter_",)),
    ("cold-start candidates (MAX_CANDIDATES)", ("cand_",)),
)


def footprint_groups(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> list[tuple[str, int]]:
    """Bytes per group of buffers (padding counted with the counters and outputs)."""
    rows = footprint(n_max, k_max)
    out, used = [], set()
    for title, keys in GROUPS:
        names = [n for n, _o, _b in rows if n not in used and n.startswith(keys)]
        used.update(names)
        out.append((title, sum(b for n, _o, b in rows if n in names)))
    out.append(("counters, outputs, alignment padding",
                footprint_bytes(n_max, k_max) - sum(b for _t, b in out)))
    return out


def footprint_table(n_max: int = sizes.N_MAX, k_max: int = sizes.K_MAX) -> str:
    """Human-readable footprint report (Markdown table)."""
    lines = [f"| buffer (N_MAX={n_max}, K_MAX={k_max}) | bytes |", "|---|---:|"]
    for title, nbytes in footprint_groups(n_max, k_max):
        lines.append(f"| {title} | {nbytes} |")
    lines.append(f"| **total (aligned)** | **{footprint_bytes(n_max, k_max)}** |")
    lines += ["", "| field | offset | bytes |", "|---|---:|---:|"]
    for name, offset, nbytes in footprint(n_max, k_max):
        lines.append(f"| `{name}` | {offset} | {nbytes} |")
    return "\n".join(lines)
