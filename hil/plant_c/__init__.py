"""The compiled plant: ``reference.plant``'s sampling period (RK4 under the ZOH, any chain) in C,
bit-identical to the Python integration, loaded with ctypes; the Python plant where it cannot be.

``plant.c`` does the same IEEE double operations in the same order as the Python list paths
(``_rk4_loops``, ``_acceleration_loops``, ``_solve_spd_loops``), built with the system C
compiler (``CC``, default ``gcc``) into ``~/.cache/flexarm/plant_c`` with ``FLAGS``: no fused
multiply-add, no fast-math, and sin/cos the very libm calls Python's ``math`` makes.  One
ctypes call per sampling period, every substep in C.

:func:`stepper_for` is a ``reference.plant.StepperFactory``; :func:`install` makes it the
default of every ``Plant``.  ``FLEXARM_PLANT=python`` keeps the Python plant; where no
compiler is present the Python plant runs and one line says so.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from reference import plant as reference_plant
from reference.dynamics import ArmDynamics

from .. import shared_library

SOURCE = Path(__file__).with_name("plant.c")
#: what makes the C the same to the bit: -ffp-contract=off (no FMA), no -ffast-math, and
#: -fno-builtin (sin and cos stay calls of libm's, never merged into sincos or folded)
FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-builtin", "-fPIC", "-shared",
         "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion", "-Werror")
BACKEND_ENV = "FLEXARM_PLANT"  # "python": the Python plant; "c" or unset: compiled if it can
MAX_BODIES = 16  # PLANT_MAX_BODIES in plant.c
OK, DOMAIN = 0, 1  # plant_advance's results (DOMAIN: Python would raise; rerun it there)

_lock = threading.Lock()
_library: ctypes.CDLL | None = None
_unavailable: str | None = None  # why there is no library (said once)
_said = False


class _Arm(ctypes.Structure):
    """``plant_arm`` of plant.c: the arm in chain order, as ``ArmDynamics``' list paths read it."""

    _fields_ = [("size", ctypes.c_int), ("n", ctypes.c_int),
                ("chain_of", ctypes.c_int * MAX_BODIES),
                ("lengths", ctypes.c_double * MAX_BODIES),
                ("masses", ctypes.c_double * MAX_BODIES),
                ("com", ctypes.c_double * MAX_BODIES),
                ("rotational", (ctypes.c_double * MAX_BODIES) * MAX_BODIES),
                ("damping", ctypes.c_double * MAX_BODIES),
                ("stiffness", ctypes.c_double * MAX_BODIES),
                ("fict_damping", ctypes.c_double * MAX_BODIES),
                ("gravity", ctypes.c_double)]


def cache_dir() -> Path:
    return shared_library.cache_dir("plant_c")


def library_path(compiler: str) -> Path:
    """The cached library of this source, these flags and this compiler."""
    digest = hashlib.sha256(SOURCE.read_bytes() + repr((FLAGS, compiler)).encode()).hexdigest()
    return cache_dir() / f"plant-{digest[:16]}.so"


def build(compiler: str | None = None) -> Path:
    """The library, compiled now unless cached; OSError or CalledProcessError on failure.
    Written under a temporary name and renamed: concurrent builds never see half a file."""
    compiler = compiler or os.environ.get("CC", "gcc")
    target = library_path(compiler)
    if target.is_file():
        return target
    if shutil.which(compiler) is None:
        raise FileNotFoundError(f"no C compiler ({compiler} is not installed; package gcc)")
    done = shared_library.compile_into(target, [compiler, *FLAGS, str(SOURCE), "-lm"])
    if done.returncode != 0:
        raise subprocess.CalledProcessError(done.returncode, done.args, done.stdout,
                                            done.stderr)
    return target


def library() -> ctypes.CDLL | None:
    """The loaded library (built on first use), or None with the reason said once."""
    global _library, _unavailable
    with _lock:
        if _library is None and _unavailable is None:
            try:
                lib = ctypes.CDLL(str(build()))
                vector = ctypes.POINTER(ctypes.c_double)
                lib.plant_advance.argtypes = (ctypes.POINTER(_Arm), vector, vector, vector,
                                              ctypes.c_double, ctypes.c_int)
                lib.plant_advance.restype = ctypes.c_int
                if lib.plant_max_bodies() != MAX_BODIES:
                    raise OSError(f"{SOURCE.name} holds {lib.plant_max_bodies()} bodies, "
                                  f"this module {MAX_BODIES}")
                _library = lib
            except subprocess.CalledProcessError as error:
                _unavailable = f"compiling {SOURCE.name} failed: {error.stderr.strip()}"
            except OSError as error:
                _unavailable = str(error)
        return _library


