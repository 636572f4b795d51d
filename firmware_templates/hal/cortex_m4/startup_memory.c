/*
 * startup_memory.c: the start-up's memory work that every bare-metal target shares (the
 * Cortex-M family's reset handler in startup.c, riscv32's startup_reset): .data copied from
 * its load address and .bss zeroed, and the stack's high-water measurement over the
 * STACK_FILL_PATTERN the reset handler wrote (declared in startup.h).
 * Plain C99 (one GNU attribute), no libc; the linker script defines the section symbols.
 *
 * The reset handler fills the stack itself, inline, before it calls anything: a function
 * called for that would overwrite its own frame.
 */
#include <stddef.h>
#include <stdint.h>

#include "startup.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;

/* the loops stay loops: gcc would otherwise turn them into calls of memcpy and memset */
__attribute__((optimize("no-tree-loop-distribute-patterns")))
void startup_init_memory(void)
{
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata; ++dst, ++src) {
        *dst = *src;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
}

size_t startup_stack_size(void)
{
    return (size_t)((uintptr_t)&_estack - (uintptr_t)&_sstack);
}

size_t startup_stack_used(void)
{
    const uint32_t *p = &_sstack;
    while (p < &_estack && *p == STACK_FILL_PATTERN) {
        ++p;
    }
    return (size_t)((uintptr_t)&_estack - (uintptr_t)p);
}
