/*
 * startup.h: what startup.c offers besides the vector table.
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

/* bytes of the stack ever written since reset (high-water mark of the pattern fill) */
size_t startup_stack_used(void);
/* bytes reserved for the stack (_estack - _sstack) */
size_t startup_stack_size(void);

#endif
