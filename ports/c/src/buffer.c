/* The measurement buffer (firmware_ref/kernels/buffer.py): rows as a receiver's tracking loops
 * report them, each tied at push time to the ephemeris segment covering its time tag. */
#include <math.h>

#include "ssp_internal.h"

SSP_API int ssp_buffer_reset(ssp_workspace_t *ws)
{
    int p;
    ws->n_meas = 0;
    ws->n_pass = 0;
    ws->n_carrier = 0;
    for (p = 0; p < SSP_P_MAX; p++) {
        ws->pass_t0_s[p] = 0.0;
        ws->pass_n_pr[p] = 0;
        ws->pass_n_rr[p] = 0;
        ws->pass_scale_pr[p] = 1.0;
        ws->pass_scale_rr[p] = 1.0;
        ws->pass_clock_adj_m[p] = NAN;
    }
    return ssp_eph_reset(ws);
}

SSP_API int ssp_buffer_clock_adjust(ssp_workspace_t *ws, int pass_idx, double adj_m)
{
    if (pass_idx < 0 || pass_idx >= SSP_P_MAX)
        return SSP_PASS_OUT_OF_RANGE;
    if (!isfinite(adj_m))
        return SSP_INVALID_INPUT;
    ws->pass_clock_adj_m[pass_idx] = adj_m;
    return SSP_CONVERGED;
}

/* the carrier table's entry of freq_hz (with pair_hz, the ionosphere-free pair's; 0 for a single
 * carrier), added when new; -1 when the table is full */
static int carrier_index(ssp_workspace_t *ws, double freq_hz, double pair_hz)
{
    int k;
    for (k = 0; k < ws->n_carrier; k++)
        if (ws->carrier_hz[k] == freq_hz && ws->carrier_pair_hz[k] == pair_hz)
            return k;
    k = ws->n_carrier;
    if (k >= SSP_MAX_CARRIERS)
        return -1;
    ws->carrier_hz[k] = freq_hz;
    ws->carrier_pair_hz[k] = pair_hz;
    ws->carrier_pair_u_ratio[k] = 0.0;
    ws->carrier_pair_count[k] = 0.0;
    ws->n_carrier = k + 1;
    return k;
}

/* the two carriers are far enough apart to combine (SSP_IONO_FREE_MIN_SEPARATION) */
static int iono_free_separable(double f_1, double f_2)
{
    double lo = f_1 < f_2 ? f_1 : f_2, hi = f_1 < f_2 ? f_2 : f_1;
    return lo * lo <= (1.0 - SSP_IONO_FREE_MIN_SEPARATION) * hi * hi;
}

/* row j and a new measurement of its satellite at its epoch on another carrier become one
 * ionosphere-free row in j's place (buffer.py _combine) */
static int combine(ssp_workspace_t *ws, int j, double pr_m, double rr_mps, double u, int has_cn0, double freq_hz)
{
    double f_j = ws->carrier_hz[ws->meas_carrier[j]], u_j = (double)ws->meas_n0_per_c_s[j];
    int j_first = f_j > freq_hz, carrier;
    double f_a = j_first ? f_j : freq_hz, f_b = j_first ? freq_hz : f_j, g_a, g_b;
    double pr_a, pr_b, rr_a, rr_b, u_a, u_b, n_pairs;
    unsigned flags = ws->meas_flags[j];
    carrier = carrier_index(ws, f_a, f_b);
    if (carrier < 0)
        return SSP_CARRIER_TABLE_FULL;
    ssp_iono_free_gains(f_a, f_b, &g_a, &g_b);
    pr_a = j_first ? ws->meas_pr_m[j] : pr_m;
    pr_b = j_first ? pr_m : ws->meas_pr_m[j];
    rr_a = j_first ? ws->meas_rr_mps[j] : rr_mps;
    rr_b = j_first ? rr_mps : ws->meas_rr_mps[j];
    u_a = j_first ? u_j : u;
    u_b = j_first ? u : u_j;
    if (flags & SSP_HAS_PR)
        ws->meas_pr_m[j] = g_a * pr_a - g_b * pr_b;
    if (flags & SSP_HAS_DOPP)
        ws->meas_rr_mps[j] = g_a * rr_a - g_b * rr_b;
    ws->meas_carrier[j] = (uint8_t)carrier;
    if (has_cn0 && (flags & SSP_HAS_CN0)) {
        ws->meas_n0_per_c_s[j] = (float)u_a;
        n_pairs = ws->carrier_pair_count[carrier];
        ws->carrier_pair_u_ratio[carrier] = (ws->carrier_pair_u_ratio[carrier] * n_pairs + u_b / u_a) / (n_pairs + 1.0);
        ws->carrier_pair_count[carrier] = n_pairs + 1.0;
    } else {
        ws->meas_n0_per_c_s[j] = 0.0f;
        ws->meas_flags[j] = (uint8_t)(flags & ~(unsigned)SSP_HAS_CN0);
    }
    return SSP_CONVERGED;
}

