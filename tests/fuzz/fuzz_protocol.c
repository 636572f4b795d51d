/* fuzz_protocol.c: libFuzzer harness of the frame decoder, the input assembler and the
 * controller's input path (protocol_feed -> ctrl_step -> protocol_pack_torque / status).
 *
 * The input is a sequence of 14-byte records, one received CAN frame each (a trailing partial
 * record is ignored):
 *     byte 0       control bits:
 *                  0x01 SEAL   replace data[0] by the correct E2E CRC (so that the fuzzer
 *                              reaches the alive, step and assembly checks without guessing it)
 *                  0x02 TICK   protocol_tick after the frame (one control period)
 *                  0x04 BLOCK  identifier 0x100 + (id & 0x3F), the protocol's identifier block
 *                  0x08 INIT   ctrl_init before the frame (as the firmware's recovery does)
 *     bytes 1-4    identifier, uint32 little-endian (any value: 29-bit, flags, garbage)
 *     byte 5       DLC (any value 0..255)
 *     bytes 6-13   the 8 data bytes
 * Each frame goes to protocol_feed as the firmware's receive path does (host main.c): when it
 * completes the inputs of a step, ctrl_step runs on them (zero torque in SAFE_STATE: the
 * fuzzer checks the receive path, not the HAL's ramp and recovery window), the
 * torque frames are packed and one STATUS page is collected and packed.
 *
 * Invariants (abort on violation): protocol_feed returns 0 or 1; every rejection counter and
 * steps_dropped never decrease, at most one of them moves per frame and none when a step
 * completes; a rejected frame changes nothing of the assembly; an accepted frame is stored in
 * its slot; *s and *p are untouched unless a step completed, and then they hold the completing
 * frame's value and last_step its step; the fault state is one of the four, WAITING until a
 * step completed, SAFE_STATE latched, consistent with missing_periods; every torque within the
 * configured limits (from fuzz_limits.h); packed frames carry DLC 8, a correct CRC, the right index and value; the
 * controller's counters never decrease.  The sanitizers (ASan, UBSan, no recovery) catch the
 * rest.
 */
#include <stdint.h>
#include <string.h>

#include "can_protocol.h"
#include "ctrl.h"
#include "fuzz_common.h"

#define RECORD 14u
#define CTL_SEAL 0x01u
#define CTL_TICK 0x02u
#define CTL_BLOCK 0x04u
#define CTL_INIT 0x08u
#define CTL_GATE 0x10u  /* in the first record: the host's gate (require_hello) */

#define ID_SENSOR_Q 0x110u
#define ID_SENSOR_D 0x118u
#define ID_SETPOINT 0x120u

/* the input slot of an identifier (Q0.., D0.., P0..), PROTOCOL_RX_FRAMES if none */
static unsigned slot_of(uint32_t id)
{
    if (id >= ID_SENSOR_Q && id < ID_SENSOR_Q + CTRL_N) {
        return (unsigned)(id - ID_SENSOR_Q);
    }
    if (id >= ID_SENSOR_D && id < ID_SENSOR_D + CTRL_M) {
        return CTRL_N + (unsigned)(id - ID_SENSOR_D);
    }
    if (id >= ID_SETPOINT && id < ID_SETPOINT + CTRL_N) {
        return CTRL_N + CTRL_M + (unsigned)(id - ID_SETPOINT);
    }
    return PROTOCOL_RX_FRAMES;
}

/* the value of slot k in a completed sample */
static int32_t slot_value(const sensor_sample *s, const setpoint *p, unsigned k)
{
    if (k < CTRL_N) {
        return s->q[k];
    }
    if (k < CTRL_N + CTRL_M) {
        return s->delta[k - CTRL_N];
    }
    return p->p[k - CTRL_N - CTRL_M];
}

