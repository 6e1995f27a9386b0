/* ssp_vectors_run VECTORS_DIR > results.json
 *
 * Runs every case of VECTORS_DIR/vectors.txt (ssp-vectors generate) through the C port and
 * writes the results file `ssp-vectors check VECTORS_DIR results.json` compares: per case the
 * status, iterations, state, covariance diagonal, integrity outputs (chi2, chi2_test, the test's
 * threshold, the error bound), the refused row or segment, and for traced
 * cases every iteration's intermediates. Doubles are written as {"x": C99 hex float}, so nothing
 * is rounded on the way. Exit 0 when every case ran (whatever its status), 2 when the
 * input cannot be read (the message names the line). A group whose sizes the runner was not
 * built for is reported as status "unsupported_size", which the check then names. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ssp_status.h"
#include "vectors_case.h"

static vec_case_t the_case;   /* static: a case holds up to VEC_MAX_ROWS rows */
static vec_result_t the_result;
static char line[4096];
static long line_no;

static int fail(const char *what)
{
    fprintf(stderr, "ssp_vectors_run: error: line %ld: %s\n", line_no, what);
    return 2;
}

static char *next_line(FILE *f)
{
    if (!fgets(line, sizeof line, f))
        return NULL;
    line_no += 1;
    if (!strchr(line, '\n') && !feof(f))
        return NULL;   /* longer than the buffer: reported as unreadable */
    return line;
}

/* the next space-separated field of the current line as a double (hex or decimal) */
static int field_double(char **p, double *v)
{
    char *end;
    *v = strtod(*p, &end);
    if (end == *p)
        return 0;
    *p = end;
    return 1;
}

static int field_int(char **p, int *v)
{
    char *end;
    long x = strtol(*p, &end, 10);
    if (end == *p)
        return 0;
    *v = (int)x;
    *p = end;
    return 1;
}

/* a double as {"x": C99 hex float} from its bits, exact on any C library (newlib's printf has
 * no %a, and its %.17g is not always the nearest decimal) */
static void print_double(double v)
{
    unsigned long long bits, mant;
    int exp_field;
    const char *sign;
    memcpy(&bits, &v, sizeof bits);
    sign = bits >> 63 ? "-" : "";
    exp_field = (int)((bits >> 52) & 0x7FFu);
    mant = bits & 0xFFFFFFFFFFFFFull;
    if (exp_field == 0x7FF)
        printf("{\"x\": \"%s\"}", mant ? "nan" : (bits >> 63 ? "-inf" : "inf"));
    else if (exp_field == 0)
        printf("{\"x\": \"%s0x0.%013llxp-1022\"}", sign, mant);
    else
        printf("{\"x\": \"%s0x1.%013llxp%+d\"}", sign, mant, exp_field - 1023);
}

static void print_doubles(const double *v, int n)
{
    int i;
    printf("[");
    for (i = 0; i < n; i++) {
        if (i)
            printf(", ");
        print_double(v[i]);
    }
    printf("]");
}