SSP_API int ssp_buffer_push(ssp_workspace_t *ws, const ssp_settings_t *st, double t_s, int sv, int pass_idx,
                            double pr_m, int has_pr, double dopp_hz, int has_dopp, double cn0_dbhz, int has_cn0,
                            double freq_hz)
{
    int n = ws->n_meas, j, seg, carrier, partner = -1;
    double rr_mps, u;
    if (pass_idx < 0 || pass_idx >= SSP_P_MAX)
        return SSP_PASS_OUT_OF_RANGE;
    if (!(has_pr || has_dopp))
        return SSP_INVALID_INPUT;
    if (!(ssp_finite(t_s) && ssp_finite(freq_hz)))
        return SSP_INVALID_INPUT;
    if ((has_pr && !ssp_finite(pr_m)) || (has_dopp && !ssp_finite(dopp_hz)))
        return SSP_INVALID_INPUT;
    if (has_cn0 && !(ssp_finite(cn0_dbhz) && st->cn0_min_dbhz <= cn0_dbhz && cn0_dbhz <= SSP_CN0_MAX_DBHZ))
        return SSP_INVALID_INPUT;
    if (!(st->freq_min_hz <= freq_hz && freq_hz <= st->freq_max_hz) || (has_pr && pr_m <= 0.0))
        return SSP_INVALID_INPUT;
    if (sv < 0 || sv > SSP_SV_MAX)
        return SSP_INVALID_INPUT;
    if (n > 0 && t_s < ws->meas_t_s[n - 1])
        return SSP_TIME_NOT_MONOTONIC;
    /* rows of one epoch are adjacent: one satellite twice at once on one carrier is a re-sent row;
     * on another carrier, with iono_free, the partner of an ionosphere-free row */
    for (j = n - 1; j >= 0 && ws->meas_t_s[j] == t_s; j--) {
        if (ssp_row_sv(ws, j) == sv) {
            int k = ws->meas_carrier[j];
            if (ws->carrier_hz[k] == freq_hz || ws->carrier_pair_hz[k] == freq_hz)
                return SSP_DUPLICATE_ROW;
            if (partner < 0 && ws->carrier_pair_hz[k] == 0.0)
                partner = j;
        }
    }
    seg = ssp_eph_find(ws, sv, t_s);
    if (seg < 0)
        return SSP_NO_EPHEMERIS;
    /* the range-rate in double precision from the carrier as given */
    rr_mps = has_dopp ? -SSP_C_MPS / freq_hz * dopp_hz : 0.0;
    u = has_cn0 ? ssp_n0_per_c_s(cn0_dbhz) : 0.0;
    if (st->iono_free && partner >= 0) {
        unsigned f = ws->meas_flags[partner];
        if (ws->meas_pass[partner] == pass_idx && ((f & SSP_HAS_PR) != 0) == (has_pr != 0)
            && ((f & SSP_HAS_DOPP) != 0) == (has_dopp != 0)
            && iono_free_separable(ws->carrier_hz[ws->meas_carrier[partner]], freq_hz))
            return combine(ws, partner, pr_m, rr_mps, u, has_cn0, freq_hz);
    }
    if (n >= SSP_N_MAX)
        return SSP_BUFFER_FULL;
    carrier = carrier_index(ws, freq_hz, 0.0);
    if (carrier < 0)
        return SSP_CARRIER_TABLE_FULL;
    if (ws->pass_n_pr[pass_idx] + ws->pass_n_rr[pass_idx] == 0)
        ws->pass_t0_s[pass_idx] = t_s;
    ws->meas_t_s[n] = t_s;
    ws->meas_pass[n] = (uint8_t)pass_idx;
    ws->meas_seg[n] = (uint8_t)seg;
    ws->meas_pr_m[n] = has_pr ? pr_m : 0.0;
    ws->meas_rr_mps[n] = rr_mps;
    ws->meas_n0_per_c_s[n] = (float)u;
    ws->meas_carrier[n] = (uint8_t)carrier;
    ws->meas_flags[n] = (uint8_t)((has_pr ? SSP_HAS_PR : 0u) | (has_dopp ? SSP_HAS_DOPP : 0u)
                                  | (has_cn0 ? SSP_HAS_CN0 : 0u));
    if (has_pr)
        ws->pass_n_pr[pass_idx] += 1;
    if (has_dopp)
        ws->pass_n_rr[pass_idx] += 1;
    if (pass_idx + 1 > ws->n_pass)
        ws->n_pass = pass_idx + 1;
    ws->n_meas = n + 1;
    return SSP_CONVERGED;
}