static void check_fault(const protocol_rx *rx)
{
    FUZZ_CHECK(rx->fault <= PROTOCOL_FAULT_SAFE_STATE);
    switch (rx->fault) {
    case PROTOCOL_FAULT_WAITING:
        FUZZ_CHECK(rx->missing_periods == 0u);
        break;
    case PROTOCOL_FAULT_OK:
        FUZZ_CHECK(rx->have_last == 1u);
        FUZZ_CHECK(rx->missing_periods == 0u);
        break;
    case PROTOCOL_FAULT_DEGRADED:
        FUZZ_CHECK(rx->have_last == 1u);
        FUZZ_CHECK(rx->missing_periods >= 1u);
        FUZZ_CHECK(rx->missing_periods < PROTOCOL_SAFE_AFTER_MISSING);
        break;
    default:  /* missing periods, or a lost sequence (then have_last until the next step) */
        FUZZ_CHECK(rx->resyncs != 0u ||
                   (rx->have_last == 1u && rx->missing_periods >= PROTOCOL_SAFE_AFTER_MISSING));
        break;
    }
    /* the lockout rule: fewer than one step's worth of agreeing rejected frames pending */
    FUZZ_CHECK(rx->candidate_count < PROTOCOL_RX_FRAMES);
}

static void check_sealed(const can_frame *f, uint32_t id, uint16_t data_id, unsigned index,
                         uint16_t step, uint8_t alive)
{
    FUZZ_CHECK(f->id == id);
    FUZZ_CHECK(f->dlc == PROTOCOL_DLC);
    FUZZ_CHECK(f->data[PROTOCOL_OFF_CRC] == e2e_crc8(data_id, &f->data[1], PROTOCOL_DLC - 1u));
    FUZZ_CHECK(f->data[PROTOCOL_OFF_COUNTER] == (uint8_t)((alive & 0x0Fu) | (index << 4)));
    FUZZ_CHECK(fuzz_u16(&f->data[PROTOCOL_OFF_STEP]) == step);
}

