"""The User-Mode Linux guest really boots here, with real SocketCAN, and cleans up after itself.

These tests need no CAN in the host kernel (that is the point): they download
Debian's user-mode-linux package on first use and boot it, about a second a
boot.  They never skip for lack of a bus.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from hil.bus import choose_bus, kernel_has_socketcan, run_on_bus, socketcan_error
from hil.guest import GuestCache, ensure_cache, run_in_guest
from hil.guest.cache import (
    CACHE_ROOT_ENV,
    INIT_FLAGS,
    INIT_SOURCE,
    SHIM_FLAGS,
    SHIM_SOURCE,
    STAGING_PREFIX,
    cache_directory,
    cache_root,
)
from hil.guest.runner import RUN_PREFIX, RUNS_DIR_NAME

REPO = Path(__file__).resolve().parents[1]
# The venv's interpreter (a symlink to a real binary, not a pyenv shim script).
PYTHON = sys.executable
BOOT_TIMEOUT = 60.0

C_ECHO_PEER = r"""
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <stdio.h>
#include <sys/socket.h>
#include <unistd.h>

/* Answers every frame 0x200 with the same data on 0x201; ends on 0x7FF. */
int main(void)
{
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    struct sockaddr_can addr = {.can_family = AF_CAN, .can_ifindex = if_nametoindex("vcan0")};
    if (s < 0 || bind(s, (struct sockaddr *)&addr, sizeof(addr)) < 0) {
        perror("c-echo");
        return 1;
    }
    printf("ready\n");
    fflush(stdout);
    struct can_frame frame;
    while (read(s, &frame, sizeof(frame)) == (ssize_t)sizeof(frame)) {
        if (frame.can_id == 0x7FF)
            return 0;
        if (frame.can_id != 0x200)
            continue;
        frame.can_id = 0x201;
        if (write(s, &frame, sizeof(frame)) != (ssize_t)sizeof(frame))
            return 2;
    }
    return 3;
}
"""

VECTOR_REGISTERS_CHECK = r"""#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <time.h>

/* Threads of one process keep their own vector registers across preemption
 * and syscalls: each fills registers with its own pattern, spins, makes
 * getppid() syscalls, and checks that the registers still hold the pattern. */

#ifdef __AVX512F__
#define LANES 8
#define LOAD(p) \
    "vpbroadcastq " p ", %%zmm0\n\tvpbroadcastq " p ", %%zmm16\n\tvpbroadcastq " p ", %%zmm31\n\t"
#define STORE "vmovdqu64 %%zmm0, %[r0]\n\tvmovdqu64 %%zmm16, %[r1]\n\tvmovdqu64 %%zmm31, %[r2]\n\t"
#define CLOBBERS "xmm0", "xmm16", "xmm31"
#define NAME "zmm0/zmm16/zmm31"
#elif defined(__AVX2__)
#define LANES 4
#define LOAD(p) \
    "vpbroadcastq " p ", %%ymm0\n\tvpbroadcastq " p ", %%ymm8\n\tvpbroadcastq " p ", %%ymm15\n\t"
#define STORE "vmovdqu %%ymm0, %[r0]\n\tvmovdqu %%ymm8, %[r1]\n\tvmovdqu %%ymm15, %[r2]\n\t"
#define CLOBBERS "xmm0", "xmm8", "xmm15"
#define NAME "ymm0/ymm8/ymm15"
#else /* SSE2, which every x86-64 CPU has */
#define LANES 2
#define LOAD(p) \
    "movq " p ", %%xmm0\n\tpunpcklqdq %%xmm0, %%xmm0\n\tmovdqa %%xmm0, %%xmm8\n\t" \
    "movdqa %%xmm0, %%xmm15\n\t"
#define STORE "movdqu %%xmm0, %[r0]\n\tmovdqu %%xmm8, %[r1]\n\tmovdqu %%xmm15, %[r2]\n\t"
#define CLOBBERS "xmm0", "xmm8", "xmm15"
#define NAME "xmm0/xmm8/xmm15"
#endif

static const double seconds = 1.0;

