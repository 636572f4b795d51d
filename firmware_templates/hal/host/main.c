/* main.c (host, i386): the firmware as a Linux process on a SocketCAN interface.
 *
 *   firmware [--interface vcan0] [--lockstep] [--period-us 5000] [--recover-after 5]
 *            [--retain PATH]
 *
 * One raw CAN socket bound to the named interface, with an acceptance filter for the
 * protocol's identifier block 0x100..0x13F (what a CAN controller's hardware filter does:
 * unrelated traffic never reaches the software; unknown identifiers inside the block are
 * counted as UNKNOWN_ID). An event loop feeds every received frame to the protocol
 * (protocol_feed), runs ctrl_step when the inputs of a step are complete and sends the torque
 * frames of that step (in the safe state: safe_torque, below), and a STATUS page every
 * PROTOCOL_STATUS_PERIOD_STEPS steps. Prints "READY ..." on stdout when it listens,
 * "STOPPED ..." when it ends (SIGINT or SIGTERM); nothing else on stdout. Fault transitions
 * are reported on stderr.
 *
 * Control periods (what protocol_tick counts):
 *   wall clock (default): one period every --period-us microseconds. A period in which no
 *     step completed is a missing period; the firmware then also sends STATUS page STATE at
 *     once (DEGRADED or SAFE_STATE), so the plant sees the fault even while its frames are
 *     lost. Every frame that has arrived is read before a tick (as a receive interrupt would
 *     have). When this process itself did not run for one or more whole periods (stopped,
 *     host load), each period it slept through is a missing period too (it answered nothing
 *     in it): after a stall of PROTOCOL_SAFE_AFTER_MISSING periods or more it is in
 *     SAFE_STATE when it runs again (their count is overruns in STOPPED).
 *     Every page is locked in memory (mlockall), since a page fault is a late tick.
 *   --lockstep: the plant runs in simulated time, so time is the step index: every completed
 *     step is one period, and every step index skipped between two completed steps (inputs
 *     never completed, abandoned or not sent at all) is one missing period, counted just
 *     before the step that completes; STATUS page STATE is then sent at once (DEGRADED or
 *     SAFE_STATE), before that step's torques. A plant that falls silent stops time: nothing
 *     is missing until it sends again.
 * After PROTOCOL_SAFE_AFTER_MISSING missing periods in a row the receiver is in SAFE_STATE
 * (protocol_tick): every completed step is answered with the safe state's torque (below) and
 * STATUS page STATE says fault = SAFE_STATE.
 *
 * I/O: frames are read with recvmmsg and sent with sendmmsg, IO_BATCH per system call; the
 * frames a burst of received frames causes are queued and sent together once it is handled,
 * in the order they were queued. (Under User-Mode Linux a system call costs tens of
 * microseconds; a lockstep step then takes one recvmmsg, which waits, and one sendmmsg.)
 *
 * Pairing: the receiver requires a HELLO carrying PROTOCOL_CONFIG_DIGEST before it takes any
 * data frame (NOT_PAIRED until then); every HELLO is answered with STATUS pages IDENTITY and
 * CONSTANTS and one DUMP frame per controller state word (the state now: at start-up the initial state
 * built from the constants), so the plant refuses a firmware of another configuration and
 * checks every word. A HELLO with another digest unpairs.
 *
 * The safe state (safe_state/safe_state.c, shared with the Cortex-M4 main loop): entering
 * SAFE_STATE holds the last torque sent and ramps it to zero over SAFE_RAMP_PERIODS periods;
 * the recovery window runs the controller on the fresh measurements, blended into the ramp,
 * and --recover-after N healthy steps in a row end it (N = 0: latched until restart, the ramp
 * alone); a joint encoder word frozen for SAFE_FROZEN_PERIODS periods while the setpoint moves
 * is a sensor fault (SAFE_STATE, STATUS page SAFETY). A restarted firmware resumes without a
 * window: ctrl_init expects step 0, and a first step with another index seeds its histories
 * from the measurement. Rejection counters and steps_dropped are kept.
 *
 * --retain PATH (default: none): the estimator's learning state is kept in PATH, mapped with
 * mmap, across a restart of this process, as a board keeps it in .noinit RAM across a reset
 * (retain/retain.h): written after every controller step (before its torque is sent), and at
 * the first step of a new process restored when valid and at most RETAIN_MAX_AGE_STEPS old;
 * the verdict is on stderr and in STOPPED (retained=...). Off by default: a process has no
 * RAM of its own that outlives it, and one default file would be shared by every firmware
 * process of the machine (parallel campaign workers): the tester gives each run its file.
 */
