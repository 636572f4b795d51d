"""The Cortex-M4 HAL (firmware_templates/hal/cortex_m4/) and codegen/emulator.py.

Independent of the real core: a stub core (tau[i] = q[i] + p[i] wrapping; state words: the
step counter and the truncated mean of delta[0], an int64 division that calls libgcc's
__aeabi_ldivmod; one saturation counter: the wraps) and a stub verify_main (the README's
record format; a truncated last record exits 3) are written to a temporary folder and built
with the firmware flags. The firmware main loop is built against a stub protocol with the
API of protocol/can_protocol.h, and once against the real generated protocol.
"""

from __future__ import annotations

import os
import random
import struct
import subprocess
from pathlib import Path

import jinja2
import pytest

from codegen import emulator

HAL = Path(__file__).resolve().parents[1] / "firmware_templates" / "hal" / "cortex_m4"
CC = "arm-none-eabi-gcc"
CFLAGS = ["-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2", "-ffreestanding",
          "-ffunction-sections", "-fdata-sections", "-Wall", "-Wextra", "-Wpedantic",
          "-Wconversion", "-Wsign-conversion", "-Werror"]
LDFLAGS = ["-nostdlib", "-T", str(HAL / "stm32f405.ld"), "-Wl,--gc-sections"]
LDLIBS = ["-lgcc"]
N, M = 2, 1
RECORD = 4 * (2 * N + M)

pytestmark = pytest.mark.needs(CC, emulator.QEMU)

STUB_CTRL_H = """\
#ifndef CTRL_H
#define CTRL_H
#include <stddef.h>
#include <stdint.h>
#define CTRL_N 2
#define CTRL_M 1
#define CTRL_STATE_WORDS 2 /* as ctrl_config.h defines it (the protocol's state digest) */
typedef struct { int32_t q[CTRL_N]; int32_t delta[CTRL_M]; } sensor_sample;
typedef struct { int32_t p[CTRL_N]; } setpoint;
typedef struct { int32_t tau[CTRL_N]; } torque_cmd;
void ctrl_init(void);
void ctrl_step(const sensor_sample *in, const setpoint *sp, uint16_t step, torque_cmd *out);
void ctrl_resume(void);
void ctrl_applied_torque(const torque_cmd *applied);
size_t ctrl_state_words(int32_t *out, size_t capacity);
#define CTRL_CONSTANT_WORDS 1
size_t ctrl_constant_words(int32_t *out, size_t capacity);
size_t ctrl_constant_words_from(int32_t *out, size_t first, size_t capacity);
#define CTRL_RETAIN_WORDS 1
size_t ctrl_retained_words(int32_t *out, size_t capacity);
int ctrl_restore(const int32_t *words, size_t count);
size_t ctrl_saturation_counts(uint32_t *out, size_t capacity);
uint32_t ctrl_saturation_total(void);
int32_t ctrl_rlse_resets(void);
#endif
"""

STUB_CTRL_C = """\
#include "ctrl.h"
static struct { int32_t steps; int64_t sum; int32_t mean; uint32_t wraps; } s;
void ctrl_init(void) { s.steps = 0; s.sum = 0; s.mean = 0; s.wraps = 0u; }
void ctrl_resume(void) { }
void ctrl_step(const sensor_sample *in, const setpoint *sp, uint16_t step, torque_cmd *out)
{
    (void)step;
    for (int i = 0; i < CTRL_N; ++i) {
        int64_t exact = (int64_t)in->q[i] + (int64_t)sp->p[i];
        uint32_t sum = (uint32_t)in->q[i] + (uint32_t)sp->p[i];
        out->tau[i] = (int32_t)sum;
        if (exact != (int64_t)out->tau[i]) {
            s.wraps++;
        }
    }
    s.steps++;
    s.sum += in->delta[0];
    s.mean = (int32_t)(s.sum / (int64_t)s.steps);
}
uint32_t ctrl_saturation_total(void) { return s.wraps; }
int32_t ctrl_rlse_resets(void) { return 0; }
size_t ctrl_state_words(int32_t *out, size_t capacity)
{
    if (capacity >= 2u) { out[0] = s.steps; out[1] = s.mean; }
    return 2u;
}
size_t ctrl_saturation_counts(uint32_t *out, size_t capacity)
{
    if (capacity >= 1u) { out[0] = s.wraps; }
    return 1u;
}
size_t ctrl_constant_words(int32_t *out, size_t capacity)
{
    (void)out;
    (void)capacity;
    return 0u;
}
size_t ctrl_constant_words_from(int32_t *out, size_t first, size_t capacity)
{
    (void)out;
    (void)first;
    (void)capacity;
    return 0u;
}
size_t ctrl_retained_words(int32_t *out, size_t capacity)
{
    if (capacity >= 1u) { out[0] = s.mean; }
    return 1u;
}
int ctrl_restore(const int32_t *words, size_t count)
{
    if (count != 1u) { return 1; }
    s.mean = words[0];
    return 0;
}
void ctrl_applied_torque(const torque_cmd *applied)
{
    (void)applied;
}
"""

