/*
 * semihost_trap.c: the RISC-V semihosting trap behind the Cortex-M family's semihost.h/.c
 * (same operation numbers and parameter blocks as on ARM; operation in a0, block in a1,
 * result in a0). Plain C99 plus GNU inline asm.
 *
 * The trap is the three-instruction sequence `slli x0, x0, 0x1f; ebreak; srai x0, x0, 7`
 * (the RISC-V semihosting specification): all three must be 32-bit, so it is assembled under
 * `.option norvc` (else ebreak becomes c.ebreak and qemu sees a plain breakpoint), and in one
 * page (the .balign keeps it inside a 16-byte block).
 */
#include "semihost.h"

int32_t semihost_call(uint32_t op, void *arg)
{
    register uint32_t a0 __asm__("a0") = op;
    register void *a1 __asm__("a1") = arg;
    __asm__ volatile(".option push\n\t.option norvc\n\t.balign 16\n\t"
                     "slli x0, x0, 0x1f\n\tebreak\n\tsrai x0, x0, 7\n\t.option pop"
                     : "+r"(a0) : "r"(a1) : "memory");
    return (int32_t)a0;
}
