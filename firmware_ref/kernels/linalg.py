"""Fixed-size, pivot-checked linear algebra on the leading n x n block of workspace matrices."""

import math

import numba

from .. import status as st_codes


@numba.njit(cache=True, error_model="numpy")
def cholesky(a, lower, n, pivot_rel_tol):
    """Lower Cholesky factor of the leading n x n block of a into ``lower``.

    Returns SINGULAR when a pivot falls below pivot_rel_tol times its original diagonal (or the
    diagonal is not positive), instead of dividing by ~0.
    """
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= lower[j, k] * lower[j, k]
        if not (a[j, j] > 0.0) or not (d > pivot_rel_tol * a[j, j]):
            return st_codes.SINGULAR
        ljj = math.sqrt(d)
        lower[j, j] = ljj
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= lower[i, k] * lower[j, k]
            lower[i, j] = s / ljj
        for i in range(j):
            lower[i, j] = 0.0
    return st_codes.CONVERGED


@numba.njit(cache=True, error_model="numpy")
def cholesky_solve(lower, b, out, n):
    """Solve L L^T out = b (leading n entries); out may alias b."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= lower[i, k] * out[k]
        out[i] = s / lower[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= lower[k, i] * out[k]
        out[i] = s / lower[i, i]


@numba.njit(cache=True, error_model="numpy")
def cholesky_inverse(lower, inv, col, n):
    """inv = (L L^T)^-1, one unit column at a time through the scratch vector col."""
    for j in range(n):
        for i in range(n):
            col[i] = 1.0 if i == j else 0.0
        cholesky_solve(lower, col, col, n)
        for i in range(n):
            inv[i, j] = col[i]


@numba.njit(cache=True, error_model="numpy")
def matmul(a, b, out, n):
    """out = a b on the leading n x n blocks (out must not alias a or b)."""
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc
