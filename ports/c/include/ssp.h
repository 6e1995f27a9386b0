/* The SSP solver's C99 port: entry points a receiver calls (firmware_ref/solver.py).
 *
 * Every function takes the caller's workspace (ssp_workspace.h: one struct holding every buffer;
 * a build sizes it with SSP_N_MAX and SSP_K_MAX) and, where it solves, the settings
 * (ssp_settings.h); it returns a status code (ssp_status.h) and never allocates, recurses or
 * keeps state of its own. Zero the workspace once and call ssp_buffer_reset() before the first
 * push; then push ephemeris segments, then measurement rows, then solve.
 *
 * State layout: x[0..2] receiver ECEF position [m]; pass p's clock bias x[3 + 2p] [m] and drift
 * x[4 + 2p] [m/s]. The leading ws->n_state entries are active after a solve. */
#ifndef SSP_H
#define SSP_H

#include "ssp_workspace.h"
#include "ssp_settings.h"
#include "ssp_status.h"

/* Linkage of the port's functions: external by default; a build that compiles the sources
 * into one translation unit for two workspace sizes (the vector runner) makes them static. */
#ifndef SSP_API
#define SSP_API
#endif

/* buffer.c: the measurement buffer and the ephemeris table */
SSP_API int ssp_buffer_reset(ssp_workspace_t *ws);
SSP_API int ssp_buffer_push(ssp_workspace_t *ws, const ssp_settings_t *st, double t_s, int sv, int pass_idx,
                            double pr_m, int has_pr, double dopp_hz, int has_dopp, double cn0_dbhz, int has_cn0,
                            double freq_hz);
/* the receiver's clock adjustment for pass pass_idx [m] (c x the whole-millisecond steps it has
 * made since it started): the clock prior's bias link then holds exactly, not modulo a step */
SSP_API int ssp_buffer_clock_adjust(ssp_workspace_t *ws, int pass_idx, double adj_m);
/* ephemeris.c: coef[axis * SSP_EPH_NCOEF + k], ECEF position per axis as a Chebyshev series over [t0, t1] */
SSP_API int ssp_eph_push(ssp_workspace_t *ws, int sv, double t0, double t1,
                         const double *coef);
SSP_API int ssp_eph_find(const ssp_workspace_t *ws, int sv, double t);
SSP_API int ssp_eph_reset(ssp_workspace_t *ws);

/* geometry.c: WGS-84 latitude, longitude [rad] and height [m] to ECEF [m] (a start from a
 * receiver's last known place) */
SSP_API void ssp_ecef_from_geodetic(double lat, double lon, double h, double ecef[3]);

/* solve.c: from the position in ws->x[0..2] (clocks initialised from the data) */
SSP_API int ssp_solve_from(ssp_workspace_t *ws, const ssp_settings_t *st);
/* the settings a solve accepts: every field in range, the ordered pairs in order and the options
 * that need one another consistent; SSP_CONVERGED, else SSP_INVALID_SETTINGS (a node checks a
 * control frame's settings with it before taking any of them) */
SSP_API int ssp_settings_check(const ssp_settings_t *st, int max_iter_slots);
/* coldstart.c: without a prior position; and from a start with the cold start as fallback */
SSP_API int ssp_solve_cold(ssp_workspace_t *ws, const ssp_settings_t *st);
SSP_API int ssp_solve_init(ssp_workspace_t *ws, const ssp_settings_t *st);

#endif
