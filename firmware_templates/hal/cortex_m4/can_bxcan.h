/*
 * can_bxcan.h: CAN1 driver for the STM32F4 bxCAN. Plain C99, no heap.
 *
 * Bit timing: 1 Mbit/s from a 42 MHz APB1 clock (SYSCLK 168 MHz, APB1 = HCLK/4):
 * prescaler 3 -> 14 MHz time quantum, 1 + 11 + 2 = 14 tq per bit, sample point 85.7 %,
 * SJW 1 tq: BTR = 0x001A0002. Pins: PB8 = CAN1_RX, PB9 = CAN1_TX (AF9); define
 * CAN_BXCAN_PINS_PA11_PA12 to use PA11/PA12 instead.
 *
 * Receive: filter bank 0 in 32-bit mask mode accepts into FIFO0 exactly what the host build's
 * socket filter accepts: standard-id data frames whose id & CAN_FILTER_MASK equals
 * CAN_FILTER_ID (default: the protocol's block 0x100..0x13F); extended and remote frames
 * never pass. The CAN1_RX0 interrupt (IRQ 20) drains FIFO0 into a ring buffer of
 * CAN_RX_RING_SIZE frames (power of two; single producer = the ISR, single consumer = the
 * main loop; a full ring drops the new frame and counts it); it also drops (and counts) a
 * remote frame, should the filter ever let one through. Transmit: the first empty of the
 * three mailboxes.
 */
#ifndef FLEXARM_CAN_BXCAN_H
#define FLEXARM_CAN_BXCAN_H

#include <stdint.h>

#include "can_frame.h"

#ifndef CAN_RX_RING_SIZE
#define CAN_RX_RING_SIZE 16u
#endif

#ifndef CAN_FILTER_ID
#define CAN_FILTER_ID 0x100u   /* the protocol's identifier block 0x100..0x13F ... */
#endif
#ifndef CAN_FILTER_MASK
#define CAN_FILTER_MASK 0x7C0u /* ... the standard-id bits compared */
#endif

#define CAN_MODE_NORMAL   0u
#define CAN_MODE_LOOPBACK 1u /* BTR.LBKM: frames sent are received, bus ignored */
#define CAN_MODE_SILENT   2u /* BTR.SILM: listen only */

typedef struct {
    uint32_t rx_frames;    /* frames put into the ring */
    uint32_t rx_dropped;   /* frames lost because the ring was full */
    uint32_t rx_overruns;  /* FIFO0 overruns reported by the hardware */
    uint32_t rx_remote;    /* remote frames dropped by the ISR */
    uint32_t tx_frames;    /* frames handed to a mailbox */
    uint32_t tx_busy;      /* can_send calls that found no empty mailbox */
} can_stats;

/* clocks, pins, bit timing, filter, interrupt; 0 = ok, -1 = init mode not entered,
 * -2 = bus synchronisation not reached (both bounded waits, no hang) */
int can_init(uint32_t mode);
/* 0 = queued in a mailbox, -1 = all three mailboxes busy (retry), -2 = invalid frame */
int can_send(const can_frame *f);
/* 1 = a frame was taken from the ring into *f, 0 = ring empty */
int can_receive(can_frame *f);
/* frames waiting in the ring */
uint32_t can_pending(void);
/* copy of the counters */
void can_get_stats(can_stats *out);

/* the FIFO0 interrupt handler (placed at IRQ 20 by startup.c) */
void CAN1_RX0_IRQHandler(void);

#endif
