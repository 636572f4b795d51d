"""The scaling planner: one Q format per firmware signal, from instrumented float runs.

The adaptive program (``reference.fixed.program``) runs on ``FloatBackend`` in closed loop over a
set of scenarios (the paper's path under each speed profile, and a payload the controller does
not know about; for the shipped law also the corners of the arm's operating envelope,
``Envelope``: payload, Ks scale and Kd of the plant, coarse noisy encoders); the largest
magnitude every signal takes is recorded. A signal whose peak,
times the headroom, is below 2^k gets k integer bits and ``bits - 1 - k`` fraction bits
(at most ``bits - 1``: a signal below 1 gets Q0.31). Constants get the smallest integer part
that holds them exactly in magnitude, with no headroom. Signals that also hold configured
values (the torque limits, P's reset threshold, the constant 1) are sized to hold those too.

A plan is a JSON file, one entry per signal: the range seen, the headroom, integer and fraction
bits, resolution, and where the entry came from ("measured", "constant", or "override": a user
may pin any entry's ``frac_bits`` and the planner keeps it).

Measuring is the cost (seconds per scenario), so ``measure_peaks`` keeps what it measured, keyed
by everything the peaks depend on: the arm's ``ArmSpec.digest()`` (every physical number of the
spec, whatever the file is called), the options, the scenarios and the law; in this process
always, and across processes in ``peaks_store`` when a caller sets one (``codegen.plan_cache``:
a folder, keyed also by the source of ``reference/``). A plan is always built afresh from the
peaks, with the identity of the arm it was asked for.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

from ..arm import ArmSpec
from ..cases import Options, Scenario
from ..errors import BadInputError
from .backend import FloatBackend
from .controller import ProgramController
from .program import ProgramConstants

DEFAULT_HEADROOM = 2.0
PLAN_VERSION = 1
#: the programs a plan can size: the paper's law, the nominal computed law (the physical
#: program without an estimator), the physical program with its estimator
PLAN_ADAPTATIONS = ("paper", "nominal", "physical")
#: the program the fixed paths (plan, generate, verify, simulate --arith fixed) run unless told:
#: the shipped mode; "paper" reproduces the paper's law (4.1)-(4.8)
DEFAULT_ADAPTATION = "physical"

#: the scenarios the default plan is measured over: (label, option overrides)
DEFAULT_SCENARIOS = (
    ("paper path, trapezoidal", {}),
    ("quintic profile", {"profile": "quintic"}),
    ("cycloidal profile", {"profile": "cycloidal"}),
    ("payload 2 kg at the tip", {"payload": 2.0}),
)


class PlanError(BadInputError):
    """A plan file or entry that cannot be used; the message names the file and the signal."""


@dataclass
class PlanEntry:
    """The Q format of one signal and the evidence for it."""

    name: str
    peak: float                 # largest |value| seen (or the constant's magnitude)
    headroom: float
    int_bits: int
    frac_bits: int
    bits: int
    source: str                 # "measured", "constant" or "override"

    @property
    def resolution(self) -> float:
        return math.ldexp(1.0, -self.frac_bits)

    @property
    def q(self) -> str:
        return f"Q{self.int_bits}.{self.frac_bits}"

    def as_json(self) -> dict:
        data = asdict(self)
        data["resolution"] = self.resolution
        data["format"] = self.q
        return data


@dataclass
class ScalingPlan:
    """One entry per signal; ``fracs()`` is what the fixed backend and the generator use."""

    bits: int
    headroom: float
    scenarios: list[str]
    entries: dict[str, PlanEntry] = field(default_factory=dict)
    #: the arm it was made for, ``ArmSpec.identity()`` (None: a hand-written plan)
    arm: dict | None = None
    #: where it was read from, for error messages
    origin: str = "plan"
    #: the program it sizes: "paper" (reference.fixed.program) or "nominal" / "physical"
    #: (reference.fixed.physical)
    adaptation: str = "paper"

    def check_arm(self, arm: ArmSpec) -> None:
        """A PlanError naming both arms when this plan was made for another arm."""
        problem = arm.mismatch(self.arm, self.origin)
        if problem is not None:
            raise PlanError(f"{problem}; make one with: flexarm plan --arm ARM --out PLAN")

    def counts(self) -> str:
        """How many formats it holds, said the same way by every command: ``43 Q formats (33
        signals, 10 constant groups)``."""
        constants = sum(name.startswith("const.") for name in self.entries)
        return (f"{len(self.entries)} Q formats ({len(self.entries) - constants} signals, "
                f"{constants} constant groups)")

    def fracs(self) -> dict[str, int]:
        return {name: entry.frac_bits for name, entry in self.entries.items()}

    def to_json(self) -> dict:
        arm = {"arm": self.arm} if self.arm is not None else {}
        if self.adaptation != "paper":      # paper plans stay as they were
            arm["adaptation"] = self.adaptation
        return {"version": PLAN_VERSION, **arm, "bits": self.bits, "headroom": self.headroom,
                "scenarios": self.scenarios,
                "signals": [e.as_json() for e in sorted(self.entries.values(),
                                                        key=lambda e: e.name)]}

    def save(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")
        return path

    @classmethod
    def from_json(cls, data: dict, source: str = "plan") -> ScalingPlan:
        try:
            bits, headroom = int(data["bits"]), float(data["headroom"])
            signals = data["signals"]
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanError(f"{source}: not a scaling plan (needs bits, headroom, signals): "
                            f"{exc}") from None
        arm = data.get("arm")
        if arm is not None and not (isinstance(arm, dict) and isinstance(arm.get("name"), str)
                                    and isinstance(arm.get("digest"), str)):
            raise PlanError(f"{source}: arm: expected {{\"name\": ..., \"digest\": ...}}, "
                            f"got {arm!r}")
        adaptation = data.get("adaptation", "paper")
        if adaptation not in PLAN_ADAPTATIONS:
            raise PlanError(f"{source}: adaptation: {adaptation!r} is not one of "
                            f"{', '.join(PLAN_ADAPTATIONS)}")
        plan = cls(bits, headroom, list(data.get("scenarios", [])), arm=arm, origin=source,
                   adaptation=adaptation)
        for index, item in enumerate(signals):
            where = f"{source}: signals[{index}]"
            try:
                name = str(item["name"])
                frac = item["frac_bits"]
            except (KeyError, TypeError):
                raise PlanError(f"{where}: needs name and frac_bits") from None
            if isinstance(frac, bool) or not isinstance(frac, int) or not 0 <= frac <= bits - 1:
                raise PlanError(f"{where} ({name}): frac_bits must be an integer in "
                                f"0..{bits - 1}, got {frac!r}")
            plan.entries[name] = PlanEntry(
                name, float(item.get("peak", 0.0)), float(item.get("headroom", headroom)),
                bits - 1 - frac, frac, bits, str(item.get("source", "override")))
        return plan

    @classmethod
    def load(cls, path: str | Path) -> ScalingPlan:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise PlanError(f"{path}: no such plan file") from None
        except json.JSONDecodeError as exc:
            raise PlanError(f"{path}: not valid JSON: {exc}") from None
        return cls.from_json(data, str(path))

    def with_overrides(self, overrides: dict[str, int]) -> ScalingPlan:
        """A copy with some signals' fraction bits pinned by the user."""
        plan = ScalingPlan(self.bits, self.headroom, list(self.scenarios), dict(self.entries),
                           self.arm, self.origin, self.adaptation)
        for name, frac in overrides.items():
            if name not in plan.entries:
                raise PlanError(f"override: no signal named {name!r} "
                                f"(signals: {', '.join(sorted(plan.entries))})")
            if not 0 <= frac <= self.bits - 1:
                raise PlanError(f"override {name}: frac_bits must be in 0..{self.bits - 1}")
            old = plan.entries[name]
            plan.entries[name] = PlanEntry(name, old.peak, old.headroom, self.bits - 1 - frac,
                                           frac, self.bits, "override")
        return plan

    def table(self) -> str:
        """The plan as a human-readable table."""
        rows = [f"{'signal':32s} {'peak seen':>11s} {'format':>8s} {'resolution':>11s}  source"]
        for e in sorted(self.entries.values(), key=lambda e: e.name):
            rows.append(f"{e.name:32s} {e.peak:11.4g} {e.q:>8s} {e.resolution:11.3g}  {e.source}")
        return "\n".join(rows)


