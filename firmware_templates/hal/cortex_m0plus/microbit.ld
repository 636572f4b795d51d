/*
 * microbit.ld: linker script for a bare-metal Cortex-M0+ image, laid out for qemu-system-arm
 * -M microbit (nRF51822: a Cortex-M0, the same ARMv6-M instruction set; qemu has no M0+).
 *
 * Memory: FLASH 256 KiB at 0x00000000 (the core fetches the vector table at 0: ARMv6-M has
 * no VTOR on this part), SRAM 32 KiB at 0x20000000: the nRF51822-QFAC variant, run with
 * `-global nrf51-soc.sram-size=32768` (qemu's default is the 16 KiB variant, too small for the
 * (6,6) controller's data and stack). Another M0+ part (RP2040: 264 KiB of SRAM) needs only
 * other ORIGIN/LENGTH values.
 *
 * Stack: full descending from _estack (top of RAM) down to _sstack; its size is
 * FLEXARM_STACK_SIZE (default 8 KiB; override with -Wl,--defsym=FLEXARM_STACK_SIZE=...).
 * .data + .bss must end below _sstack (checked by ASSERT). The Cortex-M family's startup.c
 * (hal/cortex_m4) fills the stack with STACK_FILL_PATTERN at reset, copies .data, zeroes .bss.
 *
 * Symbols used by startup.c: _sidata (load address of .data in flash), _sdata/_edata,
 * _sbss/_ebss, _sstack/_estack.
 */
ENTRY(Reset_Handler)

FLEXARM_STACK_SIZE = DEFINED(FLEXARM_STACK_SIZE) ? FLEXARM_STACK_SIZE : 0x2000;

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 256K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 32K
}

_estack = ORIGIN(RAM) + LENGTH(RAM);
_sstack = _estack - FLEXARM_STACK_SIZE;

SECTIONS
{
    .isr_vector : ALIGN(4)
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : ALIGN(4)
    {
        *(.text .text.*)
        *(.glue_7) *(.glue_7t) *(.vfp11_veneer) *(.v4_bx)
        . = ALIGN(4);
    } > FLASH

    .rodata : ALIGN(4)
    {
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    /* unwind tables some libgcc objects carry; never used (no exceptions) */
    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT> FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    ASSERT(_ebss <= _sstack, "microbit.ld: .data + .bss overlap the stack")
    ASSERT((_estack & 7) == 0, "microbit.ld: stack top must be 8-byte aligned (AAPCS)")

    /DISCARD/ :
    {
        *(.init) *(.fini) *(.init_array*) *(.fini_array*) *(.preinit_array*)
    }
}