STUB_HAL_VERIFY_H = """\
#ifndef HAL_VERIFY_H
#define HAL_VERIFY_H
#include <stddef.h>
int hal_verify_begin(int argc, char **argv);
size_t hal_verify_read(void *buf, size_t len);
int hal_verify_write(const void *buf, size_t len);
void hal_verify_end(int status);
#endif
"""

STUB_VERIFY_MAIN_C = """\
#include <stddef.h>
#include <stdint.h>
#include "ctrl.h"
#include "hal_verify.h"
int main(int argc, char **argv)
{
    sensor_sample in;
    setpoint sp;
    torque_cmd out;
    int32_t words[8];
    uint32_t sats[8];
    if (hal_verify_begin(argc, argv) != 0) { hal_verify_end(2); return 2; }
    ctrl_init();
    for (;;) {
        size_t a = hal_verify_read(&in, sizeof in);
        if (a == 0u) { break; }
        size_t b = hal_verify_read(&sp, sizeof sp);
        if (a != sizeof in || b != sizeof sp) { hal_verify_end(3); return 3; }
        ctrl_step(&in, &sp, (uint16_t)0u, &out);
        size_t nw = ctrl_state_words(words, 8u);
        size_t ns = ctrl_saturation_counts(sats, 8u);
        if (hal_verify_write(&out, sizeof out) != 0 || hal_verify_write(words, nw * 4u) != 0
            || hal_verify_write(sats, ns * 4u) != 0) { hal_verify_end(4); return 4; }
    }
    hal_verify_end(0);
    return 0;
}
"""

# the subset of protocol/can_protocol.h that main_firmware.c uses, with trivial bodies
STUB_PROTOCOL_H = """\
#ifndef CAN_PROTOCOL_H
#define CAN_PROTOCOL_H
#include <stddef.h>
#include <stdint.h>
#include "ctrl.h"
#ifndef CAN_FRAME_DEFINED
#define CAN_FRAME_DEFINED
typedef struct { uint32_t id; uint8_t dlc; uint8_t data[8]; } can_frame;
#endif
#define PROTOCOL_STATUS_PERIOD_STEPS 1u
#define PROTOCOL_STATUS_PAGES 7u
#define PROTOCOL_FAULT_WAITING 0u
#define PROTOCOL_FAULT_OK 1u
#define PROTOCOL_FAULT_DEGRADED 2u
#define PROTOCOL_FAULT_SAFE_STATE 3u
#define PROTOCOL_SAFE_AFTER_MISSING 4u
#define PROTOCOL_PAGE_STATE 0u
#define PROTOCOL_PAGE_IDENTITY 7u
#define PROTOCOL_PAGE_CONSTANTS 10u
typedef struct {
    uint32_t arrived; uint16_t last_step; uint8_t have_last; uint8_t completed; uint8_t fault;
    uint8_t missing_periods; uint8_t require_hello; uint8_t hello_reply; uint16_t sensor_faults;
} protocol_rx;
typedef struct { uint8_t fault; uint16_t saturations; uint16_t rlse_resets; } protocol_status;
void protocol_rx_init(protocol_rx *rx);
int protocol_feed(protocol_rx *rx, const can_frame *f, sensor_sample *s, setpoint *p);
uint8_t protocol_tick(protocol_rx *rx);
void protocol_pack_torque(const torque_cmd *t, uint16_t step, uint8_t alive,
                          can_frame out[CTRL_N]);
uint16_t protocol_saturation_total(const uint32_t *counts, size_t count);
void protocol_status_collect(const protocol_rx *rx, uint8_t page, uint16_t saturations,
                             uint16_t rlse_resets, protocol_status *st);
void protocol_pack_status(const protocol_status *st, uint8_t page, uint16_t step, uint8_t alive,
                          can_frame *out);
void protocol_pack_dump(uint16_t index, int32_t word, uint8_t alive, can_frame *out);
#define PROTOCOL_CONFIG_DIGEST 0x12345678u
uint32_t protocol_crc32(const int32_t *words, size_t count);
uint32_t protocol_crc32_constants(const int32_t *tail, size_t count);
#endif
"""

