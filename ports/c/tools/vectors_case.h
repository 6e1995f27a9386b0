/* The vector runner's view of one case: its inputs as read from vectors.txt, and what the port
 * produced (host_tools/vectors.py: text_set, and the results a port writes). */
#ifndef VECTORS_CASE_H
#define VECTORS_CASE_H

#include "ssp_settings.h"

#define VEC_MAX_ROWS 4096        /* rows a case may offer (more than any N_MAX the runner is built for) */
#define VEC_MAX_SEGMENTS 64
#define VEC_MAX_TRACE 50         /* = SSP_MAX_ITER */
#define VEC_MAX_STATE 18         /* = SSP_N_STATE at K_MAX 4, the largest the runner is built for */
#define VEC_ID_LEN 64
#define VEC_MAX_ADJUST 8         /* reported clock adjustments a case may carry (one a pass) */

typedef struct {
    double t_rx_s, pr_m, dopp_hz, cn0_dbhz, freq_hz;
    int sv, pass_index, has_pr, has_dopp, has_cn0;
} vec_row_t;

typedef struct {
    int sv;
    double t0_s, t1_s, coef[3][11];
} vec_segment_t;

typedef struct {
    char id[VEC_ID_LEN];
    int n_max, k_max;
    ssp_settings_t settings;
    int cold, n_trace, n_rows, n_segments, n_adjust;
    double start[3];
    int adjust_pass[VEC_MAX_ADJUST];
    double adjust_m[VEC_MAX_ADJUST];
    vec_row_t rows[VEC_MAX_ROWS];
    vec_segment_t segments[VEC_MAX_SEGMENTS];
} vec_case_t;

typedef struct {
    double x[VEC_MAX_STATE], cost, chi2, normal_upper[VEC_MAX_STATE * (VEC_MAX_STATE + 1) / 2];
    double rhs[VEC_MAX_STATE], mu, dx[VEC_MAX_STATE], step_norm, rms_pr_m, rms_rr_mps;
    int accepted;
} vec_iteration_t;

typedef struct {
    int status, iterations, n_state;
    int refused_row, refused_segment;   /* -1 when nothing was refused */
    double state[VEC_MAX_STATE], cov_diag[VEC_MAX_STATE];
    double integrity[5];                /* chi2, chi2_test, chi2_threshold, hor_error_bound_m, integrity_flags */
    int n_trace;
    vec_iteration_t trace[VEC_MAX_TRACE];
    /* on a target with a clock (VEC_ON_TARGET): the solve's ticks and the stack it used, else -1 */
    long long solve_ticks;
    long stack_bytes;
} vec_result_t;

/* one function per workspace size the runner is built with (vectors_case.c, compiled per size) */
int vec_run_case_n2048_k4(const vec_case_t *c, vec_result_t *r);
int vec_run_case_n16_k4(const vec_case_t *c, vec_result_t *r);

#endif
