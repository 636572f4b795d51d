/*
 * startup.c: what a bare-metal RV32IMC image does after crt0.S, and the stack measurement of
 * startup.h (the Cortex-M family's header, shared: STACK_FILL_PATTERN, startup_stack_used).
 * Plain C99 plus GNU inline asm, no libc.
 *
 * startup_reset fills the stack below the current sp with STACK_FILL_PATTERN, copies .data
 * from its load address, zeroes .bss and calls main(0, {NULL}); riscv_trap (every trap, see
 * crt0.S) prints "hal_verify: fault" and exits 70 through semihosting, like the Cortex-M
 * fault handlers of hal_verify.c.
 */
#include <stddef.h>
#include <stdint.h>

#include "semihost.h"
#include "startup.h"

#define RISCV_TRAP_STATUS 70

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;

int main(int argc, char **argv);
void startup_reset(void);
void riscv_trap(void);

__attribute__((noreturn, optimize("no-tree-loop-distribute-patterns")))
void startup_reset(void)
{
    uint32_t *sp;
    __asm__ volatile("mv %0, sp" : "=r"(sp));
    for (uint32_t *p = &_sstack; p < sp; ++p) {
        *p = STACK_FILL_PATTERN;
    }
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata; ++dst, ++src) {
        *dst = *src;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
    static char *argv[1] = {0};
    (void)main(0, argv);
    for (;;) {
    }
}

__attribute__((noreturn)) void riscv_trap(void)
{
    semihost_write0("hal_verify: fault\n");
    semihost_exit(RISCV_TRAP_STATUS);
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
