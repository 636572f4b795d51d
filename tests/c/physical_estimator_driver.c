/* Drives the generated estimator (core/physical/estimator.c) over recorded calls and prints
 * every state word after each, for tests/test_physical_estimator_c.py.
 *
 * Input (text, one call a line): "start r_0 .. r_{rows-1} phi_0 .. phi_{entries-1}",
 * "update ..." (the same), "gap", "reseed". Output: the state words after each call, one line
 * each, then "saturations N".
 */
#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "estimator.h"

static int read_words(FILE *in, int32_t *words, size_t count)
{
    size_t i;
    for (i = 0; i < count; ++i) {
        if (fscanf(in, "%" SCNd32, &words[i]) != 1) {
            return 0;
        }
    }
    return 1;
}

int main(int argc, char **argv)
{
    static est_state s;
    char kind[16];
    FILE *in;
    if (argc != 2 || (in = fopen(argv[1], "r")) == NULL) {
        fprintf(stderr, "usage: physical_estimator_driver CALLS\n");
        return 2;
    }
    est_init(&s);
    while (fscanf(in, "%15s", kind) == 1) {
        int32_t residual[EST_ROWS];
        int32_t phi[EST_ENTRIES];
        int32_t applied[EST_PARAMS];
        int32_t words[EST_STATE_WORDS];
        size_t count;
        size_t i;
        if (strcmp(kind, "gap") == 0) {
            est_gap(&s);
        } else if (strcmp(kind, "reseed") == 0) {
            est_reseed(&s);
        } else if (read_words(in, residual, EST_ROWS) && read_words(in, phi, EST_ENTRIES)) {
            if (strcmp(kind, "start") == 0) {
                est_start(&s, residual, phi, 1, applied);
            } else {
                est_update(&s, residual, phi, 1, applied);
            }
        } else {
            fprintf(stderr, "bad call %s\n", kind);
            return 2;
        }
        count = est_state_words(&s, words, EST_STATE_WORDS);
        for (i = 0; i < count; ++i) {
            printf(i ? " %" PRId32 : "%" PRId32, words[i]);
        }
        printf("\n");
    }
    printf("saturations %" PRIu32 "\n", est_saturation_total(&s));
    fclose(in);
    return 0;
}
