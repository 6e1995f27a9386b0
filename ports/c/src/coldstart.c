/* The cold start (firmware_ref/kernels/coldstart.py): candidates from the Doppler fly-by
 * geometry, each solved, the best kept and the ambiguity across the ground track reported; and
 * the solve from a given start that falls back to the cold start when its fit fails. */
#include <math.h>

#include "ssp_internal.h"

static int passes_test(const ssp_workspace_t *ws)
{
    return (ws->integrity_flags & SSP_FLAG_CHI2_FAILED) == 0;
}

/* WGS-84 radius at a geocentric latitude: a b / sqrt((b cos)^2 + (a sin)^2) */
static double ellipsoid_radius(double sin_geocentric_lat)
{
    double b = SSP_WGS84_A_M * sqrt(1.0 - SSP_WGS84_E2), s = sin_geocentric_lat;
    double c2 = ssp_max(1.0 - s * s, 0.0);
    return SSP_WGS84_A_M * b / sqrt(b * b * c2 + SSP_WGS84_A_M * SSP_WGS84_A_M * s * s);
}

static int add_candidate(ssp_workspace_t *ws, int n, double px, double py, double pz)
{
    if (n < SSP_MAX_CANDIDATES) {
        ws->cand_pos_m[n][0] = px;
        ws->cand_pos_m[n][1] = py;
        ws->cand_pos_m[n][2] = pz;
        return n + 1;
    }
    return n;
}

static int sv_seen_before(const ssp_workspace_t *ws, int i)
{
    int j;
    for (j = 0; j < i; j++)
        if (ssp_row_sv(ws, j) == ssp_row_sv(ws, i))
            return 1;
    return 0;
}

/* the pass in which satellite sv has the most Doppler rows: its fly-by geometry is read there */
static int longest_doppler_pass(const ssp_workspace_t *ws, int sv)
{
    int best_p = 0, best_count = -1, p, j;
    for (p = 0; p < ws->n_pass; p++) {
        int count = 0;
        for (j = 0; j < ws->n_meas; j++)
            if (ssp_row_sv(ws, j) == sv && ws->meas_pass[j] == p && (ws->meas_flags[j] & SSP_HAS_DOPP))
                count += 1;
        if (count > best_count) {
            best_p = p;
            best_count = count;
        }
    }
    return best_p;
}

/* chi-square at r over every stride-th row, each pass's clocks by init_clocks' rule, from the
 * per-pass sums of one model pass (passclocks.c) */
static double scan_chi2(ssp_workspace_t *ws, const ssp_settings_t *st, double rx, double ry, double rz, int stride)
{
    double *pr_sums = &ws->normal[0][0], *rr_sums = &ws->normal_trial[0][0], chi2, h;
    int p;
    h = ssp_clock_sums(ws, st, rx, ry, rz, stride);
    if (st->use_height_aid) {
        double z = (st->height_aid_m - h) / st->height_aid_sigma_m;
        chi2 = z * z;
    } else {
        chi2 = 0.0;
    }
    for (p = 0; p < ws->n_pass; p++) {
        int q = p * SSP_PR_STRIDE, r = p * SSP_RR_STRIDE;
        double bias, drift, b_c, d_c;
        ssp_pass_clocks(ws, pr_sums, rr_sums, p, &bias, &drift, &b_c, &d_c);
        chi2 += rr_sums[r + SSP_WRR_RR] - 2.0 * d_c * rr_sums[r + SSP_WR_RR] + d_c * d_c * rr_sums[r + SSP_W_RR];
        if (pr_sums[q + SSP_N_PR] > 0.0)
            chi2 += (pr_sums[q + SSP_WRR_PR] + b_c * b_c * pr_sums[q + SSP_W_PR]
                     + drift * drift * pr_sums[q + SSP_WDTT] - 2.0 * b_c * pr_sums[q + SSP_WR_PR]
                     - 2.0 * drift * pr_sums[q + SSP_WRDT] + 2.0 * b_c * drift * pr_sums[q + SSP_WDT]);
    }
    return chi2;
}

/* start positions that need no prior into ws->cand_pos_m; returns how many (see coldstart.py's
 * cold_start_candidates for the geometry) */