STUB_PROTOCOL_C = """\
#include "can_protocol.h"
uint32_t protocol_crc32(const int32_t *words, size_t count)
{
    uint32_t sum = 0u;
    for (size_t i = 0u; i < count; ++i) { sum += (uint32_t)words[i]; }
    return sum;
}
uint32_t protocol_crc32_constants(const int32_t *tail, size_t count)
{
    return protocol_crc32(tail, count);
}
void protocol_rx_init(protocol_rx *rx)
{
    rx->arrived = 0u; rx->last_step = 0u; rx->have_last = 0u; rx->completed = 0u;
    rx->fault = 0u; rx->missing_periods = 0u; rx->require_hello = 0u; rx->hello_reply = 0u;
}
int protocol_feed(protocol_rx *rx, const can_frame *f, sensor_sample *s, setpoint *p)
{
    uint32_t slot = f->id & 7u;
    int32_t v = (int32_t)f->data[4];
    if (slot < CTRL_N) { s->q[slot] = v; }
    else if (slot < CTRL_N + CTRL_M) { s->delta[slot - CTRL_N] = v; }
    else if (slot < 2u * CTRL_N + CTRL_M) { p->p[slot - CTRL_N - CTRL_M] = v; }
    else { return -1; }
    rx->arrived |= 1u << slot;
    if (rx->arrived != (1u << (2u * CTRL_N + CTRL_M)) - 1u) { return 0; }
    rx->arrived = 0u;
    rx->last_step = (uint16_t)(rx->last_step + 1u);
    rx->have_last = 1u;
    rx->completed = 1u;
    return 1;
}
uint8_t protocol_tick(protocol_rx *rx) { return rx->fault; }
void protocol_pack_torque(const torque_cmd *t, uint16_t step, uint8_t alive,
                          can_frame out[CTRL_N])
{
    for (uint32_t i = 0u; i < CTRL_N; ++i) {
        out[i].id = 0x100u + i;
        out[i].dlc = 8u;
        out[i].data[0] = alive;
        out[i].data[1] = (uint8_t)(step & 0xFFu);
        for (uint32_t k = 0u; k < 4u; ++k) {
            out[i].data[2u + k] = (uint8_t)(((uint32_t)t->tau[i] >> (8u * k)) & 0xFFu);
        }
        out[i].data[6] = 0u;
        out[i].data[7] = 0u;
    }
}
uint16_t protocol_saturation_total(const uint32_t *counts, size_t count)
{
    return count > 0u ? (uint16_t)(counts[0] & 0xFFFFu) : 0u;
}
void protocol_status_collect(const protocol_rx *rx, uint8_t page, uint16_t saturations,
                             uint16_t rlse_resets, protocol_status *st)
{
    (void)page;
    st->fault = rx->fault;
    st->saturations = saturations;
    st->rlse_resets = rlse_resets;
}
void protocol_pack_status(const protocol_status *st, uint8_t page, uint16_t step, uint8_t alive,
                          can_frame *out)
{
    out->id = 0x130u;
    out->dlc = 8u;
    out->data[0] = alive;
    out->data[1] = page;
    out->data[2] = (uint8_t)(step & 0xFFu);
    out->data[3] = st->fault;
    out->data[4] = (uint8_t)(st->saturations & 0xFFu);
    out->data[5] = (uint8_t)(st->rlse_resets & 0xFFu);
    out->data[6] = 0u;
    out->data[7] = 0u;
}
void protocol_pack_dump(uint16_t index, int32_t word, uint8_t alive, can_frame *out)
{
    out->id = 0x131u;
    out->dlc = 8u;
    out->data[0] = alive;
    out->data[1] = (uint8_t)(index & 0xFFu);
    for (uint32_t k = 0u; k < 4u; ++k) {
        out->data[2u + k] = (uint8_t)(((uint32_t)word >> (8u * k)) & 0xFFu);
    }
    out->data[6] = 0u;
    out->data[7] = 0u;
}
"""