static void *worker(void *arg)
{
    uint64_t pattern = 0x0101010101010101ull * (uint64_t)(uintptr_t)arg;
    long rounds = 0, corruptions = 0;
    struct timespec start, now;
    clock_gettime(CLOCK_MONOTONIC, &start);
    do {
        uint64_t r[3][LANES];
        long spins = 200000, calls = 20;
        __asm__ volatile(LOAD("%[p]")
                         "1: dec %[spins]\n\tjnz 1b\n\t"
                         "2: mov $110, %%eax\n\tsyscall\n\tdec %[calls]\n\tjnz 2b\n\t"
                         STORE
                         : [spins] "+r"(spins), [calls] "+r"(calls),
                           [r0] "=m"(r[0]), [r1] "=m"(r[1]), [r2] "=m"(r[2])
                         : [p] "m"(pattern)
                         : "rax", "rcx", "r11", "memory", CLOBBERS);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < LANES; j++)
                corruptions += r[i][j] != pattern;
        rounds++;
        clock_gettime(CLOCK_MONOTONIC, &now);
    } while ((now.tv_sec - start.tv_sec) + (now.tv_nsec - start.tv_nsec) / 1e9 < seconds);
    printf("thread %lu: %ld rounds\n", (unsigned long)(uintptr_t)arg, rounds);
    return (void *)corruptions;
}