def unavailable_reason() -> str | None:
    """Why :func:`stepper_for` gives no compiled plant here (None: it does)."""
    if os.environ.get(BACKEND_ENV, "c") == "python":
        return f"{BACKEND_ENV}=python"
    library()
    return _unavailable


class CompiledStepper:
    """One plant's ``reference.plant.Stepper`` on the compiled library."""

    def __init__(self, lib: ctypes.CDLL, dyn: ArmDynamics, step: float, substeps: int):
        self._advance = lib.plant_advance
        self.dyn, self.step, self.substeps = dyn, float(step), int(substeps)
        self.size, self.n = dyn.size, dyn.n
        arm = _Arm(size=dyn.size, n=dyn.n, gravity=float(dyn.gravity))
        m = dyn.size - dyn.n
        for i in range(dyn.size):
            arm.chain_of[i] = dyn._scalar_chain_of[i]
            arm.lengths[i] = dyn._scalar_lengths[i]
            arm.masses[i] = dyn._scalar_masses[i]
            arm.com[i] = dyn._scalar_com[i]
            for j in range(dyn.size):
                arm.rotational[i][j] = dyn._scalar_rotational[i][j]
        for k in range(dyn.n):
            arm.damping[k] = dyn._scalar_damping[k]
        for k in range(m):
            arm.stiffness[k] = dyn._scalar_stiffness[k]
            arm.fict_damping[k] = dyn._scalar_fict_damping[k]
        self._arm = arm
        self._arm_ref = ctypes.byref(arm)
        # the call's buffers (ctypes arrays) and numpy views of them: copying into a view is
        # much cheaper than handing ctypes a fresh array's address every call
        self._buffers = tuple((ctypes.c_double * size)() for size in (self.size, self.size,
                                                                       self.n))
        self._views = tuple(np.frombuffer(b, dtype=np.float64) for b in self._buffers)

    def __call__(self, x: np.ndarray, x_dot: np.ndarray,
                 tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xs, vs, ts = self._views
        try:
            if len(x) != self.size or len(x_dot) != self.size or len(tau) != self.n:
                raise ValueError("not the plant's shape")  # (numpy would broadcast it)
            xs[:], vs[:], ts[:] = x, x_dot, tau
        except (ValueError, TypeError, OverflowError):
            return self._python(x, x_dot, tau)  # whatever Python does with it
        if self._advance(self._arm_ref, *self._buffers, self.step, self.substeps) != OK:
            return self._python(x, x_dot, tau)  # Python raises there: the same outcome
        return xs.copy(), vs.copy()

    def _python(self, x, x_dot, tau) -> tuple[np.ndarray, np.ndarray]:
        return reference_plant.python_period(self.dyn, x, x_dot, tau, self.step, self.substeps)

    def __deepcopy__(self, memo) -> CompiledStepper:
        return self  # no state of its own: the plant's copy shares it

    def __reduce__(self):
        return (stepper_for, (self.dyn, self.step, self.substeps))


def stepper_for(dyn: ArmDynamics, step: float, substeps: int) -> CompiledStepper | None:
    """A ``reference.plant.StepperFactory``: the compiled stepper, or None (the Python plant)
    with one line on stderr, once, saying why."""
    global _said
    reason = None if dyn.size <= MAX_BODIES else f"{dyn.size} bodies (at most {MAX_BODIES})"
    reason = reason or unavailable_reason()
    if reason is not None:
        if not _said and os.environ.get(BACKEND_ENV) != "python":
            print(f"[plant] the Python plant runs (same results, slower): {reason}",
                  file=sys.stderr)
            _said = True
        return None
    return CompiledStepper(_library, dyn, step, substeps)


def install() -> None:
    """Every ``reference.plant.Plant`` made from now on in this process steps in C."""
    reference_plant.use_stepper_factory(stepper_for)
