/*
 * can_bxcan.c: CAN1 driver for the STM32F4 bxCAN, see can_bxcan.h. Plain C99 plus a GNU
 * compiler barrier; no heap, every wait bounded. Register map: RM0090 (STM32F405/407)
 * section 32.9; CAN1 at 0x40006400.
 */
#include <stddef.h>
#include <stdint.h>

#include "can_bxcan.h"
#include "startup.h"

/* ---- register map ---------------------------------------------------------------- */

typedef struct {
    volatile uint32_t TIR;  /* identifier, TXRQ */
    volatile uint32_t TDTR; /* DLC */
    volatile uint32_t TDLR; /* data bytes 0..3 */
    volatile uint32_t TDHR; /* data bytes 4..7 */
} bxcan_tx_mailbox;

typedef struct {
    volatile uint32_t RIR;
    volatile uint32_t RDTR;
    volatile uint32_t RDLR;
    volatile uint32_t RDHR;
} bxcan_fifo_mailbox;

typedef struct {
    volatile uint32_t FR1;
    volatile uint32_t FR2;
} bxcan_filter;

typedef struct {
    volatile uint32_t MCR;   /* 0x000 master control */
    volatile uint32_t MSR;   /* 0x004 master status */
    volatile uint32_t TSR;   /* 0x008 transmit status */
    volatile uint32_t RF0R;  /* 0x00C receive FIFO 0 */
    volatile uint32_t RF1R;  /* 0x010 receive FIFO 1 */
    volatile uint32_t IER;   /* 0x014 interrupt enable */
    volatile uint32_t ESR;   /* 0x018 error status */
    volatile uint32_t BTR;   /* 0x01C bit timing */
    uint32_t reserved0[88];  /* 0x020 .. 0x17F */
    bxcan_tx_mailbox tx[3];  /* 0x180 */
    bxcan_fifo_mailbox rx[2];/* 0x1B0 FIFO0, 0x1C0 FIFO1 */
    uint32_t reserved1[12];  /* 0x1D0 .. 0x1FF */
    volatile uint32_t FMR;   /* 0x200 filter master */
    volatile uint32_t FM1R;  /* 0x204 filter mode (0 = mask) */
    uint32_t reserved2;
    volatile uint32_t FS1R;  /* 0x20C filter scale (1 = 32 bit) */
    uint32_t reserved3;
    volatile uint32_t FFA1R; /* 0x214 filter FIFO assignment (0 = FIFO0) */
    uint32_t reserved4;
    volatile uint32_t FA1R;  /* 0x21C filter activation */
    uint32_t reserved5[8];
    bxcan_filter filter[28]; /* 0x240 */
} bxcan_regs;

#define OFFSET_CHECK(name, member, offset) \
    typedef char name[(offsetof(bxcan_regs, member) == (offset)) ? 1 : -1]
OFFSET_CHECK(check_btr, BTR, 0x01Cu);
OFFSET_CHECK(check_tx, tx, 0x180u);
OFFSET_CHECK(check_rx, rx, 0x1B0u);
OFFSET_CHECK(check_fmr, FMR, 0x200u);
OFFSET_CHECK(check_fa1r, FA1R, 0x21Cu);
OFFSET_CHECK(check_filter, filter, 0x240u);

#define CAN1 ((bxcan_regs *)0x40006400u)

#define CAN_MCR_INRQ  (1u << 0)
#define CAN_MCR_SLEEP (1u << 1)
#define CAN_MCR_TXFP  (1u << 2)
#define CAN_MCR_ABOM  (1u << 6)
#define CAN_MSR_INAK  (1u << 0)
#define CAN_MSR_SLAK  (1u << 1)
#define CAN_TSR_TME0  (1u << 26)
#define CAN_TSR_TME1  (1u << 27)
#define CAN_TSR_TME2  (1u << 28)
#define CAN_RF0R_FMP0 (3u << 0)
#define CAN_RF0R_FULL0 (1u << 3)
#define CAN_RF0R_FOVR0 (1u << 4)
#define CAN_RF0R_RFOM0 (1u << 5)
#define CAN_IER_FMPIE0 (1u << 1)
#define CAN_IER_FOVIE0 (1u << 3)
#define CAN_BTR_LBKM  (1u << 30)
#define CAN_BTR_SILM  (1u << 31)
#define CAN_TIR_TXRQ  (1u << 0)
#define CAN_ID_IDE    (1u << 2)
#define CAN_ID_RTR    (1u << 1)
#define CAN_FMR_FINIT (1u << 0)