#define _GNU_SOURCE 1 /* recvmmsg, sendmmsg */

#include <errno.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include "can_protocol.h"
#include "ctrl.h"
#include "retain_file.h"
#include "safe_state.h"

/* acceptance filter: the protocol's identifier block */
#define PROTOCOL_ID_BLOCK 0x100u
#define PROTOCOL_ID_BLOCK_MASK 0x7C0u

#define RX_BURST 256 /* frames read between two looks at the clock, at most */
#define IO_BATCH 16  /* frames moved by one recvmmsg or sendmmsg */
#define LOCKSTEP_WAIT_US 100000L /* lockstep: longest wait for a frame before looking again */

static volatile sig_atomic_t stop_requested;

static void request_stop(int signal_number)
{
    (void)signal_number;
    stop_requested = 1;
}

typedef struct {
    const char *interface;
    int lockstep;
    long period_us;
    long recover_after;
    const char *retain_path;     /* --retain: the retained-state file, NULL: none */
} options;

static int parse_count(const char *text, long lo, long hi, long *out)
{
    char *end = NULL;
    long value;
    errno = 0;
    value = strtol(text, &end, 10);
    if (errno != 0 || end == text || *end != '\0' || value < lo || value > hi) {
        return 1;
    }
    *out = value;
    return 0;
}

static int parse_options(int argc, char **argv, options *opt)
{
    int i;
    opt->interface = "vcan0";
    opt->lockstep = 0;
    opt->period_us = 5000;
    opt->recover_after = (long)SAFE_DEFAULT_RECOVER_AFTER;
    opt->retain_path = NULL;
    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--interface") == 0 && i + 1 < argc) {
            opt->interface = argv[++i];
        } else if (strcmp(argv[i], "--retain") == 0 && i + 1 < argc) {
            opt->retain_path = argv[++i];
        } else if (strcmp(argv[i], "--lockstep") == 0) {
            opt->lockstep = 1;
        } else if (strcmp(argv[i], "--period-us") == 0 && i + 1 < argc) {
            if (parse_count(argv[++i], 1L, 60000000L, &opt->period_us) != 0) {
                fprintf(stderr, "firmware: --period-us must be an integer in 1..60000000\n");
                return 1;
            }
        } else if (strcmp(argv[i], "--recover-after") == 0 && i + 1 < argc) {
            if (parse_count(argv[++i], 0L, (long)SAFE_MAX_RECOVER_AFTER,
                            &opt->recover_after) != 0) {
                fprintf(stderr, "firmware: --recover-after must be an integer in 0..65535\n");
                return 1;
            }
        } else {
            fprintf(stderr,
                    "usage: %s [--interface IF] [--lockstep] [--period-us US] "
                    "[--recover-after STEPS] [--retain PATH]\n",
                    argv[0]);
            return 1;
        }
    }
    return 0;
}

