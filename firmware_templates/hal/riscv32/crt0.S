/*
 * crt0.S: reset entry of a bare-metal RV32IMC image (qemu-system-riscv32 -M virt -bios none
 * jumps to 0x80000000, where virt.ld puts .text.start). Sets gp and sp, points mtvec at
 * riscv_trap_entry and calls startup_reset (startup.c), which never returns.
 *
 * -march=rv32imc has no Zicsr (gcc 12 splits it out), yet -march=rv32imc_zicsr selects the
 * rv64 multilib and the link fails: the one csrw is assembled with Zicsr enabled locally.
 */
    .section .text.start, "ax"
    .globl _start
_start:
    .option push
    .option norelax
    la gp, __global_pointer$
    .option pop
    la sp, _estack
    la t0, riscv_trap_entry
    .option push
    .option arch, +zicsr
    csrw mtvec, t0
    .option pop
    call startup_reset
1:  j 1b

/* any trap (illegal instruction, misaligned or faulting access, ecall): a fresh stack, then
 * riscv_trap (startup.c), which ends the run; mtvec needs a 4-aligned address (direct mode) */
    .balign 4
    .globl riscv_trap_entry
riscv_trap_entry:
    la sp, _estack
    call riscv_trap
2:  j 2b
