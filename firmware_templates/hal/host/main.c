/* main.c (host, i386): the firmware as a Linux process on a SocketCAN interface.
 *
 *   firmware [--interface vcan0] [--lockstep] [--period-us 5000]
 *
 * One raw CAN socket bound to the named interface; an event loop that feeds every received
 * frame to the protocol (protocol_feed), runs ctrl_step when the inputs of a step are complete
 * and sends the torque frames of that step (zero torque in the safe state), and a STATUS page
 * every PROTOCOL_STATUS_PERIOD_STEPS steps. The fault state advances once per control period:
 * on the wall clock (default), or once per completed step in --lockstep mode, where the plant
 * runs in simulated time. Prints "READY ..." on stdout when it listens, "STOPPED ..." when it
 * ends (SIGINT or SIGTERM); nothing else on stdout.
 */
#define _DEFAULT_SOURCE 1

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
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "can_protocol.h"
#include "ctrl.h"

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
} options;

static int parse_options(int argc, char **argv, options *opt)
{
    int i;
    opt->interface = "vcan0";
    opt->lockstep = 0;
    opt->period_us = 5000;
    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--interface") == 0 && i + 1 < argc) {
            opt->interface = argv[++i];
        } else if (strcmp(argv[i], "--lockstep") == 0) {
            opt->lockstep = 1;
        } else if (strcmp(argv[i], "--period-us") == 0 && i + 1 < argc) {
            opt->period_us = strtol(argv[++i], NULL, 10);
            if (opt->period_us <= 0) {
                fprintf(stderr, "firmware: --period-us must be > 0\n");
                return 1;
            }
        } else {
            fprintf(stderr, "usage: %s [--interface IF] [--lockstep] [--period-us US]\n",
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

static int send_frame(int fd, const can_frame *frame)
{
    struct can_frame raw;
    memset(&raw, 0, sizeof raw);
    raw.can_id = frame->id & CAN_SFF_MASK;
    raw.can_dlc = frame->dlc;
    memcpy(raw.data, frame->data, sizeof raw.data);
    return write(fd, &raw, sizeof raw) == (ssize_t)sizeof raw ? 0 : -1;
}

static long long now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000LL + ts.tv_nsec / 1000;
}

typedef struct {
    protocol_rx rx;
    uint8_t torque_alive;
    uint8_t status_alive;
    uint8_t status_page;
    unsigned long steps;
    unsigned long send_errors;
} firmware;

static uint16_t saturations_16(void)
{
    uint32_t total = ctrl_saturation_total();
    return (uint16_t)(total > 0xFFFFu ? 0xFFFFu : total);
}

static void run_step(firmware *fw, int fd, const sensor_sample *sample, const setpoint *sp)
{
    torque_cmd cmd;
    can_frame frames[CTRL_N];
    size_t i;
    if (fw->rx.fault == PROTOCOL_FAULT_SAFE_STATE) {
        memset(&cmd, 0, sizeof cmd);            /* safe state: zero torque */
    } else {
        ctrl_step(sample, sp, &cmd);
    }
    protocol_pack_torque(&cmd, fw->rx.last_step, fw->torque_alive, frames);
    fw->torque_alive = (uint8_t)((fw->torque_alive + 1u) & 0x0Fu);
    for (i = 0; i < CTRL_N; ++i) {
        if (send_frame(fd, &frames[i]) != 0) {
            fw->send_errors++;
        }
    }
    fw->steps++;
    if (fw->steps % PROTOCOL_STATUS_PERIOD_STEPS == 0) {
        protocol_status status;
        can_frame frame;
        int32_t resets = ctrl_rlse_resets();
        protocol_status_collect(&fw->rx, saturations_16(),
                                (uint16_t)(resets > 0xFFFF ? 0xFFFF : resets), &status);
        protocol_pack_status(&status, fw->status_page, fw->rx.last_step, fw->status_alive,
                             &frame);
        fw->status_page = (uint8_t)((fw->status_page + 1u) % PROTOCOL_STATUS_PAGES);
        fw->status_alive = (uint8_t)((fw->status_alive + 1u) & 0x0Fu);
        if (send_frame(fd, &frame) != 0) {
            fw->send_errors++;
        }
    }
}

int main(int argc, char **argv)
{
    options opt;
    firmware fw;
    struct sigaction action;
    long long next_tick;
    int fd;
    if (parse_options(argc, argv, &opt) != 0) {
        return 2;
    }
    memset(&action, 0, sizeof action);
    action.sa_handler = request_stop;
    sigaction(SIGINT, &action, NULL);
    sigaction(SIGTERM, &action, NULL);
    fd = open_can(opt.interface);
    if (fd < 0) {
        return 1;
    }
    memset(&fw, 0, sizeof fw);
    ctrl_init();
    protocol_rx_init(&fw.rx);
    printf("READY interface=%s n=%d m=%d lockstep=%d\n", opt.interface, CTRL_N, CTRL_M,
           opt.lockstep);
    fflush(stdout);
    next_tick = now_us() + opt.period_us;
    while (!stop_requested) {
        struct pollfd wait_for = { fd, POLLIN, 0 };
        long long timeout_us = opt.lockstep ? 100000LL : next_tick - now_us();
        int ready = poll(&wait_for, 1, timeout_us > 0 ? (int)((timeout_us + 999) / 1000) : 0);
        if (ready < 0 && errno != EINTR) {
            fprintf(stderr, "firmware: poll: %s\n", strerror(errno));
            break;
        }
        if (ready > 0 && (wait_for.revents & POLLIN)) {
            struct can_frame raw;
            ssize_t got = read(fd, &raw, sizeof raw);
            if (got == (ssize_t)sizeof raw) {
                can_frame frame;
                sensor_sample sample;
                setpoint sp;
                frame.id = raw.can_id & CAN_EFF_FLAG ? 0xFFFFFFFFu : raw.can_id & CAN_SFF_MASK;
                frame.dlc = raw.can_dlc;
                memcpy(frame.data, raw.data, sizeof frame.data);
                if (protocol_feed(&fw.rx, &frame, &sample, &sp)) {
                    run_step(&fw, fd, &sample, &sp);
                    if (opt.lockstep) {
                        (void)protocol_tick(&fw.rx);
                    }
                }
            }
        }
        if (!opt.lockstep && now_us() >= next_tick) {
            (void)protocol_tick(&fw.rx);
            next_tick += opt.period_us;
        }
    }
    printf("STOPPED steps=%lu fault=%u send_errors=%lu\n", fw.steps, (unsigned)fw.rx.fault,
           fw.send_errors);
    fflush(stdout);
    close(fd);
    return 0;
}