# the subset of safe_state/safe_state.h that main_firmware.c uses: the controller's step as
# it is, a tick that is protocol_tick (the policy itself is tested in tests/test_safe_state.py)
STUB_SAFE_STATE_H = """\
#ifndef SAFE_STATE_H
#define SAFE_STATE_H
#include <stdint.h>
#include "can_protocol.h"
#include "ctrl.h"
#define SAFE_DEFAULT_RECOVER_AFTER 5u
typedef void (*safe_state_controller)(void *context, const sensor_sample *in,
                                      const setpoint *sp, uint16_t step, torque_cmd *out);
typedef struct {
    safe_state_controller controller; void *context;
    uint32_t entries; uint32_t recoveries; uint8_t fault_seen;
} safe_state;
void safe_state_init(safe_state *s, uint32_t recover_after, uint8_t fault,
                     safe_state_controller controller, void *context);
uint8_t safe_state_tick(safe_state *s, protocol_rx *rx, int completed);
void safe_state_skipped(safe_state *s, protocol_rx *rx, uint32_t gap);
int safe_state_answer(safe_state *s, protocol_rx *rx, const sensor_sample *in,
                      const setpoint *sp, int had_last, uint32_t advance, torque_cmd *out);
void safe_state_recover(safe_state *s, protocol_rx *rx);
void safe_state_digest(protocol_rx *rx);
#endif
"""

STUB_SAFE_STATE_C = """\
#include "safe_state.h"
void safe_state_init(safe_state *s, uint32_t recover_after, uint8_t fault,
                     safe_state_controller controller, void *context)
{
    (void)recover_after;
    s->controller = controller; s->context = context;
    s->entries = 0u; s->recoveries = 0u; s->fault_seen = fault;
}
uint8_t safe_state_tick(safe_state *s, protocol_rx *rx, int completed)
{
    (void)completed;
    s->fault_seen = protocol_tick(rx);
    return s->fault_seen;
}
void safe_state_skipped(safe_state *s, protocol_rx *rx, uint32_t gap)
{
    (void)s; (void)rx; (void)gap;
}
int safe_state_answer(safe_state *s, protocol_rx *rx, const sensor_sample *in,
                      const setpoint *sp, int had_last, uint32_t advance, torque_cmd *out)
{
    (void)had_last; (void)advance;
    s->controller(s->context, in, sp, rx->last_step, out);
    return 0;
}
void safe_state_recover(safe_state *s, protocol_rx *rx)
{
    (void)s; (void)rx;
}
void safe_state_digest(protocol_rx *rx)
{
    (void)rx;
}
"""

VERIFY_HAL = ["startup.c", "startup_memory.c", "semihost.c", "hal_verify.c", "libc_min.c"]
FIRMWARE_HAL = ["startup.c", "startup_memory.c", "can_bxcan.c", "main_firmware.c", "libc_min.c"]
#: the retained-state unit the firmware image links (its .noinit storage)
RETAIN = HAL.parents[1] / "retain"
FIRMWARE_RETAIN = [str(RETAIN / f) for f in ("retain.c", "retain_noinit.c")]
#: the safe-state unit (the real one beside the real protocol; a stub beside the stub's)
SAFE_STATE = HAL.parents[1] / "safe_state"


# ---- the Python side of the stub ------------------------------------------------------------

def wrap32(v: int) -> int:
    return (v + 2**31) % 2**32 - 2**31


def trunc_div(a: int, b: int) -> int:
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


def stub_model(records: list[tuple[int, ...]]) -> bytes:
    """What the stub verification ELF writes: tau[2], steps, mean, wraps per record."""
    steps = total = wraps = 0
    out = []
    for q0, q1, d0, p0, p1 in records:
        tau = []
        for q, p in ((q0, p0), (q1, p1)):
            tau.append(wrap32(q + p))
            wraps += tau[-1] != q + p
        steps += 1
        total += d0
        out.append(struct.pack("<4iI", *tau, steps, trunc_div(total, steps), wraps))
    return b"".join(out)


