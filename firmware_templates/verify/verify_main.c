/* verify_main.c: feed recorded inputs to ctrl_step and write every output, for the bit-exact
 * comparison with the Python model (codegen/verify.py). Target independent: the I/O goes
 * through hal_verify_* (see firmware_templates/README.md for the file formats). Each record
 * starts with a control word: bits 0-15 the step index, CONTROL_RESUME ctrl_resume and
 * CONTROL_INIT ctrl_init before the step; CONTROL_RETAIN a restart that keeps the retained
 * state (firmware_templates/retain): ctrl_retained_words, ctrl_init, ctrl_restore.
 */
#include <stddef.h>
#include <stdint.h>

#include "ctrl.h"
#include "hal_verify.h"
#include "qmath.h"

#define RECORD_IN (1 + CTRL_N + CTRL_M + CTRL_N)
#define CONTROL_STEP 0xFFFFu
#define CONTROL_RESUME 0x10000u
#define CONTROL_INIT 0x20000u
#define CONTROL_RETAIN 0x40000u
#define RETAINED_WORDS (CTRL_RETAIN_WORDS > 0 ? CTRL_RETAIN_WORDS : 1)
#define RECORD_OUT (CTRL_N + CTRL_STATE_WORDS + CTRL_SIGNALS * SAT_KINDS)

/* little-endian encoding, independent of the target's byte order */
static void put_u32(uint8_t *bytes, uint32_t value)
{
    bytes[0] = (uint8_t)(value & 0xFFu);
    bytes[1] = (uint8_t)((value >> 8) & 0xFFu);
    bytes[2] = (uint8_t)((value >> 16) & 0xFFu);
    bytes[3] = (uint8_t)((value >> 24) & 0xFFu);
}

static uint32_t get_u32(const uint8_t *bytes)
{
    return (uint32_t)bytes[0] | ((uint32_t)bytes[1] << 8) | ((uint32_t)bytes[2] << 16) |
           ((uint32_t)bytes[3] << 24);
}

static int32_t as_int32(uint32_t value)
{
    return value >= 0x80000000u ? (int32_t)(value - 0x80000000u) - INT32_MAX - 1
                                : (int32_t)value;
}

static uint32_t as_uint32(int32_t value)
{
    return (uint32_t)value;   /* modulo 2^32: defined */
}

int main(int argc, char **argv)
{
    static uint8_t in_bytes[4 * RECORD_IN];
    static uint8_t out_bytes[4 * RECORD_OUT];
    static int32_t words[CTRL_STATE_WORDS];
    static uint32_t counts[CTRL_SIGNALS * SAT_KINDS];
    sensor_sample sample;
    setpoint sp;
    torque_cmd cmd;
    size_t i;
    if (hal_verify_begin(argc, argv) != 0) {
        hal_verify_end(2);
        return 2;
    }
    ctrl_init();
    while (hal_verify_read(in_bytes, sizeof in_bytes) == sizeof in_bytes) {
        size_t at = 1;
        uint32_t control = get_u32(&in_bytes[0]);
        if ((control & (CONTROL_INIT | CONTROL_RETAIN)) != 0u) {
            int32_t retained[RETAINED_WORDS];
            size_t kept = ctrl_retained_words(retained, RETAINED_WORDS);
            ctrl_init();
            if ((control & CONTROL_RETAIN) != 0u) {
                (void)ctrl_restore(retained, kept);
            }
        }
        if ((control & CONTROL_RESUME) != 0u) {
            ctrl_resume();
        }
        for (i = 0; i < CTRL_N; ++i) {
            sample.q[i] = as_int32(get_u32(&in_bytes[4 * at++]));
        }
        for (i = 0; i < CTRL_M; ++i) {
            sample.delta[i] = as_int32(get_u32(&in_bytes[4 * at++]));
        }
        for (i = 0; i < CTRL_N; ++i) {
            sp.p[i] = as_int32(get_u32(&in_bytes[4 * at++]));
        }
        ctrl_step(&sample, &sp, (uint16_t)(control & CONTROL_STEP), &cmd);
        (void)ctrl_state_words(words, CTRL_STATE_WORDS);
        (void)ctrl_saturation_counts(counts, CTRL_SIGNALS * SAT_KINDS);
        at = 0;
        for (i = 0; i < CTRL_N; ++i) {
            put_u32(&out_bytes[4 * at++], as_uint32(cmd.tau[i]));
        }
        for (i = 0; i < CTRL_STATE_WORDS; ++i) {
            put_u32(&out_bytes[4 * at++], as_uint32(words[i]));
        }
        for (i = 0; i < CTRL_SIGNALS * SAT_KINDS; ++i) {
            put_u32(&out_bytes[4 * at++], counts[i]);
        }
        if (hal_verify_write(out_bytes, sizeof out_bytes) != 0) {
            hal_verify_end(3);
            return 3;
        }
    }
    hal_verify_end(0);
    return 0;
}
