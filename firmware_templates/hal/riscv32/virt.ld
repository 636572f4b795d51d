/*
 * virt.ld: linker script for a bare-metal RV32IMC image under qemu-system-riscv32 -M virt
 * -bios none, which starts at 0x80000000 whatever the ELF's entry: crt0.S's .text.start is
 * placed there first.
 *
 * Memory (qemu's 128 MiB of RAM at 0x80000000, split as a microcontroller would be): "FLASH"
 * 512 KiB at 0x80000000 (code, constants, the load image of .data), RAM 128 KiB at
 * 0x80080000. Stack: full descending from _estack (top of RAM) down to _sstack, size
 * FLEXARM_STACK_SIZE (default 8 KiB). Symbols for crt0.S and startup.c: _sidata, _sdata/_edata,
 * _sbss/_ebss, _sstack/_estack, __global_pointer$ (gp-relative addressing of small data).
 */
OUTPUT_ARCH(riscv)
ENTRY(_start)

FLEXARM_STACK_SIZE = DEFINED(FLEXARM_STACK_SIZE) ? FLEXARM_STACK_SIZE : 0x2000;

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x80000000, LENGTH = 512K
    RAM   (rwx) : ORIGIN = 0x80080000, LENGTH = 128K
}

_estack = ORIGIN(RAM) + LENGTH(RAM);
_sstack = _estack - FLEXARM_STACK_SIZE;

SECTIONS
{
    .text : ALIGN(4)
    {
        KEEP(*(.text.start))
        *(.text .text.*)
        . = ALIGN(4);
    } > FLASH

    .rodata : ALIGN(4)
    {
        *(.rodata .rodata.* .srodata .srodata.*)
        . = ALIGN(4);
    } > FLASH

    .data : ALIGN(4)
    {
        _sdata = .;
        __global_pointer$ = . + 0x800;
        *(.data .data.* .sdata .sdata.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT> FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.sbss .sbss.* .bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    ASSERT(_ebss <= _sstack, "virt.ld: .data + .bss overlap the stack")
    ASSERT((_estack & 15) == 0, "virt.ld: stack top must be 16-byte aligned (RISC-V psABI)")

    /DISCARD/ :
    {
        *(.init) *(.fini) *(.init_array*) *(.fini_array*) *(.preinit_array*) *(.eh_frame*)
    }
}
