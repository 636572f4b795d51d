/*
 * main_firmware.c: bare-metal firmware main loop for the STM32F405 (Cortex-M4).
 * Plain C99 plus GNU inline asm (cpsid/cpsie/wfi); no libc, no heap, every loop bounded
 * except the main loop itself.
 *
 * Uses core/ctrl.h (ctrl_init, ctrl_saturation_total, ctrl_rlse_resets), safe_state.h,
 * protocol/can_protocol.h (protocol_rx_init, protocol_feed, protocol_tick,
 * protocol_pack_torque, protocol_status_*) and can_bxcan.h (CAN1, ring buffer filled by the
 * CAN1_RX0 interrupt). The rules are those of the host build (hal/host/main.c), so that both
 * answer every frame sequence alike:
 *
 *   clock_init:  SYSCLK 168 MHz from the PLL, APB1 42 MHz (what can_bxcan.c's 1 Mbit/s bit
 *                timing assumes), APB2 84 MHz; source: HSE of FIRMWARE_HSE_HZ (default
 *                8 MHz), or the 16 MHz HSI with FIRMWARE_CLOCK_HSI (HSI is +-1 %: too coarse
 *                for 1 Mbit/s on a real bus, fine in loopback on a bench).
 *   pairing:     as the host: no data frame is taken before a HELLO with this build's
 *                configuration digest (NOT_PAIRED); every HELLO is answered with STATUS page
 *                IDENTITY and one DUMP frame per controller state word.
 *   main loop:   each received frame goes to protocol_feed; when it completes the inputs of a
 *                step, the step is answered: safe_state_answer (ctrl_step, or in SAFE_STATE
 *                the safe state's torque), the
 *                CTRL_N torque frames of that step (one alive counter for all torque sends),
 *                and every PROTOCOL_STATUS_PERIOD_STEPS steps the next status page (own alive
 *                counter). Sleeps (WFI) while nothing is pending.
 *   SysTick:     every FIRMWARE_PERIOD_US (default 5000 us, the paper's T = 5 ms) one control
 *                period: protocol_tick; a period in which no step completed is a missing
 *                period, and then, in DEGRADED or SAFE_STATE, STATUS page STATE goes out at
 *                once (the plant sees the fault while its frames are lost).
 *   lockstep:    firmware_options.lockstep = 1 (never on a real bus): as the host's
 *                --lockstep, every step index skipped between two completed steps is a
 *                missing period, counted just before the step that completes, and STATUS page
 *                STATE is sent then, before its torques. The emulated board (hil/board)
 *                delivers one SysTick after each answered step, so time is the step index.
 *   safe state:  safe_state/safe_state.c, the unit the host shares (safe_state.h): the
 *                held torque ramped to zero over SAFE_RAMP_PERIODS periods, the recovery
 *                window of firmware_options.recover_after = N healthy steps (0: latched
 *                until reset, the ramp alone), the controller's torque blended in and fed
 *                back as its torque history, the frozen-encoder check.
 * firmware_options sits in flash (.rodata): set it at build time (-DFIRMWARE_LOCKSTEP,
 * -DFIRMWARE_RECOVER_AFTER) or patch the image before flashing; the board patches it.
 * If the clock or CAN cannot be started, firmware_halt() spins sending nothing (the drives
 * must time out to a safe state on their own).
 * Counters for a debugger (or the board): g_steps, g_safe_entries, g_recoveries,
 * g_sensor_faults, g_unsent_frames; g_fault_seen, the fault state; g_retain_verdict says what
 * the controller started from (retain/retain.h).
 * retained state: the estimator's learning state is kept in .noinit RAM (retain_noinit.c)
 *              across a reset, written after every controller step (before its torque is
 *              sent) and restored at the first step after a reset when valid and at most
 *              RETAIN_MAX_AGE_STEPS old (controller_step), as the host's --retain.
 */
#include <stddef.h>
#include <stdint.h>

#include "can_bxcan.h"
#include "can_protocol.h"
#include "ctrl.h"
#include "retain_noinit.h"
#include "safe_state.h"

int main(int argc, char **argv);
void SysTick_Handler(void);