int main(void)
{
    pthread_t threads[4];
    long total = 0;
    for (uintptr_t i = 0; i < 4; i++)
        pthread_create(&threads[i], NULL, worker, (void *)(i + 1));
    for (int i = 0; i < 4; i++) {
        void *corrupted;
        pthread_join(threads[i], &corrupted);
        total += (long)corrupted;
    }
    printf("%s: %ld corrupted lanes\n", NAME, total);
    return total != 0;
}
"""

PYTHON_CAN_SCRIPT = textwrap.dedent(
    """
    import subprocess, sys, time
    import can

    def bus(can_id):
        return can.Bus(interface="socketcan", channel="vcan0",
                       can_filters=[{"can_id": can_id, "can_mask": 0x7FF}])

    with can.Bus(interface="socketcan", channel="vcan0") as sender, bus(0x123) as receiver:
        sender.send(can.Message(arbitration_id=0x123, data=b"flexarm", is_extended_id=False))
        got = receiver.recv(timeout=5)
        print("python-can", hex(got.arbitration_id), got.data.decode())

        echo = subprocess.Popen([sys.argv[1]], stdout=subprocess.PIPE, text=True)
        assert echo.stdout.readline().strip() == "ready"
        rounds = 500
        with bus(0x201) as replies:
            started = time.perf_counter()
            for i in range(rounds):
                data = i.to_bytes(4, "little")
                sender.send(can.Message(arbitration_id=0x200, data=data, is_extended_id=False))
                reply = replies.recv(timeout=5)
                assert reply is not None and bytes(reply.data) == data, (i, reply)
            elapsed = time.perf_counter() - started
        sender.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        print("c-echo", rounds, "round trips ok, exit", echo.wait(timeout=5))
        print(f"{rounds / elapsed:.0f} python-can to C round trips/s", file=sys.stderr)
    """
)


def guest_processes_of_this_test_run() -> list[str]:
    """Host processes of guests started by this pytest process that are still alive."""
    marker = f"umid={RUN_PREFIX}{os.getpid()}-".encode()
    alive = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
            command_line = (proc / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if marker in command_line and state not in ("Z", "X"):
            alive.append(f"{proc.name} {state} {command_line[:80]!r}")
    return alive


def run_dirs_of_this_test_run() -> list[Path]:
    return sorted((cache_root() / RUNS_DIR_NAME).glob(f"{RUN_PREFIX}{os.getpid()}-*"))


@pytest.fixture(scope="module")
def cache() -> GuestCache:
    return ensure_cache()


@pytest.fixture(autouse=True)
def nothing_left_behind():
    """(d) After every test: no host process of its guests runs, no run dir is left."""
    yield
    assert guest_processes_of_this_test_run() == []
    assert run_dirs_of_this_test_run() == []


def test_cache_is_built_once_even_by_concurrent_callers(tmp_path, monkeypatch):
    """(a) Two simultaneous first calls build one complete cache; later calls reuse it."""
    monkeypatch.setenv(CACHE_ROOT_ENV, str(tmp_path / "uml"))
    steps: list[str] = []
    results: list[GuestCache] = []

    def first_use() -> None:
        results.append(ensure_cache(log=steps.append))

    callers = [threading.Thread(target=first_use) for _ in range(2)]
    for caller in callers:
        caller.start()
    for caller in callers:
        caller.join()

    assert len(results) == 2 and results[0].directory == results[1].directory
    built = results[0]
    assert built.directory == cache_directory() == tmp_path / "uml" / built.directory.name
    assert sum(step.startswith("downloading") for step in steps) == 1
    manifest_text = (built.directory / "manifest.json").read_text()
    assert json.loads(manifest_text) == built.manifest

    assert os.access(built.kernel, os.X_OK) and built.kernel.stat().st_size > 5_000_000
    assert os.access(built.init, os.X_OK)
    assert built.shim.read_bytes()[:4] == b"\x7fELF"
    assert [module.name for module in built.modules] == [
        "can.ko",
        "can-raw.ko",
        "can-bcm.ko",
        "can-gw.ko",
        "can-dev.ko",
        "vcan.ko",
        "vxcan.ko",
    ]
    assert all(module.is_file() for module in built.modules)
    assert not list(built.directory.parent.glob(STAGING_PREFIX + "*"))

    again: list[str] = []
    assert ensure_cache(log=again.append).directory == built.directory
    assert again == []
    assert (built.directory / "manifest.json").read_text() == manifest_text


@pytest.mark.parametrize("source", [SHIM_SOURCE, INIT_SOURCE], ids=lambda path: path.name)
def test_c_helpers_compile_without_warnings(source, tmp_path):
    flags = SHIM_FLAGS if source == SHIM_SOURCE else INIT_FLAGS
    compiled = subprocess.run(
        ["gcc", *flags, "-Werror", "-o", str(tmp_path / "out"), str(source)],
        capture_output=True,
        text=True,
    )
    assert compiled.returncode == 0, compiled.stderr
    assert compiled.stderr == ""


def test_command_status_output_environment_and_cwd_come_back(cache, tmp_path, capsys):
    """(b) Exit status, stdout, stderr (returned, and streamed live); env and cwd are passed."""
    script = 'echo "out $GUEST_TEST_VALUE"; pwd; echo "home=${HOME-unset}"; echo err >&2; exit 3'
    env = {"PATH": os.environ["PATH"], "GUEST_TEST_VALUE": "seen in the guest"}
    done = run_in_guest(
        ["sh", "-c", script],
        env=env,
        cwd=tmp_path,
        timeout=BOOT_TIMEOUT,
        stream=True,
        text=True,
        cache=cache,
    )
    expected_stdout = f"out seen in the guest\n{tmp_path}\nhome=unset\n"
    assert done.returncode == 3
    assert done.stdout == expected_stdout
    assert done.stderr == "err\n"
    streamed = capsys.readouterr()
    assert (streamed.out, streamed.err) == (expected_stdout, "err\n")


def test_a_signal_comes_back_negative_and_exec_failure_as_127(cache):
    killed = run_in_guest(["sh", "-c", "kill -KILL $$"], timeout=BOOT_TIMEOUT, cache=cache)
    assert killed.returncode == -9
    missing = run_in_guest(["no-such-command-here"], timeout=BOOT_TIMEOUT, cache=cache)
    assert missing.returncode == 127
    assert b"no-such-command-here" in missing.stderr


def test_python_can_and_a_c_raw_socket_peer_talk_over_vcan0_in_the_guest(cache, tmp_path):
    """(c) python-can socketcan on vcan0, Bus to Bus and to a C raw-socket echo."""
    peer_source = tmp_path / "c_echo.c"
    peer_source.write_text(C_ECHO_PEER)
    peer = tmp_path / "c_echo"
    subprocess.run(["gcc", "-O2", "-Wall", "-o", str(peer), str(peer_source)], check=True)

    done = run_in_guest(
        [PYTHON, "-c", PYTHON_CAN_SCRIPT, str(peer)],
        cwd=REPO,
        timeout=BOOT_TIMEOUT,
        text=True,
        cache=cache,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [
        "python-can 0x123 flexarm",
        "c-echo 500 round trips ok, exit 0",
    ]
    print(done.stderr.strip())  # the measured rate, shown with pytest -s


def test_guest_threads_keep_their_vector_registers(cache, tmp_path):
    """The shim hands UML's part of each task's XSAVE state through intact.

    Four threads of one guest process each hold their own pattern in vector
    registers (zmm0/zmm16/zmm31 with AVX-512, else ymm0/ymm8/ymm15 with AVX2, else
    xmm0/xmm8/xmm15) across busy loops, preemption and guest syscalls.
    """
    flags = Path("/proc/cpuinfo").read_text().split()
    isa = next((f"-m{flag}" for flag in ("avx512f", "avx2") if flag in flags), "-msse2")
    source = tmp_path / "vector_registers.c"
    source.write_text(VECTOR_REGISTERS_CHECK)
    program = tmp_path / "vector_registers"
    subprocess.run(
        ["gcc", "-O2", "-Wall", isa, "-pthread", "-o", str(program), str(source)], check=True
    )
    done = run_in_guest([str(program)], timeout=BOOT_TIMEOUT, text=True, cache=cache)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.splitlines()[-1].endswith(": 0 corrupted lanes")


def test_chooser_says_uml_here_and_native_inside_the_guest(cache):
    """(e) Without kernel CAN the host needs the guest; the chooser run in there says native."""
    host_lacks_can = not kernel_has_socketcan()
    if host_lacks_can:
        here = choose_bus("vcan0", allow_create=False)
        assert here.path == "uml"
        assert here.reason == f"kernel has no CAN: errno {socketcan_error().errno}"
        assert here.describe().startswith("using User-Mode Linux guest (kernel has no CAN: errno")

    inside = "from hil.bus import choose_bus; print(choose_bus('vcan0').path)"
    choice, done = run_on_bus([PYTHON, "-c", inside], "vcan0", cwd=REPO, timeout=BOOT_TIMEOUT)
    assert done.returncode == 0, done.stderr
    assert done.stdout == b"native\n"
    if host_lacks_can:
        assert choice.path == "uml"


def test_two_guests_run_side_by_side_each_with_its_own_vcan0(cache):
    """Two guests at once: each one's vcan0 carries only its own frames."""
    own_frames_only = (
        "import sys, time, can\n"
        "own_id = int(sys.argv[1])\n"
        "with can.Bus(interface='socketcan', channel='vcan0') as sender, \\\n"
        "        can.Bus(interface='socketcan', channel='vcan0') as listener:\n"
        "    seen = set()\n"
        "    end = time.monotonic() + 2.0\n"
        "    while time.monotonic() < end:\n"
        "        sender.send(can.Message(arbitration_id=own_id, is_extended_id=False))\n"
        "        while (frame := listener.recv(timeout=0.02)) is not None:\n"
        "            seen.add(frame.arbitration_id)\n"
        "    print(sorted(seen))\n"
    )
    results: dict[int, subprocess.CompletedProcess] = {}

    def guest(own_id: int) -> None:
        results[own_id] = run_in_guest(
            [PYTHON, "-c", own_frames_only, str(own_id)],
            cwd=REPO,
            timeout=BOOT_TIMEOUT,
            text=True,
            cache=cache,
        )

    guests = [threading.Thread(target=guest, args=(own_id,)) for own_id in (0x10, 0x20)]
    for thread in guests:
        thread.start()
    for thread in guests:
        thread.join()
    for own_id, done in results.items():
        assert done.returncode == 0, done.stderr
        assert done.stdout == f"[{own_id}]\n"


def test_timeout_kills_the_guest_and_removes_its_run_dir(cache):
    """(d) A guest past its timeout is killed whole: nothing of it runs, no run dir stays."""
    started = time.monotonic()
    with pytest.raises(subprocess.TimeoutExpired) as expired:
        run_in_guest(["sh", "-c", "echo started; sleep 60"], timeout=3.0, cache=cache)
    assert time.monotonic() - started < 10
    assert expired.value.output == b"started\n"
    assert guest_processes_of_this_test_run() == []
    assert run_dirs_of_this_test_run() == []