def integer_bits(magnitude: float) -> int:
    """The fewest integer bits k >= 0 with magnitude < 2^k."""
    if magnitude <= 0 or not math.isfinite(magnitude):
        return 0 if magnitude <= 0 else 63
    k = max(0, math.frexp(magnitude)[1])          # magnitude < 2^k, >= 2^(k-1)
    return k


def constant_peaks(constants) -> dict[str, float]:
    """Magnitudes of the constant groups (one format per group)."""
    c = constants
    if hasattr(c, "constant_groups"):           # the physical program's constants
        return {name: max(abs(v) for v in values)
                for name, values in c.constant_groups().items()}
    groups = {
        "const.link_length": c.link_lengths,
        "const.torque_period": [c.torque_period],
        "const.spring_regressor": c.spring_regressor,
        "const.damping_regressor": c.damping_regressor or [0.0],
        "const.inv_period": [c.inv_period, 2.0 * c.inv_period],
        "const.inv_forgetting": [c.inv_forgetting],
        "const.bracket": c.bracket_coefficients,
        "const.inv_stiffness": c.inv_stiffness or [0.0],
        "const.spring_t2": c.spring_t2 or [0.0],
        "const.fast_rhs": [*c.fast_rhs1, *c.fast_rhs2],
    }
    return {name: max(abs(v) for v in values) for name, values in groups.items()}


