/* node_clock_ms() on a POSIX system: the monotonic clock (a firmware build supplies its timer's). */
#define _POSIX_C_SOURCE 200809L
#include <time.h>

#include "node_core.h"

double node_clock_ms(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e3 + (double)t.tv_nsec * 1e-6;
}
