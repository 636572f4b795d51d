"""The generated firmware's core (its host C build) in this process, as a closed-loop controller.

A generated folder's ``core/`` (ctrl.c and what it includes: the law, the estimator, qmath) is
the firmware's arithmetic, bit-exact to the Python integer program (``reference.fixed``) on
every target (``flexarm verify``). Built here into a shared library with ``core_access.c``
(which includes ctrl.c whole and adds two calls: one ``ctrl_step`` on a word array, and the
saturation counters with the estimator's, per signal), loaded with ctypes, it runs a campaign's
integer closed loop in a few milliseconds of C instead of the Python program's second:

- :func:`load_core`: the library of a generated folder (built on first use into
  ``~/.cache/flexarm/firmware_core``, named by the digest of the sources, the flags and the
  compiler; written under a temporary name and renamed), one per process and folder;
- :class:`FirmwareCore`: ``init``, ``step``, ``resume``, the saturation counters as the Python
  ``SatCounter``'s sites (``saturation_sites``), ``fault_count`` (``ctrl_rlse_resets``);
- :class:`FirmwareController`: the core behind ``reference.loop``'s controller interface, its
  inputs quantised exactly as ``reference.fixed.controller.ProgramController`` quantises them
  (the CAN frames' words).

The core's state is the library's one static struct: a process runs one loop on a core at a
time (``FirmwareCore.lock``). ``unavailable_reason`` says why a folder cannot run here (no
compiler, a build error, a plan of other than 32-bit words).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import threading
from pathlib import Path

import numpy as np

from reference.controllers.base import Controller
from reference.errors import RunFailedError
from reference.fixed import trig
from reference.fixed.program import STEP_MASK
from reference.fixed.qformat import QFormat

from .. import shared_library

ACCESS = Path(__file__).with_name("core_access.c")
#: the Makefile's warnings; -O0: integer C without undefined behaviour (the sanitizer tests)
#: gives the same words at every level, and the whole core builds in about 0.5 s of CPU
#: against 7 s at -O2 while a step costs about 15 us against 10 (measured at load 6: 1,201
#: steps 0.018 / 0.010 s), nothing beside a closed loop's Python
FLAGS = ("-std=c99", "-O0", "-fPIC", "-shared", "-Wall", "-Wextra", "-Wpedantic",
         "-Wconversion", "-Wsign-conversion", "-Werror")

_lock = threading.Lock()
_cores: dict[Path, FirmwareCore] = {}


class CoreUnavailable(RunFailedError):
    """The folder's core cannot run in this process (the message says why)."""


def cache_dir() -> Path:
    return shared_library.cache_dir("firmware_core")


def core_sources(folder: Path) -> list[Path]:
    """The generated core's files (``core/*.c``, ``core/*.h``) in a stable order."""
    return sorted((Path(folder) / "core").glob("*.[ch]"))


def library_path(folder: Path, compiler: str) -> Path:
    """The cached library of these sources, this access file, these flags and compiler."""
    digest = hashlib.sha256(repr((FLAGS, compiler)).encode())
    for path in [ACCESS, *core_sources(folder)]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return cache_dir() / f"core-{digest.hexdigest()[:16]}.so"


def build(folder: Path, compiler: str | None = None) -> Path:
    """The folder's core library, compiled now unless cached; ``CoreUnavailable`` when it
    cannot be."""
    compiler = compiler or os.environ.get("CC", "gcc")
    folder = Path(folder)
    if not (folder / "core" / "ctrl.c").is_file():
        raise CoreUnavailable(f"{folder}: no core/ctrl.c (not a generated firmware folder)")
    target = library_path(folder, compiler)
    if target.is_file():
        return target
    if shutil.which(compiler) is None:
        raise CoreUnavailable(f"no C compiler ({compiler} is not installed; package gcc)")
    sources = [str(p) for p in core_sources(folder) if p.suffix == ".c" and p.name != "ctrl.c"]
    done = shared_library.compile_into(
        target, [compiler, *FLAGS, f"-I{folder / 'core'}", str(ACCESS), *sources])
    if done.returncode != 0:
        raise CoreUnavailable(f"compiling {folder}/core failed: "
                              f"{(done.stderr.strip().splitlines() or ['?'])[0]}")
    return target


