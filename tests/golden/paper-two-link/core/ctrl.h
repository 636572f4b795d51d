/* ctrl.h: the adaptive self-tuning composite controller (4.1)-(4.8) of paper-two-link.
 *
 * One call of ctrl_step per sampling period T: the sensor sample at t_i and the setpoint
 * p^d(t_{i+1}) in, the torque held over [t_i, t_{i+1}) out. All state is one static struct
 * inside ctrl.c; ctrl_init() sets it to the generated initial state.
 */
#ifndef CTRL_H
#define CTRL_H

#include <stddef.h>
#include <stdint.h>

#include "ctrl_config.h"

typedef struct {
    int32_t q[CTRL_N];       /* joint encoder angles, binary angle (2^32 per turn) */
    int32_t delta[CTRL_M];   /* fictitious-joint deflections (strain gauges), binary angle */
} sensor_sample;

typedef struct {
    int32_t p[CTRL_N];       /* desired end-point p^d(t_{i+1}), F_ENDPOINT */
} setpoint;

typedef struct {
    int32_t tau[CTRL_N];     /* actuator torque, F_TORQUE */
} torque_cmd;

/* Set the controller to its initial state (Theta_0, P0, the arm at rest at the path start,
 * expecting step 0; a first step with another index resumes from its measurement). */
void ctrl_init(void);

/* One control step (see reference/fixed/program.py, which this mirrors to the bit). step: the
 * step index of the inputs (the frames' 16-bit step field). An index that is not the last + 1
 * is a gap: the lost samples are interpolated, the held torque is the torque history and the
 * RLSE waits for three consecutive samples (gap guard). */
void ctrl_step(const sensor_sample *in, const setpoint *sp, uint16_t step, torque_cmd *out);

/* Resume after a safe state: the next ctrl_step seeds the histories from its measurement and
 * setpoint (not the path start); the estimate, covariance, gains and counters are kept. */
void ctrl_resume(void);

/* Every state word in the order of intermediate.json "state_layout"; returns the count. */
size_t ctrl_state_words(int32_t *out, size_t capacity);

/* Every constant of ctrl_config.h and ctrl_constants.h as int32 words, in the order of
 * codegen/constant_words.py; returns the count (CTRL_CONSTANT_WORDS). */
#define CTRL_CONSTANT_WORDS 147
size_t ctrl_constant_words(int32_t *out, size_t capacity);

/* Saturation counters [signal][kind] flattened; returns the count (CTRL_SIGNALS * SAT_KINDS). */
size_t ctrl_saturation_counts(uint32_t *out, size_t capacity);

/* Event counters for the status frame. */
uint32_t ctrl_saturation_total(void);
int32_t ctrl_rlse_resets(void);

#endif /* CTRL_H */
