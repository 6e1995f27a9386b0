/* What a receiver's firmware links of the port, for the size and stack figures: one static
 * workspace at the build's SSP_N_MAX and SSP_K_MAX, the pushes and the solves. Not run; its
 * inputs come from a volatile so that nothing is optimised away. */
#include "ssp.h"

static ssp_workspace_t workspace;
static volatile double input;

int main(void)
{
    ssp_settings_t st;
    double coef[3 * SSP_EPH_NCOEF] = {0.0};
    int s;
    ssp_settings_defaults(&st);
    ssp_buffer_reset(&workspace);
    s = ssp_eph_push(&workspace, 1, input, input + 600.0, coef);
    s |= ssp_buffer_push(&workspace, &st, input, 1, 0, input, 1, input, 1, input, 1, input);
    s |= ssp_solve_init(&workspace, &st);
    s |= ssp_solve_cold(&workspace, &st);
    return s;
}
