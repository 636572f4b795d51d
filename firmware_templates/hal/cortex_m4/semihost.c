/*
 * semihost.c: ARM semihosting by hand, see semihost.h. Plain C99 plus GNU inline asm.
 */
#include "semihost.h"

/* the trap is ARM's; the wrappers below are the same on every architecture with semihosting
 * (RISC-V links its trap from hal/riscv32/semihost_trap.c) */
#if defined(__arm__)
int32_t semihost_call(uint32_t op, void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return (int32_t)r0;
}
#endif

static uint32_t text_length(const char *s)
{
    uint32_t n = 0u;
    while (s[n] != '\0') {
        ++n;
    }
    return n;
}

static uint32_t word_of_ptr(const void *p)
{
    return (uint32_t)(uintptr_t)p;
}

int32_t semihost_open(const char *path, uint32_t mode)
{
    uint32_t block[3] = {word_of_ptr(path), mode, text_length(path)};
    return semihost_call(SEMIHOST_SYS_OPEN, block);
}

int32_t semihost_close(int32_t handle)
{
    uint32_t block[1] = {(uint32_t)handle};
    return semihost_call(SEMIHOST_SYS_CLOSE, block);
}

uint32_t semihost_read(int32_t handle, void *buf, uint32_t len)
{
    uint32_t block[3] = {(uint32_t)handle, word_of_ptr(buf), len};
    return (uint32_t)semihost_call(SEMIHOST_SYS_READ, block);
}

uint32_t semihost_write(int32_t handle, const void *buf, uint32_t len)
{
    uint32_t block[3] = {(uint32_t)handle, word_of_ptr(buf), len};
    return (uint32_t)semihost_call(SEMIHOST_SYS_WRITE, block);
}

void semihost_write0(const char *text)
{
    /* the parameter is the string itself, not a block; the cast drops const only for the
     * asm operand, the host does not write to it */
    (void)semihost_call(SEMIHOST_SYS_WRITE0, (void *)(uintptr_t)text);
}

int32_t semihost_get_cmdline(char *buf, uint32_t *len)
{
    uint32_t block[2] = {word_of_ptr(buf), *len};
    int32_t r = semihost_call(SEMIHOST_SYS_GET_CMDLINE, block);
    *len = block[1];
    return r;
}

void semihost_exit(int status)
{
    uint32_t block[2] = {SEMIHOST_ADP_STOPPED_APPLICATION_EXIT, (uint32_t)status};
    for (;;) {
        (void)semihost_call(SEMIHOST_SYS_EXIT_EXTENDED, block);
    }
}
