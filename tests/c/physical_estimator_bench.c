/* A bare-metal shell around the generated estimator for codegen.emulator.count_instructions
 * (tests/test_physical_estimator_c.py): one call of the estimator per bench_call, its state
 * words out; bench_step is the same call without the dump, for counting its instructions.
 *
 * A call is int32 words: kind (0 start, 1 update, 2 gap, 3 reseed), then the raw residual
 * (EST_ROWS) and the raw regressor entries (EST_ENTRIES).
 */
#include <stdint.h>

#include "estimator.h"

static est_state state;

void bench_init(void);
void bench_step(const int32_t *call, int32_t *applied);
void bench_call(const int32_t *call, int32_t *words);
int main(int argc, char **argv);

void bench_init(void)
{
    est_init(&state);
}

void bench_step(const int32_t *call, int32_t *applied)
{
    const int32_t *residual = call + 1;
    const int32_t *phi = call + 1 + EST_ROWS;
    switch (call[0]) {
    case 0:
        est_start(&state, residual, phi, 1, applied);
        break;
    case 1:
        est_update(&state, residual, phi, 1, applied);
        break;
    case 2:
        est_gap(&state);
        break;
    default:
        est_reseed(&state);
        break;
    }
}

void bench_call(const int32_t *call, int32_t *words)
{
    int32_t applied[EST_PARAMS];
    bench_step(call, applied);
    (void)est_state_words(&state, words, EST_STATE_WORDS);
    words[EST_STATE_WORDS] = (int32_t)est_saturation_total(&state);
}

int main(int argc, char **argv)
{
    (void)argc;
    (void)argv;
    bench_init();
    return 0;
}