def make_records(count: int, seed: int = 7) -> list[tuple[int, ...]]:
    rng = random.Random(seed)
    extremes = [-(2**31), 2**31 - 1, -1, 0, 1]
    return [tuple(rng.choice(extremes) if rng.random() < 0.2 else rng.randint(-(2**31), 2**31 - 1)
                  for _ in range(2 * N + M)) for _ in range(count)]


def pack(records) -> bytes:
    return b"".join(struct.pack("<5i", *r) for r in records)


# ---- building -------------------------------------------------------------------------------

def compile_c(args: list[str], cwd: Path) -> None:
    completed = subprocess.run([CC, *CFLAGS, *args], cwd=cwd, capture_output=True, text=True,
                               check=False)
    output = (completed.stdout + completed.stderr).strip()
    assert completed.returncode == 0 and not output, f"{' '.join(args)}:\n{output}"


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("m4")
    for folder, files in {"core": {"ctrl.h": STUB_CTRL_H, "ctrl.c": STUB_CTRL_C},
                          "verify": {"hal_verify.h": STUB_HAL_VERIFY_H,
                                     "verify_main.c": STUB_VERIFY_MAIN_C},
                          "protocol": {"can_protocol.h": STUB_PROTOCOL_H,
                                       "can_protocol.c": STUB_PROTOCOL_C},
                          "safe_state": {"safe_state.h": STUB_SAFE_STATE_H,
                                         "safe_state.c": STUB_SAFE_STATE_C}}.items():
        (root / folder).mkdir()
        for name, text in files.items():
            (root / folder / name).write_text(text)
    include = ["-Icore", "-Iverify", "-Iprotocol", "-Isafe_state", f"-I{HAL}", f"-I{RETAIN}"]
    verify_sources = [str(HAL / f) for f in VERIFY_HAL] + ["core/ctrl.c", "verify/verify_main.c"]
    firmware_sources = ([str(HAL / f) for f in FIRMWARE_HAL] + FIRMWARE_RETAIN
                        + ["core/ctrl.c", "protocol/can_protocol.c", "safe_state/safe_state.c"])
    compile_c([*include, *LDFLAGS, "-o", "verify.elf", *verify_sources, *LDLIBS], root)
    compile_c([*include, *LDFLAGS, "-o", "firmware.elf", *firmware_sources, *LDLIBS], root)
    objects = []
    for source in sorted(set(verify_sources + firmware_sources)):
        obj = root / (Path(source).stem + ".o")
        compile_c([*include, "-c", source, "-o", str(obj)], root)
        objects.append(obj)
    return {"root": root, "verify": root / "verify.elf", "firmware": root / "firmware.elf",
            "objects": objects}


# ---- verification ELF under qemu ------------------------------------------------------------

def test_verify_elf_under_qemu_matches_the_model(built):
    root = built["root"]
    records = make_records(20)
    (root / "in20.bin").write_bytes(pack(records))
    status, _, stderr = emulator.run_qemu(built["verify"], ["verify", "in20.bin", "out20.bin"],
                                          cwd=root, timeout=30)   # a hang is a failure
    assert status == 0, stderr
    assert stderr == ""
    assert (root / "out20.bin").read_bytes() == stub_model(records)


def test_exit_status_is_passed_back(built):
    root = built["root"]
    records = make_records(20, seed=3)
    (root / "short.bin").write_bytes(pack(records) + b"\x01\x02\x03")  # truncated 21st record
    status, _, _ = emulator.run_qemu(built["verify"], ["verify", "short.bin", "short.out"],
                                     cwd=root, timeout=30)
    assert status == 3
    assert (root / "short.out").read_bytes() == stub_model(records)  # flushed before exit
    status, _, stderr = emulator.run_qemu(built["verify"], ["verify", "absent.bin", "x.out"],
                                          cwd=root, timeout=30)
    assert status == 2
    assert "cannot open input" in stderr
    status, _, stderr = emulator.run_qemu(built["verify"], ["verify"], cwd=root, timeout=30)
    assert status == 2 and "usage" in stderr