def held_values(constants) -> dict[str, float]:
    """Configured values that live in a signal's format, which its range must hold."""
    if hasattr(constants, "held_values"):       # the physical program's constants
        return constants.held_values()
    excitation = max((abs(v) for row in constants.excitation for v in row), default=0.0)
    return {
        "torque": max([*constants.torque_limits, excitation, *map(abs, constants.holding_torque)]),
        "covariance": max(constants.p0, constants.p_reset),
        "regress_phi": 1.0,
        "fast.spring": 1.0,
        "rlse.denominator": 1.0,
        "fast.gram_inverse.right": 1.0,
        "endpoint": max(abs(v) for v in constants.pd_start),
    }


@dataclass(frozen=True)
class Envelope:
    """The operating envelope a shipped-law plan is sized over: the plants (payload at the tip,
    Ks scale, Kd of the fictitious joints) and sensors (encoder bits, noise) the arm is claimed
    to run on, as the corners ``physical_scenarios`` measures."""

    payload_kg: float
    stiffness_scales: tuple[float, float]     # softest, stiffest
    damping: tuple[float, float]              # N m s/rad: least, most
    encoder_bits: int                         # coarsest
    noise_rad: float                          # worst


#: the paper arm's: what the robustness campaigns sweep (campaigns/robustness-full.toml:
#: payload 0-4 kg, Ks x0.5-1.5, Kd 0-2 N m s/rad, 12- to 20-bit encoders, noise to 1e-4 rad)
ENVELOPES = {"paper-two-link": Envelope(4.0, (0.5, 1.5), (0.0, 2.0), 12, 1e-4)}
#: any other arm's: the same with the planner's 2 kg payload (on three-link-two-flexible the
#: float law diverges at 1.7 s with 4 kg on Ks x0.5 undamped links; 2 kg it holds)
DEFAULT_ENVELOPE = Envelope(2.0, (0.5, 1.5), (0.0, 2.0), 12, 1e-4)


def envelope_of(arm: str) -> Envelope:
    """The envelope of the arm named ``arm`` (a shipped name or a path to its TOML, by the
    file's stem): ``ENVELOPES``, else ``DEFAULT_ENVELOPE``."""
    return ENVELOPES.get(Path(str(arm)).stem, DEFAULT_ENVELOPE)


def physical_scenarios(arm: str = "paper-two-link"):
    """The physical program's plan scenarios: the default ones, and the corners of the arm's
    envelope (``envelope_of``) that the shipped law must hold without saturating: the heaviest
    payload on the softest undamped and on the stiffest most damped links (plant changes
    the controller does not know: ``reference.cases.PLANT_KEYS``), and the coarsest encoders
    with the worst noise over the whole run (their quantum feeds the estimator's raw inputs
    and the damping force). Not a corner: the heaviest payload on soft undamped links read
    through 12-bit encoders (on the paper arm the float law itself diverges at 0.52 s there;
    a plan cannot be sized on a diverging run)."""
    from ..plant import SensorModel

    e = envelope_of(arm)
    (soft, stiff), (undamped, damped) = e.stiffness_scales, e.damping
    coarse = SensorModel(2 * math.pi / 2**e.encoder_bits, e.noise_rad, seed=1)
    return (*DEFAULT_SCENARIOS,
            (f"payload {e.payload_kg:g} kg, Ks x{soft:g}, Kd {undamped:g}",
             {"payload": e.payload_kg, "stiffness_scale": soft, "damping": undamped}),
            (f"payload {e.payload_kg:g} kg, Ks x{stiff:g}, Kd {damped:g}",
             {"payload": e.payload_kg, "stiffness_scale": stiff, "damping": damped}),
            (f"{e.encoder_bits}-bit encoders, noise {e.noise_rad:g} rad",
             {"sensors": coarse}))


