/* block_counter.c: unicorn UC_HOOK_BLOCK callback that counts the Thumb instructions of every
 * translated block executed, in C (a Python hook costs about 4 us per block: 2.5 ms per
 * control step). Code is read from the host buffer that backs the board's flash; a block
 * outside it is counted in `outside` (the firmware never runs from RAM). When the count
 * reaches `limit` the hook calls `stop` (uc_emu_stop) and sets `limited`: a runaway loop
 * ends the run (cheaper than uc_emu_start's own count, which hooks every instruction). */
#include <stdint.h>

typedef struct {
    uint64_t instructions;
    uint64_t blocks;
    uint64_t outside;
    const uint8_t *flash;
    uint64_t flash_base;
    uint64_t flash_size;
    uint64_t limit;
    int (*stop)(void *uc);
    uint32_t limited;
} block_counter;

void block_counter_hook(void *uc, uint64_t address, uint32_t size, void *user_data)
{
    block_counter *c = (block_counter *)user_data;
    (void)uc;
    c->blocks++;
    if (address < c->flash_base || address - c->flash_base + size > c->flash_size) {
        c->outside++;
        return;
    }
    const uint8_t *code = c->flash + (address - c->flash_base);
    uint32_t i = 0u;
    while (i + 1u < size) {
        uint8_t top = (uint8_t)(code[i + 1u] >> 3);
        i += (top == 0x1Du || top == 0x1Eu || top == 0x1Fu) ? 4u : 2u;
        c->instructions++;
    }
    if (c->instructions >= c->limit && c->limited == 0u) {
        c->limited = 1u;
        (void)c->stop(uc);
    }
}