def test_run_verify_elf_and_stack_report(built, tmp_path):
    records = make_records(5, seed=11)
    (tmp_path / "in.bin").write_bytes(pack(records))
    emulator.run_verify_elf(built["verify"], tmp_path / "in.bin", tmp_path / "out.bin")
    assert (tmp_path / "out.bin").read_bytes() == stub_model(records)
    with pytest.raises(RuntimeError, match="exit status 2"):
        emulator.run_verify_elf(built["verify"], tmp_path / "absent.bin", tmp_path / "o.bin")
    status, _, stderr = emulator.run_qemu(built["verify"], ["verify", "in.bin", "o.bin", "stack"],
                                          cwd=tmp_path, timeout=30)
    assert status == 0
    used = emulator.parse_stack_report(stderr)
    assert used is not None and 16 <= used < 2048
    with pytest.raises(ValueError):
        emulator.semihosting_config(["a b"])
    assert emulator.semihosting_config(["x,y"]).endswith("arg=x,,y")


def test_timeout_leaves_nothing_running(built):
    # the firmware never ends under qemu (no RCC model: clock_init fails, it halts in WFI)
    elf = built["firmware"]
    with pytest.raises(subprocess.TimeoutExpired):
        emulator.run_qemu(elf, ["firmware"], cwd=built["root"], timeout=1.0)
    assert no_qemu_running(elf)