class FirmwareCore:
    """One generated folder's core library: the firmware's ctrl_* calls on its one state."""

    def __init__(self, folder: Path):
        from codegen.build import read_intermediate

        self.folder = Path(folder)
        self.intermediate = read_intermediate(self.folder)
        self.n, self.m = int(self.intermediate["n"]), int(self.intermediate["m"])
        self.lib = lib = ctypes.CDLL(str(build(self.folder)))
        words = ctypes.POINTER(ctypes.c_int32)
        lib.core_step.argtypes = (words, ctypes.c_uint16, words)
        lib.core_step.restype = None
        lib.core_saturation_counts.argtypes = (ctypes.POINTER(ctypes.c_uint32), ctypes.c_size_t)
        lib.core_saturation_counts.restype = ctypes.c_size_t
        lib.ctrl_saturation_total.restype = ctypes.c_uint32
        lib.ctrl_rlse_resets.restype = ctypes.c_int32
        for name in ("ctrl_state_words", "ctrl_retained_words"):
            getattr(lib, name).argtypes = (words, ctypes.c_size_t)
            getattr(lib, name).restype = ctypes.c_size_t
        lib.ctrl_restore.argtypes = (words, ctypes.c_size_t)
        lib.ctrl_restore.restype = ctypes.c_int
        lib.ctrl_applied_torque.argtypes = (words,)
        lib.ctrl_applied_torque.restype = None
        self._state = (ctypes.c_int32 * lib.ctrl_state_words(None, 0))()
        self._retained = (ctypes.c_int32 * max(1, lib.ctrl_retained_words(None, 0)))()
        self.sites = self._sites()
        self._counts = (ctypes.c_uint32 * len(self.sites))()
        if lib.core_saturation_counts(self._counts, 0) != len(self.sites):
            raise CoreUnavailable(f"{self.folder}: the core has "
                                  f"{lib.core_saturation_counts(self._counts, 0)} saturation "
                                  f"counters, intermediate.json names {len(self.sites)}")
        self._in = (ctypes.c_int32 * (2 * self.n + self.m))()
        self._tau = (ctypes.c_int32 * self.n)()
        self._step = lib.core_step
        self.lock = threading.RLock()

    def _sites(self) -> list[str]:
        """The ``SatCounter`` site of each counter ``core_saturation_counts`` writes: the law's
        signals by kind (``codegen.intermediate.saturation_index``'s naming: the kind
        ``word`` is the signal's own name), then the estimator's (its sites in
        ``reference.fixed.physical.estimator`` order, checked against the C names)."""
        kinds = self.intermediate["saturation_kinds"]
        pairs = [(signal, kind) for signal in self.intermediate["signals"] for kind in kinds]
        est = self.intermediate.get("est")
        if est:
            from reference.fixed.physical.estimator import (
                SIGNALS,
                SITE_COST,
                SITE_ENERGY,
                macro_name,
            )

            names = (*SIGNALS, SITE_ENERGY, SITE_COST)
            if [macro_name(s) for s in names] != list(est["signals"]):
                raise CoreUnavailable(f"{self.folder}: the estimator's signals are not "
                                      "reference.fixed.physical.estimator's")
            pairs += [(signal, kind) for signal in names for kind in kinds]
        return [signal if kind == "word" else f"{signal}.{kind}" for signal, kind in pairs]

    def init(self) -> None:
        """ctrl_init: the initial state, every counter 0."""
        self.lib.ctrl_init()

    def resume(self) -> None:
        """ctrl_resume: the next step seeds the histories from its measurement."""
        self.lib.ctrl_resume()

    def step(self, words: list[int], index: int) -> list[int]:
        """ctrl_step on q, delta (int32 binary angles) and p (F_ENDPOINT) words; the torque
        words."""
        self._in[:] = words
        self._step(self._in, index & STEP_MASK, self._tau)
        return self._tau[:]

    def saturation_sites(self) -> dict[str, int]:
        """The counts by site, as ``SatCounter.as_dict`` (sites that saturated, sorted)."""
        self.lib.core_saturation_counts(self._counts, len(self._counts))
        counts: dict[str, int] = {}
        for site, count in zip(self.sites, self._counts, strict=True):
            if count:
                counts[site] = counts.get(site, 0) + int(count)
        return dict(sorted(counts.items()))

    def saturation_total(self) -> int:
        """ctrl_saturation_total (the law's counters and the estimator's)."""
        return int(self.lib.ctrl_saturation_total())

    def fault_count(self) -> int:
        """ctrl_rlse_resets: the paper law's RLSE resets, the shipped law's model faults."""
        return int(self.lib.ctrl_rlse_resets())

    def state_words(self) -> list[int]:
        """ctrl_state_words: every state word (intermediate.json's ``state_layout``)."""
        self.lib.ctrl_state_words(self._state, len(self._state))
        return self._state[:]

    def applied_torque(self, torque: list[int]) -> None:
        """ctrl_applied_torque: the torque held this period becomes the torque history."""
        self._tau[:] = [int(w) for w in torque]
        self.lib.ctrl_applied_torque(self._tau)

    def retained_words(self) -> list[int]:
        """ctrl_retained_words: the learning state a restart keeps."""
        count = self.lib.ctrl_retained_words(self._retained, len(self._retained))
        return self._retained[:count]

    def restore(self, words: list[int]) -> None:
        """ctrl_restore (after ctrl_init, before the first step)."""
        buffer = (ctypes.c_int32 * max(1, len(words)))(*words)
        if self.lib.ctrl_restore(buffer, len(words)) != 0:
            raise ValueError(f"restore: {len(words)} words, this law keeps "
                             f"{len(self.retained_words())}")


