/* Reset and the two interrupts a bare-metal run under QEMU needs: the FPU enabled, then newlib's
 * semihosting start-up (_start of rdimon-crt0: bss zeroed, argv from the host, main called), and
 * SysTick counting its wraps so that cm_ticks() reads a 64-bit count of the core clock. Under
 * `qemu-system-arm -icount shift=0` every instruction advances virtual time by 1 ns, so the
 * count is a deterministic instruction count (board clock 25 MHz: 40 instructions a tick). */
#include <stdint.h>

#include "cm_timer.h"

extern void _start(void);
extern uint32_t __StackTop;

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_RELOAD 0x00FFFFFFu

static volatile uint32_t systick_wraps;

void Reset_Handler(void);
void SysTick_Handler(void);
void Default_Handler(void);

void Reset_Handler(void)
{
#if defined(__ARM_FP)
    SCB_CPACR |= (0xFu << 20);   /* CP10 and CP11: full access to the FPU */
    __asm volatile("dsb\n\tisb");
#endif
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 7u;               /* processor clock, interrupt on wrap, enabled */
    _start();
    for (;;) {
    }
}

void SysTick_Handler(void)
{
    systick_wraps += 1;
}

void Default_Handler(void)
{
    for (;;) {
    }
}

uint64_t cm_ticks(void)
{
    uint32_t wraps, now;
    do {   /* a wrap between the two reads is seen as a changed wrap count */
        wraps = systick_wraps;
        now = SYST_CVR;
    } while (wraps != systick_wraps);
    return (uint64_t)wraps * (SYST_RELOAD + 1u) + (SYST_RELOAD - now);
}

/* stack high-water mark of what runs between cm_stack_paint() and cm_stack_used(): the
 * CM_STACK_DEPTH bytes below the caller's stack pointer are painted, then the lowest overwritten
 * word is found. (newlib's start-up moves the stack to where the semihosting host says, the top of
 * the board's PSRAM under QEMU, so the meter works relative to the stack pointer, not to a section.) */
#define PAINT 0xC0FFEE5Au
static uint32_t *paint_top, *paint_bottom;

void cm_stack_paint(void)
{
    uint32_t *sp, *p;
    __asm volatile("mov %0, sp" : "=r"(sp));
    paint_top = sp - 16;   /* this function's own frame stays above */
    paint_bottom = paint_top - CM_STACK_DEPTH / 4;
    for (p = paint_bottom; p < paint_top; p++)
        *(volatile uint32_t *)p = PAINT;
}

uint32_t cm_stack_used(void)
{
    const uint32_t *p = paint_bottom;
    while (p < paint_top && *(const volatile uint32_t *)p == PAINT)
        p++;
    return (uint32_t)((uintptr_t)paint_top - (uintptr_t)p);
}

typedef void (*vector_t)(void);
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16] = {
    (vector_t)(uintptr_t)&__StackTop, Reset_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,   /* NMI .. UsageFault */
    0, 0, 0, 0,
    Default_Handler, Default_Handler, 0, Default_Handler,                                 /* SVC, Debug, -, PendSV */
    SysTick_Handler,
};