static int open_can(const char *interface)
{
    struct ifreq request;
    struct sockaddr_can address;
    struct can_filter accept;
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        fprintf(stderr, "firmware: socket(PF_CAN): %s\n", strerror(errno));
        return -1;
    }
    memset(&request, 0, sizeof request);
    if (strlen(interface) >= sizeof request.ifr_name) {
        fprintf(stderr, "firmware: interface name too long: %s\n", interface);
        close(fd);
        return -1;
    }
    strcpy(request.ifr_name, interface);
    if (ioctl(fd, SIOCGIFINDEX, &request) < 0) {
        fprintf(stderr, "firmware: interface %s: %s\n", interface, strerror(errno));
        close(fd);
        return -1;
    }
    accept.can_id = PROTOCOL_ID_BLOCK;
    accept.can_mask = PROTOCOL_ID_BLOCK_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
    if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, &accept, sizeof accept) < 0) {
        fprintf(stderr, "firmware: acceptance filter: %s\n", strerror(errno));
        close(fd);
        return -1;
    }
    memset(&address, 0, sizeof address);
    address.can_family = AF_CAN;
    address.can_ifindex = request.ifr_ifindex;
    if (bind(fd, (struct sockaddr *)&address, sizeof address) < 0) {
        fprintf(stderr, "firmware: bind %s: %s\n", interface, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

/* frames moved by one system call: each header points at its own frame */
typedef struct {
    struct can_frame frames[IO_BATCH];
    struct iovec iov[IO_BATCH];
    struct mmsghdr headers[IO_BATCH];
} io_batch;

static void io_batch_init(io_batch *batch)
{
    unsigned i;
    memset(batch, 0, sizeof *batch);
    for (i = 0u; i < IO_BATCH; ++i) {
        batch->iov[i].iov_base = &batch->frames[i];
        batch->iov[i].iov_len = sizeof batch->frames[i];
        batch->headers[i].msg_hdr.msg_iov = &batch->iov[i];
        batch->headers[i].msg_hdr.msg_iovlen = 1;
    }
}

static long long now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000LL + ts.tv_nsec / 1000;
}

typedef struct {
    protocol_rx rx;
    io_batch tx;                 /* frames queued to send */
    unsigned tx_count;
    io_batch rx_batch;           /* frames read by the last recvmmsg */
    uint8_t torque_alive;
    uint8_t status_alive;
    uint8_t status_page;
    uint8_t dump_alive;
    safe_state safe;             /* the safe-state policy (safe_state.h) */
    unsigned long steps;
    unsigned long send_errors;
    unsigned long overruns;      /* wall clock: periods this process slept through (missing) */
    unsigned long io_calls;      /* recvmmsg and sendmmsg calls made */
    retain_unit retain;          /* the learning state kept across a restart (--retain) */
} firmware;

/* sends every queued frame, in order; a frame the interface refuses is a send error */
static void flush_frames(firmware *fw, int fd)
{
    unsigned done = 0u;
    while (done < fw->tx_count) {
        int sent = sendmmsg(fd, &fw->tx.headers[done], fw->tx_count - done, 0);
        fw->io_calls++;
        if (sent <= 0) {
            if (sent < 0 && errno == EINTR) {
                continue;
            }
            fw->send_errors++;   /* this frame is lost; the rest are still tried */
            ++done;
        } else {
            done += (unsigned)sent;
        }
    }
    fw->tx_count = 0u;
}

static void send_frame(firmware *fw, int fd, const can_frame *frame)
{
    struct can_frame *raw;
    if (fw->tx_count == IO_BATCH) {
        flush_frames(fw, fd);
    }
    raw = &fw->tx.frames[fw->tx_count++];
    memset(raw, 0, sizeof *raw);
    raw->can_id = frame->id & CAN_SFF_MASK;
    raw->can_dlc = frame->dlc;
    memcpy(raw->data, frame->data, sizeof raw->data);
}

static uint16_t saturations_16(void)
{
    uint32_t total = ctrl_saturation_total();
    return (uint16_t)(total > 0xFFFFu ? 0xFFFFu : total);
}

static void send_status(firmware *fw, int fd, uint8_t page)
{
    protocol_status status;
    can_frame frame;
    int32_t resets = ctrl_rlse_resets();
    protocol_status_collect(&fw->rx, page, saturations_16(),
                            (uint16_t)(resets > 0xFFFF ? 0xFFFF : resets), &status);
    protocol_pack_status(&status, page, fw->rx.last_step, fw->status_alive, &frame);
    fw->status_alive = (uint8_t)((fw->status_alive + 1u) & 0x0Fu);
    send_frame(fw, fd, &frame);
}

/* the answer to a HELLO: STATUS page IDENTITY (the digest it was built for), page CONSTANTS
 * (the digest of its constants), then every controller state word in a DUMP frame, so that
 * the plant checks the pairing, every constant and every word */
static void answer_hello(firmware *fw, int fd)
{
    int32_t words[CTRL_STATE_WORDS];
    size_t count = ctrl_state_words(words, CTRL_STATE_WORDS);
    size_t i;
    can_frame frame;
    fw->rx.hello_reply = 0u;
    send_status(fw, fd, (uint8_t)PROTOCOL_PAGE_IDENTITY);
    send_status(fw, fd, (uint8_t)PROTOCOL_PAGE_CONSTANTS);
    for (i = 0u; i < count; ++i) {
        protocol_pack_dump((uint16_t)i, words[i], fw->dump_alive, &frame);
        fw->dump_alive = (uint8_t)((fw->dump_alive + 1u) & 0x0Fu);
        send_frame(fw, fd, &frame);
    }
}

/* the stderr report of a SAFE_STATE entry (entries: the count before the call that may
 * have entered it) */
static void report_entry(const firmware *fw, uint32_t entries)
{
    if (fw->safe.entries != entries) {
        fprintf(stderr, "firmware: SAFE_STATE after %u missing periods, %u lost sequences, "
                "%u frozen encoders (reason %u, last step %u)\n",
                (unsigned)fw->rx.missing_periods, (unsigned)fw->rx.resyncs,
                (unsigned)fw->rx.sensor_faults, (unsigned)fw->rx.safe_reason,
                (unsigned)fw->rx.last_step);
    }
}

/* the controller's step for the safe-state unit (its safe_state_controller hook), with the
 * retained state's hooks: before the first step of this process the record found at boot is
 * restored if it is young enough (retain_first_step, the verdict on stderr); after every step
 * the state is written to the record, before its torque is sent */
static void controller_step(void *context, const sensor_sample *in, const setpoint *sp,
                            uint16_t step, torque_cmd *out)
{
    firmware *fw = context;
    if (fw->retain.first_done == 0u) {
        uint8_t verdict = retain_first_step(&fw->retain, step);
        fprintf(stderr, "firmware: retained state %s at step %u (record of step %u)\n",
                retain_verdict_name(verdict), (unsigned)step, (unsigned)fw->retain.found_step);
    }
    ctrl_step(in, sp, step, out);
    retain_save(&fw->retain, step);
}

/* one control period (completed: a step completed in it): safe_state_tick */
static uint8_t tick(firmware *fw, int completed)
{
    uint32_t entries = fw->safe.entries;
    uint8_t fault = safe_state_tick(&fw->safe, &fw->rx, completed);
    report_entry(fw, entries);
    return fault;
}

static void run_step(firmware *fw, int fd, const sensor_sample *sample, const setpoint *sp,
                     int had_last, unsigned advance)
{
    torque_cmd cmd;
    can_frame frames[CTRL_N];
    size_t i;
    uint32_t entries = fw->safe.entries;
    int recover = safe_state_answer(&fw->safe, &fw->rx, sample, sp, had_last, advance, &cmd);
    report_entry(fw, entries);
    protocol_pack_torque(&cmd, fw->rx.last_step, fw->torque_alive, frames);
    fw->torque_alive = (uint8_t)((fw->torque_alive + 1u) & 0x0Fu);
    for (i = 0; i < CTRL_N; ++i) {
        send_frame(fw, fd, &frames[i]);
    }
    fw->steps++;
    if (fw->steps % PROTOCOL_STATUS_PERIOD_STEPS == 0) {
        send_status(fw, fd, fw->status_page);
        fw->status_page = (uint8_t)((fw->status_page + 1u) % PROTOCOL_STATUS_PAGES);
    }
    if (recover) {   /* the controller has run through the window: it goes on as it is */
        safe_state_recover(&fw->safe, &fw->rx);
        fprintf(stderr, "firmware: recovered after %lu healthy steps (last step %u), "
                "controller in charge again\n", (unsigned long)fw->safe.recover_after,
                (unsigned)fw->rx.last_step);
    }
}

/* one received frame through the protocol, and the step it completes */
static void handle_frame(firmware *fw, int fd, const options *opt, const struct can_frame *raw)
{
    can_frame frame;
    sensor_sample sample;
    setpoint sp;
    uint8_t had_last = fw->rx.have_last;
    uint16_t previous = fw->rx.last_step;
    frame.id = (raw->can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG)) != 0u ? 0xFFFFFFFFu
                                                                 : raw->can_id & CAN_SFF_MASK;
    frame.dlc = raw->can_dlc;
    memcpy(frame.data, raw->data, sizeof frame.data);
    if (protocol_feed(&fw->rx, &frame, &sample, &sp) == 0) {
        if (fw->rx.hello_reply != 0u) {
            answer_hello(fw, fd);
        }
    } else {
        /* after a lost sequence have_last was 0 until this step: nothing to count from */
        uint16_t advance;
        advance = (uint16_t)((unsigned)fw->rx.last_step - (unsigned)previous);
        if (opt->lockstep && had_last != 0u && advance > 1u) {
            uint32_t entries = fw->safe.entries;
            safe_state_skipped(&fw->safe, &fw->rx, (uint32_t)advance - 1u);
            report_entry(fw, entries);
            send_status(fw, fd, (uint8_t)PROTOCOL_PAGE_STATE);
        }
        run_step(fw, fd, &sample, &sp, had_last != 0u, advance);
        if (opt->lockstep) {
            (void)tick(fw, 1);
        }
    }
}

