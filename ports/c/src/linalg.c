/* Fixed-size, pivot-checked linear algebra on the leading n x n block (firmware_ref/kernels/linalg.py). */
#include <math.h>

#include "ssp_internal.h"

SSP_API int ssp_cholesky(ssp_mat_t *a, ssp_mat_t *lower, int n, double pivot_rel_tol)
{
    /* SINGULAR when a pivot falls below pivot_rel_tol of its original diagonal, instead of
     * dividing by ~0 */
    int i, j, k;
    for (j = 0; j < n; j++) {
        double d = a[j][j], ljj;
        for (k = 0; k < j; k++)
            d -= lower[j][k] * lower[j][k];
        if (!(a[j][j] > 0.0) || !(d > pivot_rel_tol * a[j][j]))
            return SSP_SINGULAR;
        ljj = sqrt(d);
        lower[j][j] = ljj;
        for (i = j + 1; i < n; i++) {
            double s = a[i][j];
            for (k = 0; k < j; k++)
                s -= lower[i][k] * lower[j][k];
            lower[i][j] = s / ljj;
        }
        for (i = 0; i < j; i++)
            lower[i][j] = 0.0;
    }
    return SSP_CONVERGED;
}

SSP_API void ssp_cholesky_solve(ssp_mat_t *lower, const double *b, double *out, int n)
{
    /* L L^T out = b; out may alias b */
    int i, k;
    for (i = 0; i < n; i++) {
        double s = b[i];
        for (k = 0; k < i; k++)
            s -= lower[i][k] * out[k];
        out[i] = s / lower[i][i];
    }
    for (i = n - 1; i >= 0; i--) {
        double s = out[i];
        for (k = i + 1; k < n; k++)
            s -= lower[k][i] * out[k];
        out[i] = s / lower[i][i];
    }
}

SSP_API void ssp_cholesky_inverse(ssp_mat_t *lower, ssp_mat_t *inv, double *col, int n)
{
    int i, j;
    for (j = 0; j < n; j++) {
        for (i = 0; i < n; i++)
            col[i] = i == j ? 1.0 : 0.0;
        ssp_cholesky_solve(lower, col, col, n);
        for (i = 0; i < n; i++)
            inv[i][j] = col[i];
    }
}

SSP_API void ssp_matmul(ssp_mat_t *a, ssp_mat_t *b, ssp_mat_t *out, int n)
{
    int i, j, k;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++)
                acc += a[i][k] * b[k][j];
            out[i][j] = acc;
        }
}
