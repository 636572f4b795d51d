/*
 * startup.c: what a bare-metal RV32IMC image does after crt0.S. The Cortex-M family's
 * startup.h and startup_memory.c are shared: STACK_FILL_PATTERN, startup_init_memory,
 * startup_stack_used.
 * Plain C99 plus GNU inline asm, no libc.
 *
 * startup_reset fills the stack below the current sp with STACK_FILL_PATTERN, copies .data
 * from its load address and zeroes .bss (startup_init_memory) and calls main(0, {NULL}); riscv_trap (every trap, see
 * crt0.S) prints "hal_verify: fault" and exits 70 through semihosting, like the Cortex-M
 * fault handlers of hal_verify.c.
 */
#include <stddef.h>
#include <stdint.h>

#include "semihost.h"
#include "startup.h"

#define RISCV_TRAP_STATUS 70

extern uint32_t _sstack;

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
    startup_init_memory();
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
