/* block_counter.c: unicorn UC_HOOK_BLOCK callback that counts the Thumb instructions of every
 * translated block executed, in C (a Python hook costs about 4 us per block: 2.5 ms per
 * control step). Code is read from the host buffer that backs the board's flash; a block
 * outside it is counted in `outside` (the firmware never runs from RAM). When the count
 * reaches `limit` the hook calls `stop` (uc_emu_stop) and sets `limited`: a runaway loop
 * ends the run (cheaper than uc_emu_start's own count, which hooks every instruction).
 * A block's count is decoded once and kept in `known` (one word per flash halfword: the
 * block's size << 16 | its count, 0 while unknown), as decoding every execution cost more
 * than running the block. */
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
    uint32_t *known; /* flash_size / 2 words */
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
    uint32_t *known = &c->known[(address - c->flash_base) >> 1];
    if (size < 0x10000u && *known >> 16 == size && *known != 0u) {
        c->instructions += *known & 0xFFFFu;
    } else {
        const uint8_t *code = c->flash + (address - c->flash_base);
        uint32_t i = 0u;
        uint32_t count = 0u;
        while (i + 1u < size) {
            uint8_t top = (uint8_t)(code[i + 1u] >> 3);
            i += (top == 0x1Du || top == 0x1Eu || top == 0x1Fu) ? 4u : 2u;
            count++;
        }
        c->instructions += count;
        if (size < 0x10000u && count < 0x10000u) {
            *known = size << 16 | count;
        }
    }
    if (c->instructions >= c->limit && c->limited == 0u) {
        c->limited = 1u;
        (void)c->stop(uc);
    }
}