/* wall clock: the ticks due at now (>= next_tick), one per period since next_tick, including
 * the periods this process itself slept through (stopped, descheduled: it answered nothing in
 * them, so they are missing periods like any other; counted in overruns). The first sees the
 * steps completed since the last tick; each tick without one sends STATUS page STATE when the
 * fault state is DEGRADED or SAFE_STATE (at most 256 ticks are run: missing_periods saturates
 * at 255 and SAFE_STATE is latched). Returns the next tick. */
static long long wall_clock_ticks(firmware *fw, int fd, const options *opt, long long next_tick)
{
    long long periods = 1 + (now_us() - next_tick) / opt->period_us;
    long long k;
    for (k = 0; k < periods && k < 256; ++k) {
        uint8_t completed = fw->rx.completed;
        uint8_t fault = tick(fw, completed != 0u);
        if (completed == 0u) {
            if (fault == PROTOCOL_FAULT_DEGRADED || fault == PROTOCOL_FAULT_SAFE_STATE) {
                send_status(fw, fd, (uint8_t)PROTOCOL_PAGE_STATE);
            }
        }
    }
    fw->overruns += (unsigned long)(periods - 1);
    return next_tick + periods * opt->period_us;
}

/* the frames waiting on the socket, at most IO_BATCH; how many. flags: MSG_DONTWAIT (never
 * blocks) or MSG_WAITFORONE (waits for the first, up to the socket's SO_RCVTIMEO) */