def program_controller(adaptation: str):
    """The ``ProgramController`` class that runs the program of ``adaptation``."""
    if adaptation not in PLAN_ADAPTATIONS:
        raise PlanError(f"adaptation: {adaptation!r} is not one of "
                        f"{', '.join(PLAN_ADAPTATIONS)}")
    if adaptation == "paper":
        return ProgramController
    from .physical.controller import LearningProgramController, PhysicalProgramController
    return LearningProgramController if adaptation == "physical" else PhysicalProgramController


def law_of(plan: ScalingPlan | None, adaptation: str | None) -> str:
    """The law a command runs: ``adaptation`` when given (a ``plan`` for another law is a
    ``plan_mismatch``), else the plan's, else ``DEFAULT_ADAPTATION``."""
    if plan is not None and adaptation not in (None, plan.adaptation):
        raise plan_mismatch(plan, adaptation)
    return adaptation or (plan.adaptation if plan is not None else DEFAULT_ADAPTATION)


def plan_mismatch(plan: ScalingPlan, adaptation: str) -> PlanError:
    """The error for a plan made for another program than ``adaptation``: it names both and
    the two ways out."""
    return PlanError(f"{plan.origin}: a plan for --adaptation {plan.adaptation}, not "
                     f"{adaptation}; make one with: flexarm plan --adaptation {adaptation} "
                     f"(or run the plan's law: --adaptation {plan.adaptation})")


def plan_scenarios(adaptation: str, arm: str = "paper-two-link"):
    """The scenarios a plan for ``adaptation`` on ``arm`` is measured over:
    ``DEFAULT_SCENARIOS``, for "physical" ``physical_scenarios(arm)``."""
    return physical_scenarios(arm) if adaptation == "physical" else DEFAULT_SCENARIOS


def measure_peaks(arm: str, options: Options, scenarios=None,
                  progress=None, adaptation: str = DEFAULT_ADAPTATION) -> dict[str, float]:
    """Largest |value| of every program signal over the scenarios (float program, closed loop;
    default ``plan_scenarios(adaptation, arm)``).

    The controller's constants always come from the nominal scenario; a payload changes only
    the plant.
    """
    if scenarios is None:
        scenarios = plan_scenarios(adaptation, arm)
    nominal = Scenario.load(arm, **options.__dict__)
    controller_class = program_controller(adaptation)
    key = peaks_key(nominal.arm, options, scenarios, adaptation)
    kept = _kept_peaks(key)
    if kept is not None:
        for label, _ in scenarios:
            if progress is not None:
                progress(label)
        return kept
    constants = controller_class.constants_for(nominal)
    peaks: dict[str, float] = {}
    for label, overrides in scenarios:
        scenario = Scenario.load(arm, **{**options.__dict__, **overrides})
        backend = FloatBackend()
        record = scenario.run(controller_class(scenario, backend, constants))
        if record.error is not None:
            raise PlanError(f"scenario {label!r}: the float program {record.error}")
        for name, value in backend.peaks.items():
            peaks[name] = max(peaks.get(name, 0.0), value)
        if progress is not None:
            progress(label)
    _keep_peaks(key, peaks)
    return dict(peaks)


class PeaksStore(Protocol):
    """Somewhere beyond this process to keep measured peaks (``codegen.plan_cache`` keeps them
    in a folder): ``load`` gives the peaks kept under a key or None, ``save`` keeps them."""

    def load(self, key: str) -> dict[str, float] | None: ...

    def save(self, key: str, peaks: dict[str, float]) -> None: ...


#: peaks measured in this process, by ``peaks_key``
_PEAKS_KEPT: dict[str, dict[str, float]] = {}
#: where peaks are also kept across processes (None: this process only); set by the caller
#: that owns files (``codegen.plan_cache``), so that this module does no I/O
peaks_store: PeaksStore | None = None


