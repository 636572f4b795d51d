/* safe_state.c: the safe-state policy of safe_state.h (README "Faults and the safe state").
 * Torques are F_TORQUE words (torque_cmd); the ramp and blend are int64 products with C
 * truncation toward zero; hil.session.FirmwareModel is its Python mirror. */
#include "safe_state.h"

#include <stddef.h>

void safe_state_init(safe_state *s, uint32_t recover_after, uint8_t fault,
                     safe_state_controller controller, void *context)
{
    size_t i;
    s->controller = controller;
    s->context = context;
    s->recover_after = recover_after;
    for (i = 0u; i < CTRL_N; ++i) {
        s->last_torque[i] = 0;
        s->trusted_torque[i] = 0;
        s->hold[i] = 0;
        s->last_q[i] = 0;
        s->last_setpoint[i] = 0;
        s->trusted_setpoint[i] = 0;
        s->frozen_run[i] = 0u;
        s->repeat_run[i] = 0u;
        s->last_change[i] = 0;
        s->change_gap[i] = 0u;
        s->changes[i] = 0u;
        s->changed_bits[i] = 0u;
    }
    s->frozen_joint = 0u;
    s->ramp_left = 0u;
    s->missed = 0u;
    s->healthy_run = 0u;
    s->authority = 0u;
    s->seed_due = 0u;
    s->fault_seen = fault;
    s->frozen = 0u;
    s->have_inputs = 0u;
    s->entries = 0u;
    s->recoveries = 0u;
}

void safe_state_digest(protocol_rx *rx)
{
    int32_t words[] = { 0, SAFE_CONSTANT_WORDS };
    words[0] = (int32_t)rx->constants_digest;
    rx->constants_digest = protocol_crc32(words, sizeof words / sizeof words[0]);
}

/* the receiver has just gone to SAFE_STATE: hold the last torque sent (a frozen encoder: the
 * last one sent before its word froze), start the ramp and the recovery window */
static void enter(safe_state *s, protocol_rx *rx, uint8_t reason)
{
    const int32_t *hold = reason == SAFE_REASON_FROZEN_SIGNAL ? s->trusted_torque
                                                               : s->last_torque;
    size_t i;
    rx->safe_reason = reason;
    s->entries++;
    s->healthy_run = 0u;
    for (i = 0u; i < CTRL_N; ++i) {
        s->hold[i] = hold[i];
    }
    s->ramp_left = SAFE_RAMP_PERIODS;
    s->missed = 0u;
    s->seed_due = 1u;
    s->authority = 0u;
    s->fault_seen = PROTOCOL_FAULT_SAFE_STATE;
}

/* the receiver's own reasons: missing periods, else a lost sequence */
static uint8_t receiver_reason(const protocol_rx *rx)
{
    return rx->missing_periods >= PROTOCOL_SAFE_AFTER_MISSING ? (uint8_t)SAFE_REASON_MISSING
                                                               : (uint8_t)SAFE_REASON_LOST_SEQUENCE;
}

uint8_t safe_state_tick(safe_state *s, protocol_rx *rx, int completed)
{
    uint8_t fault = protocol_tick(rx);
    if (fault == PROTOCOL_FAULT_SAFE_STATE) {
        if (s->fault_seen != PROTOCOL_FAULT_SAFE_STATE) {
            enter(s, rx, receiver_reason(rx));
        } else if (s->ramp_left > 0u && !s->frozen) {
            s->ramp_left--;    /* a frozen word holds the torque: the ramp waits for it */
        }
        if (!completed) {
            s->healthy_run = 0u;
            if (s->missed < 255u) {
                s->missed++;
            }
        }
    }
    s->fault_seen = fault;
    return fault;
}

void safe_state_skipped(safe_state *s, protocol_rx *rx, uint32_t gap)
{
    uint32_t i;
    uint8_t completed = rx->completed;
    rx->completed = 0u;
    for (i = 0u; i < gap && i < 255u; ++i) {
        (void)safe_state_tick(s, rx, 0);
    }
    rx->completed = completed;
}

/* one joint word's runs since it last changed: in moving periods (a still setpoint neither
 * counts nor ends it) and in all periods; a changed word ends both and notes the change (the
 * uint32 difference read as int32: binary angles wrap) and the periods since the one before */
