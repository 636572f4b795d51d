/* fuzz_ctrl.c: libFuzzer harness of ctrl_step alone, on arbitrary sensor and setpoint words.
 *
 * The input is a sequence of records of 1 + 4 (2N + M) bytes (a trailing partial record is
 * ignored): a control byte, then the words q[N], delta[M], p[N] (int32 little-endian, any
 * value: every binary angle is an angle, every setpoint word a point, saturations are fine).
 *     control bits 0x01 INIT   ctrl_init before the record
 *                  0x02 DELTA  the words are increments, added (mod 2^32) to the previous
 *                              inputs after division by 2^(8 k), k = bits 0x0C >> 2: smooth
 *                              trajectories, slow drifts, small noise
 *                  0xF0        the record runs 1 + (bits >> 4) steps (with DELTA: a ramp)
 * so that a short input drives the controller for many steps.
 *
 * Invariants (abort on violation): every torque within the configured limits; the state-word
 * count is CTRL_STATE_WORDS; saturation counters and RLSE resets never decrease and the total
 * is their saturating sum.  The sanitizers (ASan, UBSan, no recovery) catch any overflow,
 * shift or out-of-bounds access in the integer arithmetic.
 */
#include <stdint.h>
#include <string.h>

#include "ctrl.h"
#include "fuzz_common.h"

#define WORDS (2 * CTRL_N + CTRL_M)
#define RECORD (1u + 4u * WORDS)
#define CTL_INIT 0x01u
#define CTL_DELTA 0x02u

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    uint32_t word[WORDS];
    fuzz_ctrl_seen seen;
    uint16_t step = 0u;       /* consecutive step indices from 0 (restarted by INIT) */
    size_t at;
    unsigned i;

    memset(word, 0, sizeof word);
    ctrl_init();
    fuzz_ctrl_seen_init(&seen);
    for (at = 0; at + RECORD <= size; at += RECORD) {
        const uint8_t *rec = &data[at];
        uint8_t ctl = rec[0];
        unsigned repeat = 1u + (ctl >> 4u);
        int32_t divisor = (int32_t)1 << (8u * ((ctl >> 2u) & 3u));
        unsigned k;

        if ((ctl & CTL_INIT) != 0u) {
            ctrl_init();
            fuzz_ctrl_seen_init(&seen);
            step = 0u;
        }
        for (k = 0; k < repeat; ++k) {
            sensor_sample in;
            setpoint sp;
            torque_cmd out;
            for (i = 0; i < WORDS; ++i) {
                uint32_t w = fuzz_u32(&rec[1u + 4u * i]);
                if ((ctl & CTL_DELTA) != 0u) {
                    word[i] += (uint32_t)(fuzz_i32(w) / divisor);
                } else {
                    word[i] = w;
                }
            }
            for (i = 0; i < CTRL_N; ++i) {
                in.q[i] = fuzz_i32(word[i]);
                sp.p[i] = fuzz_i32(word[CTRL_N + CTRL_M + i]);
            }
            for (i = 0; i < CTRL_M; ++i) {
                in.delta[i] = fuzz_i32(word[CTRL_N + i]);
            }
            memset(&out, 0xA5, sizeof out);
            ctrl_step(&in, &sp, step, &out);
            step = (uint16_t)(step + 1u);
            fuzz_check_torque(&out);
            fuzz_check_ctrl(&seen);
        }
    }
    return 0;
}
