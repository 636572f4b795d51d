/* safe_state_driver.c: the generated core, protocol and safe_state units on a recorded frame
 * sequence, in the lockstep order of the HAL main loops (tests/test_safe_state.py builds it
 * with the project's warning flags and -fsanitize=undefined,address and compares every line
 * with hil.session.FirmwareModel).
 *
 *   safe_state_driver RECOVER_AFTER < frames
 *   frames: one per line, "ID B0 B1 B2 B3 B4 B5 B6 B7" in hex
 *   out:    one line per completed step: "step tau0 .. tauN-1 fault missing_periods
 *           safe_reason frozen_signal sensor_faults entries recoveries"
 */
#include <stdio.h>
#include <stdlib.h>

#include "can_protocol.h"
#include "ctrl.h"
#include "safe_state.h"

static void controller_step(void *context, const sensor_sample *in, const setpoint *sp,
                            uint16_t step, torque_cmd *out)
{
    (void)context;
    ctrl_step(in, sp, step, out);
}

int main(int argc, char **argv)
{
    protocol_rx rx;
    safe_state safe;
    can_frame frame;
    unsigned id;
    unsigned bytes[8];
    long recover_after = argc > 1 ? strtol(argv[1], NULL, 10) : 5L;
    ctrl_init();
    protocol_rx_init(&rx);
    rx.require_hello = 1u;
    safe_state_init(&safe, (uint32_t)recover_after, rx.fault, controller_step, NULL);
    while (scanf("%x %x %x %x %x %x %x %x %x", &id, &bytes[0], &bytes[1], &bytes[2], &bytes[3],
                 &bytes[4], &bytes[5], &bytes[6], &bytes[7]) == 9) {
        sensor_sample sample;
        setpoint sp;
        torque_cmd cmd;
        uint8_t had_last = rx.have_last;
        uint16_t previous = rx.last_step;
        uint16_t advance;
        int recover;
        size_t i;
        frame.id = id;
        frame.dlc = 8u;
        for (i = 0u; i < 8u; ++i) {
            frame.data[i] = (uint8_t)bytes[i];
        }
        if (protocol_feed(&rx, &frame, &sample, &sp) == 0) {
            rx.hello_reply = 0u;
            continue;
        }
        advance = (uint16_t)((unsigned)rx.last_step - (unsigned)previous);
        if (had_last != 0u && advance > 1u) {
            safe_state_skipped(&safe, &rx, (uint32_t)advance - 1u);
        }
        recover = safe_state_answer(&safe, &rx, &sample, &sp, had_last != 0u, advance, &cmd);
        printf("%u", (unsigned)rx.last_step);
        for (i = 0u; i < CTRL_N; ++i) {
            printf(" %ld", (long)cmd.tau[i]);
        }
        if (recover) {
            safe_state_recover(&safe, &rx);
        }
        (void)safe_state_tick(&safe, &rx, 1);
        printf(" %u %u %u %u %u %lu %lu\n", (unsigned)rx.fault, (unsigned)rx.missing_periods,
               (unsigned)rx.safe_reason, (unsigned)rx.frozen_signal,
               (unsigned)rx.sensor_faults, (unsigned long)safe.entries,
               (unsigned long)safe.recoveries);
    }
    return 0;
}
