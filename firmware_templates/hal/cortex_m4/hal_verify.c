/*
 * hal_verify.c: the verification HAL of firmware_templates/README.md for the Cortex-M4
 * (STM32F405 under qemu-system-arm -M netduinoplus2), on ARM semihosting. Plain C99, no libc.
 *
 * File names: argv[1] (input) and argv[2] (output) when the caller passes argc >= 3;
 * otherwise (the normal case: startup.c calls main(0, {NULL})) from SYS_GET_CMDLINE, which
 * qemu 7.2 builds by joining the -semihosting-config arg= values with single spaces
 * (no quoting, so names must not contain spaces). With
 *     -semihosting-config enable=on,target=native,arg=verify,arg=in.bin,arg=out.bin
 * the command line is "verify in.bin out.bin": token 0 is the program name, 1 the input,
 * 2 the output (relative to qemu's working directory). An optional 4th token "stack" makes
 * hal_verify_end print "stack_high_water=<bytes>\n" (SYS_WRITE0, qemu's stderr).
 *
 * Exit status: hal_verify_end(status) ends qemu through SYS_EXIT_EXTENDED with `status`
 * (if status is 0 but flushing or closing the output failed, it exits 1 instead).
 * A fault (NMI, HardFault, MemManage, BusFault, UsageFault) prints "hal_verify: fault" and
 * exits HAL_VERIFY_FAULT_STATUS (70), so a crashing core ends the run instead of spinning.
 *
 * I/O is buffered (HAL_VERIFY_IN_BUF / HAL_VERIFY_OUT_BUF bytes) to keep semihosting traps
 * (one host round trip each) few.
 */
#include <stddef.h>
#include <stdint.h>

#include "semihost.h"
#include "startup.h"

/* the HAL API of firmware_templates/README.md */
int hal_verify_begin(int argc, char **argv);
size_t hal_verify_read(void *buf, size_t len);
int hal_verify_write(const void *buf, size_t len);
void hal_verify_end(int status);

#define HAL_VERIFY_FAULT_STATUS 70
#define HAL_VERIFY_CMDLINE_MAX 512u
#define HAL_VERIFY_MAX_TOKENS 4u
#ifndef HAL_VERIFY_IN_BUF
#define HAL_VERIFY_IN_BUF 1024u
#endif
#ifndef HAL_VERIFY_OUT_BUF
#define HAL_VERIFY_OUT_BUF 2048u
#endif

static int32_t g_in = -1;
static int32_t g_out = -1;
static int g_write_failed;
static int g_report_stack;

static uint8_t g_in_buf[HAL_VERIFY_IN_BUF];
static uint32_t g_in_pos;
static uint32_t g_in_len;
static uint8_t g_out_buf[HAL_VERIFY_OUT_BUF];
static uint32_t g_out_len;

static char g_cmdline[HAL_VERIFY_CMDLINE_MAX];

static int text_equal(const char *a, const char *b)
{
    size_t i = 0u;
    while (a[i] != '\0' && a[i] == b[i]) {
        ++i;
    }
    return a[i] == b[i];
}

/* splits g_cmdline in place at spaces; returns the number of tokens (at most max) */
static uint32_t split_cmdline(char **tokens, uint32_t max)
{
    uint32_t count = 0u;
    char *c = g_cmdline;
    while (*c != '\0' && count < max) {
        while (*c == ' ') {
            *c++ = '\0';
        }
        if (*c == '\0') {
            break;
        }
        tokens[count++] = c;
        while (*c != '\0' && *c != ' ') {
            ++c;
        }
    }
    return count;
}

