/* retain_noinit.c: the bare-metal build's retained storage, one area in the .noinit RAM
 * section: the linker script places it outside .data and .bss (NOLOAD), so the start-up
 * neither copies nor zeroes it and a reset (watchdog, fault, the reset pin, a debugger's)
 * leaves it as it was; a power cut does not (SRAM then powers up undefined, which the
 * record's magic and CRC reject). */
#include "retain_noinit.h"

__attribute__((section(".noinit")))
static retain_area g_retained;

retain_area *retain_noinit_area(void)
{
    return &g_retained;
}