static void print_result(const vec_case_t *c, const vec_result_t *r, int first, int supported)
{
    int k, ns = r->n_state;
    printf("%s\n  \"%s\": {\"status\": \"%s\", \"iterations\": %d, ", first ? "" : ",", c->id,
           supported ? ssp_status_name(r->status) : "unsupported_size", r->iterations);
    if (r->refused_row >= 0)
        printf("\"refused_row\": %d, ", r->refused_row);
    if (r->refused_segment >= 0)
        printf("\"refused_segment\": %d, ", r->refused_segment);
    if (r->solve_ticks >= 0)   /* a target's own figures (not compared): the solve's clock ticks, stack */
        printf("\"solve_ticks\": %lld, \"stack_bytes\": %ld, ", r->solve_ticks, r->stack_bytes);
    printf("\"state\": ");
    print_doubles(r->state, ns);
    printf(", \"cov_diag\": ");
    print_doubles(r->cov_diag, ns);
    printf(", \"integrity\": ");   /* chi2, chi2_test, chi2_threshold, hor_error_bound_m, integrity_flags */
    print_doubles(r->integrity, r->status >= 0 ? 5 : 0);
    printf(", \"trace\": [");
    for (k = 0; k < r->n_trace; k++) {
        const vec_iteration_t *it = &r->trace[k];
        printf("%s\n    {\"x\": ", k ? "," : "");
        print_doubles(it->x, ns);
        printf(", \"cost\": ");
        print_double(it->cost);
        printf(", \"chi2\": ");
        print_double(it->chi2);
        printf(", \"normal_upper\": ");
        print_doubles(it->normal_upper, ns * (ns + 1) / 2);
        printf(", \"rhs\": ");
        print_doubles(it->rhs, ns);
        printf(", \"mu\": ");
        print_double(it->mu);
        printf(", \"dx\": ");
        print_doubles(it->dx, ns);
        printf(", \"step_norm\": ");
        print_double(it->step_norm);
        printf(", \"accepted\": %s, \"rms_pr_m\": ", it->accepted ? "true" : "false");
        print_double(it->rms_pr_m);
        printf(", \"rms_rr_mps\": ");
        print_double(it->rms_rr_mps);
        printf("}");
    }
    printf("]}");
}

static int set_setting(ssp_settings_t *st, const char *name, const char *value)
{
    int i;
    for (i = 0; i < SSP_SETTINGS_N_FIELDS; i++) {
        const ssp_settings_field_t *f = &ssp_settings_fields[i];
        if (strcmp(f->name, name) == 0) {
            char *end;
            if (f->is_int) {
                long long v = strtoll(value, &end, 10);
                *(int64_t *)((char *)st + f->offset) = (int64_t)v;
            } else {
                *(double *)((char *)st + f->offset) = strtod(value, &end);
            }
            return end != value;
        }
    }
    return 0;
}

/* read the rest of the case whose header is in `line`; 0 or the exit code */
static int read_case(FILE *f, vec_case_t *c)
{
    char init[16];
    int j;
    c->n_adjust = 0;
    if (sscanf(line, "case %63s %d %d %15s %d %d", c->id, &c->n_segments, &c->n_rows, init, &c->n_trace,
               &c->n_adjust) < 5)
        return fail("expected 'case ID N_SEGMENTS N_ROWS INIT TRACE [N_ADJ]'");
    if (c->n_adjust < 0 || c->n_adjust > VEC_MAX_ADJUST)
        return fail("more clock adjustments than the runner holds (VEC_MAX_ADJUST)");
    if (c->n_rows < 0 || c->n_rows > VEC_MAX_ROWS || c->n_segments < 0 || c->n_segments > VEC_MAX_SEGMENTS)
        return fail("more rows or segments than the runner holds (VEC_MAX_ROWS, VEC_MAX_SEGMENTS)");
    c->cold = strcmp(init, "cold") == 0;
    if (!c->cold) {
        char *p;
        if (strcmp(init, "start") != 0)
            return fail("INIT must be cold or start");
        if (!next_line(f) || strncmp(line, "start ", 6) != 0)
            return fail("expected 'start X Y Z'");
        p = line + 6;
        for (j = 0; j < 3; j++)
            if (!field_double(&p, &c->start[j]))
                return fail("a start coordinate is not a number");
    }
    for (j = 0; j < c->n_segments; j++) {
        vec_segment_t *g = &c->segments[j];
        char *p;
        int a, k;
        if (!next_line(f) || strncmp(line, "segment ", 8) != 0)
            return fail("expected a 'segment' line");
        p = line + 8;
        if (!field_int(&p, &g->sv) || !field_double(&p, &g->t0_s) || !field_double(&p, &g->t1_s))
            return fail("segment: SV T0 T1 are not numbers");
        for (a = 0; a < 3; a++)
            for (k = 0; k < 11; k++)
                if (!field_double(&p, &g->coef[a][k]))
                    return fail("segment: fewer than 33 coefficients");
    }
    for (j = 0; j < c->n_rows; j++) {
        vec_row_t *w = &c->rows[j];
        char *p;
        if (!next_line(f) || strncmp(line, "row ", 4) != 0)
            return fail("expected a 'row' line");
        p = line + 4;
        if (!field_double(&p, &w->t_rx_s) || !field_int(&p, &w->sv) || !field_int(&p, &w->pass_index)
            || !field_double(&p, &w->pr_m) || !field_int(&p, &w->has_pr) || !field_double(&p, &w->dopp_hz)
            || !field_int(&p, &w->has_dopp) || !field_double(&p, &w->cn0_dbhz) || !field_int(&p, &w->has_cn0)
            || !field_double(&p, &w->freq_hz))
            return fail("row: expected T_RX SV PASS PR HAS_PR DOPP HAS_DOPP CN0 HAS_CN0 FREQ");
    }
    for (j = 0; j < c->n_adjust; j++) {
        char *p;
        if (!next_line(f) || strncmp(line, "clock_adjust ", 13) != 0)
            return fail("expected a 'clock_adjust' line");
        p = line + 13;
        if (!field_int(&p, &c->adjust_pass[j]) || !field_double(&p, &c->adjust_m[j]))
            return fail("clock_adjust: expected PASS ADJ_M");
    }
    return 0;
}

