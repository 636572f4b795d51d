"""Arm spec + controller options + scaling plan -> the intermediate of the firmware: a typed,
versioned structure, written as ``intermediate.json`` and read back by every consumer.

The intermediate is everything the templates need and nothing they must compute: sizes, the Q
format (fraction bits) of every signal, every constant already converted to its integer by the
same code that the Python fixed-point model uses (the program's own ``firmware_words()``:
``AdaptiveProgram`` or ``PhysicalProgram`` on ``FixedBackend``, every word checked to fit
int32), the initial state, the state-word layout, the saturation sites and the sine/cosine
kernel's constants (``trig.kernel_constants()``). It is written to the output folder
(``intermediate.json``) so a generation can be inspected and diffed; its ``version`` says
which layout of that file this is, and every reader checks it first (:func:`check_version`,
:meth:`Intermediate.load`): a file of another version is a one-line error naming it.

| type | what it is | JSON |
|---|---|---|
| :class:`Intermediate` | one generation's description (the templates' context) | the whole file |
| :class:`ArmRecord` | which arm: name, C name, spec file, ``ArmSpec.digest()`` | ``"arm"`` |
| ``ProgramWords`` (reference.fixed.words) | the program's words | ``"constants"``, ``"held"``... |
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from reference.arm import ArmSpec
from reference.fixed import trig
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import ScalingPlan
from reference.fixed.program import AdaptiveProgram, ProgramConstants
from reference.fixed.words import (
    ProgramWords,
    WordError,
    WordGroup,
    check_int32_tree,
)
from reference.fixed.words import int32_words as _int32_words

#: the layout of intermediate.json; a reader refuses any other (bump it when a key changes)
INTERMEDIATE_VERSION = 1

#: saturation kinds counted per signal in the C (``sat[signal][kind]``), and how a Python
#: SatCounter site name maps onto them: "<signal>" word, "<signal>.acc", ".align", ".div0",
#: "torque.limit"
SATURATION_KINDS = ("word", "acc", "align", "div0", "limit")

_C_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = {
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch", "typedef",
    "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex", "_Imaginary",
}


def c_identifier(name: str, field: str) -> str:
    """``name`` if it is a valid, non-reserved C identifier; else an error naming ``field``."""
    if not isinstance(name, str) or not _C_IDENTIFIER.match(name) or name in _C_KEYWORDS:
        raise IntermediateError(f"{field}: {name!r} is not a valid C identifier")
    if name.startswith("__") or re.match(r"^_[A-Z]", name):
        raise IntermediateError(f"{field}: {name!r} is reserved in C")
    return name


def signal_macro(signal: str) -> str:
    """C name of a signal: ``fast.gram_inverse.left`` -> ``FAST_GRAM_INVERSE_LEFT``."""
    return c_identifier(re.sub(r"[^A-Za-z0-9]", "_", signal).upper(), f"signal {signal!r}")


class IntermediateError(WordError):
    """A value that cannot be put into C, or an intermediate.json this flexarm cannot read;
    the message names the field or the file."""


def int32_words(values, field: str):
    """Nested lists of int32 words, checked; anything else is an error naming ``field``."""
    return _int32_words(values, field, IntermediateError)


@dataclass(frozen=True)
class ArmRecord:
    """Which arm a generation is for: its name, its C name, the spec file it came from and
    ``ArmSpec.digest()`` (None for a synthetic controller)."""

    name: str
    c_name: str
    source: str
    digest: str | None = None

    def to_json(self) -> dict:
        return {"name": self.name, "c_name": self.c_name, "source": self.source,
                "digest": self.digest}

    @classmethod
    def from_json(cls, data) -> ArmRecord:
        if not isinstance(data, Mapping) or set(data) != {"name", "c_name", "source", "digest"}:
            raise IntermediateError(f"arm: expected name, c_name, source and digest, got {data!r}")
        return cls(str(data["name"]), c_identifier(data["c_name"], "arm.c_name"),
                   str(data["source"]), data["digest"])


#: the keys of intermediate.json, in the order written; "target" is the folder's (render.py)
_PAPER_KEYS = ("version", "arm", "options", "n", "m", "size", "bodies", "regressor",
               "chain_order", "endpoint_angle_bodies", "formats", "format_macros", "signals",
               "saturation_kinds", "constants", "held", "initial_state", "state_layout",
               "state_word_count", "trig")
_PHYSICAL_KEYS = ("version", "adaptation", "arm", "options", "n", "m", "size", "bodies",
                  "theta_size", "chain_order", "body_of_x", "endpoint_angle_bodies", "formats",
                  "format_macros", "signals", "saturation_kinds", "constants", "held",
                  "initial_state", "state_layout", "state_word_count", "trig")
_ESTIMATOR_KEYS = ("est", "estimator_constants")


@dataclass(frozen=True)
class Intermediate:
    """One generation's description: what the templates render and ``intermediate.json``
    holds (:meth:`to_json`, :meth:`from_json`, :meth:`load`).

    ``adaptation``: the program the C mirrors ("paper": the RLSE law (4.1)-(4.8); "nominal",
    "physical": the shipped law of ``reference.fixed.physical``, without or with its
    estimator); ``n``, ``m``: actual and fictitious joints; ``bodies``: bodies of the chain;
    ``formats``: the plan's fraction bits by signal; ``signals``: the signals with
    saturation counters, in counter order; ``words``: the program's ``firmware_words()``;
    ``trig``: the sine/cosine kernel's constants; ``regressor`` (paper), ``theta_size`` and
    ``body_of_x`` (shipped law): what only that program has."""

    adaptation: str
    arm: ArmRecord
    options: dict
    n: int
    m: int
    bodies: int
    chain_order: tuple[int, ...]
    endpoint_angle_bodies: tuple[int, ...]
    formats: dict[str, int]
    signals: tuple[str, ...]
    words: ProgramWords
    trig: dict[str, Any]
    regressor: str | None = None
    theta_size: int | None = None
    body_of_x: tuple[int, ...] | None = None
    version: int = INTERMEDIATE_VERSION

    def __post_init__(self):
        for name, frac in self.formats.items():
            if isinstance(frac, bool) or not isinstance(frac, int) or not 0 <= frac <= 31:
                raise IntermediateError(f"plan.{name}.frac_bits: {frac!r} outside 0..31")
        check_int32_tree(self.trig, "trig")
        paper = self.adaptation == "paper"
        if paper != (self.regressor is not None) or paper == (self.theta_size is not None):
            raise IntermediateError(f"adaptation: {self.adaptation!r} with regressor "
                                    f"{self.regressor!r}, theta_size {self.theta_size!r}")

    @property
    def size(self) -> int:
        """n + m: the entries of x = [q; delta]."""
        return self.n + self.m

    @property
    def format_macros(self) -> dict[str, str]:
        """The C name of every planned format (``F_<macro>``)."""
        return {signal: signal_macro(signal) for signal in self.formats}

    def to_json(self) -> dict:
        """The JSON form, keys in the order of the file (the templates' context)."""
        w = self.words
        values = {
            "version": self.version, "adaptation": self.adaptation, "arm": self.arm.to_json(),
            "options": self.options, "n": self.n, "m": self.m, "size": self.size,
            "bodies": self.bodies, "regressor": self.regressor, "theta_size": self.theta_size,
            "chain_order": list(self.chain_order),
            "body_of_x": None if self.body_of_x is None else list(self.body_of_x),
            "endpoint_angle_bodies": list(self.endpoint_angle_bodies),
            "formats": dict(self.formats), "format_macros": self.format_macros,
            "signals": list(self.signals), "saturation_kinds": list(SATURATION_KINDS),
            "constants": {name: group.to_json() for name, group in w.constants.items()},
            "held": w.held, "initial_state": w.initial_state,
            "state_layout": [[name, list(shape)] for name, shape in w.state_layout],
            "state_word_count": w.state_word_count, "trig": self.trig,
        }
        if self.adaptation == "paper":
            return {key: values[key] for key in _PAPER_KEYS}
        estimator = {}
        if w.estimator is not None:
            estimator = {"est": w.estimator, "estimator_constants": {
                name: value.to_json() if isinstance(value, WordGroup) else value
                for name, value in w.estimator_constants.items()}}
        return {**estimator, **{key: values[key] for key in _PHYSICAL_KEYS}}

    @classmethod
    def from_json(cls, data, where: str = "intermediate") -> Intermediate:
        """The structure of a JSON form (a ``target`` key, the folder's, is ignored); a
        version other than :data:`INTERMEDIATE_VERSION`, a missing or unknown key or a field
        that disagrees with the rest is an :class:`IntermediateError` naming ``where``."""
        check_version(data, where)
        adaptation = data.get("adaptation", "paper")
        keys = _PAPER_KEYS if adaptation == "paper" else _PHYSICAL_KEYS
        optional = () if adaptation == "paper" else _ESTIMATOR_KEYS
        missing = [key for key in keys if key not in data]
        unknown = [key for key in data if key not in (*keys, *optional, "target")]
        if missing or unknown:
            raise IntermediateError(f"{where}: keys missing {missing}, unknown {unknown}")
        try:
            words = ProgramWords.make(
                {name: WordGroup.from_json(group, f"constants.{name}")
                 for name, group in data["constants"].items()},
                data["held"], data["initial_state"],
                [(name, tuple(shape)) for name, shape in data["state_layout"]],
                data.get("est"), _estimator_constants(data.get("estimator_constants")))
            intermediate = cls(
                adaptation, ArmRecord.from_json(data["arm"]), data["options"], data["n"],
                data["m"], data["bodies"], tuple(data["chain_order"]),
                tuple(data["endpoint_angle_bodies"]), dict(data["formats"]),
                tuple(data["signals"]), words, data["trig"], data.get("regressor"),
                data.get("theta_size"),
                None if data.get("body_of_x") is None else tuple(data["body_of_x"]),
                data["version"])
        except WordError as exc:
            raise IntermediateError(f"{where}: {exc}") from None
        except (TypeError, ValueError, AttributeError) as exc:
            raise IntermediateError(f"{where}: not an intermediate ({exc})") from None
        derived = intermediate.to_json()
        for key in ("size", "format_macros", "saturation_kinds", "state_word_count"):
            if data[key] != derived[key]:
                raise IntermediateError(f"{where}: {key} {data[key]!r} disagrees with the rest "
                                        f"of the file ({derived[key]!r})")
        return intermediate

    @classmethod
    def load(cls, path: str | Path) -> Intermediate:
        """From ``path``: an ``intermediate.json`` or the firmware folder holding one."""
        return cls.from_json(read_json(path), str(_file(path)))


def _estimator_constants(data):
    if data is None:
        return None
    return {name: WordGroup.from_json(value, f"estimator_constants.{name}")
            if isinstance(value, Mapping) else value for name, value in data.items()}


def _file(path: str | Path) -> Path:
    path = Path(path)
    return path / "intermediate.json" if path.is_dir() else path


def check_version(data, where: str = "intermediate") -> None:
    """An :class:`IntermediateError` naming ``where`` unless ``data`` (an intermediate's JSON
    form) is of :data:`INTERMEDIATE_VERSION`, the one layout this flexarm reads."""
    version = data.get("version") if isinstance(data, Mapping) else None
    if version != INTERMEDIATE_VERSION:
        raise IntermediateError(f"{where}: intermediate version {version!r}, this flexarm "
                                f"reads version {INTERMEDIATE_VERSION} (regenerate the folder "
                                f"with flexarm generate)")


def read_json(path: str | Path) -> dict:
    """The JSON form of ``path`` (an ``intermediate.json`` or its firmware folder), its
    version checked: what the folder's readers (build, verify, hil) take."""
    file = _file(path)
    if not file.is_file():
        raise FileNotFoundError(f"{path}: not a generated firmware folder (no intermediate.json)")
    try:
        data = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise IntermediateError(f"{file}: not JSON ({exc})") from None
    check_version(data, str(file))
    return data


def as_json(intermediate: Intermediate | Mapping, where: str = "intermediate") -> Mapping:
    """The JSON form of ``intermediate`` (a structure, or a JSON form whose version is
    checked): what the functions that read an intermediate take."""
    if isinstance(intermediate, Intermediate):
        return intermediate.to_json()
    check_version(intermediate, where)
    return intermediate


def build_intermediate(arm_name: str, arm_source: str, constants: ProgramConstants,
                       plan: ScalingPlan, options: dict,
                       arm_digest: str | None = None) -> Intermediate:
    """The intermediate of the paper's program (``AdaptiveProgram``) for one arm, its
    program constants and a scaling plan; ``arm_digest`` (``ArmSpec.digest()``) records
    which arm exactly."""
    program, signals, formats, name = _program_and_formats(AdaptiveProgram, constants, plan,
                                                           arm_name)
    return Intermediate(
        "paper", ArmRecord(arm_name, name, arm_source, arm_digest), options,
        constants.n, constants.m, len(constants.link_lengths), tuple(constants.chain_order),
        tuple(constants.endpoint_angle_bodies), formats, tuple(signals),
        program.firmware_words(), trig.kernel_constants(), regressor=constants.regressor)


def build_physical_intermediate(arm_name: str, arm_source: str, constants, plan: ScalingPlan,
                                options: dict, arm_digest: str | None = None) -> Intermediate:
    """The intermediate of the physical program (``reference.fixed.physical``, the shipped
    law; ``constants``: its ``PhysicalConstants``): the same frame as
    :func:`build_intermediate`, with ``adaptation`` ("nominal": no estimator) choosing the
    templates."""
    from reference.fixed.physical.law import PhysicalProgram

    program, signals, formats, name = _program_and_formats(PhysicalProgram, constants, plan,
                                                           arm_name)
    n, m = constants.n, constants.m
    return Intermediate(
        constants.adaptation, ArmRecord(arm_name, name, arm_source, arm_digest), options,
        n, m, n + m, tuple(constants.model.chain_order),
        (n + m - 1,) if n == 3 else (), formats, tuple(signals), program.firmware_words(),
        trig.kernel_constants(), theta_size=constants.theta_size,
        body_of_x=tuple(program.model.order))


def _program_and_formats(program_class, constants, plan: ScalingPlan, arm_name: str):
    """The program on the plan's backend (its constants converted, none saturated), the
    signals, the formats and the arm's C name."""
    if plan.bits != 32:
        raise IntermediateError(f"plan.bits: firmware words are int32, the plan has {plan.bits}")
    backend = FixedBackend(plan.fracs(), bits=32)
    program = program_class(backend, constants)
    if backend.sat.total():
        raise IntermediateError(
            f"plan: constants do not fit their formats: {backend.sat.as_dict()}")
    signals = sorted(name for name in plan.entries if not name.startswith("const."))
    formats = {name: entry.frac_bits for name, entry in sorted(plan.entries.items())}
    for name, frac in formats.items():
        if not 0 <= frac <= 31:
            raise IntermediateError(f"plan.{name}.frac_bits: {frac} outside 0..31")
    name = c_identifier(re.sub(r"[^A-Za-z0-9]", "_", arm_name), "arm.name")
    return program, signals, formats, name


def saturation_index(intermediate: dict, site: str) -> tuple[int, int]:
    """(signal index, kind index) of a Python SatCounter site in the C counter table."""
    kinds = intermediate["saturation_kinds"]
    signals = intermediate["signals"]
    if site in signals:
        return signals.index(site), kinds.index("word")
    base, _, kind = site.rpartition(".")
    if kind in kinds and base in signals:
        return signals.index(base), kinds.index(kind)
    raise IntermediateError(f"saturation site {site!r} has no counter in the firmware")


def check_arm(intermediate: dict, arm: ArmSpec, where: str) -> None:
    """An IntermediateError naming both arms when ``intermediate`` (of the firmware folder
    ``where``) was generated for another arm; an intermediate without a digest (older
    generations) is taken as it is."""
    recorded = intermediate.get("arm") or {}
    if recorded.get("digest") is None:
        return
    problem = arm.mismatch(recorded, f"firmware folder {where}")
    if problem is not None:
        raise IntermediateError(f"{problem}; generate one with: flexarm generate --arm ARM")
