/* fuzz_common.h: what both libFuzzer harnesses share (invariant checks, little-endian reads).
 *
 * The harnesses are compiled by codegen/fuzz.py against a freshly generated firmware folder
 * (-I DIR/core -I DIR/protocol) and a generated fuzz_limits.h beside them, which holds what the
 * harness may know of the configuration besides the public headers:
 *     #define FUZZ_TORQUE_LIMIT { ... }       the torque limits of intermediate.json, F_TORQUE
 *     #define FUZZ_SATURATION_COUNTERS ...    signals x saturation kinds of intermediate.json
 * A violated invariant prints one line on stderr and aborts, which libFuzzer reports as a
 * crash ("deadly signal") and saves as an artifact.
 */
#ifndef FUZZ_COMMON_H
#define FUZZ_COMMON_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "ctrl.h"
#include "fuzz_limits.h"

#define FUZZ_CHECK(cond)                                                                  \
    do {                                                                                  \
        if (!(cond)) {                                                                    \
            fprintf(stderr, "%s:%d: invariant violated: %s\n", __FILE__, __LINE__, #cond); \
            abort();                                                                      \
        }                                                                                 \
    } while (0)

static const int32_t fuzz_torque_limit[CTRL_N] = FUZZ_TORQUE_LIMIT;

static inline uint32_t fuzz_u32(const uint8_t *d)
{
    return (uint32_t)d[0] | ((uint32_t)d[1] << 8) | ((uint32_t)d[2] << 16) |
           ((uint32_t)d[3] << 24);
}

static inline uint16_t fuzz_u16(const uint8_t *d)
{
    return (uint16_t)((unsigned)d[0] | ((unsigned)d[1] << 8));
}

/* two's complement pattern to int32 without implementation-defined conversion */
static inline int32_t fuzz_i32(uint32_t u)
{
    return (u & 0x80000000u) != 0u ? -(int32_t)(~u) - 1 : (int32_t)u;
}

/* every torque within its configured limit (the limits are positive, so no overflow) */
static inline void fuzz_check_torque(const torque_cmd *out)
{
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        FUZZ_CHECK(fuzz_torque_limit[i] > 0);
        FUZZ_CHECK(out->tau[i] <= fuzz_torque_limit[i]);
        FUZZ_CHECK(out->tau[i] >= -fuzz_torque_limit[i]);
    }
}

/* the controller's inspection API: the state-word count, saturation counters that never
 * decrease (saturating uint32), their total, the RLSE reset counter (never decreasing) */
typedef struct {
    uint32_t sat[FUZZ_SATURATION_COUNTERS];
    int32_t rlse_resets;
} fuzz_ctrl_seen;

static inline void fuzz_ctrl_seen_init(fuzz_ctrl_seen *seen)
{
    size_t i;
    for (i = 0; i < FUZZ_SATURATION_COUNTERS; ++i) {
        seen->sat[i] = 0u;
    }
    seen->rlse_resets = 0;
}

static inline void fuzz_check_ctrl(fuzz_ctrl_seen *seen)
{
    int32_t words[CTRL_STATE_WORDS + 1];
    uint32_t sat[FUZZ_SATURATION_COUNTERS + 1];
    uint64_t sum = 0u;
    size_t i;
    int32_t resets;
    FUZZ_CHECK(ctrl_state_words(words, CTRL_STATE_WORDS + 1) == CTRL_STATE_WORDS);
    FUZZ_CHECK(ctrl_saturation_counts(NULL, 0) == FUZZ_SATURATION_COUNTERS);
    FUZZ_CHECK(ctrl_saturation_counts(sat, FUZZ_SATURATION_COUNTERS + 1) ==
               FUZZ_SATURATION_COUNTERS);
    for (i = 0; i < FUZZ_SATURATION_COUNTERS; ++i) {
        FUZZ_CHECK(sat[i] >= seen->sat[i]);
        seen->sat[i] = sat[i];
        sum += sat[i];
    }
    FUZZ_CHECK(ctrl_saturation_total() == (sum > UINT32_MAX ? UINT32_MAX : (uint32_t)sum));
    resets = ctrl_rlse_resets();
    FUZZ_CHECK(resets >= seen->rlse_resets);
    seen->rlse_resets = resets;
}

#endif /* FUZZ_COMMON_H */
