/* retain_driver.c: the retained-state unit (firmware_templates/retain) on its own, for
 * tests/test_retain.py: the host's storage (a mapped file), the record written and checked.
 *
 *   retain_driver save FILE STEP COUNT   COUNT records after steps STEP, STEP + 1, ...: record
 *                                        k holds the prior's words + 1000 (k + 1) + i (word i)
 *   retain_driver boot FILE STEP         retain_open, then retain_first_step(STEP)
 *   retain_driver words                  the retained words and the constant words
 *
 * Prints "key=value" lines; the words as one line of decimal integers. Exit 2 when FILE
 * cannot be mapped (retain_map_file's message on stderr).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "can_protocol.h"
#include "ctrl.h"
#include "retain.h"
#include "retain_file.h"

static void print_words(const char *name, const int32_t *words, size_t count)
{
    size_t i;
    printf("%s=", name);
    for (i = 0; i < count; ++i) {
        printf(i == 0 ? "%ld" : " %ld", (long)words[i]);
    }
    printf("\n");
}

static int words(void)
{
    int32_t retained[RETAIN_CAPACITY];
    int32_t constants[CTRL_CONSTANT_WORDS];
    size_t count = ctrl_retained_words(retained, RETAIN_CAPACITY);
    print_words("retained", retained, count);
    print_words("constants", constants, ctrl_constant_words(constants, CTRL_CONSTANT_WORDS));
    printf("config_digest=%lu\nplan_hash=%lu\nrecord_bytes=%lu\n",
           (unsigned long)PROTOCOL_CONFIG_DIGEST, (unsigned long)retain_plan_hash(),
           (unsigned long)sizeof(retain_record));
    return 0;
}

int main(int argc, char **argv)
{
    retain_unit unit;
    retain_area *area;
    int32_t retained[RETAIN_CAPACITY];
    uint8_t verdict;
    long step;
    long k;
    ctrl_init();
    if (argc == 2 && strcmp(argv[1], "words") == 0) {
        return words();
    }
    if (argc < 4) {
        fprintf(stderr, "usage: retain_driver save FILE STEP COUNT | boot FILE STEP | words\n");
        return 2;
    }
    area = retain_map_file(argv[2]);
    if (area == NULL) {
        return 2;
    }
    step = strtol(argv[3], NULL, 10);
    verdict = retain_open(&unit, area);
    printf("boot=%s\n", retain_verdict_name(verdict));
    if (strcmp(argv[1], "save") == 0 && argc == 5) {
        int32_t prior[RETAIN_CAPACITY];
        size_t count = ctrl_retained_words(prior, RETAIN_CAPACITY);
        size_t i;
        for (k = 0; k < strtol(argv[4], NULL, 10); ++k) {
            for (i = 0; i < count; ++i) {
                retained[i] = prior[i] + (int32_t)(1000 * (k + 1)) + (int32_t)i;
            }
            if (ctrl_restore(retained, count) != 0) {
                return 1;
            }
            retain_save(&unit, (uint16_t)((step + k) & 0xFFFF));
        }
        printf("sequence=%lu\n", (unsigned long)unit.sequence);
        return 0;
    }
    verdict = retain_first_step(&unit, (uint16_t)(step & 0xFFFF));
    printf("first=%s\nfound_step=%lu\nfound_slot=%u\n", retain_verdict_name(verdict),
           (unsigned long)unit.found_step, (unsigned)unit.found_slot);
    print_words("retained", retained, ctrl_retained_words(retained, RETAIN_CAPACITY));
    return 0;
}