class CoreCounters:
    """The program's ``b.sat`` as the tester's firmware model reads it: the core's counters
    (``ctrl_init`` zeroes them, so ``reset`` after ``initial_state`` has nothing left to do)."""

    def __init__(self, core: FirmwareCore):
        self.core = core

    def total(self) -> int:
        return self.core.saturation_total()

    def as_dict(self) -> dict[str, int]:
        return self.core.saturation_sites()

    def reset(self) -> None:
        """Nothing: the counters were zeroed by the ``ctrl_init`` of ``initial_state``."""


class CoreState:
    """The program state of a :class:`CoreProgram`: the core's one state, read and written
    through its calls (``flat``, the torque history ``torque_1``, the retained words)."""

    def __init__(self, core: FirmwareCore):
        self.core = core

    def flat(self) -> list[int]:
        return self.core.state_words()

    @property
    def rlse_resets(self) -> int:
        """ctrl_rlse_resets (``hil.firmware_program.fault_count`` reads it)."""
        return self.core.fault_count()

    @property
    def torque_1(self) -> list[int]:
        raise AttributeError("torque_1: the core's torque history is written, not read here")

    @torque_1.setter
    def torque_1(self, torque: list[int]) -> None:
        self.core.applied_torque(torque)

    def retained_words(self) -> list[int]:
        return self.core.retained_words()

    def restore(self, words: list[int]) -> None:
        self.core.restore(words)


class CoreProgram:
    """The core with the Python integer program's interface as the tester's firmware model
    (``hil.session.FirmwareModel``, ``hil.faults.FaultModel``) calls it: ``initial_state``,
    ``step(state, q, delta, p, index)``, ``resume(state)``, ``b.sat``. One state at a time (the
    core's): a new ``initial_state`` is the firmware's ``ctrl_init``."""

    def __init__(self, core: FirmwareCore):
        self.core = core
        self.b = type("CoreBackend", (), {"sat": CoreCounters(core), "fixed": True})()

    def initial_state(self) -> CoreState:
        self.core.init()
        return CoreState(self.core)

    def step(self, state: CoreState, q, delta, p, index: int) -> list[int]:
        words = [_int32(int(w) & 0xFFFFFFFF) for w in (*q, *delta, *p)]
        return self.core.step(words, index)

    def resume(self, state: CoreState) -> None:
        self.core.resume()


def load_core(folder: Path) -> FirmwareCore:
    """The process's ``FirmwareCore`` of ``folder`` (loaded once)."""
    folder = Path(folder).absolute()
    with _lock:
        core = _cores.get(folder)
        if core is None:
            core = _cores[folder] = FirmwareCore(folder)
        return core


def unavailable_reason(folder: Path, bits: int) -> str | None:
    """Why ``folder``'s core cannot run the loop here (None: it can)."""
    if bits != 32:
        return f"the plan's words are {bits}-bit (the firmware's are 32-bit)"
    try:
        load_core(folder)
    except (CoreUnavailable, OSError) as exc:
        return str(exc)
    return None


def _int32(word: int) -> int:
    """A binary angle in [0, 2^32) (``trig.rad_to_binary``) as the frame's int32 bits."""
    return word - (1 << 32) if word >= 1 << 31 else word


class FirmwareController(Controller):
    """The firmware core as ``reference.loop``'s controller: sensors quantised to the CAN
    frames' words (as ``ProgramController`` on the fixed backend), the torque words back in
    newtons metres. Hold ``core.lock`` over the whole loop."""

    name = "adaptive"

    def __init__(self, scenario, core: FirmwareCore, fracs: dict[str, int], bits: int = 32):
        super().__init__(scenario.dyn, scenario.options.period)
        self.core = core
        self.endpoint_format = QFormat(fracs["endpoint"], bits)
        self.torque_format = QFormat(fracs["torque"], bits)
        self.next_index = 0
        self.resuming = False

    def reset(self, meas, setpoint: np.ndarray, holding_torque: np.ndarray) -> None:
        self.check_measurement(meas, setpoint)
        self.core.init()
        self.next_index, self.resuming = 0, False

    def lost_steps(self, periods: int) -> None:
        self.next_index = (self.next_index + periods) & STEP_MASK

    def resume(self) -> None:
        self.resuming = True

    def step(self, meas, setpoint_next: np.ndarray) -> np.ndarray:
        self.check_measurement(meas, setpoint_next)
        words = ([_int32(trig.rad_to_binary(float(v))) for v in meas.q]
                 + [_int32(trig.rad_to_binary(float(v))) for v in meas.delta]
                 + [self.endpoint_format.to_fixed(float(v)) for v in setpoint_next])
        if self.resuming:
            self.core.resume()
            self.resuming = False
        torque = self.core.step(words, self.next_index)
        self.next_index = (self.next_index + 1) & STEP_MASK
        self.step_index += 1
        return np.array([self.torque_format.to_float(v) for v in torque])

    def record(self) -> dict[str, np.ndarray]:
        return {}