static int cold_start_candidates(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int n = 0, n_sv_pr = 0, stride, i;
    for (i = 0; i < ws->n_meas; i++)
        if ((ws->meas_flags[i] & SSP_HAS_PR) && !sv_seen_before(ws, i))
            n_sv_pr += 1;
    if (n_sv_pr >= 4)
        n = add_candidate(ws, n, 0.0, 0.0, 0.0);   /* the classic GNSS start: the Earth's centre */
    stride = ws->n_meas / SSP_SCAN_ROWS;
    if (stride < 1)
        stride = 1;
    for (i = 0; i < ws->n_meas; i++) {
        int sv, p, best = -1, prev = -1, nxt = -1, a, b, g, j, side_k;
        double best_rr = INFINITY, slope, st6[6], v, rr, sin_a, cos_a, rho, dt_ca, sx, sy, sz, rs;
        double nx, ny, nz, nn, ax_, ay_, az_, step_rad;
        if (n + 2 > SSP_MAX_CANDIDATES)
            break;
        if (sv_seen_before(ws, i))
            continue;
        sv = ssp_row_sv(ws, i);
        p = longest_doppler_pass(ws, sv);
        for (j = i; j < ws->n_meas; j++) {
            if (ssp_row_sv(ws, j) == sv && ws->meas_pass[j] == p && (ws->meas_flags[j] & SSP_HAS_DOPP)) {
                double r_j = ws->meas_rr_mps[j];
                if (fabs(r_j) < best_rr) {
                    best_rr = fabs(r_j);
                    best = j;
                }
            }
        }
        if (best < 0)
            continue;
        for (j = best - 1; j >= 0; j--)
            if (ssp_row_sv(ws, j) == sv && ws->meas_pass[j] == p && (ws->meas_flags[j] & SSP_HAS_DOPP)
                && ws->meas_t_s[j] < ws->meas_t_s[best]) {
                prev = j;
                break;
            }
        for (j = best + 1; j < ws->n_meas; j++)
            if (ssp_row_sv(ws, j) == sv && ws->meas_pass[j] == p && (ws->meas_flags[j] & SSP_HAS_DOPP)
                && ws->meas_t_s[j] > ws->meas_t_s[best]) {
                nxt = j;
                break;
            }
        a = prev >= 0 ? prev : best;
        b = nxt >= 0 ? nxt : best;
        if (a == b)
            continue;
        slope = (ws->meas_rr_mps[b] - ws->meas_rr_mps[a]) / (ws->meas_t_s[b] - ws->meas_t_s[a]);
        if (!(slope > 0.0))
            continue;
        g = ws->meas_seg[best];
        ssp_eph_state(ws, g, ws->meas_t_s[best], st6);   /* a candidate needs no light time */
        v = sqrt(st6[3] * st6[3] + st6[4] * st6[4] + st6[5] * st6[5]);
        rr = ws->meas_rr_mps[best];
        sin_a = ssp_max(-0.99, ssp_min(0.99, rr / v));
        cos_a = sqrt(1.0 - sin_a * sin_a);
        rho = v * v * cos_a * cos_a / slope;
        dt_ca = -rho * sin_a / v;   /* closest approach is this much after the row */
        sx = st6[0] + st6[3] * dt_ca;
        sy = st6[1] + st6[4] * dt_ca;
        sz = st6[2] + st6[5] * dt_ca;
        rs = sqrt(sx * sx + sy * sy + sz * sz);
        nx = sy * st6[5] - sz * st6[4];   /* orbit normal: the cross-track direction */
        ny = sz * st6[3] - sx * st6[5];
        nz = sx * st6[4] - sy * st6[3];
        nn = sqrt(nx * nx + ny * ny + nz * nz);
        if (nn == 0.0)
            continue;
        nx = nx / nn;
        ny = ny / nn;
        nz = nz / nn;
        ax_ = ny * sz / rs - nz * sy / rs;   /* along track, ahead of the satellite */
        ay_ = nz * sx / rs - nx * sz / rs;
        az_ = nx * sy / rs - ny * sx / rs;
        step_rad = (acos(ssp_min(1.0, SSP_EARTH_RADIUS_M / rs)) + SSP_SCAN_HORIZON_MARGIN_RAD) / SSP_SCAN_STEPS;
        for (side_k = 0; side_k < 2; side_k++) {
            double side = side_k == 0 ? 1.0 : -1.0, best_chi2 = INFINITY, best_x = 0.0, best_y = 0.0, best_z = 0.0;
            int line;
            for (line = 0; line < SSP_SCAN_LINES; line++) {
                double phi = (line - (SSP_SCAN_LINES - 1) / 2) * SSP_SCAN_LINE_RAD;
                double cx = cos(phi) * sx / rs + sin(phi) * ax_;
                double cy = cos(phi) * sy / rs + sin(phi) * ay_;
                double cz = cos(phi) * sz / rs + sin(phi) * az_;
                int step;
                for (step = 0; step < SSP_SCAN_STEPS; step++) {
                    double theta = side * (step + 0.5) * step_rad;
                    double dx_ = cos(theta) * cx + sin(theta) * nx;
                    double dy_ = cos(theta) * cy + sin(theta) * ny;
                    double dz_ = cos(theta) * cz + sin(theta) * nz;
                    /* on the ellipsoid: 20 km of radius would outweigh the cross-track signal */
                    double r_e = ellipsoid_radius(dz_), chi2;
                    double px_ = r_e * dx_, py_ = r_e * dy_, pz_ = r_e * dz_;
                    chi2 = scan_chi2(ws, st, px_, py_, pz_, stride);
                    if (chi2 < best_chi2) {
                        best_chi2 = chi2;
                        best_x = px_;
                        best_y = py_;
                        best_z = pz_;
                    }
                }
            }
            n = add_candidate(ws, n, best_x, best_y, best_z);
        }
    }
    if (n == 0 && ws->n_meas > 0) {
        double st6[6], rs;
        int g = ws->meas_seg[0];
        ssp_eph_state(ws, g, ws->meas_t_s[0], st6);
        rs = sqrt(st6[0] * st6[0] + st6[1] * st6[1] + st6[2] * st6[2]);
        n = add_candidate(ws, n, SSP_EARTH_RADIUS_M * st6[0] / rs, SSP_EARTH_RADIUS_M * st6[1] / rs,
                          SSP_EARTH_RADIUS_M * st6[2] / rs);
    }
    return n;
}