/* what the firmware does with a completed step: control, torque frames, one status page */
static void answer(const protocol_rx *rx, const sensor_sample *s, const setpoint *p,
                   fuzz_ctrl_seen *seen, unsigned steps)
{
    torque_cmd cmd;
    can_frame frames[CTRL_N];
    can_frame status;
    protocol_status st;
    uint32_t total;
    int32_t resets;
    uint8_t page = (uint8_t)(steps % PROTOCOL_STATUS_PAGES);
    uint8_t alive = (uint8_t)(steps & 0x0Fu);
    unsigned i;

    if (rx->fault == PROTOCOL_FAULT_SAFE_STATE) {
        memset(&cmd, 0, sizeof cmd);
    } else {
        ctrl_step(s, p, rx->last_step, &cmd);
        fuzz_check_ctrl(seen);
    }
    fuzz_check_torque(&cmd);
    memset(frames, 0xA5, sizeof frames);
    protocol_pack_torque(&cmd, rx->last_step, alive, frames);
    for (i = 0; i < CTRL_N; ++i) {
        check_sealed(&frames[i], 0x100u + i, (uint16_t)(PROTOCOL_CONFIG_TAG << 11 | (0x100u + i)),
                     i, rx->last_step, alive);
        FUZZ_CHECK(fuzz_i32(fuzz_u32(&frames[i].data[PROTOCOL_OFF_VALUE])) == cmd.tau[i]);
    }
    total = ctrl_saturation_total();
    resets = ctrl_rlse_resets();
    protocol_status_collect(rx, page, (uint16_t)(total > 0xFFFFu ? 0xFFFFu : total),
                            (uint16_t)(resets > 0xFFFF ? 0xFFFF : resets), &st);
    FUZZ_CHECK(st.fault == rx->fault && st.steps_dropped == rx->steps_dropped);
    memset(&status, 0xA5, sizeof status);
    protocol_pack_status(&st, page, rx->last_step, alive, &status);
    check_sealed(&status, 0x130u, 0x130u, page, rx->last_step, alive);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    protocol_rx rx;
    fuzz_ctrl_seen seen;
    unsigned steps = 0u;
    size_t at;
    int safe = 0;

    ctrl_init();
    fuzz_ctrl_seen_init(&seen);
    protocol_rx_init(&rx);
    if (size >= RECORD && (data[0] & CTL_GATE) != 0u) {
        rx.require_hello = 1u;
    }
    for (at = 0; at + RECORD <= size; at += RECORD) {
        const uint8_t *rec = &data[at];
        uint8_t ctl = rec[0];
        can_frame f;
        sensor_sample s, s0;
        setpoint p, p0;
        protocol_rx before;
        unsigned i, moved = 0u, slot;
        int r, saturated = 0;

        f.id = fuzz_u32(&rec[1]);
        if ((ctl & CTL_BLOCK) != 0u) {
            f.id = 0x100u + (f.id & 0x3Fu);
        }
        f.dlc = rec[5];
        memcpy(f.data, &rec[6], 8u);
        if ((ctl & CTL_SEAL) != 0u) {
            uint16_t data_id = (f.id == CAN_ID_STATUS || f.id == CAN_ID_HELLO ||
                                f.id == CAN_ID_DUMP) ? (uint16_t)f.id
                                              : (uint16_t)(PROTOCOL_CONFIG_TAG << 11 |
                                                           (f.id & 0x7FFu));
            f.data[PROTOCOL_OFF_CRC] = e2e_crc8(data_id, &f.data[1], 7u);
        }
        if ((ctl & CTL_INIT) != 0u) {
            ctrl_init();
            fuzz_ctrl_seen_init(&seen);
        }
        memset(&s, 0x5A, sizeof s);
        memset(&p, 0x5A, sizeof p);
        s0 = s;
        p0 = p;
        before = rx;

        r = protocol_feed(&rx, &f, &s, &p);

        FUZZ_CHECK(r == 0 || r == 1);
        for (i = 0; i < PROTOCOL_REJECT_REASONS; ++i) {
            FUZZ_CHECK(rx.rejected[i] >= before.rejected[i]);
            FUZZ_CHECK(rx.rejected[i] <= before.rejected[i] + 1u);
            moved += rx.rejected[i] - before.rejected[i];
            saturated |= before.rejected[i] == 0xFFFFu;  /* a rejection may then go uncounted */
        }
        FUZZ_CHECK(moved <= 1u);
        FUZZ_CHECK(rx.steps_dropped >= before.steps_dropped);
        FUZZ_CHECK(rx.steps_dropped <= before.steps_dropped + 1u);
        FUZZ_CHECK(rx.resyncs >= before.resyncs && rx.resyncs <= before.resyncs + 1u);
        /* the gate: nothing completes before a HELLO with our digest; a HELLO decides it */
        FUZZ_CHECK(!(before.require_hello != 0u && before.paired == 0u && r == 1));
        FUZZ_CHECK(rx.hellos >= before.hellos && rx.hellos <= before.hellos + 1u);
        if (rx.hellos != before.hellos) {
            FUZZ_CHECK(r == 0 && moved == 0u && rx.hello_reply == 1u);
            FUZZ_CHECK(rx.paired == (fuzz_u32(&f.data[PROTOCOL_OFF_VALUE]) ==
                                     PROTOCOL_CONFIG_DIGEST));
        } else if (before.hellos != 0xFFFFu) {
            FUZZ_CHECK(rx.paired == before.paired);
        }
        if (rx.resyncs != before.resyncs) {  /* a lost sequence: followed, in SAFE_STATE */
            FUZZ_CHECK(r == 0 && moved == 0u && rx.have_last == 0u);
            FUZZ_CHECK(rx.fault == (before.fault == PROTOCOL_FAULT_WAITING
                                        ? PROTOCOL_FAULT_WAITING : PROTOCOL_FAULT_SAFE_STATE));
        } else {
            FUZZ_CHECK(rx.fault == before.fault);
        }
        FUZZ_CHECK(rx.missing_periods == before.missing_periods);
        slot = slot_of(f.id);
        if (moved == 1u) {          /* rejected: nothing of the assembly changed */
            FUZZ_CHECK(r == 0);
            FUZZ_CHECK(rx.arrived == before.arrived && rx.step == before.step);
            FUZZ_CHECK(rx.have_last == before.have_last && rx.last_step == before.last_step);
            FUZZ_CHECK(rx.steps_dropped == before.steps_dropped);
            FUZZ_CHECK(memcmp(rx.value, before.value, sizeof rx.value) == 0);
            if (before.require_hello != 0u && f.id == CAN_ID_HELLO) {
                /* a bad HELLO: its own length, CRC and index checks, never UNKNOWN_ID */
                FUZZ_CHECK(rx.rejected[PROTOCOL_REJ_UNKNOWN_ID] ==
                           before.rejected[PROTOCOL_REJ_UNKNOWN_ID]);
            } else if (slot >= PROTOCOL_RX_FRAMES) {  /* the first check: the identifier */
                FUZZ_CHECK(rx.rejected[PROTOCOL_REJ_UNKNOWN_ID] ==
                           before.rejected[PROTOCOL_REJ_UNKNOWN_ID] + 1u);
            } else if (f.dlc != PROTOCOL_DLC) {  /* then the length */
                FUZZ_CHECK(rx.rejected[PROTOCOL_REJ_BAD_DLC] ==
                           before.rejected[PROTOCOL_REJ_BAD_DLC] + 1u);
            }
        } else if (!saturated && !(rx.require_hello != 0u && f.id == CAN_ID_HELLO)) {
            /* accepted: an input frame, stored in its slot */
            uint16_t step = fuzz_u16(&f.data[PROTOCOL_OFF_STEP]);
            int32_t value = fuzz_i32(fuzz_u32(&f.data[PROTOCOL_OFF_VALUE]));
            FUZZ_CHECK(slot < PROTOCOL_RX_FRAMES);
            FUZZ_CHECK(f.dlc == PROTOCOL_DLC);
            FUZZ_CHECK((unsigned)(f.data[PROTOCOL_OFF_COUNTER] >> 4) ==
                       (slot < CTRL_N ? slot : slot < CTRL_N + CTRL_M ? slot - CTRL_N
                                                                     : slot - CTRL_N - CTRL_M));
            FUZZ_CHECK(rx.value[slot] == value);
            FUZZ_CHECK((rx.alive_synced >> slot & 1u) == 1u);
            FUZZ_CHECK(rx.last_alive[slot] == (f.data[PROTOCOL_OFF_COUNTER] & 0x0Fu));
            if (before.have_last != 0u && rx.have_last != 0u) {  /* inside the window */
                uint16_t ahead = (uint16_t)((unsigned)step - (unsigned)before.last_step);
                FUZZ_CHECK(ahead >= 1u && ahead <= PROTOCOL_STEP_WINDOW);
            }
            if (r == 1) {
                FUZZ_CHECK(rx.arrived == 0u && rx.have_last == 1u && rx.completed == 1u);
                FUZZ_CHECK(rx.last_step == step && rx.candidate_count == 0u);
                FUZZ_CHECK(rx.steps_dropped == before.steps_dropped);
                FUZZ_CHECK(slot_value(&s, &p, slot) == value);
            } else {
                FUZZ_CHECK((rx.arrived >> slot & 1u) == 1u && rx.step == step);
                FUZZ_CHECK(rx.arrived != PROTOCOL_RX_ALL);
            }
        }
        if (r == 0) {
            FUZZ_CHECK(memcmp(&s, &s0, sizeof s) == 0 && memcmp(&p, &p0, sizeof p) == 0);
        } else {
            answer(&rx, &s, &p, &seen, steps);
            ++steps;
        }
        check_fault(&rx);
        if ((ctl & CTL_TICK) != 0u) {
            uint8_t fault = protocol_tick(&rx);
            FUZZ_CHECK(fault == rx.fault && rx.completed == 0u);
            if (r == 1 && !safe) {
                FUZZ_CHECK(fault == PROTOCOL_FAULT_OK);
            }
            check_fault(&rx);
        }
        if (safe) {
            FUZZ_CHECK(rx.fault == PROTOCOL_FAULT_SAFE_STATE);  /* latched */
        }
        safe = rx.fault == PROTOCOL_FAULT_SAFE_STATE;
    }
    return 0;
}