#ifndef FIRMWARE_HSE_HZ
#define FIRMWARE_HSE_HZ 8000000u
#endif
#ifndef FIRMWARE_PERIOD_US
#define FIRMWARE_PERIOD_US 5000u
#endif
#ifndef FIRMWARE_RECOVER_AFTER
#define FIRMWARE_RECOVER_AFTER SAFE_DEFAULT_RECOVER_AFTER
#endif
#ifndef FIRMWARE_LOCKSTEP
#define FIRMWARE_LOCKSTEP 0u
#endif
#define FIRMWARE_SYSCLK_HZ 168000000u
#define FIRMWARE_SEND_RETRIES 1000u
#define FIRMWARE_WAIT_LOOPS 1000000u
#define FIRMWARE_MAX_TICKS_AT_ONCE 255u

/* ---- clocks ------------------------------------------------------------------------- */

#define RCC_CR      (*(volatile uint32_t *)0x40023800u)
#define RCC_PLLCFGR (*(volatile uint32_t *)0x40023804u)
#define RCC_CFGR    (*(volatile uint32_t *)0x40023808u)
#define FLASH_ACR   (*(volatile uint32_t *)0x40023C00u)

#define RCC_CR_HSION  (1u << 0)
#define RCC_CR_HSIRDY (1u << 1)
#define RCC_CR_HSEON  (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON  (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_SRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL  2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define FLASH_ACR_5WS (5u | (1u << 8) | (1u << 9) | (1u << 10)) /* + prefetch, I and D cache */

#ifdef FIRMWARE_CLOCK_HSI
#define PLL_INPUT_HZ 16000000u
#define PLL_SOURCE 0u
#define OSC_ON RCC_CR_HSION
#define OSC_READY RCC_CR_HSIRDY
#else
#define PLL_INPUT_HZ FIRMWARE_HSE_HZ
#define PLL_SOURCE RCC_PLLCFGR_SRC_HSE
#define OSC_ON RCC_CR_HSEON
#define OSC_READY RCC_CR_HSERDY
#endif
/* VCO input 1 MHz, VCO 336 MHz, SYSCLK = VCO/2 = 168 MHz, USB = VCO/7 = 48 MHz */
#define PLL_M (PLL_INPUT_HZ / 1000000u)
#define PLL_N 336u
#define PLL_P_DIV2 0u
#define PLL_Q 7u
typedef char check_pll_input[(PLL_M >= 2u && PLL_M <= 63u && PLL_M * 1000000u == PLL_INPUT_HZ)
                             ? 1 : -1];

/* ---- SysTick ------------------------------------------------------------------------ */

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_CSR_ENABLE_TICKINT_CORECLK 7u
#define SYSTICK_RELOAD (FIRMWARE_SYSCLK_HZ / 1000000u * FIRMWARE_PERIOD_US - 1u)
typedef char check_systick_reload[(SYSTICK_RELOAD >= 1u && SYSTICK_RELOAD <= 0xFFFFFFu)
                                  ? 1 : -1];

/* ---- options (flash) and state ----------------------------------------------------- */

typedef struct {
    uint32_t lockstep;      /* 1: time is the step index (emulated board only) */
    uint32_t recover_after; /* healthy steps that end SAFE_STATE, 0 = latched */
} firmware_options_t;

/* in flash (.rodata); always read through a volatile lvalue, so that a patched image is
 * obeyed (the compiler may not fold the initialiser into the code) */
extern const firmware_options_t firmware_options;
const firmware_options_t firmware_options = {FIRMWARE_LOCKSTEP, FIRMWARE_RECOVER_AFTER};
#define FIRMWARE_OPTION(field) (((const volatile firmware_options_t *)&firmware_options)->field)

static volatile uint32_t g_ticks;          /* written only by SysTick_Handler */
static volatile uint32_t g_unsent_frames;  /* diagnostics, readable with a debugger */
static volatile uint32_t g_steps;          /* completed steps answered */
static volatile uint32_t g_safe_entries;   /* copies of g_safe's counters */
static volatile uint32_t g_recoveries;
static volatile uint32_t g_sensor_faults;  /* frozen joint encoders (g_rx.sensor_faults) */
static volatile uint8_t g_fault_seen;      /* the fault state after the last tick */

static protocol_rx g_rx;
static safe_state g_safe;                  /* the safe-state policy (safe_state.h) */
static uint8_t g_torque_alive;
static uint8_t g_status_alive;
static uint8_t g_status_page;
static uint8_t g_dump_alive;