/* AMBIGUOUS when a candidate converged to a distinct fit whose chi-square is within
 * ambiguity_dchi2 of the best's; that fit in ws->alt_pos_m / ws->alt_chi2 */
static int ambiguity(ssp_workspace_t *ws, const ssp_settings_t *st, int best, int nc)
{
    double sep = ssp_max(5.0 * ws->sigma_h_m, st->ambiguity_min_sep_m);
    int alt = -1, c, a;
    for (c = 0; c < nc; c++) {
        double d = 0.0;
        if (c == best || ws->cand_status[c] < 0)
            continue;
        for (a = 0; a < 3; a++) {
            double e = ws->cand_final_pos_m[c][a] - ws->x[a];
            d += e * e;
        }
        if (sqrt(d) > sep && (alt < 0 || ws->cand_chi2[c] < ws->cand_chi2[alt]))
            alt = c;
    }
    ws->alt_chi2 = INFINITY;
    if (alt < 0)
        return SSP_CONVERGED;
    ws->alt_chi2 = ws->cand_chi2[alt];
    for (a = 0; a < 3; a++)
        ws->alt_pos_m[a] = ws->cand_final_pos_m[alt][a];
    return ws->cand_chi2[alt] - ws->chi2 < st->ambiguity_dchi2 ? SSP_AMBIGUOUS : SSP_CONVERGED;
}

/* candidates c and d converged to one optimum, told apart only by rounding (coldstart.py _same_fit):
 * the same status, fixes within step_tol_m, chi-squares within COST_REL_EPS of each other */
