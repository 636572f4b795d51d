/*
 * an505.ld: linker script for a bare-metal Cortex-M33 image, laid out for qemu-system-arm
 * -M mps2-an505 (the Arm MPS2 FPGA image AN505: a Cortex-M33 that boots in the Secure state).
 *
 * Memory (Secure aliases): FLASH = SSRAM1, 4 MiB at 0x10000000, where the core fetches the
 * vector table after reset; RAM = SSRAM2 and SSRAM3, 4 MiB contiguous at 0x38000000.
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
    FLASH (rx)  : ORIGIN = 0x10000000, LENGTH = 4096K
    RAM   (rwx) : ORIGIN = 0x38000000, LENGTH = 4096K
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

    ASSERT(_ebss <= _sstack, "an505.ld: .data + .bss overlap the stack")
    ASSERT((_estack & 7) == 0, "an505.ld: stack top must be 8-byte aligned (AAPCS)")

    /DISCARD/ :
    {
        *(.init) *(.fini) *(.init_array*) *(.fini_array*) *(.preinit_array*)
    }
}
