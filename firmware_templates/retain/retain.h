/* retain.h: the controller's learning state kept across a firmware restart (not a power cut).
 *
 * A record holds what ctrl_retained_words gives (the estimate and its covariance, see
 * ctrl.h) with the step index it was taken after, in storage that a reset does not clear:
 * on the Cortex-M4 a .noinit RAM section (stm32f405.ld; the start-up neither copies nor
 * zeroes it), on the host build a file mapped with mmap (--retain PATH, retain_file.c).
 * Two slots are written in turn, each ended by its CRC-32, so that a reset in the middle
 * of a write leaves the other slot, one step older, valid.
 *
 * At boot (retain_open) each slot is checked: magic, version, word count, CRC-32 and plan
 * hash (CRC-32 of every controller constant, PROTOCOL_CONFIG_DIGEST, the word count and
 * RETAIN_VERSION: a firmware of another plan, arm, protocol or law never loads it); the newer
 * valid one is kept. At the first controller step (retain_first_step) it is restored if it
 * is at most RETAIN_MAX_AGE_STEPS steps older than that step (step indices modulo 2^16, as
 * the CAN frames carry them), before ctrl_step seeds the histories from the measurement;
 * anything else leaves the prior (Theta_0, P0) and the verdict says why. After every
 * controller step retain_save writes the state into the older slot.
 *
 * Integer only, no heap; the CRC is protocol_crc32 (CRC-32 of zlib, each word little-endian).
 */
#ifndef RETAIN_H
#define RETAIN_H

#include <stddef.h>
#include <stdint.h>

#include "ctrl.h"

#define RETAIN_MAGIC 0x4E544552u     /* "RETN" as little-endian bytes */
#define RETAIN_VERSION 1u            /* the record's format and the retained layout */
#define RETAIN_MAX_AGE_STEPS 200u    /* 1 s at T = 5 ms: an older record is a different run */
#define RETAIN_SLOTS 2
#define RETAIN_HEAD_WORDS 6          /* magic .. count */
#define RETAIN_CAPACITY (CTRL_RETAIN_WORDS > 0 ? CTRL_RETAIN_WORDS : 1)

typedef struct {
    uint32_t magic;                  /* RETAIN_MAGIC */
    uint32_t version;                /* RETAIN_VERSION */
    uint32_t plan_hash;              /* retain_plan_hash() of the firmware that wrote it */
    uint32_t sequence;               /* records written (wraps); the newer slot is larger */
    uint32_t step;                   /* step index the state was taken after, 0..65535 */
    uint32_t count;                  /* words used, CTRL_RETAIN_WORDS */
    int32_t words[RETAIN_CAPACITY];  /* ctrl_retained_words */
    uint32_t crc;                    /* CRC-32 of every word above */
} retain_record;

typedef struct {
    retain_record slot[RETAIN_SLOTS];
} retain_area;

/* why the controller starts from what it starts from (retain_verdict_name) */
enum {
    RETAIN_NO_STORAGE = 0,           /* no storage (host without --retain) */
    RETAIN_NOTHING_KEPT,             /* this law has no learning state (nominal) */
    RETAIN_EMPTY,                    /* no record (power-on: no magic in either slot) */
    RETAIN_BAD_CRC,                  /* a record with a wrong CRC (torn or corrupted) */
    RETAIN_OTHER_VERSION,            /* another record format or word count */
    RETAIN_OTHER_PLAN,               /* written by a firmware of another plan or law */
    RETAIN_PENDING,                  /* a valid record, its age decided at the first step */
    RETAIN_TOO_OLD,                  /* valid, but more than RETAIN_MAX_AGE_STEPS old */
    RETAIN_RESTORED,                 /* restored at the first step */
    RETAIN_VERDICTS
};

typedef struct {
    retain_area *area;               /* the storage, NULL: none */
    uint32_t plan_hash;              /* this firmware's */
    uint32_t sequence;               /* of the last record written or found */
    uint32_t found_step;             /* the step of the record found (RETAIN_PENDING) */
    uint8_t found_slot;              /* its slot */
    uint8_t verdict;                 /* RETAIN_* */
    uint8_t first_done;              /* retain_first_step has run */
} retain_unit;

/* CRC-32 of the constants, PROTOCOL_CONFIG_DIGEST, CTRL_RETAIN_WORDS and RETAIN_VERSION. */
uint32_t retain_plan_hash(void);

/* CRC-32 of a record's words before its crc field (RETAIN_HEAD_WORDS + count). */
uint32_t retain_record_crc(const retain_record *r);

/* At boot, after ctrl_init: checks the slots of area (NULL: no storage); the verdict. */
uint8_t retain_open(retain_unit *u, retain_area *area);

/* Before the first controller step after boot (later calls do nothing): a pending record at
 * most RETAIN_MAX_AGE_STEPS older than step is restored (ctrl_restore); the verdict. */
uint8_t retain_first_step(retain_unit *u, uint16_t step);

/* After a controller step of index step: the state into the older slot, CRC last. */
void retain_save(retain_unit *u, uint16_t step);

/* "restored", "too-old", ... for stderr and the STOPPED line */
const char *retain_verdict_name(uint8_t verdict);

#endif /* RETAIN_H */