static retain_unit g_retain;               /* the learning state kept across a reset */
static volatile uint32_t g_retain_verdict; /* its RETAIN_* verdict, for a debugger or the board */
static sensor_sample g_sample;
static setpoint g_setpoint;
static can_frame g_frames[CTRL_N];

void SysTick_Handler(void)
{
    g_ticks = g_ticks + 1u;
}

static int wait_bits(volatile uint32_t *reg, uint32_t mask, uint32_t value)
{
    for (uint32_t i = 0u; i < FIRMWARE_WAIT_LOOPS; ++i) {
        if ((*reg & mask) == value) {
            return 0;
        }
    }
    return -1;
}

static int clock_init(void)
{
    RCC_CR |= OSC_ON;
    if (wait_bits(&RCC_CR, OSC_READY, OSC_READY) != 0) {
        return -1;
    }
    RCC_CR &= ~RCC_CR_PLLON;
    RCC_PLLCFGR = PLL_M | (PLL_N << 6) | (PLL_P_DIV2 << 16) | PLL_SOURCE | (PLL_Q << 24);
    RCC_CR |= RCC_CR_PLLON;
    if (wait_bits(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY) != 0) {
        return -2;
    }
    FLASH_ACR = FLASH_ACR_5WS;
    RCC_CFGR = RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2; /* AHB /1, still on HSI */
    RCC_CFGR = RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2 | RCC_CFGR_SW_PLL;
    if (wait_bits(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL) != 0) {
        return -3;
    }
    return 0;
}

static void systick_init(void)
{
    SYST_RVR = SYSTICK_RELOAD;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_ENABLE_TICKINT_CORECLK;
}

__attribute__((noreturn)) static void firmware_halt(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    for (;;) {
        __asm__ volatile("wfi");
    }
}

/* sleep until an interrupt unless a frame or a tick is pending; PRIMASK closes the race
 * between the check and WFI (a pending interrupt still ends WFI, and is taken at cpsie) */
static void wait_for_event(uint32_t seen_ticks)
{
    __asm__ volatile("cpsid i" ::: "memory");
    if (can_pending() == 0u && g_ticks == seen_ticks) {
        __asm__ volatile("wfi");
    }
    __asm__ volatile("cpsie i" ::: "memory");
}

static void send_frame(const can_frame *f)
{
    for (uint32_t i = 0u; i < FIRMWARE_SEND_RETRIES; ++i) {
        if (can_send(f) != -1) {
            return;
        }
    }
    g_unsent_frames = g_unsent_frames + 1u;
}

static void send_torque(const torque_cmd *t)
{
    protocol_pack_torque(t, g_rx.last_step, g_torque_alive, g_frames);
    g_torque_alive = (uint8_t)((g_torque_alive + 1u) & 0x0Fu);
    for (uint32_t i = 0u; i < CTRL_N; ++i) {
        send_frame(&g_frames[i]);
    }
}

static uint16_t saturate_16(uint32_t value)
{
    return (uint16_t)(value > 0xFFFFu ? 0xFFFFu : value);
}

static void send_status(uint8_t page)
{
    protocol_status st;
    can_frame f;
    int32_t resets = ctrl_rlse_resets();
    protocol_status_collect(&g_rx, page, saturate_16(ctrl_saturation_total()),
                            saturate_16(resets < 0 ? 0u : (uint32_t)resets), &st);
    protocol_pack_status(&st, page, g_rx.last_step, g_status_alive, &f);
    g_status_alive = (uint8_t)((g_status_alive + 1u) & 0x0Fu);
    send_frame(&f);
}

/* the controller's step for the safe-state unit (its safe_state_controller hook), with the
 * retained state's hooks as the host's: the record found at boot restored before the first
 * step if young enough (retain_first_step), the state written after each step */
static void controller_step(void *context, const sensor_sample *in, const setpoint *sp,
                            uint16_t step, torque_cmd *out)
{
    (void)context;
    g_retain_verdict = retain_first_step(&g_retain, step);
    ctrl_step(in, sp, step, out);
    retain_save(&g_retain, step);
}

/* one control period (completed: a step completed in it): safe_state_tick */
static uint8_t tick(uint32_t completed)
{
    uint8_t fault = safe_state_tick(&g_safe, &g_rx, completed != 0u);
    g_safe_entries = g_safe.entries;
    g_fault_seen = fault;
    return fault;
}

