/* core_access.c: the generated core's ctrl.c with the calls a campaign makes in one process.
 *
 * Compiled with the generated folder's core/ on the include path, into one shared library
 * (hil/firmware_core/__init__.py): ctrl.c is included here whole, so that its static state is
 * this library's and the estimator's per-signal saturation counters (inside that state; the
 * public ctrl_saturation_counts has only the law's) can be read. Nothing of the firmware's
 * arithmetic is changed or added.
 */
#include "ctrl.c"

/* One ctrl_step: words = q[CTRL_N], delta[CTRL_M], p[CTRL_N] (binary angles as int32, the
 * setpoint in F_ENDPOINT); tau = the torque words (F_TORQUE). */
void core_step(const int32_t *words, uint16_t step, int32_t *tau)
{
    sensor_sample sample;
    setpoint sp;
    torque_cmd cmd;
    size_t i;
    for (i = 0; i < CTRL_N; ++i) {
        sample.q[i] = words[i];
        sp.p[i] = words[CTRL_N + CTRL_M + i];
    }
    for (i = 0; i < CTRL_M; ++i) {
        sample.delta[i] = words[CTRL_N + i];
    }
    ctrl_step(&sample, &sp, step, &cmd);
    for (i = 0; i < CTRL_N; ++i) {
        tau[i] = cmd.tau[i];
    }
}

/* The law's counters [signal][kind] (as ctrl_saturation_counts) followed by the estimator's
 * [est signal][kind] (none without an estimator); returns the count written or needed. */
size_t core_saturation_counts(uint32_t *out, size_t capacity)
{
    size_t at = ctrl_saturation_counts(out, capacity);
#ifdef EST_ESTIMATOR_H
    size_t i;
    size_t k;
    for (i = 0; i < EST_SIGNALS; ++i) {
        for (k = 0; k < SAT_KINDS; ++k) {
            if (at < capacity) {
                out[at] = state.est.sat[i][k];
            }
            ++at;
        }
    }
#endif
    return at;
}