int hal_verify_begin(int argc, char **argv)
{
    const char *in_name;
    const char *out_name;
    g_in_pos = 0u;
    g_in_len = 0u;
    g_out_len = 0u;
    g_write_failed = 0;
    g_report_stack = 0;
    if (argc >= 3 && argv != NULL) {
        in_name = argv[1];
        out_name = argv[2];
        g_report_stack = argc >= 4 && text_equal(argv[3], "stack");
    } else {
        char *tokens[HAL_VERIFY_MAX_TOKENS];
        uint32_t len = HAL_VERIFY_CMDLINE_MAX;
        if (semihost_get_cmdline(g_cmdline, &len) != 0) {
            semihost_write0("hal_verify: SYS_GET_CMDLINE failed\n");
            return -1;
        }
        if (len >= HAL_VERIFY_CMDLINE_MAX) {
            len = HAL_VERIFY_CMDLINE_MAX - 1u;
        }
        g_cmdline[len] = '\0';
        uint32_t n = split_cmdline(tokens, HAL_VERIFY_MAX_TOKENS);
        if (n < 3u) {
            semihost_write0("hal_verify: usage: arg=PROG,arg=INPUT,arg=OUTPUT[,arg=stack]\n");
            return -1;
        }
        in_name = tokens[1];
        out_name = tokens[2];
        g_report_stack = n >= 4u && text_equal(tokens[3], "stack");
    }
    g_in = semihost_open(in_name, SEMIHOST_OPEN_RB);
    if (g_in < 0) {
        semihost_write0("hal_verify: cannot open input\n");
        return -2;
    }
    g_out = semihost_open(out_name, SEMIHOST_OPEN_WB);
    if (g_out < 0) {
        semihost_write0("hal_verify: cannot open output\n");
        (void)semihost_close(g_in);
        g_in = -1;
        return -3;
    }
    return 0;
}

size_t hal_verify_read(void *buf, size_t len)
{
    uint8_t *dst = (uint8_t *)buf;
    size_t done = 0u;
    if (g_in < 0) {
        return 0u;
    }
    while (done < len) {
        if (g_in_pos == g_in_len) {
            uint32_t not_read = semihost_read(g_in, g_in_buf, HAL_VERIFY_IN_BUF);
            if (not_read >= HAL_VERIFY_IN_BUF) {
                break; /* end of file (or error) */
            }
            g_in_len = HAL_VERIFY_IN_BUF - not_read;
            g_in_pos = 0u;
        }
        while (done < len && g_in_pos < g_in_len) {
            dst[done++] = g_in_buf[g_in_pos++];
        }
    }
    return done;
}

static int flush_output(void)
{
    if (g_out_len > 0u) {
        if (semihost_write(g_out, g_out_buf, g_out_len) != 0u) {
            g_write_failed = 1;
        }
        g_out_len = 0u;
    }
    return g_write_failed ? -1 : 0;
}

int hal_verify_write(const void *buf, size_t len)
{
    const uint8_t *src = (const uint8_t *)buf;
    if (g_out < 0) {
        return -1;
    }
    for (size_t i = 0u; i < len; ++i) {
        if (g_out_len == HAL_VERIFY_OUT_BUF && flush_output() != 0) {
            return -1;
        }
        g_out_buf[g_out_len++] = src[i];
    }
    return g_write_failed ? -1 : 0;
}

static void write_decimal(const char *prefix, size_t value)
{
    char text[48];
    char digits[12];
    size_t n = 0u;
    size_t k = 0u;
    do {
        digits[n++] = (char)('0' + (int)(value % 10u));
        value /= 10u;
    } while (value != 0u && n < sizeof digits);
    while (prefix[k] != '\0' && k < sizeof text - sizeof digits - 2u) {
        text[k] = prefix[k];
        ++k;
    }
    while (n > 0u) {
        text[k++] = digits[--n];
    }
    text[k++] = '\n';
    text[k] = '\0';
    semihost_write0(text);
}

void hal_verify_end(int status)
{
    if (g_out >= 0) {
        if (flush_output() != 0 || semihost_close(g_out) != 0) {
            g_write_failed = 1;
        }
        g_out = -1;
    }
    if (g_in >= 0) {
        (void)semihost_close(g_in);
        g_in = -1;
    }
    if (status == 0 && g_write_failed) {
        semihost_write0("hal_verify: writing the output failed\n");
        status = 1;
    }
    if (g_report_stack) {
        write_decimal("stack_high_water=", startup_stack_used());
    }
    semihost_exit(status);
}

/* faults end the verification run instead of spinning until qemu's timeout */
static void fault(void)
{
    semihost_write0("hal_verify: fault\n");
    semihost_exit(HAL_VERIFY_FAULT_STATUS);
}

void NMI_Handler(void);
void HardFault_Handler(void);
void MemManage_Handler(void);
void BusFault_Handler(void);
void UsageFault_Handler(void);

void NMI_Handler(void) { fault(); }
void HardFault_Handler(void) { fault(); }
void MemManage_Handler(void) { fault(); }
void BusFault_Handler(void) { fault(); }
void UsageFault_Handler(void) { fault(); }
