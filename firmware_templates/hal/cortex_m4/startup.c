/*
 * startup.c: vector table and reset handler for a bare-metal STM32F405 (Cortex-M4).
 * Plain C99 (GNU attributes for sections, weak aliases and inline asm), no libc.
 *
 * Reset_Handler: fills the stack below the current SP with STACK_FILL_PATTERN (for the
 * high-water measurement of startup_memory.c), copies .data from flash and zeroes .bss
 * (startup_init_memory, startup_memory.c) and calls
 * main(0, {NULL}) (argc 0 with argv[0] == NULL is valid C; the verification HAL takes its
 * file names from semihosting, the firmware main ignores both). If main returns, it spins.
 *
 * Every handler is a weak alias of Default_Handler (spins forever); define a function of the
 * same name (e.g. CAN1_RX0_IRQHandler in can_bxcan.c, HardFault_Handler in hal_verify.c) to
 * override it.
 */
#include <stddef.h>
#include <stdint.h>

#include "startup.h"

extern uint32_t _sstack, _estack;

int main(int argc, char **argv);

void Reset_Handler(void);
void Default_Handler(void);

#define WEAK_ALIAS __attribute__((weak, alias("Default_Handler")))

/* Cortex-M4 system exceptions */
void NMI_Handler(void) WEAK_ALIAS;
void HardFault_Handler(void) WEAK_ALIAS;
void MemManage_Handler(void) WEAK_ALIAS;
void BusFault_Handler(void) WEAK_ALIAS;
void UsageFault_Handler(void) WEAK_ALIAS;
void SVC_Handler(void) WEAK_ALIAS;
void DebugMon_Handler(void) WEAK_ALIAS;
void PendSV_Handler(void) WEAK_ALIAS;
void SysTick_Handler(void) WEAK_ALIAS;

/* STM32F405 interrupts this HAL names (every other IRQ goes to Default_Handler) */
void CAN1_TX_IRQHandler(void) WEAK_ALIAS;
void CAN1_RX0_IRQHandler(void) WEAK_ALIAS;
void CAN1_RX1_IRQHandler(void) WEAK_ALIAS;
void CAN1_SCE_IRQHandler(void) WEAK_ALIAS;

typedef void (*vector_fn)(void);

typedef struct {
    uint32_t *initial_sp;
    vector_fn exceptions[15];                 /* positions 1..15 */
    vector_fn irq[STM32F405_IRQ_COUNT];       /* positions 16..97 */
} vector_table;

#define IRQ_DEFAULTS_8 Default_Handler, Default_Handler, Default_Handler, Default_Handler, \
                       Default_Handler, Default_Handler, Default_Handler, Default_Handler

__attribute__((section(".isr_vector"), used))
const vector_table g_vector_table = {
    &_estack,
    {
        Reset_Handler,      /*  1 */
        NMI_Handler,        /*  2 */
        HardFault_Handler,  /*  3 */
        MemManage_Handler,  /*  4 */
        BusFault_Handler,   /*  5 */
        UsageFault_Handler, /*  6 */
        0, 0, 0, 0,         /*  7..10 reserved */
        SVC_Handler,        /* 11 */
        DebugMon_Handler,   /* 12 */
        0,                  /* 13 reserved */
        PendSV_Handler,     /* 14 */
        SysTick_Handler,    /* 15 */
    },
    {
        /* IRQ 0..18: WWDG .. ADC */
        IRQ_DEFAULTS_8, IRQ_DEFAULTS_8, Default_Handler, Default_Handler, Default_Handler,
        CAN1_TX_IRQHandler,  /* IRQ 19 */
        CAN1_RX0_IRQHandler, /* IRQ 20 */
        CAN1_RX1_IRQHandler, /* IRQ 21 */
        CAN1_SCE_IRQHandler, /* IRQ 22 */
        /* IRQ 23..81: EXTI9_5 .. FPU */
        IRQ_DEFAULTS_8, IRQ_DEFAULTS_8, IRQ_DEFAULTS_8, IRQ_DEFAULTS_8, IRQ_DEFAULTS_8,
        IRQ_DEFAULTS_8, IRQ_DEFAULTS_8, Default_Handler, Default_Handler, Default_Handler,
    },
};

/* an initialiser list longer than 82 IRQ slots fails to compile, a shorter one would leave
 * NULL slots: tests/test_cortex_m4_hal.py reads the linked table back and checks every slot
 * and the position of CAN1_RX0 */

void Default_Handler(void)
{
    for (;;) {
    }
}

__attribute__((optimize("no-tree-loop-distribute-patterns")))
void Reset_Handler(void)
{
    uint32_t *sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (uint32_t *p = &_sstack; p < sp; ++p) {
        *p = STACK_FILL_PATTERN;
    }
    startup_init_memory();
    static char *argv[1] = {0};
    (void)main(0, argv);
    for (;;) {
    }
}