static unsigned receive_frames(firmware *fw, int fd, const options *opt, int flags)
{
    int got = recvmmsg(fd, fw->rx_batch.headers, IO_BATCH, flags, NULL);
    unsigned i;
    fw->io_calls++;
    if (got <= 0) {
        return 0u;
    }
    for (i = 0u; i < (unsigned)got; ++i) {
        if (fw->rx_batch.headers[i].msg_len == sizeof(struct can_frame)) {
            handle_frame(fw, fd, opt, &fw->rx_batch.frames[i]);
        }
    }
    return (unsigned)got;
}

/* everything that has arrived (at most RX_BURST frames), as a receive interrupt would */
static void receive_burst(firmware *fw, int fd, const options *opt, int first_flags)
{
    unsigned burst = receive_frames(fw, fd, opt, first_flags);
    unsigned got = burst;
    while (got == IO_BATCH && burst < RX_BURST) {
        got = receive_frames(fw, fd, opt, MSG_DONTWAIT);
        burst += got;
    }
}

/* at boot, after ctrl_init: the retained-state storage (--retain's file mapped, or NULL)
 * checked, what was found on stderr */
static void open_retained(firmware *fw, retain_area *area)
{
    uint8_t verdict = retain_open(&fw->retain, area);
    fprintf(stderr, "firmware: retained state at boot: %s\n", retain_verdict_name(verdict));
}

