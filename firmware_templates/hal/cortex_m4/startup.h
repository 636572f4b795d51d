/*
 * startup.h: what startup.c and startup_memory.c offer besides the vector table (the
 * stack measurement and the memory set-up are shared by riscv32's start-up).
 * Plain C99, no libc; target: STM32F405 (Cortex-M4), linker script stm32f405.ld.
 */
#ifndef FLEXARM_STARTUP_H
#define FLEXARM_STARTUP_H

#include <stddef.h>
#include <stdint.h>

/* word written over the whole stack at reset, before main */
#define STACK_FILL_PATTERN 0xA5C3E187u

/* STM32F405 IRQ numbers used by this HAL (position in the vector table = 16 + IRQn) */
#define CAN1_TX_IRQn  19
#define CAN1_RX0_IRQn 20
#define CAN1_RX1_IRQn 21
#define CAN1_SCE_IRQn 22
#define STM32F405_IRQ_COUNT 82

/* startup_memory.c: copy .data from its load address, zero .bss (reset, after the fill) */
void startup_init_memory(void);
/* bytes of the stack ever written since reset (high-water mark of the pattern fill) */
size_t startup_stack_used(void);
/* bytes reserved for the stack (_estack - _sstack) */
size_t startup_stack_size(void);

#endif
