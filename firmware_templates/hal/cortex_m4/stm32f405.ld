/*
 * stm32f405.ld: linker script for a bare-metal STM32F405 (Cortex-M4), as emulated by
 * qemu-system-arm -M netduinoplus2 and as on the real part.
 *
 * Memory: FLASH 1 MiB at 0x08000000 (aliased at 0 after reset, where the core fetches the
 * vector table), SRAM 128 KiB at 0x20000000 (SRAM1 112 KiB + SRAM2 16 KiB, contiguous on the
 * real part; qemu 7.2 maps 192 KiB there, so 128 KiB is the part's figure and runs on both).
 * The 64 KiB CCM RAM at 0x10000000 is not modelled by qemu and is not used.
 *
 * Stack: full descending from _estack (top of RAM) down to _sstack; its size is
 * FLEXARM_STACK_SIZE (default 8 KiB; override with -Wl,--defsym=FLEXARM_STACK_SIZE=...).
 * .data + .bss must end below _sstack (checked by ASSERT). startup.c fills the stack with
 * STACK_FILL_PATTERN at reset, so the high-water mark can be measured (startup_stack_used()).
 *
 * Symbols used by startup.c: _sidata (load address of .data in flash), _sdata/_edata,
 * _sbss/_ebss, _sstack/_estack.
 *
 * .noinit (NOLOAD, after .bss, below the stack): RAM that the start-up neither copies nor
 * zeroes (it touches only .data, .bss and the stack), so it keeps its content across a
 * reset: the retained controller state (retain/retain_noinit.c). _snoinit/_enoinit bound it.
 */
ENTRY(Reset_Handler)

FLEXARM_STACK_SIZE = DEFINED(FLEXARM_STACK_SIZE) ? FLEXARM_STACK_SIZE : 0x2000;

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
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

    .noinit (NOLOAD) : ALIGN(4)
    {
        _snoinit = .;
        KEEP(*(.noinit .noinit.*))
        . = ALIGN(4);
        _enoinit = .;
    } > RAM

    ASSERT(_enoinit <= _sstack, "stm32f405.ld: .data + .bss + .noinit overlap the stack")
    ASSERT((_estack & 7) == 0, "stm32f405.ld: stack top must be 8-byte aligned (AAPCS)")

    /DISCARD/ :
    {
        *(.init) *(.fini) *(.init_array*) *(.fini_array*) *(.preinit_array*)
    }
}
