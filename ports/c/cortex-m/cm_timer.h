/* The bare-metal runner's clock and stack meter (startup.c). */
#ifndef CM_TIMER_H
#define CM_TIMER_H
#include <stdint.h>

#define CM_CLOCK_HZ 25000000u        /* QEMU's mps2 boards: SysTick's processor clock */
#define CM_INSTRUCTIONS_PER_TICK 40u  /* -icount shift=0: 1 ns an instruction, 40 ns a tick */

#define CM_STACK_DEPTH 32768u       /* bytes the stack meter paints below its caller */

uint64_t cm_ticks(void);
void cm_stack_paint(void);
uint32_t cm_stack_used(void);
#endif