def peaks_key(arm: ArmSpec, options: Options, scenarios, adaptation: str) -> str:
    """What the peaks of ``measure_peaks`` depend on, as one digest: the arm's physics
    (``ArmSpec.digest()``), every option, every scenario (label and overrides) and the law
    (a store across processes adds the program's source)."""
    what = {"arm": arm.digest(), "options": repr(options), "adaptation": adaptation,
            "scenarios": [[label, sorted((k, repr(v)) for k, v in overrides.items())]
                          for label, overrides in scenarios]}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def _kept_peaks(key: str) -> dict[str, float] | None:
    """The peaks measured before under ``key`` (this process, else ``peaks_store``), a copy."""
    if key not in _PEAKS_KEPT and peaks_store is not None:
        stored = peaks_store.load(key)
        if stored is not None:
            _PEAKS_KEPT[key] = {name: float(value) for name, value in stored.items()}
    return dict(_PEAKS_KEPT[key]) if key in _PEAKS_KEPT else None


def _keep_peaks(key: str, peaks: dict[str, float]) -> None:
    _PEAKS_KEPT[key] = dict(peaks)
    if peaks_store is not None:
        peaks_store.save(key, dict(peaks))


def propose_plan(arm: str = "paper-two-link", options: Options | None = None, bits: int = 32,
                 headroom: float = DEFAULT_HEADROOM, scenarios=None,
                 peaks: dict[str, float] | None = None, progress=None,
                 adaptation: str = DEFAULT_ADAPTATION) -> ScalingPlan:
    """Measure (unless ``peaks`` is given) and size every signal for ``bits``-bit words;
    ``adaptation``: the program it sizes (``PLAN_ADAPTATIONS``; default the shipped mode,
    "physical"); ``scenarios`` default to
    ``DEFAULT_SCENARIOS``, for "physical" to ``physical_scenarios(arm)``."""
    if scenarios is None:
        scenarios = plan_scenarios(adaptation, arm)
    options = options or Options()
    if not 8 <= bits <= 32:
        raise PlanError(f"bits: word length must be in 8..32, got {bits}")
    if not headroom >= 1.0:
        raise PlanError(f"headroom: must be >= 1, got {headroom}")
    controller_class = program_controller(adaptation)
    if peaks is None:
        peaks = measure_peaks(arm, options, scenarios, progress, adaptation)
    nominal = Scenario.load(arm, **options.__dict__)
    plan = plan_from_peaks(peaks, controller_class.constants_for(nominal), bits, headroom,
                           [label for label, _ in scenarios])
    plan.arm = nominal.arm.identity()
    plan.adaptation = adaptation
    return plan


def plan_from_peaks(peaks: dict[str, float], constants: ProgramConstants, bits: int = 32,
                    headroom: float = DEFAULT_HEADROOM, scenarios=()) -> ScalingPlan:
    """Size every measured signal and every constant group for ``bits``-bit words."""
    plan = ScalingPlan(bits, headroom, list(scenarios))
    held = held_values(constants)
    for name, peak in peaks.items():
        needed = max(peak * headroom, held.get(name, 0.0) * 1.0001)
        int_bits = min(integer_bits(needed), bits - 1)
        plan.entries[name] = PlanEntry(name, peak, headroom, int_bits, bits - 1 - int_bits,
                                       bits, "measured")
    for name, peak in constant_peaks(constants).items():
        int_bits = min(integer_bits(peak), bits - 1)
        plan.entries[name] = PlanEntry(name, peak, 1.0, int_bits, bits - 1 - int_bits, bits,
                                       "constant")
    if getattr(constants, "estimator", None) is not None:    # the estimator's own entries
        from .physical.estimator import plan_entries
        plan.entries.update(plan_entries(peaks, constants.estimator, bits, headroom))
    if hasattr(constants, "constant_groups"):   # the physical program
        from .physical.law import FIXED_FORMATS
        for name, value in held.items():        # held only (e.g. theta_applied at zero)
            if name not in plan.entries:
                int_bits = min(integer_bits(value * 1.0001), bits - 1)
                plan.entries[name] = PlanEntry(name, 0.0, headroom, int_bits,
                                               bits - 1 - int_bits, bits, "held")
        for name, frac in FIXED_FORMATS.items():
            plan.entries[name] = PlanEntry(name, 0.0, 1.0, bits - 1 - frac, frac, bits,
                                           "fixed")
    return plan