/* one SysTick period: a period without a completed step is missing */
static void on_period(void)
{
    uint8_t completed = g_rx.completed;
    uint8_t fault = tick(completed);
    if (completed == 0u) {
        if (fault == PROTOCOL_FAULT_DEGRADED || fault == PROTOCOL_FAULT_SAFE_STATE) {
            send_status((uint8_t)PROTOCOL_PAGE_STATE);
        }
    }
}

/* the answer to a completed step; had_last: a step completed before it; advance: its index
 * less that one's */
static void on_step(uint32_t had_last, uint32_t advance)
{
    torque_cmd cmd;
    int recover = safe_state_answer(&g_safe, &g_rx, &g_sample, &g_setpoint, had_last != 0u,
                                    advance, &cmd);
    g_safe_entries = g_safe.entries;
    g_sensor_faults = g_rx.sensor_faults;
    send_torque(&cmd);
    g_steps = g_steps + 1u;
    if (g_steps % PROTOCOL_STATUS_PERIOD_STEPS == 0u) {
        send_status(g_status_page);
        g_status_page = (uint8_t)((g_status_page + 1u) % PROTOCOL_STATUS_PAGES);
    }
    if (recover) {   /* the controller has run through the window: it goes on as it is */
        safe_state_recover(&g_safe, &g_rx);
        g_recoveries = g_safe.recoveries;
        g_fault_seen = g_safe.fault_seen;
    }
}

/* the answer to a HELLO: STATUS pages IDENTITY (the digest it was built for) and CONSTANTS
 * (the digest of its constants), then every
 * controller state word in a DUMP frame, as the host does (the plant checks the pairing and
 * every word) */
static void answer_hello(void)
{
    int32_t words[CTRL_STATE_WORDS];
    size_t count = ctrl_state_words(words, CTRL_STATE_WORDS);
    g_rx.hello_reply = 0u;
    send_status((uint8_t)PROTOCOL_PAGE_IDENTITY);
    send_status((uint8_t)PROTOCOL_PAGE_CONSTANTS);
    for (size_t i = 0u; i < count; ++i) {
        can_frame f;
        protocol_pack_dump((uint16_t)i, words[i], g_dump_alive, &f);
        g_dump_alive = (uint8_t)((g_dump_alive + 1u) & 0x0Fu);
        send_frame(&f);
    }
}

static void on_frame(const can_frame *in)
{
    uint8_t had_last = g_rx.have_last;
    uint16_t previous = g_rx.last_step;
    if (protocol_feed(&g_rx, in, &g_sample, &g_setpoint) != 1) {
        if (g_rx.hello_reply != 0u) {
            answer_hello();
        }
        return;
    }
    uint16_t advance = (uint16_t)((uint32_t)g_rx.last_step - (uint32_t)previous);
    if (FIRMWARE_OPTION(lockstep) != 0u && had_last != 0u && advance > 1u) {
        safe_state_skipped(&g_safe, &g_rx, (uint32_t)advance - 1u);
        g_safe_entries = g_safe.entries;
        send_status((uint8_t)PROTOCOL_PAGE_STATE);
    }
    on_step(had_last, advance);
}

int main(int argc, char **argv)
{
    (void)argc;
    (void)argv;
    if (clock_init() != 0) {
        firmware_halt();
    }
    ctrl_init();
    g_retain_verdict = retain_open(&g_retain, retain_noinit_area());
    protocol_rx_init(&g_rx);
    g_rx.require_hello = 1u;   /* data frames only after a HELLO with this build's digest */
    safe_state_digest(&g_rx);
    safe_state_init(&g_safe, FIRMWARE_OPTION(recover_after), g_rx.fault, controller_step, NULL);
    if (can_init(CAN_MODE_NORMAL) != 0) {
        firmware_halt();
    }
    uint32_t seen_ticks = g_ticks;
    systick_init();
    for (;;) {
        uint32_t ticks = g_ticks;
        uint32_t due = ticks - seen_ticks;
        if (due != 0u) {
            seen_ticks = ticks;
            if (due > FIRMWARE_MAX_TICKS_AT_ONCE) {
                due = FIRMWARE_MAX_TICKS_AT_ONCE;
            }
            for (uint32_t k = 0u; k < due; ++k) {
                on_period();
            }
            continue;
        }
        can_frame in;
        if (can_receive(&in) == 0) {
            wait_for_event(seen_ticks);
            continue;
        }
        on_frame(&in);
    }
}