def no_qemu_running(elf: Path) -> bool:
    """No qemu process (zombies aside) has ``elf`` on its command line."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().split(b"\0")
            status = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if status != "Z" and cmdline and b"qemu" in cmdline[0] and \
                str(elf.resolve()).encode() in cmdline:
            return False
    return True


# ---- the images -----------------------------------------------------------------------------

def vector_table(elf: Path) -> tuple[list[int], dict[str, int]]:
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as stream:
        image = ELFFile(stream)
        data = image.get_section_by_name(".isr_vector").data()
        symbols = {s.name: s["st_value"] for s in image.get_section_by_name(".symtab")
                   .iter_symbols() if s.name}
    return list(struct.unpack(f"<{len(data) // 4}I", data)), symbols


def test_vector_tables(built):
    vectors, sym = vector_table(built["firmware"])
    assert len(vectors) == 16 + 82
    assert vectors[0] == sym["_estack"] == 0x2002_0000
    assert vectors[1] == sym["Reset_Handler"] | 1
    assert vectors[15] == sym["SysTick_Handler"] | 1 != sym["Default_Handler"] | 1
    assert vectors[16 + 20] == sym["CAN1_RX0_IRQHandler"] | 1 != sym["Default_Handler"] | 1
    assert all(v & 1 for i, v in enumerate(vectors[1:], 1) if i not in (7, 8, 9, 10, 13))
    assert all(vectors[i] == 0 for i in (7, 8, 9, 10, 13))
    assert all(v == sym["Default_Handler"] | 1 for i, v in enumerate(vectors[16:])
               if i not in (19, 20, 21, 22))
    verify_vectors, vsym = vector_table(built["verify"])
    assert verify_vectors[3] == vsym["HardFault_Handler"] | 1 != vsym["Default_Handler"] | 1
    assert vsym["_sidata"] >= 0x0800_0000 and vsym["_sdata"] >= 0x2000_0000


def test_firmware_variants_compile(built):
    root = built["root"]
    include = ["-Icore", "-Iprotocol", "-Isafe_state", f"-I{HAL}", f"-I{RETAIN}"]
    compile_c([*include, "-DCAN_BXCAN_PINS_PA11_PA12", "-DCAN_RX_RING_SIZE=32u", "-c",
               str(HAL / "can_bxcan.c"), "-o", "can_pa.o"], root)
    compile_c([*include, "-DFIRMWARE_CLOCK_HSI", "-DFIRMWARE_PERIOD_US=1000u", "-c",
               str(HAL / "main_firmware.c"), "-o", "main_hsi.o"], root)


def test_firmware_against_the_real_protocol(built, tmp_path):
    from codegen.protocol import describe_protocol
    from codegen.safe_state import template_context as safe_state_context

    context = describe_protocol(N, M, endpoint_frac=16, torque_frac=16).template_context()
    templates = HAL.parents[1]
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates)),
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True, keep_trailing_newline=True)
    (tmp_path / "protocol").mkdir()
    for name in ("can_protocol.h", "can_protocol.c"):
        text = env.get_template(f"protocol/{name}.j2").render(**context)
        (tmp_path / "protocol" / name).write_text(text)
    (tmp_path / "safe_state").mkdir()
    config = env.get_template("safe_state/safe_state_config.h.j2").render(
        safe_state=safe_state_context())
    (tmp_path / "safe_state" / "safe_state_config.h").write_text(config)
    core = built["root"] / "core"
    compile_c([f"-I{core}", "-Iprotocol", "-Isafe_state", f"-I{SAFE_STATE}", f"-I{HAL}",
               f"-I{RETAIN}", *LDFLAGS, "-o", "fw.elf",
               *[str(HAL / f) for f in FIRMWARE_HAL], *FIRMWARE_RETAIN, str(core / "ctrl.c"),
               "protocol/can_protocol.c", str(SAFE_STATE / "safe_state.c"), *LDLIBS], tmp_path)
    assert emulator.float_helpers(tmp_path / "fw.elf") == []


def test_no_floating_point(built, tmp_path):
    files = [*built["objects"], built["verify"], built["firmware"]]
    assert emulator.float_helpers(*files) == []
    for path in files:
        assert emulator.vfp_instructions(path) == [], path
    # the checks do see floating point when there is some
    (tmp_path / "f.c").write_text("float f(float a, int b) { return a * (float)b + 1.5f; }\n")
    subprocess.run([CC, "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2", "-c", "f.c",
                    "-o", "soft.o"], cwd=tmp_path, check=True)
    assert {"__aeabi_fmul", "__aeabi_i2f"} <= set(emulator.float_helpers(tmp_path / "soft.o"))
    subprocess.run([CC, "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16",
                    "-O2", "-c", "f.c", "-o", "hard.o"], cwd=tmp_path, check=True)
    assert emulator.vfp_instructions(tmp_path / "hard.o")


def test_code_size(built):
    size = emulator.code_size(built["verify"])
    assert set(size) >= {"text", "data", "bss"}
    assert 500 < size["text"] < 64 * 1024
    assert size["flash"] == size["text"] + size["data"]
    firmware = emulator.code_size(built["firmware"])
    assert firmware["bss"] >= 16 * 16  # the CAN receive ring


# ---- instruction counts ---------------------------------------------------------------------

def test_instruction_counts_are_plausible_and_deterministic(built):
    records = make_records(50, seed=5)
    inputs = [struct.pack("<5i", *r) for r in records]
    first = emulator.count_instructions(built["verify"], inputs, n=N, m=M, profile=True)
    again = emulator.count_instructions(built["verify"], inputs, n=N, m=M)
    assert first.per_call == again.per_call
    assert first.calls == 50
    assert 40 < first.min <= first.mean <= first.max < 400
    assert first.setup["ctrl_init"] < 40
    assert "__aeabi_ldivmod" in first.per_function  # callees are counted
    assert 0 < first.stack_bytes < 512
    expected = stub_model(records)
    assert first.outputs == [expected[20 * k: 20 * k + 8] for k in range(50)]
    # every instruction executed, condition-failed IT-block ones included: the qemu trace
    # agrees exactly; unicorn's per-instruction hook skips those, so it can only count fewer
    traced = emulator.count_instructions(built["verify"], inputs, n=N, m=M, method="qemu")
    assert traced.per_call == first.per_call
    executed = emulator.count_instructions(built["verify"], inputs[:10], n=N, m=M,
                                           method="code")
    assert all(e <= b for e, b in zip(executed.per_call, first.per_call, strict=False))
    zeros = emulator.count_instructions(built["verify"], calls=3, n=N, m=M)
    assert zeros.calls == 3 and zeros.outputs == [bytes(8)] * 3


def test_instruction_count_errors(built):
    with pytest.raises(emulator.EmulatorError, match="no symbol"):
        emulator.count_instructions(built["verify"], calls=1, n=N, m=M, function="nope")
    with pytest.raises(ValueError, match="expected 20"):
        emulator.count_instructions(built["verify"], [bytes(12)], n=N, m=M)
    with pytest.raises(emulator.EmulatorError, match="did not finish"):
        # the firmware never ends under qemu: the trace is cut at the timeout, qemu killed
        emulator.count_instructions(built["firmware"], calls=1, n=N, m=M, method="qemu",
                                    timeout=1.0)
    assert no_qemu_running(built["firmware"])
    with pytest.raises(emulator.EmulatorError, match="did not return"):
        # Default_Handler spins forever
        emulator.count_instructions(built["verify"], calls=1, n=N, m=M,
                                    function="Default_Handler", max_instructions=10_000)