static void joint_runs(safe_state *s, size_t i, int32_t word, int moving)
{
    if (!s->have_inputs) {
        s->frozen_run[i] = 0u;
        s->repeat_run[i] = 0u;
    } else if (word != s->last_q[i]) {
        uint32_t change = (uint32_t)word - (uint32_t)s->last_q[i];
        s->last_change[i] = change >= 0x80000000u ? -(int32_t)(~change) - 1 : (int32_t)change;
        s->change_gap[i] = s->repeat_run[i] < 0xFFFFu ? (uint16_t)(s->repeat_run[i] + 1u)
                                                      : (uint16_t)0xFFFFu;
        if (s->changes[i] < 2u) {
            s->changes[i]++;
        }
        s->changed_bits[i] |= (uint32_t)word ^ (uint32_t)s->last_q[i];
        s->frozen_run[i] = 0u;
        s->repeat_run[i] = 0u;
    } else {
        if (moving && s->frozen_run[i] < 0xFFFFu) {
            s->frozen_run[i]++;
        }
        if (s->repeat_run[i] < 0xFFFFu) {
            s->repeat_run[i]++;
        }
    }
}

/* a joint word frozen: SAFE_FROZEN_PERIODS moving periods, or (once it has changed twice)
 * more moving periods than its last measured rate allows: |last change| x moving run above
 * limit x gap, the limit SAFE_FROZEN_MOTION_WORDS, or SAFE_FROZEN_PERIODS counts of the
 * encoder if more (its count: the lowest bit that has ever changed in its word, so a 12-bit
 * encoder's 2^20-word count makes the limit 2^25: a count held 32 times its last interval);
 * int64: |change| <= 2^31, run and gap < 2^16, limit <= 2^36 */
static int joint_frozen(const safe_state *s, size_t i)
{
    int64_t change = s->last_change[i];
    uint32_t bits = s->changed_bits[i];
    int64_t limit = (int64_t)(bits & (~bits + 1u)) * (int64_t)SAFE_FROZEN_PERIODS;
    if (s->frozen_run[i] >= SAFE_FROZEN_PERIODS) {
        return 1;
    }
    if (change < 0) {
        change = -change;
    }
    if (limit < (int64_t)SAFE_FROZEN_MOTION_WORDS) {
        limit = (int64_t)SAFE_FROZEN_MOTION_WORDS;
    }
    return s->changes[i] >= 2u && s->frozen_run[i] > 0u &&
           change * (int64_t)s->frozen_run[i] > limit * (int64_t)s->change_gap[i];
}

/* each joint word's runs (joint_runs, compared with the last completed step's word, across a
 * gap too); returns 1 when a joint has just become frozen (joint_frozen; the first one in
 * rx->frozen_signal, counted in rx->sensor_faults). A frozen joint stays frozen until its word
 * changes; then the ramp starts again from the torque last sent. */
static int frozen_check(safe_state *s, protocol_rx *rx, const sensor_sample *in,
                        const setpoint *sp)
{
    int moving = 0;
    int frozen = 0;
    uint8_t first = 0u;
    size_t i;
    for (i = 0u; i < CTRL_N; ++i) {
        if (s->have_inputs && sp->p[i] != s->last_setpoint[i]) {
            moving = 1;
        }
    }
    for (i = 0u; i < CTRL_N; ++i) {
        joint_runs(s, i, in->q[i], moving);
        s->last_q[i] = in->q[i];
        s->last_setpoint[i] = sp->p[i];
    }
    for (i = 0u; i < CTRL_N; ++i) {
        if (joint_frozen(s, i) && !frozen) {
            frozen = 1;
            first = (uint8_t)i;
        }
    }
    s->have_inputs = 1u;
    if (s->frozen && !frozen) {
        for (i = 0u; i < CTRL_N; ++i) {
            s->hold[i] = s->last_torque[i];
        }
        s->ramp_left = SAFE_RAMP_PERIODS;
    }
    if (frozen) {
        s->frozen_joint = first;
    }
    if (frozen && !s->frozen) {
        s->frozen = 1u;
        rx->frozen_signal = first;
        if (rx->sensor_faults < 0xFFFFu) {
            rx->sensor_faults++;
        }
        return 1;
    }
    s->frozen = (uint8_t)frozen;
    return 0;
}

/* the ramp e = hold * left / SAFE_RAMP_PERIODS and, with the controller's torque u of the
 * window (or NULL), e + (u - e) * authority / recover_after; int64 products (|u - e| < 2^32,
 * authority <= 65535), quotients truncated toward zero; the result lies between e and u */
static void torque(const safe_state *s, const torque_cmd *computed, torque_cmd *out)
{
    size_t i;
    for (i = 0u; i < CTRL_N; ++i) {
        int64_t e = (int64_t)s->hold[i] * (int64_t)s->ramp_left / (int64_t)SAFE_RAMP_PERIODS;
        if (computed != NULL && s->recover_after > 0u) {
            e += ((int64_t)computed->tau[i] - e) * (int64_t)s->authority /
                 (int64_t)s->recover_after;
        }
        out->tau[i] = (int32_t)e;
    }
}

