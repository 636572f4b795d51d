/*
 * semihost.h: ARM semihosting by hand (bkpt 0xAB; operation in r0, parameter block in r1),
 * no libc. Works under qemu-system-arm with -semihosting-config enable=on,target=native.
 * On real hardware without a debugger attached, bkpt escalates to HardFault: link this only
 * into verification images.
 */
#ifndef FLEXARM_SEMIHOST_H
#define FLEXARM_SEMIHOST_H

#include <stddef.h>
#include <stdint.h>

#define SEMIHOST_SYS_OPEN          0x01u
#define SEMIHOST_SYS_CLOSE         0x02u
#define SEMIHOST_SYS_WRITE0        0x04u
#define SEMIHOST_SYS_WRITE         0x05u
#define SEMIHOST_SYS_READ          0x06u
#define SEMIHOST_SYS_GET_CMDLINE   0x15u
#define SEMIHOST_SYS_EXIT          0x18u
#define SEMIHOST_SYS_EXIT_EXTENDED 0x20u

#define SEMIHOST_ADP_STOPPED_APPLICATION_EXIT 0x20026u

/* SYS_OPEN modes (fopen equivalents) */
#define SEMIHOST_OPEN_R  0u
#define SEMIHOST_OPEN_RB 1u
#define SEMIHOST_OPEN_W  4u
#define SEMIHOST_OPEN_WB 5u
#define SEMIHOST_OPEN_AB 9u

/* raw call: returns r0 */
int32_t semihost_call(uint32_t op, void *arg);

/* handle >= 0, or -1. path relative to the debugger's (qemu's) working directory */
int32_t semihost_open(const char *path, uint32_t mode);
/* 0 = ok, -1 = error */
int32_t semihost_close(int32_t handle);
/* both return the number of bytes NOT transferred (0 = all), as SYS_READ/SYS_WRITE do */
uint32_t semihost_read(int32_t handle, void *buf, uint32_t len);
uint32_t semihost_write(int32_t handle, const void *buf, uint32_t len);
/* NUL-terminated text to the debug console (qemu: its stderr unless a chardev is given) */
void semihost_write0(const char *text);
/* command line (qemu: the arg= values joined by single spaces, NUL-terminated) into buf;
 * *len is the capacity on entry and the length without the NUL on return; 0 = ok, -1 = error
 * (e.g. buffer too small) */
int32_t semihost_get_cmdline(char *buf, uint32_t *len);
/* SYS_EXIT_EXTENDED {ADP_Stopped_ApplicationExit, status}: qemu exits with status */
__attribute__((noreturn)) void semihost_exit(int status);

#endif
