"""The paper's simulation cases (Section 5) as named, optioned scenarios.

A ``Scenario`` is everything one closed-loop run needs besides the controller choice: the arm,
its desired path and the paper's options. ``make_controller`` builds the controller of a case:

- ``collocated``: (5.3)-(5.4), rigid-link model;
- ``collocated-static``: the same with static (gravity-deflection) compensation;
- ``composite``: (3.5)-(3.15), parameters computed along the desired path;
- ``adaptive``: the adaptive law chosen by ``Options.adaptation``:
  ``physical`` (default, the shipped mode: the composite law on the bulk model computed on line
  from the measured state, corrected by a slow estimate of payload, stiffness, damping and bias;
  ``reference/controllers/physical/``) or ``paper`` ((4.1)-(4.8) with the RLSE (4.6), the
  paper's self-tuning law, for reproducing Section 5.3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .arm import ArmSpec, load_arm, perturbed_plant
from .controllers.adaptive import AdaptiveController, initial_estimate
from .controllers.base import Controller
from .controllers.collocated import CollocatedController
from .controllers.composite import CompositeController
from .controllers.physical.controller import PhysicalAdaptiveController
from .dynamics import ArmDynamics
from .loop import Record, initial_state, run_closed_loop
from .plant import SensorModel
from .trajectory import CirclePath

CASES = ("collocated", "collocated-static", "composite", "adaptive")
#: what the adaptive case runs: the shipped mode first (the default)
ADAPTATIONS = ("physical", "paper")
START_CHOICES = ("own", "endpoint")


@dataclass(frozen=True)
class Options:
    """The documented choices where the paper is ambiguous (see README, "Errata")."""

    profile: str = "trapezoidal"      # speed profile along the circle
    regressor: str = "zoh"            # adaptive: "zoh" (erratum 6) or "printed"
    poles: str = "formula"            # "formula" (s = -20, -60; erratum 1) or "printed"
    eps_bar: str = "printed"          # composite: (3.14) "printed" or "stored" (erratum 5)
    period: float = 0.005             # T, s
    step: float = 0.001               # RK4 step h, s
    duration: float = 6.0             # whole run, s (path 4 s, then held)
    path_duration: float = 4.0        # s
    sensors: SensorModel = field(default_factory=SensorModel)
    payload: float = 0.0              # kg at the tip, known to the plant only
    adaptation: str = "physical"      # adaptive case: "physical" (shipped) or "paper" (4.1)-(4.8)
    #: "own": each case at rest in the equilibrium its own law holds at p^d(0) (the rigid-IK
    #: collocated law: joints at the rigid IK, links sagging; the others: end-point on the
    #: path); "endpoint": every case with the end-point on p^d(0) (the old start)
    start: str = "own"

    def __post_init__(self):
        if self.adaptation not in ADAPTATIONS:
            raise ValueError(f"adaptation: {self.adaptation!r} is not one of "
                             f"{', '.join(ADAPTATIONS)}")
        if self.start not in START_CHOICES:
            raise ValueError(f"start: {self.start!r} is not one of {', '.join(START_CHOICES)}")


@dataclass(frozen=True)
class PlantChange:
    """What the plant has that neither the controller nor its options know (besides
    ``Options.payload``): every fictitious joint's Ks times ``stiffness_scale``, its Kd replaced
    by ``damping`` (None: the arm's). The scaling planner's envelope scenarios use it."""

    stiffness_scale: float = 1.0
    damping: float | None = None


#: the keywords of ``Scenario.load`` that go to its ``PlantChange``, not to ``Options``
PLANT_KEYS = ("stiffness_scale", "damping")


@dataclass
class Scenario:
    """One arm with its path and options, ready to run any case; ``plant``: what the plant
    has besides the payload that the controller's model does not (nominal by default)."""

    arm: ArmSpec
    options: Options = field(default_factory=Options)
    plant: PlantChange = field(default_factory=PlantChange)

    def __post_init__(self):
        self.dyn = ArmDynamics(self.arm)
        self.plant_dyn = (ArmDynamics(perturbed_plant(self.arm, self.options.payload,
                                                      self.plant.stiffness_scale,
                                                      self.plant.damping))
                          if self.options.payload or self.plant != PlantChange() else self.dyn)
        self.path = CirclePath(self.arm.path, self.arm.endpoint_dim, self.options.profile,
                               self.options.path_duration)

    @classmethod
    def load(cls, arm: str = "paper-two-link", **options) -> Scenario:
        """The scenario of the arm named ``arm``; ``options``: ``Options`` fields, and the
        ``PLANT_KEYS`` of a ``PlantChange``."""
        plant = PlantChange(**{key: options.pop(key) for key in PLANT_KEYS if key in options})
        return cls(load_arm(arm), Options(**options), plant)

    def initial_state(self):
        """The controllers' view of the start: the nominal arm at rest at the path start."""
        return initial_state(self.dyn, self.path.start, self.arm.path.elbow)

    def make_controller(self, case: str) -> Controller:
        o, dyn, elbow = self.options, self.dyn, self.arm.path.elbow
        if case == "collocated":
            return CollocatedController(dyn, o.period, o.poles, elbow=elbow)
        if case == "collocated-static":
            return CollocatedController(dyn, o.period, o.poles, static_compensation=True,
                                        elbow=elbow)
        if case == "composite":
            return CompositeController(dyn, o.period, o.poles, o.eps_bar, elbow=elbow)
        if case == "adaptive" and o.adaptation == "physical":
            return PhysicalAdaptiveController(dyn, o.period, o.poles)
        if case == "adaptive":
            x0, _ = self.initial_state()
            return AdaptiveController(dyn, initial_estimate(dyn, x0, o.period), o.period,
                                      o.poles, o.regressor)
        raise ValueError(f"case: {case!r} is not one of {', '.join(CASES)}")

    def run(self, controller: Controller | str, progress=None, lost_steps=()) -> Record:
        """The closed loop of a case; ``lost_steps``: samples at which the controller is not
        called (the plant holds the torque; see ``reference.loop``)."""
        if isinstance(controller, str):
            controller = self.make_controller(controller)
        o = self.options
        return run_closed_loop(self.plant_dyn, controller, self.path, o.duration, o.period, o.step,
                               o.sensors, self.arm.path.elbow, progress,
                               self.start_for(controller), lost_steps)

    def start_for(self, controller: Controller) -> str:
        """Where ``controller``'s run starts (``reference.loop.STARTS``): its own equilibrium
        at p^d(0) unless the options say every case starts with the end-point on the path."""
        rigid_collocated = (isinstance(controller, CollocatedController)
                            and not controller.static_compensation)
        return "rigid-ik" if self.options.start == "own" and rigid_collocated else "endpoint"