static int same_fit(const ssp_workspace_t *ws, const ssp_settings_t *st, int c, int d)
{
    double dist2 = 0.0, chi2_c = ws->cand_chi2[c], chi2_d = ws->cand_chi2[d];
    int a;
    if (ws->cand_status[c] != ws->cand_status[d])
        return 0;
    for (a = 0; a < 3; a++) {
        double e = ws->cand_final_pos_m[c][a] - ws->cand_final_pos_m[d][a];
        dist2 += e * e;
    }
    return dist2 <= st->step_tol_m * st->step_tol_m
           && fabs(chi2_c - chi2_d) <= SSP_COST_REL_EPS * ssp_max(chi2_c, chi2_d);
}

SSP_API int ssp_solve_cold(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    int s, nc, total = 0, best = -1, first_fail = SSP_SINGULAR, c, a;
    ssp_clear_exclusions(ws);
    s = ssp_prepare(ws, st);
    if (s != SSP_CONVERGED) {
        ws->status = s;
        ws->iterations = 0;
        ws->total_iterations = 0;
        ws->n_candidates = 0;
        return s;
    }
    nc = cold_start_candidates(ws, st);
    ws->n_candidates = nc;
    for (c = 0; c < nc; c++) {
        for (a = 0; a < 3; a++)
            ws->x[a] = ws->cand_pos_m[c][a];
        s = ssp_solve_from(ws, st);
        total += ws->iterations;
        ws->cand_status[c] = s;
        ws->cand_chi2[c] = s >= 0 ? ws->chi2 : INFINITY;
        for (a = 0; a < 3; a++)
            ws->cand_final_pos_m[c][a] = ws->x[a];
        if (s < 0) {
            if (c == 0)
                first_fail = s;
            continue;
        }
        if (best < 0 || ws->cand_status[c] < ws->cand_status[best]
            || (ws->cand_status[c] == ws->cand_status[best] && ws->cand_chi2[c] < ws->cand_chi2[best]))
            best = c;
    }
    if (best < 0) {
        ws->status = first_fail;
        ws->total_iterations = total;
        return first_fail;
    }
    if (best != nc - 1 && same_fit(ws, st, best, nc - 1))
        best = nc - 1;
    if (best == nc - 1) {
        /* the last candidate solved is the best: the workspace holds its full result */
        s = ws->cand_status[best];
        ws->total_iterations = total;
    } else {
        for (a = 0; a < 3; a++)
            ws->x[a] = ws->cand_pos_m[best][a];
        s = ssp_solve_from(ws, st);
        ws->total_iterations = total + ws->iterations;
    }
    if (s == SSP_CONVERGED) {
        s = ambiguity(ws, st, best, nc);
        ws->status = s;
    }
    return s;
}

SSP_API int ssp_solve_init(ssp_workspace_t *ws, const ssp_settings_t *st)
{
    double x0 = ws->x[0], y0 = ws->x[1], z0 = ws->x[2], init_chi2, ix, iy, iz, sep;
    int s, start_failed, have_init, used, sc;
    ws->init_rejected = 0;
    ws->n_candidates = 0;
    s = ssp_solve_from(ws, st);
    ws->total_iterations = ws->iterations;
    /* another start helps only an iteration that went wrong, not input the cold start refuses too */
    start_failed = s == SSP_SINGULAR || s == SSP_DIVERGED;
    if (!st->init_fallback || (s >= 0 && passes_test(ws)) || (s < 0 && !start_failed))
        return s;
    have_init = s >= 0;
    init_chi2 = ws->chi2;
    ix = ws->x[0];
    iy = ws->x[1];
    iz = ws->x[2];
    sep = ssp_max(5.0 * ws->sigma_h_m, st->ambiguity_min_sep_m);
    used = ws->iterations;
    sc = ssp_solve_cold(ws, st);
    used += ws->total_iterations;
    if (sc >= 0 || !have_init) {
        double ex = ws->x[0] - ix, ey = ws->x[1] - iy, ez = ws->x[2] - iz;
        double d = sqrt(ex * ex + ey * ey + ez * ez);
        if (!have_init || (d > sep && ws->chi2 < init_chi2)) {
            ws->init_rejected = 1;
            ws->total_iterations = used;
            return sc;
        }
    }
    ws->x[0] = x0;
    ws->x[1] = y0;
    ws->x[2] = z0;
    s = ssp_solve_from(ws, st);
    ws->n_candidates = 0;
    ws->total_iterations = used + ws->iterations;
    return s;
}