int main(int argc, char **argv)
{
    options opt;
    firmware fw;
    struct sigaction action;
    long long next_tick;
    int fd;
    retain_area *retained = NULL;   /* --retain's file, mapped */
    if (parse_options(argc, argv, &opt) != 0) {
        return 2;
    }
    if (opt.retain_path != NULL && (retained = retain_map_file(opt.retain_path)) == NULL) {
        return 2;   /* a file that cannot be mapped: a bad option */
    }
    memset(&action, 0, sizeof action);
    action.sa_handler = request_stop;
    sigaction(SIGINT, &action, NULL);
    sigaction(SIGTERM, &action, NULL);
    if (!opt.lockstep && mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
        /* on the wall clock a page fault is a late tick: keep every page resident */
        fprintf(stderr, "firmware: mlockall: %s (continuing without)\n", strerror(errno));
    }
    fd = open_can(opt.interface);
    if (fd < 0) {
        return 1;
    }
    if (opt.lockstep) {
        struct timeval wait_limit = { 0, LOCKSTEP_WAIT_US };
        if (setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &wait_limit, sizeof wait_limit) < 0) {
            fprintf(stderr, "firmware: SO_RCVTIMEO: %s\n", strerror(errno));
            close(fd);
            return 1;
        }
    }
    memset(&fw, 0, sizeof fw);
    io_batch_init(&fw.tx);
    io_batch_init(&fw.rx_batch);
    ctrl_init();
    open_retained(&fw, retained);
    protocol_rx_init(&fw.rx);
    fw.rx.require_hello = 1u;  /* data frames only from a plant of the same configuration */
    safe_state_digest(&fw.rx);
    safe_state_init(&fw.safe, (uint32_t)opt.recover_after, fw.rx.fault, controller_step, &fw);
    printf("READY interface=%s n=%d m=%d lockstep=%d period_us=%ld safe_after=%u "
           "recover_after=%ld\n", opt.interface, CTRL_N, CTRL_M, opt.lockstep, opt.period_us,
           (unsigned)PROTOCOL_SAFE_AFTER_MISSING, opt.recover_after);
    fflush(stdout);
    next_tick = now_us() + opt.period_us;
    while (!stop_requested) {
        struct pollfd wait_for = { fd, POLLIN, 0 };
        long long timeout_us;
        int ready;
        if (opt.lockstep) {
            /* time is the step index: wait inside recvmmsg (SO_RCVTIMEO bounds the wait, so
             * a stop request is seen within LOCKSTEP_WAIT_US) */
            receive_burst(&fw, fd, &opt, MSG_WAITFORONE);
            flush_frames(&fw, fd);
            continue;
        }
        timeout_us = next_tick - now_us();
        ready = poll(&wait_for, 1, timeout_us > 0 ? (int)((timeout_us + 999) / 1000) : 0);
        if (ready < 0 && errno != EINTR) {
            fprintf(stderr, "firmware: poll: %s\n", strerror(errno));
            break;
        }
        if (ready > 0 && (wait_for.revents & POLLIN)) {
            /* everything that has arrived, before the period's tick looks at it */
            receive_burst(&fw, fd, &opt, MSG_DONTWAIT);
        }
        if (now_us() >= next_tick) {
            next_tick = wall_clock_ticks(&fw, fd, &opt, next_tick);
        }
        flush_frames(&fw, fd);
    }
    printf("STOPPED steps=%lu fault=%u send_errors=%lu safe_entries=%lu recoveries=%lu "
           "overruns=%lu io_calls=%lu sensor_faults=%u retained=%s\n", fw.steps,
           (unsigned)fw.rx.fault, fw.send_errors, (unsigned long)fw.safe.entries,
           (unsigned long)fw.safe.recoveries, fw.overruns, fw.io_calls,
           (unsigned)fw.rx.sensor_faults, retain_verdict_name(fw.retain.verdict));
    fflush(stdout);
    close(fd);
    return 0;
}