/* a joint word frozen, the first at joint j = frozen_joint > 0: the joints before j (their
 * links' absolute angles still measured) get the controller's torque on the setpoint of the
 * last trusted step (a stop there), j and the joints after it (whose absolute angle nothing
 * measures) the held torque; what is sent is the controller's torque history */
static void stop(safe_state *s, const protocol_rx *rx, const sensor_sample *in, torque_cmd *out)
{
    setpoint stop_at;
    torque_cmd computed;
    size_t i;
    for (i = 0u; i < CTRL_N; ++i) {
        stop_at.p[i] = s->trusted_setpoint[i];
    }
    s->controller(s->context, in, &stop_at, rx->last_step, &computed);
    torque(s, NULL, out);
    for (i = 0u; i < (size_t)s->frozen_joint; ++i) {
        out->tau[i] = computed.tau[i];
    }
    ctrl_applied_torque(out);
}

/* a step in SAFE_STATE: the healthy count; the controller seeded (the window's first step
 * after more than SAFE_BRIDGE_PERIODS lost periods, such a gap inside the window, or a word
 * that was frozen), or on through the gap guard (the window's first step after a shorter
 * outage: full authority at once; later steps: one more step of authority); its torque blended into the ramp and fed
 * back as its torque history. Returns whether the step ends SAFE_STATE. */
static int safe_step(safe_state *s, const protocol_rx *rx, const sensor_sample *in,
                     const setpoint *sp, int had_last, uint32_t advance, torque_cmd *out)
{
    uint32_t lost = advance > s->missed + 1u ? advance - 1u : s->missed;
    int healthy = had_last && advance == 1u && s->missed == 0u && !s->frozen;
    torque_cmd computed;
    s->healthy_run = healthy ? s->healthy_run + 1u : 0u;
    if (!had_last || lost > SAFE_BRIDGE_PERIODS || s->frozen) {
        s->seed_due = 1u;         /* a long outage, or a frozen word: seeded once it moves */
    } else if (s->seed_due && rx->safe_reason != SAFE_REASON_FROZEN_SIGNAL) {
        s->seed_due = 0u;         /* the window's first step after a short outage: bridged */
        s->authority = s->recover_after;   /* by the gap guard, full authority at once */
    }
    s->missed = 0u;
    if (s->recover_after > 0u && s->frozen && s->frozen_joint > 0u) {
        stop(s, rx, in, out);
        return 0;
    }
    if (s->recover_after == 0u || s->frozen) {
        torque(s, NULL, out);              /* latched: the ramp; a frozen word: the hold */
        return 0;
    }
    if (s->seed_due) {
        s->seed_due = 0u;
        s->authority = 0u;
        ctrl_resume();   /* this step seeds the histories from its measurement */
    } else if (s->authority < s->recover_after) {
        s->authority++;
    }
    s->controller(s->context, in, sp, rx->last_step, &computed);
    torque(s, &computed, out);
    ctrl_applied_torque(out);   /* the blend is what the drives hold: the torque history */
    return s->healthy_run >= s->recover_after;
}

int safe_state_answer(safe_state *s, protocol_rx *rx, const sensor_sample *in,
                      const setpoint *sp, int had_last, uint32_t advance, torque_cmd *out)
{
    int recover = 0;
    int any_run = 0;
    size_t i;
    if (rx->fault == PROTOCOL_FAULT_SAFE_STATE && s->fault_seen != PROTOCOL_FAULT_SAFE_STATE) {
        enter(s, rx, receiver_reason(rx));   /* a lost sequence: protocol_feed went there */
    }
    if (frozen_check(s, rx, in, sp) &&
        rx->fault != PROTOCOL_FAULT_SAFE_STATE) {
        rx->fault = PROTOCOL_FAULT_SAFE_STATE;
        enter(s, rx, SAFE_REASON_FROZEN_SIGNAL);
    }
    if (rx->fault == PROTOCOL_FAULT_SAFE_STATE) {
        recover = safe_step(s, rx, in, sp, had_last, advance, out);
    } else {
        s->controller(s->context, in, sp, rx->last_step, out);
    }
    for (i = 0u; i < CTRL_N; ++i) {
        s->last_torque[i] = out->tau[i];
        if (s->repeat_run[i] != 0u) {
            any_run = 1;
        }
    }
    if (!any_run) {
        for (i = 0u; i < CTRL_N; ++i) {
            s->trusted_torque[i] = out->tau[i];
            s->trusted_setpoint[i] = sp->p[i];
        }
    }
    return recover;
}

void safe_state_recover(safe_state *s, protocol_rx *rx)
{
    rx->fault = PROTOCOL_FAULT_OK;
    rx->missing_periods = 0u;
    s->fault_seen = PROTOCOL_FAULT_OK;
    s->healthy_run = 0u;
    s->recoveries++;
}
