/* retain.c: the retained-state record (retain.h): its plan hash, CRC-32, the checks at boot,
 * the restore at the first step and the write after every controller step. */
#include "retain.h"

#include "can_protocol.h"

/* every field of the record is a 32-bit word: the CRC runs over them as an int32 array */
typedef char retain_record_is_words[sizeof(retain_record) ==
                                    4u * (RETAIN_HEAD_WORDS + RETAIN_CAPACITY + 1u) ? 1 : -1];

/* the slots' order of age: a is newer than b (sequence numbers wrap) */
static int newer(uint32_t a, uint32_t b)
{
    return a != b && ((a - b) & 0x80000000u) == 0u;
}

uint32_t retain_plan_hash(void)
{
    int32_t tail[3];                    /* after the constant words, streamed by the CRC */
    tail[0] = (int32_t)PROTOCOL_CONFIG_DIGEST;
    tail[1] = (int32_t)CTRL_RETAIN_WORDS;
    tail[2] = (int32_t)RETAIN_VERSION;
    return protocol_crc32_constants(tail, 3u);
}

uint32_t retain_record_crc(const retain_record *r)
{
    size_t used = r->count <= RETAIN_CAPACITY ? (size_t)r->count : (size_t)RETAIN_CAPACITY;
    /* the head and the words are contiguous int32-sized fields (retain_record_is_words) */
    return protocol_crc32((const int32_t *)(const void *)r, RETAIN_HEAD_WORDS + used);
}

/* one slot's verdict: RETAIN_PENDING when it holds a record this firmware may load */
static uint8_t check_slot(const retain_record *r, uint32_t plan_hash)
{
    if (r->magic != RETAIN_MAGIC) {
        return RETAIN_EMPTY;
    }
    if (r->version != RETAIN_VERSION || r->count != (uint32_t)CTRL_RETAIN_WORDS) {
        return RETAIN_OTHER_VERSION;
    }
    if (r->crc != retain_record_crc(r)) {
        return RETAIN_BAD_CRC;
    }
    if (r->plan_hash != plan_hash) {
        return RETAIN_OTHER_PLAN;
    }
    return RETAIN_PENDING;
}

uint8_t retain_open(retain_unit *u, retain_area *area)
{
    uint8_t verdict[RETAIN_SLOTS];
    unsigned i;
    u->area = area;
    u->plan_hash = retain_plan_hash();
    u->sequence = 0u;
    u->found_step = 0u;
    u->found_slot = 0u;
    u->first_done = 0u;
    if (area == NULL) {
        u->verdict = RETAIN_NO_STORAGE;
        return u->verdict;
    }
    if (CTRL_RETAIN_WORDS == 0) {
        u->verdict = RETAIN_NOTHING_KEPT;
        return u->verdict;
    }
    u->verdict = RETAIN_EMPTY;
    for (i = 0u; i < RETAIN_SLOTS; ++i) {
        verdict[i] = check_slot(&area->slot[i], u->plan_hash);
        if (verdict[i] == RETAIN_PENDING) {
            if (u->verdict != RETAIN_PENDING || newer(area->slot[i].sequence, u->sequence)) {
                u->verdict = RETAIN_PENDING;
                u->found_slot = (uint8_t)i;
                u->sequence = area->slot[i].sequence;
                u->found_step = area->slot[i].step;
            }
        } else if (u->verdict != RETAIN_PENDING && verdict[i] > u->verdict) {
            u->verdict = verdict[i];   /* no valid slot: the most telling reason */
        }
    }
    return u->verdict;
}

uint8_t retain_first_step(retain_unit *u, uint16_t step)
{
    uint32_t age;
    if (u->first_done != 0u) {
        return u->verdict;
    }
    u->first_done = 1u;
    if (u->verdict != RETAIN_PENDING) {
        return u->verdict;
    }
    age = ((uint32_t)step - u->found_step) & 0xFFFFu;
    if (age > RETAIN_MAX_AGE_STEPS) {
        u->verdict = RETAIN_TOO_OLD;
        return u->verdict;
    }
    (void)ctrl_restore(u->area->slot[u->found_slot].words, (size_t)CTRL_RETAIN_WORDS);
    u->verdict = RETAIN_RESTORED;
    return u->verdict;
}

void retain_save(retain_unit *u, uint16_t step)
{
    retain_record *r;
    if (u->area == NULL || CTRL_RETAIN_WORDS == 0) {
        return;
    }
    u->sequence += 1u;
    r = &u->area->slot[u->sequence % RETAIN_SLOTS];
    r->magic = 0u;                   /* invalid while it is written */
    r->version = RETAIN_VERSION;
    r->plan_hash = u->plan_hash;
    r->sequence = u->sequence;
    r->step = (uint32_t)step;
    r->count = (uint32_t)ctrl_retained_words(r->words, RETAIN_CAPACITY);
    r->magic = RETAIN_MAGIC;
    r->crc = retain_record_crc(r);
}

const char *retain_verdict_name(uint8_t verdict)
{
    static const char *const names[RETAIN_VERDICTS] = {
        "no-storage", "nothing-kept", "empty", "bad-crc", "other-version", "other-plan",
        "pending", "too-old", "restored",
    };
    return verdict < RETAIN_VERDICTS ? names[verdict] : "unknown";
}
