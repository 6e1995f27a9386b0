/* Memory of QEMU's mps2-an500 (Cortex-M7) and mps2-an386 (Cortex-M4) boards: 4 MiB of SSRAM at 0
 * (code, constants) and 4 MiB at 0x20000000 (data, bss, heap, stack). QEMU loads every section at
 * its address, so .data is linked where it runs (no copy from flash at reset). */
MEMORY
{
  CODE (rx) : ORIGIN = 0x00000000, LENGTH = 4M
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(Reset_Handler)
HEAP_SIZE = DEFINED(HEAP_SIZE) ? HEAP_SIZE : 0x10000;   /* the size probes link with 0: the port never allocates */
STACK_SIZE = DEFINED(STACK_SIZE) ? STACK_SIZE : 0x1000;    /* the reset stack only: newlib's semihosting start-up (rdimon-crt0) moves the
                           stack to where QEMU says, the top of the board's 16 MiB PSRAM */

SECTIONS
{
    .text : {
        KEEP(*(.isr_vector))
        *(.text*)
        KEEP(*(.init))
        KEEP(*(.fini))
        *(.rodata*)
        KEEP(*(.eh_frame*))
    } > CODE
    .ARM.exidx : { __exidx_start = .; *(.ARM.exidx* .gnu.linkonce.armexidx.*) __exidx_end = .; } > CODE
    .preinit_array : { PROVIDE_HIDDEN(__preinit_array_start = .); KEEP(*(.preinit_array)) PROVIDE_HIDDEN(__preinit_array_end = .); } > CODE
    .init_array : { PROVIDE_HIDDEN(__init_array_start = .); KEEP(*(SORT(.init_array.*))) KEEP(*(.init_array)) PROVIDE_HIDDEN(__init_array_end = .); } > CODE
    .fini_array : { PROVIDE_HIDDEN(__fini_array_start = .); KEEP(*(SORT(.fini_array.*))) KEEP(*(.fini_array)) PROVIDE_HIDDEN(__fini_array_end = .); } > CODE
    .data : { __data_start__ = .; *(.data*) __data_end__ = .; } > RAM
    .bss (NOLOAD) : { . = ALIGN(8); __bss_start__ = .; *(.bss*) *(COMMON) . = ALIGN(8); __bss_end__ = .; } > RAM
    .heap (NOLOAD) : { . = ALIGN(8); end = .; __end__ = .; . = . + HEAP_SIZE; __HeapLimit = .; } > RAM
    .stack (NOLOAD) : { . = ALIGN(8); __StackLimit = .; . = . + STACK_SIZE; __StackTop = .; } > RAM
    PROVIDE(__stack = __StackTop);
}