/* 1 Mbit/s at APB1 = 42 MHz: BRP 3, TS1 11 tq, TS2 2 tq, SJW 1 tq */
#define CAN_APB1_HZ 42000000u
#define CAN_BRP 3u
#define CAN_TS1 11u
#define CAN_TS2 2u
#define CAN_SJW 1u
#define CAN_BTR_1MBIT (((CAN_SJW - 1u) << 24) | ((CAN_TS2 - 1u) << 20) | \
                       ((CAN_TS1 - 1u) << 16) | (CAN_BRP - 1u))
typedef char check_bitrate[(CAN_APB1_HZ / (CAN_BRP * (1u + CAN_TS1 + CAN_TS2)) == 1000000u)
                           ? 1 : -1];
typedef char check_btr_value[(CAN_BTR_1MBIT == 0x001A0002u) ? 1 : -1];

/* RCC, GPIO, NVIC */
#define RCC_AHB1ENR (*(volatile uint32_t *)0x40023830u)
#define RCC_APB1ENR (*(volatile uint32_t *)0x40023840u)
#define RCC_APB1ENR_CAN1EN (1u << 25)

typedef struct {
    volatile uint32_t MODER, OTYPER, OSPEEDR, PUPDR, IDR, ODR, BSRR, LCKR, AFR[2];
} gpio_regs;

#ifdef CAN_BXCAN_PINS_PA11_PA12
#define CAN_GPIO ((gpio_regs *)0x40020000u)
#define CAN_GPIO_EN (1u << 0)
#define CAN_PIN_RX 11u
#define CAN_PIN_TX 12u
#else
#define CAN_GPIO ((gpio_regs *)0x40020400u)
#define CAN_GPIO_EN (1u << 1)
#define CAN_PIN_RX 8u
#define CAN_PIN_TX 9u
#endif
#define GPIO_AF9_CAN1 9u

#define NVIC_ISER ((volatile uint32_t *)0xE000E100u)
#define NVIC_IPR  ((volatile uint8_t *)0xE000E400u)
#define CAN_RX0_PRIORITY 0x80u

#define CAN_WAIT_LOOPS 1000000u

#define COMPILER_BARRIER() __asm__ volatile("" ::: "memory")

/* ---- receive ring (ISR produces, main loop consumes) ------------------------------- */

typedef char check_ring_size[((CAN_RX_RING_SIZE & (CAN_RX_RING_SIZE - 1u)) == 0u &&
                              CAN_RX_RING_SIZE >= 2u) ? 1 : -1];
#define RING_MASK (CAN_RX_RING_SIZE - 1u)

static can_frame g_ring[CAN_RX_RING_SIZE];
static volatile uint32_t g_head; /* written only by the ISR */
static volatile uint32_t g_tail; /* written only by the main loop */

static volatile uint32_t g_rx_frames, g_rx_dropped, g_rx_overruns; /* ISR */
static volatile uint32_t g_rx_remote;                              /* ISR */
static volatile uint32_t g_tx_frames, g_tx_busy;                   /* main loop */

/* ---- helpers ------------------------------------------------------------------------ */

static void put_bytes(uint8_t *dst, uint32_t word)
{
    dst[0] = (uint8_t)(word & 0xFFu);
    dst[1] = (uint8_t)((word >> 8) & 0xFFu);
    dst[2] = (uint8_t)((word >> 16) & 0xFFu);
    dst[3] = (uint8_t)(word >> 24);
}

static uint32_t get_bytes(const uint8_t *src)
{
    return (uint32_t)src[0] | ((uint32_t)src[1] << 8) | ((uint32_t)src[2] << 16) |
           ((uint32_t)src[3] << 24);
}

static int wait_msr(uint32_t mask, uint32_t value)
{
    for (uint32_t i = 0u; i < CAN_WAIT_LOOPS; ++i) {
        if ((CAN1->MSR & mask) == value) {
            return 0;
        }
    }
    return -1;
}

