/*
 * can_frame.h: one classic CAN frame as the firmware's drivers and protocol exchange it.
 * Plain C99. Identifier convention as SocketCAN: 11-bit standard id in bits 10..0, or a
 * 29-bit extended id in bits 28..0 with CAN_ID_EXT set.
 */
#ifndef FLEXARM_CAN_FRAME_H
#define FLEXARM_CAN_FRAME_H

#include <stdint.h>

/* the same struct as protocol/can_protocol.h, under its guard: whichever header comes first
 * defines it (C99 forbids a second identical typedef) */
#ifndef CAN_FRAME_DEFINED
#define CAN_FRAME_DEFINED
typedef struct {
    uint32_t id;     /* standard id, or extended id | CAN_ID_EXT */
    uint8_t dlc;     /* 0..8 */
    uint8_t data[8];
} can_frame;
#endif

#define CAN_ID_EXT      0x80000000u
#define CAN_STD_ID_MASK 0x000007FFu
#define CAN_EXT_ID_MASK 0x1FFFFFFFu
#define CAN_MAX_DLC     8u

#endif