int main(int argc, char **argv)
{
    static char path[1024];
    FILE *f;
    int first = 1, n_settings = 0, in_group = 0;
    if (argc != 2) {
        fprintf(stderr, "usage: ssp_vectors_run VECTORS_DIR > results.json\n"
                        "  runs VECTORS_DIR/vectors.txt (ssp-vectors generate) through the C port;\n"
                        "  compare with: ssp-vectors check VECTORS_DIR results.json\n");
        return 2;
    }
    snprintf(path, sizeof path, "%s/vectors.txt", argv[1]);
    f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "ssp_vectors_run: error: cannot open %s\n", path);
        return 2;
    }
    if (!next_line(f) || strncmp(line, "ssp-vectors-text 1", 18) != 0)
        return fail("not a vectors.txt of version 1 (expected 'ssp-vectors-text 1')");
    printf("{\"generator\": \"ports/c ssp_vectors_run\", \"cases\": {");
    while (next_line(f)) {
        if (strncmp(line, "end", 3) == 0) {
            printf("\n}}\n");
            fclose(f);
            return 0;
        }
        if (strncmp(line, "group ", 6) == 0) {
            char id[VEC_ID_LEN];
            if (sscanf(line, "group %63s %d %d %d", id, &the_case.n_max, &the_case.k_max, &n_settings) != 4)
                return fail("expected 'group ID N_MAX K_MAX N_SETTINGS'");
            ssp_settings_defaults(&the_case.settings);
            in_group = 1;
        } else if (strncmp(line, "setting ", 8) == 0) {
            char name[64], value[64];
            if (sscanf(line, "setting %63s %63s", name, value) != 2 || !set_setting(&the_case.settings, name, value))
                return fail("unknown setting or a value that is not a number");
            n_settings -= 1;
        } else if (strncmp(line, "case ", 5) == 0) {
            int code, supported = 1;
            if (!in_group || n_settings != 0)
                return fail("a case before its group's settings were complete");
            code = read_case(f, &the_case);
            if (code)
                return code;
            if (the_case.n_max == 2048 && the_case.k_max == 4)
                vec_run_case_n2048_k4(&the_case, &the_result);
            else if (the_case.n_max == 16 && the_case.k_max == 4)
                vec_run_case_n16_k4(&the_case, &the_result);
            else {
                memset(&the_result, 0, sizeof the_result);
                supported = 0;
            }
            print_result(&the_case, &the_result, first, supported);
            first = 0;
            fflush(stdout);
        } else {
            return fail("unknown record (expected group, setting, case or end)");
        }
    }
    return fail("the file ends without 'end'");
}