static void pin_alternate(gpio_regs *gpio, uint32_t pin, uint32_t pull_up)
{
    uint32_t shift2 = pin * 2u;
    uint32_t shift4 = (pin & 7u) * 4u;
    gpio->MODER = (gpio->MODER & ~(3u << shift2)) | (2u << shift2);   /* alternate */
    gpio->OTYPER &= ~(1u << pin);                                      /* push-pull */
    gpio->OSPEEDR |= 3u << shift2;                                     /* very high */
    gpio->PUPDR = (gpio->PUPDR & ~(3u << shift2)) | (pull_up << shift2);
    gpio->AFR[pin >> 3] = (gpio->AFR[pin >> 3] & ~(0xFu << shift4)) | (GPIO_AF9_CAN1 << shift4);
}

/* ---- API ---------------------------------------------------------------------------- */

int can_init(uint32_t mode)
{
    RCC_AHB1ENR |= CAN_GPIO_EN;
    RCC_APB1ENR |= RCC_APB1ENR_CAN1EN;
    (void)RCC_APB1ENR; /* read back: the clock is running before the first access */
    pin_alternate(CAN_GPIO, CAN_PIN_RX, 1u);
    pin_alternate(CAN_GPIO, CAN_PIN_TX, 0u);

    g_head = 0u;
    g_tail = 0u;

    /* leave sleep, enter initialisation */
    CAN1->MCR = (CAN1->MCR & ~CAN_MCR_SLEEP) | CAN_MCR_INRQ;
    if (wait_msr(CAN_MSR_INAK | CAN_MSR_SLAK, CAN_MSR_INAK) != 0) {
        return -1;
    }
    /* automatic bus-off recovery, transmit in request order, automatic retransmission */
    CAN1->MCR = (CAN1->MCR | CAN_MCR_ABOM | CAN_MCR_TXFP) & ~CAN_MCR_SLEEP;
    uint32_t btr = CAN_BTR_1MBIT;
    if ((mode & CAN_MODE_LOOPBACK) != 0u) {
        btr |= CAN_BTR_LBKM;
    }
    if ((mode & CAN_MODE_SILENT) != 0u) {
        btr |= CAN_BTR_SILM;
    }
    CAN1->BTR = btr;

    /* filter bank 0: 32-bit mask mode into FIFO0, what the host's socket filter passes:
     * standard data frames with (id & CAN_FILTER_MASK) == CAN_FILTER_ID (the protocol's
     * block 0x100..0x13F); IDE and RTR are compared too, so extended and remote frames
     * never reach the FIFO (RM0090 32.7.4: STID in bits 31:21, IDE bit 2, RTR bit 1) */
    CAN1->FMR |= CAN_FMR_FINIT;
    CAN1->FA1R &= ~1u;
    CAN1->FS1R |= 1u;
    CAN1->FM1R &= ~1u;
    CAN1->FFA1R &= ~1u;
    CAN1->filter[0].FR1 = CAN_FILTER_ID << 21;
    CAN1->filter[0].FR2 = (CAN_FILTER_MASK << 21) | CAN_ID_IDE | CAN_ID_RTR;
    CAN1->FA1R |= 1u;
    CAN1->FMR &= ~CAN_FMR_FINIT;

    CAN1->IER = CAN_IER_FMPIE0 | CAN_IER_FOVIE0;
    NVIC_IPR[CAN1_RX0_IRQn] = CAN_RX0_PRIORITY;
    NVIC_ISER[CAN1_RX0_IRQn >> 5] = 1u << (CAN1_RX0_IRQn & 31);

    /* leave initialisation: needs 11 recessive bits on the bus */
    CAN1->MCR &= ~CAN_MCR_INRQ;
    if (wait_msr(CAN_MSR_INAK, 0u) != 0) {
        return -2;
    }
    return 0;
}

