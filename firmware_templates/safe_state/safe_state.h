/* safe_state.h: the firmware's safe-state policy, one unit for every HAL main loop (host,
 * i386, Cortex-M4); mirrored to the bit by hil.session.FirmwareModel. Integers only.
 *
 *   entering SAFE_STATE  (missing periods or a lost sequence: protocol_rx; a frozen joint
 *                        encoder: this unit) holds the last torque sent (for a frozen encoder
 *                        the last one sent before its word froze) and ramps it to zero over
 *                        SAFE_RAMP_PERIODS periods, one step of the ramp per period; while a
 *                        joint word stays frozen the ramp waits (the torque is held).
 *   recovery window      the controller on the fresh measurements: after an outage of at
 *                        most SAFE_BRIDGE_PERIODS lost periods it goes on through its gap
 *                        guard with full authority (a = N); after a longer one or a frozen
 *                        word (and a gap of more than SAFE_BRIDGE_PERIODS inside the window)
 *                        ctrl_resume seeds it and its torque u is blended into the ramp e:
 *                        e + (u - e) a / N, the authority a = 0 at the seed and one more each
 *                        step, at most N = recover_after; the blend is fed back as the
 *                        controller's torque history (ctrl_applied_torque); N healthy steps
 *                        in a row end it.
 *   frozen-signal check  a joint encoder word bit-identical for SAFE_FROZEN_PERIODS
 *                        consecutive periods while the setpoint moves, or for longer than
 *                        its last measured rate allows (|last change| x repeat / gap above
 *                        SAFE_FROZEN_MOTION_WORDS), is a sensor fault: SAFE_STATE (reason
 *                        SAFE_REASON_FROZEN_SIGNAL, STATUS page SAFETY); while a word stays
 *                        frozen (the first at joint j) the joints before j get the
 *                        controller's torque on the last trusted setpoint (a stop there), j
 *                        and the joints after it the held torque.
 */
#ifndef SAFE_STATE_H
#define SAFE_STATE_H

#include <stdint.h>

#include "can_protocol.h"
#include "ctrl.h"
#include "safe_state_config.h"

/* the controller's step as the HAL runs it: ctrl_step and whatever the HAL does around it
 * (context: the HAL's own pointer, handed back) */
typedef void (*safe_state_controller)(void *context, const sensor_sample *in,
                                      const setpoint *sp, uint16_t step, torque_cmd *out);

typedef struct {
    safe_state_controller controller;  /* every controller step goes through it */
    void *context;
    uint32_t recover_after;          /* N: healthy steps that end SAFE_STATE, 0 = latched */
    int32_t last_torque[CTRL_N];     /* the last torque sent, F_TORQUE (as torque_cmd) */
    int32_t trusted_torque[CTRL_N];  /* the last one sent while no joint word repeated */
    int32_t hold[CTRL_N];            /* the ramp's start, F_TORQUE */
    uint32_t ramp_left;              /* periods left of the ramp, 0..SAFE_RAMP_PERIODS */
    uint32_t missed;                 /* missing periods in SAFE_STATE since its last step */
    uint32_t healthy_run;            /* consecutive healthy steps in SAFE_STATE */
    uint32_t authority;              /* the controller's share of the window, 0..N */
    uint8_t seed_due;                /* ctrl_resume due before the next step in SAFE_STATE */
    uint8_t fault_seen;              /* fault state after the last tick */
    uint8_t frozen;                  /* a joint word frozen for SAFE_FROZEN_PERIODS */
    uint8_t have_inputs;             /* last_q and last_setpoint hold a step */
    uint8_t frozen_joint;            /* the first (most proximal) frozen joint */
    int32_t last_q[CTRL_N];          /* the last completed step's joint words, binary angle */
    int32_t last_setpoint[CTRL_N];   /* ... and setpoint, F_ENDPOINT */
    int32_t trusted_setpoint[CTRL_N];  /* the setpoint of the step trusted_torque answered */
    uint16_t frozen_run[CTRL_N];     /* moving periods each joint word has been bit-identical */
    uint16_t repeat_run[CTRL_N];     /* periods (moving or not) it has been bit-identical */
    int32_t last_change[CTRL_N];     /* its last change, binary-angle words */
    uint16_t change_gap[CTRL_N];     /* periods between its last two changes */
    uint8_t changes[CTRL_N];         /* changes seen, at most 2 */
    uint32_t changed_bits[CTRL_N];   /* every bit that has changed in it (its lowest: the count) */
    uint32_t entries;                /* SAFE_STATE entries (STOPPED safe_entries) */
    uint32_t recoveries;
} safe_state;

/* start-up: nothing sent yet (zero torque), fault the receiver's; controller(context, ...)
 * runs each controller step */
void safe_state_init(safe_state *s, uint32_t recover_after, uint8_t fault,
                     safe_state_controller controller, void *context);

/* after protocol_rx_init, before any frame: the safe state's macros (safe_state_config.h)
 * folded into the CONSTANTS digest, rx->constants_digest = CRC-32 of {that digest,
 * SAFE_CONSTANT_WORDS} (codegen.safe_state.fold_digest), so that a plant built with another
 * safe state refuses this firmware */
void safe_state_digest(protocol_rx *rx);

/* one control period: protocol_tick, and entering SAFE_STATE or one step of its ramp;
 * completed: a step completed in the period. Returns the fault state. */
uint8_t safe_state_tick(safe_state *s, protocol_rx *rx, int completed);

/* lockstep: the step indices skipped before the step that just completed (gap, at most 255
 * counted) are missing periods, ticked before that step is answered (protocol_tick sees no
 * completion) */
void safe_state_skipped(safe_state *s, protocol_rx *rx, uint32_t gap);

/* the answer to a completed step (had_last: a step completed before it; advance: its index
 * less that one's): ctrl_step, or in SAFE_STATE the ramp and blend. Returns 1 when the step
 * ends SAFE_STATE (call safe_state_recover once its frames are sent). */
int safe_state_answer(safe_state *s, protocol_rx *rx, const sensor_sample *in,
                      const setpoint *sp, int had_last, uint32_t advance, torque_cmd *out);

/* SAFE_STATE ends: fault OK; the controller goes on as it is */
void safe_state_recover(safe_state *s, protocol_rx *rx);

#endif /* SAFE_STATE_H */