int can_send(const can_frame *f)
{
    uint32_t tir;
    if (f->dlc > CAN_MAX_DLC) {
        return -2;
    }
    if ((f->id & CAN_ID_EXT) != 0u) {
        tir = ((f->id & CAN_EXT_ID_MASK) << 3) | CAN_ID_IDE;
    } else {
        if (f->id > CAN_STD_ID_MASK) {
            return -2;
        }
        tir = f->id << 21;
    }
    uint32_t tsr = CAN1->TSR;
    uint32_t box;
    if ((tsr & CAN_TSR_TME0) != 0u) {
        box = 0u;
    } else if ((tsr & CAN_TSR_TME1) != 0u) {
        box = 1u;
    } else if ((tsr & CAN_TSR_TME2) != 0u) {
        box = 2u;
    } else {
        g_tx_busy = g_tx_busy + 1u;
        return -1;
    }
    CAN1->tx[box].TDTR = f->dlc;
    CAN1->tx[box].TDLR = get_bytes(&f->data[0]);
    CAN1->tx[box].TDHR = get_bytes(&f->data[4]);
    CAN1->tx[box].TIR = tir | CAN_TIR_TXRQ;
    g_tx_frames = g_tx_frames + 1u;
    return 0;
}

int can_receive(can_frame *f)
{
    uint32_t tail = g_tail;
    if (g_head == tail) {
        return 0;
    }
    COMPILER_BARRIER(); /* read the slot only after seeing the ISR's head */
    const can_frame *slot = &g_ring[tail & RING_MASK];
    f->id = slot->id;
    f->dlc = slot->dlc;
    for (uint32_t i = 0u; i < CAN_MAX_DLC; ++i) {
        f->data[i] = slot->data[i];
    }
    COMPILER_BARRIER(); /* free the slot only after copying it */
    g_tail = tail + 1u;
    return 1;
}

uint32_t can_pending(void)
{
    return g_head - g_tail;
}

void can_get_stats(can_stats *out)
{
    out->rx_frames = g_rx_frames;
    out->rx_dropped = g_rx_dropped;
    out->rx_overruns = g_rx_overruns;
    out->rx_remote = g_rx_remote;
    out->tx_frames = g_tx_frames;
    out->tx_busy = g_tx_busy;
}

void CAN1_RX0_IRQHandler(void)
{
    /* FIFO0 is 3 deep: at most 3 frames per entry, the IRQ stays pending if more arrive */
    for (uint32_t n = 0u; n < 3u && (CAN1->RF0R & CAN_RF0R_FMP0) != 0u; ++n) {
        uint32_t rir = CAN1->rx[0].RIR;
        uint32_t rdtr = CAN1->rx[0].RDTR;
        uint32_t rdlr = CAN1->rx[0].RDLR;
        uint32_t rdhr = CAN1->rx[0].RDHR;
        CAN1->RF0R = CAN_RF0R_RFOM0; /* release the FIFO output mailbox */
        if ((rir & CAN_ID_RTR) != 0u) {
            /* a remote frame carries no data: never queued (the filter already stops
             * them; this holds if the filter is ever opened) */
            g_rx_remote = g_rx_remote + 1u;
            continue;
        }

        uint32_t head = g_head;
        if (head - g_tail >= CAN_RX_RING_SIZE) {
            g_rx_dropped = g_rx_dropped + 1u;
            continue;
        }
        can_frame *slot = &g_ring[head & RING_MASK];
        if ((rir & CAN_ID_IDE) != 0u) {
            slot->id = ((rir >> 3) & CAN_EXT_ID_MASK) | CAN_ID_EXT;
        } else {
            slot->id = (rir >> 21) & CAN_STD_ID_MASK;
        }
        uint32_t dlc = rdtr & 0xFu;
        slot->dlc = (uint8_t)(dlc > CAN_MAX_DLC ? CAN_MAX_DLC : dlc);
        put_bytes(&slot->data[0], rdlr);
        put_bytes(&slot->data[4], rdhr);
        COMPILER_BARRIER(); /* publish the slot before the index */
        g_head = head + 1u;
        g_rx_frames = g_rx_frames + 1u;
    }
    uint32_t rf0r = CAN1->RF0R;
    if ((rf0r & CAN_RF0R_FOVR0) != 0u) {
        g_rx_overruns = g_rx_overruns + 1u;
        CAN1->RF0R = CAN_RF0R_FOVR0 | CAN_RF0R_FULL0; /* rc_w1: clear both flags */
    } else if ((rf0r & CAN_RF0R_FULL0) != 0u) {
        CAN1->RF0R = CAN_RF0R_FULL0;
    }
}
