"""The shipped adaptive law ("physical" mode) as the firmware computes it, on either backend.

The composite two-time-scale law (3.5)-(3.14) on the corrected bulk model computed on line from
the measured state (``model.py``), as ``reference.controllers.physical.controller`` does it in
float: on ``FloatBackend`` this program equals ``PhysicalAdaptiveController(learn=False)`` to
rounding (no estimator plugged in), on ``FixedBackend`` it is the bit-exact specification of
the generated C. One step, with the float controller's k (p^d_k = the setpoint of this call):

1. Kinematics (2.3) at the measured angles: "endpoint" p_k, "deflection" eps_k.
2. Histories: the path start, a resume (seed), or a gap (p and eps on the straight line, p^d
   on the parabola through its two last samples and the present one), as the float
   controller; the second step after a seed takes p^d_{k-2} = 2 p^d_{k-1} - p^d_k. Before
   that, with the estimator, the input gate (``holds_outlier``): a raw sample off the line of
   the two last ones by more than s SPIKE_ACCELERATION T^2 is a lost step (the torque held;
   the next step bridges it), at most SPIKE_HOLD_MAX running, then a seed.
3. The deflections through F(z) = (1 - a)^2 / (1 - a z^-1)^2 "phys.deflection_filter" (the
   estimator's ``angles`` filter), their rate "phys.rate" = (eps_f,k - eps_f,k-1) / T.
4. theta_applied: zero words (no estimator: the nominal computed law), or the estimator's
   answer (``EstimatorPlug``) from the raw residual and regressor at t_{k-1}; a raw angle
   whose second difference passes SPIKE_ACCELERATION T^2 (a sensor spike) is a gap for the
   estimator (``spiked``: it waits for three samples without it).
5. The model at x = [q_k; eps_f,k] and x_dot = [J_q^-1 (D p^d_k / T - J_delta eps_f_dot);
   eps_f_dot] ("phys.path_rate", "phys.tip_rate", "phys.rate"): A_pp, A_ep, B_pp, c_p,
   c_eps, E_ep, E_ee.
6. Slow part (3.10)/(3.12) with Z = double pole z: tau_bar = A_pp u ("phys.inertial_torque")
   + B_pp v ("phys.damping_torque") + c_p, where
   u = "bracket" = [D2 p^d + (2 - 2z) e_{k-1} + (z^2 - 1) e_{k-2}] / T^2 and
   v = "phys.slow_rate" = [D p^d + (1 - 2z) e_{k-1} + z^2 e_{k-2}] / T, both sums on the
   positions p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} ("phys.tau_bar").
7. Quasi-static reference ("path" variant): eps_path = -Ks^-1 (A_ep D2 p^d / T^2 + c_eps)
   "phys.path_deflection" (stored), and the present feedback offset eps_bar - eps_path =
   -Ks^-1 A_ep (u_fb + A_pp^-1 B_pp w) "phys.qs_offset" (u_fb + A_pp^-1 B_pp w:
   "phys.feedback_total", A_pp^-1 by "phys.slow_solve"), with u_fb = u - D2 p^d / T^2,
   w = v - (p^d_k - p_k) / T = (-2z e_{k-1} + z^2 e_{k-2}) / T (exactly (3.5) with
   erratum 4: A_pp^-1 (tau_bar - B_pp (p^d_k - p_k) / T - c_p) = u + A_pp^-1 B_pp w),
   its force A_ep (u_fb + A_pp^-1 B_pp w) within +-OFFSET_FORCE_LIMIT (1.2 N m: it carries the
   slow feedback's second difference of the quantised end-point, at 12 bits 29 mrad rms on the
   paper arm, the loop at its actuators' limits without the bound). The stored eps_path
   moves at most PATH_SLEW (2 mrad) per step, and on the first step after the histories were
   filled from a measurement (path start, resume, restart) its history is this eps_path (both
   bounds: integer compares on words of one format, no site).
8. Fast gains (3.8) on E_ep, E_ee and Ks = Ks0 (1 + sigma) ("fast.*", ``program.fast_gains``);
   tau_hat = K1 (eps_k - eps_path,k-1 - offset) + K2 (eps_{k-1} - eps_path,k-2 - offset) in
   one accumulator "tau_fast"; "torque" = tau_bar + tau_hat, clamped to the actuator limits.

A singular J_q or A (a pivot below ``linalg.PIVOT_MIN``) is counted in ``model_faults`` and the
last torque is held; a singular Gram matrix keeps the last good fast gains (``gain_faults``).

One rule of the integer form: a lincomb sums products of one format (or single words);
products of different formats are first rounded into their own signals, because aligning them
in one 64-bit accumulator would overflow (measured: 2,894 saturations in "phys.tip_rate" and
21 mm off float before the split, none and 0.00003 mm after).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...arm import ArmSpec
from ...controllers.gains import PolePlacement
from ...controllers.physical.controller import OFFSET_FORCE_LIMIT, PATH_SLEW
from ...controllers.physical.estimator import SPIKE_ACCELERATION, SPIKE_HOLD_MAX, outlier
from .. import linalg
from ..program import (
    COUNTER_MAX,
    STEP_MASK,
    _bracket_on_positions,
    fast_gains,
)
from ..words import ProgramWords, WordGroup
from .model import THETA_SITE, BulkModel, ModelConstants, model_constants

#: the angles filter's rate, rad/s (EstimatorSettings.filter_rate)
FILTER_RATE = 30.0
#: the largest |theta| the estimator's box allows (bias_range, N m): theta_applied's range
THETA_RANGE = 20.0
#: formats that are not planned: the model's deflection angle as a binary angle (Q0.31
#: half-turns)
FIXED_FORMATS = {"phys.model_angle": 31}
#: 1/pi in Q0.31: radians to half-turns
INV_PI_Q31 = round(2**31 / math.pi)


@dataclass
class PhysicalConstants:
    """Every constant of the law, in real units (converted by the backend)."""

    model: ModelConstants
    period: float
    slow_pole: float
    fast_pole: float
    filter_pole: float
    torque_limits: list[float]
    pd_start: list[float]
    holding_torque: list[float]
    adaptation: str = "nominal"            # "nominal": no estimator; "physical": estimator
    #: the estimator's constants (``estimator.EstimatorConstants``) when adaptation is
    #: "physical"
    estimator: object | None = None

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def m(self) -> int:
        return self.model.m

    @property
    def theta_size(self) -> int:
        return 1 + 2 * self.m + self.n

    def bracket(self) -> list[float]:
        """(3.12)'s u on p^d_k, p^d_{k-1}, p^d_{k-2}, e_{k-1}, e_{k-2} (all / T^2)."""
        z, inv_t2 = self.slow_pole, 1.0 / self.period**2
        return [inv_t2, -2.0 * inv_t2, inv_t2, (2.0 - 2.0 * z) * inv_t2, (z * z - 1.0) * inv_t2]

    def slow_rate(self) -> list[float]:
        """v on p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (all / T)."""
        z, inv_t = self.slow_pole, 1.0 / self.period
        return [inv_t, -2.0 * z * inv_t, z * z * inv_t, (2.0 * z - 1.0) * inv_t, -z * z * inv_t]

    def feedback_rate(self) -> list[float]:
        """w on p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (all / T)."""
        z, inv_t = self.slow_pole, 1.0 / self.period
        return [-2.0 * z * inv_t, z * z * inv_t, 2.0 * z * inv_t, -z * z * inv_t]

    def feedback_acceleration(self) -> list[float]:
        """u_fb on p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (all / T^2)."""
        z, inv_t2 = self.slow_pole, 1.0 / self.period**2
        return [(2.0 - 2.0 * z) * inv_t2, (z * z - 1.0) * inv_t2, -(2.0 - 2.0 * z) * inv_t2,
                -(z * z - 1.0) * inv_t2]

    def filter_coefficients(self) -> list[float]:
        a = self.filter_pole
        return [2.0 * a, -a * a, (1.0 - a) ** 2]

    def fast_rhs(self) -> tuple[tuple[float, float], tuple[float, float]]:
        z, inv_t2 = self.fast_pole, 1.0 / self.period**2
        return (2.0 * z * inv_t2, -2.0 * inv_t2), (-(z * z) * inv_t2, inv_t2)

    def constant_groups(self) -> dict[str, list[float]]:
        """Every constant group (one Q format each) and its values."""
        (r1, o1), (r2, o2) = self.fast_rhs()
        inv_t = 1.0 / self.period
        raw = ({"const.phys.raw_difference": [math.pi / (2.0 * self.period),
                                              math.pi / self.period**2],
                "const.phys.half": [0.5]} if self.estimator is not None else {})
        return {
            **self.model.constant_groups(), **raw,
            "const.bracket": self.bracket(),
            "const.phys.rate": self.slow_rate() + self.feedback_rate() + [inv_t, 2 * inv_t],
            "const.phys.feedback": self.feedback_acceleration(),
            "const.phys.filter": self.filter_coefficients(),
            "const.spring_t2": [self.period**2 * k for k in self.model.stiffness] or [0.0],
            "const.fast_rhs": [r1, o1, r2, o2],
        }

    def held_values(self) -> dict[str, float]:
        """Configured values that live in a signal's format, which its range must hold."""
        return {
            "torque": max([*self.torque_limits, *map(abs, self.holding_torque)]),
            "endpoint": max(abs(v) for v in self.pd_start),
            "fast.spring": 1.0,
            "fast.gram_inverse.right": 1.0,
            "phys.jacobian": 1.0,
            "phys.mass_solve.right": 1.0,
            "phys.path_deflection": PATH_SLEW,
            "phys.offset_force": OFFSET_FORCE_LIMIT,
            THETA_SITE: THETA_RANGE,
            "est.raw_phi.bias": 1.0,
        }


def physical_constants(arm: ArmSpec, pd_start, holding_torque, period: float = 0.005,
                       poles: str = "formula", adaptation: str = "nominal") -> PhysicalConstants:
    placement = PolePlacement.choose(poles, period)
    estimator = None
    if adaptation == "physical":
        from .estimator import estimator_constants

        estimator = estimator_constants(arm.n, arm.m, arm.fictitious_damping, period)
    return PhysicalConstants(
        model=model_constants(arm), period=period, slow_pole=placement.slow,
        fast_pole=placement.fast, filter_pole=math.exp(-FILTER_RATE * period),
        torque_limits=[min(limit, 1e9) for limit in arm.torque_limits],
        pd_start=[float(v) for v in pd_start],
        holding_torque=[float(v) for v in holding_torque], adaptation=adaptation,
        estimator=estimator)


@dataclass
class PhysicalState:
    """All the law's state: a plain record (int32 words in fixed point)."""

    gain1: list[list]            # last good K1_hat, n x m         ("fast.gain1")
    gain2: list[list]            # last good K2_hat, n x m         ("fast.gain2")
    theta_applied: list          # what the law applies, 1+2m+n    ("est.theta_applied")
    endpoint_1: list             # p_{k-1}                         ("endpoint")
    deflection_1: list           # eps_{k-1}                       ("deflection")
    setpoint_1: list             # p^d_{k-1}                       ("endpoint")
    setpoint_2: list             # p^d_{k-2}
    path_1: list                 # eps_path,k-1                    ("phys.path_deflection")
    path_2: list                 # eps_path,k-2
    filter_1: list               # eps_f,k-1                       ("phys.deflection_filter")
    filter_2: list               # eps_f,k-2
    torque_1: list               # torque held over the last interval ("torque")
    torque_2: list               # ... and the one before
    primed: int = 0              # histories filled from a measurement
    seeded: int = 0              # the last step seeded the histories (resume)
    last_step: int = STEP_MASK   # index of the last step computed ("step -1")
    steps: int = 0
    model_faults: int = 0
    gain_faults: int = 0
    extra: dict = field(default_factory=dict)   # the estimator's own state (plug)

    def words(self) -> dict[str, list]:
        out = {}
        for name, value in self.__dict__.items():
            if name != "extra":
                out[name] = list(np.ravel(np.asarray(value, dtype=object)))
        return out

    def flat(self) -> list:
        """All state words in the order of ``physical_state_layout`` (``ctrl_state_words``),
        then, with the estimator, the raw angle history (signed) and the estimator's words."""
        words = self.words()
        n, m = len(self.endpoint_1), len(self.deflection_1)
        out = [w for name, _ in physical_state_layout(n, m) for w in words[name]]
        if "estimator" in self.extra:
            for angles in self.extra.get("raw", [[0] * (n + m)] * 2):
                out += [_signed_word(a) for a in angles]
            out += self.extra["estimator"].flat()
        return out


def _signed_word(value):
    """A binary angle (uint32 bit pattern) as the int32 the C stores."""
    if not isinstance(value, int):
        return value
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= 1 << 31 else value


def physical_state_layout(n: int, m: int) -> list[tuple[str, tuple[int, ...]]]:
    """(field, shape) of every state field, in declaration order (row-major within)."""
    return [("gain1", (n, m)), ("gain2", (n, m)), ("theta_applied", (1 + 2 * m + n,)),
            ("endpoint_1", (n,)), ("deflection_1", (m,)), ("setpoint_1", (n,)),
            ("setpoint_2", (n,)), ("path_1", (m,)), ("path_2", (m,)), ("filter_1", (m,)),
            ("filter_2", (m,)), ("torque_1", (n,)), ("torque_2", (n,)), ("primed", ()),
            ("seeded", ()), ("last_step", ()), ("steps", ()), ("model_faults", ()),
            ("gain_faults", ())]


class EstimatorPlug:
    """The law's one interface to an estimator: ``reference.fixed.physical.estimator``'s
    ``EstimatorProgram`` (estimator.py), its state kept in ``PhysicalState.extra``.

    ``start`` (the rest state at the path start), ``update`` (once per step) get the raw model
    residual r_k (n+m words, "est.raw_residual") and regressor Phi_k ((n+m) x (1+2m+n) words,
    "est.raw_phi.*") at t_{k-1} and return theta_applied (1+2m+n words, "est.theta_applied");
    ``gap`` and ``reseed`` are the gap guard's events; ``wants_sample`` says whether ``update``
    reads its inputs (not on the two samples after a gap). No plug (``estimator=None``) is
    the nominal law: theta_applied = 0."""

    def __init__(self, program, learn: bool = True):
        self.program = program
        self.learn = learn

    def state(self, state: PhysicalState):
        if "estimator" not in state.extra:
            state.extra["estimator"] = self.program.initial_state()
        return state.extra["estimator"]

    def start(self, state: PhysicalState, residual, phi) -> list:
        return self.program.start(self.state(state), residual, phi, self.learn)

    def update(self, state: PhysicalState, residual, phi) -> list:
        return self.program.update(self.state(state), residual, phi, self.learn)

    def wants_sample(self, state: PhysicalState) -> bool:
        return self.program.wants_sample(self.state(state))

    def gap(self, state: PhysicalState) -> None:
        self.program.gap(self.state(state))

    def reseed(self, state: PhysicalState) -> None:
        self.program.reseed(self.state(state))


def _count(counter: int) -> int:
    return counter + 1 if counter < COUNTER_MAX else counter


class PhysicalProgram:
    """The law's control step on a backend; constants converted once."""

    def __init__(self, backend, constants: PhysicalConstants,
                 estimator: EstimatorPlug | None = None):
        self.b = b = backend
        self.k = k = constants
        self.n, self.m = k.n, k.m
        self.model = BulkModel(backend, k.model)
        c = self._const
        if estimator is None and k.estimator is not None:
            from .estimator import EstimatorProgram

            estimator = EstimatorPlug(EstimatorProgram(backend, k.estimator))
            self.c_raw_rate, self.c_raw_acc = (c("const.phys.raw_difference", v) for v in
                                               (math.pi / (2.0 * k.period), math.pi / k.period**2))
            self.c_half = c("const.phys.half", 0.5)
        self.estimator = estimator
        self.c_bracket = _bracket_on_positions([c("const.bracket", v) for v in k.bracket()])
        self.c_slow_rate = [c("const.phys.rate", v) for v in k.slow_rate()]
        self.c_feedback_rate = [c("const.phys.rate", v) for v in k.feedback_rate()]
        self.c_feedback = [c("const.phys.feedback", v) for v in k.feedback_acceleration()]
        inv_t = 1.0 / k.period
        self.c_inv_period = c("const.phys.rate", inv_t)
        self.c_minus_inv_period = (-self.c_inv_period[0], self.c_inv_period[1])
        self.c_path = [c("const.bracket", v) for v in (k.bracket()[:3])]
        self.c_filter = [c("const.phys.filter", v) for v in k.filter_coefficients()]
        self.c_spring_t2 = [c("const.spring_t2", k.period**2 * v) for v in k.model.stiffness]
        (r1, o1), (r2, o2) = k.fast_rhs()
        self.c_rhs1 = (c("const.fast_rhs", r1), c("const.fast_rhs", o1))
        self.c_rhs2 = (c("const.fast_rhs", r2), c("const.fast_rhs", o2))
        self.v_one_spring = self._in("fast.spring", 1.0)
        self.v_limits = [self._in("torque", v) for v in k.torque_limits]
        self.v_path_slew = self._in("phys.path_deflection", PATH_SLEW)
        #: SPIKE_ACCELERATION T^2 as a binary angle (Q0.31 half-turns): the raw sample's gate
        self.v_spike = round(SPIKE_ACCELERATION * k.period**2 / math.pi * 2**31)
        self.v_offset_force = self._in("phys.offset_force", OFFSET_FORCE_LIMIT)
        self.zero = 0.0 if not b.fixed else 0

    _const = BulkModel._const
    _in = BulkModel._in

    def f(self, site: str):
        return self.b.frac(site)

    def firmware_words(self) -> ProgramWords:
        """Every word the firmware holds (on a FixedBackend): the model's and the law's
        constant groups, the words held in a signal's format, the initial state, the state
        layout and, with the estimator, its description and the raw sample's constants; each
        checked to fit int32 (``codegen.intermediate`` puts them into C)."""
        if not self.b.fixed:
            raise ValueError("firmware_words: needs a program on a FixedBackend")
        from ..backend import PI_Q29

        group, pairs = WordGroup.of, WordGroup.of_pairs
        n, m = self.n, self.m
        model, model_held = self.model.firmware_words()
        fict_damping = model.pop("fict_damping")
        constants = {
            **model,
            "bracket": pairs(self.c_bracket, "bracket"),
            "path_acc": pairs(self.c_path, "path_acc"),
            "slow_rate": pairs(self.c_slow_rate, "slow_rate"),
            "feedback_rate": pairs(self.c_feedback_rate, "feedback_rate"),
            "inv_period": group(self.c_inv_period, "inv_period"),
            "minus_inv_period": group(self.c_minus_inv_period, "minus_inv_period"),
            "feedback": pairs(self.c_feedback, "feedback"),
            "filter": pairs(self.c_filter, "filter"),
            "spring_t2": pairs(self.c_spring_t2, "spring_t2"),
            "fast_rhs1": pairs(self.c_rhs1, "fast_rhs1"),
            "fast_rhs2": pairs(self.c_rhs2, "fast_rhs2"),
            "pi_q29": WordGroup(PI_Q29, 29, "pi_q29"),
            "inv_pi_q31": WordGroup(INV_PI_Q31, 31, "inv_pi_q31"),
        }
        held = {
            "one_spring": self.v_one_spring, "one_jacobian": model_held["one_jacobian"],
            "one_mass_solve": 1 << self.f("phys.mass_solve.right"),
            "torque_limit": self.v_limits, "path_slew": self.v_path_slew,
            "offset_force_limit": self.v_offset_force,
            "pivot_min": {site: linalg.pivot_threshold(self.f(f"{site}.left"))
                          for site in ("phys.jq_inverse", "phys.mass_solve", "phys.slow_solve",
                                       "fast.gram_inverse")},
        }
        state = self.initial_state()
        initial = {"setpoint": state.setpoint_1, "torque": state.torque_1}
        layout = physical_state_layout(n, m)
        if self.k.estimator is None:
            return ProgramWords.make(constants, held, initial, layout)
        from .estimator import firmware_constants, state_layout

        layout = layout + [("raw_1", (n + m,)), ("raw_2", (n + m,))] + [
            (f"est.{name}", shape) for name, shape in state_layout(n, m)]
        raw = {"fict_damping": fict_damping,
               "raw_rate": group(self.c_raw_rate, "raw_rate"),
               "raw_acc": group(self.c_raw_acc, "raw_acc"),
               "half": group(self.c_half, "half"),
               "one_phi_bias": model_held["one_phi_bias"], "spike_limit": self.v_spike}
        return ProgramWords.make(constants, held, initial, layout,
                                 firmware_constants(self.estimator.program), raw)

    # -- state -----------------------------------------------------------------------------
    def initial_state(self) -> PhysicalState:
        k, n, m, zero = self.k, self.n, self.m, self.zero
        pd = [self._in("endpoint", v) for v in k.pd_start]
        hold = [self._in("torque", v) for v in k.holding_torque]
        state = PhysicalState(
            gain1=[[zero] * m for _ in range(n)], gain2=[[zero] * m for _ in range(n)],
            theta_applied=[zero] * k.theta_size,
            endpoint_1=[zero] * n, deflection_1=[zero] * m,
            setpoint_1=list(pd), setpoint_2=list(pd),
            path_1=[zero] * m, path_2=[zero] * m, filter_1=[zero] * m, filter_2=[zero] * m,
            torque_1=list(hold), torque_2=list(hold))
        if self.estimator is not None:
            self.estimator.state(state)
            state.extra["raw"] = [[zero] * k.model.size, [zero] * k.model.size]
        return state

    def resume(self, state: PhysicalState) -> None:
        """Leave a safe state: the next step seeds the histories from its measurement."""
        state.primed = 0

    # -- the step --------------------------------------------------------------------------
    def kinematics(self, q_sensor, delta_sensor):
        """(2.3) at the measured angles: p and eps (radians, "deflection")."""
        b = self.b
        endpoint = self.model.endpoint(*self.model.chain(list(q_sensor) + list(delta_sensor)))
        deflection = [b.binary_to_rad("deflection", a) for a in delta_sensor]
        return endpoint, deflection

    def step(self, state: PhysicalState, q_sensor, delta_sensor, setpoint,
             step_index: int | None = None) -> list:
        """One control step; mutates ``state`` and returns the torque held over the period."""
        b = self.b
        f = self.f
        index = (state.last_step + 1) & STEP_MASK if step_index is None \
            else step_index & STEP_MASK
        gap = (index - state.last_step - 1) & STEP_MASK
        if self.holds_outlier(state, list(q_sensor) + list(delta_sensor), gap):
            return list(state.torque_1)          # a lost step: the next one bridges it
        endpoint, deflection = self.kinematics(q_sensor, delta_sensor)
        self._angles_now = list(q_sensor) + list(delta_sensor)
        extrapolate = state.seeded
        state.seeded = 0
        if not state.primed:
            if gap == 0 and state.steps == 0:   # the path start: at rest before t = 0
                self.prime(state, endpoint, deflection, list(q_sensor) + list(delta_sensor))
            else:                               # a resume or a restart in mid-path
                self.seed(state, endpoint, deflection, setpoint)
                state.seeded = 1
        elif gap:
            self.bridge(state, endpoint, deflection, setpoint, gap)
        state.last_step = index
        setpoint_2 = state.setpoint_2
        if extrapolate:                  # second step after a seed: D2 p^d = 0
            f_p = f("endpoint")
            setpoint_2 = [b.lincomb("endpoint", [(a, f_p), (a, f_p), (-c, f_p)])
                          for a, c in zip(state.setpoint_1, setpoint, strict=True)]
        filtered, rate = self.filter_deflection(state, deflection)
        if self.estimator is not None:
            state.theta_applied = self.estimator_step(state, q_sensor, delta_sensor)
        torque = self.control(state, q_sensor, endpoint, deflection, setpoint, setpoint_2,
                              filtered, rate)
        state.endpoint_1, state.deflection_1 = endpoint, deflection
        state.setpoint_2, state.setpoint_1 = state.setpoint_1, list(setpoint)
        state.torque_2, state.torque_1 = state.torque_1, torque
        state.steps = _count(state.steps)
        return torque

    def prime(self, state: PhysicalState, endpoint, deflection, angles=None) -> None:
        """The path start: the arm at rest at this measurement before t = 0 (``angles``: the
        measured x; the estimator starts from the static equations there)."""
        state.endpoint_1, state.deflection_1 = list(endpoint), list(deflection)
        state.path_1, state.path_2 = list(deflection), list(deflection)
        state.filter_1, state.filter_2 = list(deflection), list(deflection)
        state.primed = 1
        if self.estimator is not None and angles is not None:
            state.extra["raw"] = [list(angles), list(angles)]
            zero = [0 * v for v in self._rest_rates()]
            residual, phi = self.raw_residual_and_regressor(angles, zero, zero, state.torque_1,
                                                            self.f("torque"))
            # the fictitious joints' statics alone (the float ``start_rows``): the torque held
            # before t = 0 is not known, HOLDING_TORQUE0 is the nominal model's
            residual = [0 * v if i < self.n else v for i, v in enumerate(residual)]
            phi = [[0 * v for v in row] if i < self.n else row for i, row in enumerate(phi)]
            state.theta_applied = self.estimator.start(state, residual, phi)

    def seed(self, state: PhysicalState, endpoint, deflection, setpoint) -> None:
        """Leaving a safe state: every history at the present measurement and setpoint."""
        self.prime(state, endpoint, deflection)
        state.setpoint_1, state.setpoint_2 = list(setpoint), list(setpoint)
        state.torque_2 = list(state.torque_1)
        if self.estimator is not None:
            x = self._angles_now
            state.extra["raw"] = [list(x), list(x)]
            self.estimator.reseed(state)

    def bridge(self, state: PhysicalState, endpoint, deflection, setpoint, gap: int) -> None:
        """``gap`` periods lost: p and eps on the straight line from the last sample to this
        one, p^d on the parabola (``lost_setpoint``); the angles filter is fed the lost
        samples; eps_path and the torque are held."""
        b, span = self.b, gap + 1
        last_eps = state.deflection_1
        lost = [[self.lost_setpoint(prev, last, now, j, span)
                 for prev, last, now in zip(state.setpoint_2, state.setpoint_1, setpoint,
                                            strict=True)]
                for j in (gap, gap - 1)]
        state.setpoint_1, state.setpoint_2 = lost
        state.endpoint_1 = [b.interpolate(a, c, gap, span)
                            for a, c in zip(state.endpoint_1, endpoint, strict=True)]
        state.deflection_1 = [b.interpolate(a, c, gap, span)
                              for a, c in zip(last_eps, deflection, strict=True)]
        state.path_2 = list(state.path_1)
        state.torque_2 = list(state.torque_1)
        for j in range(1, gap + 1):
            self.filter_deflection(state, [b.interpolate(a, c, j, span)
                                           for a, c in zip(last_eps, deflection, strict=True)])
        if self.estimator is not None:
            x_last, x_now = state.extra["raw"][0], self._angles_now
            raw = state.extra["raw"]
            for j in range(1, gap + 1):
                raw[:] = [[self._interpolate_angle(a, c, j, span)
                           for a, c in zip(x_last, x_now, strict=True)], raw[0]]
            self.estimator.gap(state)

    def lost_setpoint(self, prev, last, now, j: int, span: int):
        """The lost setpoint p^d_{a+j} on the parabola through p^d_{a-1} (``prev``), p^d_a
        (``last``) and p^d_{a+span} (``now``), as the float controller's ``_parabola``: the
        line from last to now less (j / span) ((span - j) / (span + 1)) times the curvature
        now - (span + 1) last + span prev ("endpoint"); j = 0 gives ``last`` itself. A
        straight line would make D2 p^d zero at the bridge step, and the stored eps_path
        jump by about 6 mrad (issue 12: 190-340 N m asked of a 200 N m joint)."""
        b = self.b
        if j == 0:
            return last
        f_p = self.f("endpoint")
        curvature = b.lincomb("endpoint", [(now, f_p), (last, f_p, -(span + 1), 0),
                                           (prev, f_p, span, 0)])
        bend = b.interpolate(0, b.interpolate(0, curvature, j, span), span - j, span + 1)
        return b.lincomb("endpoint", [(b.interpolate(last, now, j, span), f_p),
                                      (-bend, f_p)])

    def filter_deflection(self, state: PhysicalState, deflection):
        """F(z) on the deflections (the estimator's angles filter) and the filtered rate."""
        b = self.b
        f_f, f_e = self.f("phys.deflection_filter"), self.f("deflection")
        (c1, fc), (c2, _), (g, _) = self.c_filter
        filtered = [b.lincomb("phys.deflection_filter",
                              [(y1, f_f, c1, fc), (y2, f_f, c2, fc), (x, f_e, g, fc)])
                    for y1, y2, x in zip(state.filter_1, state.filter_2, deflection,
                                         strict=True)]
        inv_t, f_it = self.c_inv_period
        minus_inv_t, _ = self.c_minus_inv_period
        rate = [b.lincomb("phys.rate", [(y, f_f, inv_t, f_it), (y1, f_f, minus_inv_t, f_it)])
                for y, y1 in zip(filtered, state.filter_1, strict=True)]
        state.filter_2, state.filter_1 = state.filter_1, filtered
        return filtered, rate

    def _rest_rates(self) -> list:
        return [self.zero] * self.k.model.size

    def _interpolate_angle(self, a, c, num: int, den: int):
        """a + (c - a) num / den for angles (binary angles: the wrapped difference)."""
        b = self.b
        if not b.fixed:
            return b.interpolate(a, c, num, den)
        return (a + b.interpolate(0, b.signed_angle((c - a) & 0xFFFFFFFF), num, den)) \
            & 0xFFFFFFFF

    def estimator_step(self, state: PhysicalState, q_sensor, delta_sensor) -> list:
        """Push this sample into the raw angle history; the estimator's update on the raw
        residual and regressor at t_{k-1} from the central differences (as the float
        ``PhysicalEstimator.raw_sample``), with the mean of the two last torques."""
        b = self.b
        x0 = list(q_sensor) + list(delta_sensor)
        x1, x2 = state.extra["raw"]
        state.extra["raw"] = [x0, x1]
        if self.spiked(x0, x1, x2):           # a sensor outlier: a gap before this sample
            self.estimator.gap(state)
        if not self.estimator.wants_sample(state):
            return self.estimator.update(state, None, None)
        if b.fixed:
            half, f_half = self.c_half
            rate_c, f_rc = self.c_raw_rate
            acc_c, f_ac = self.c_raw_acc
            rate = [b.lincomb("phys.raw_rate",
                              [(b.signed_angle((a - c) & 0xFFFFFFFF), 31, rate_c, f_rc)])
                    for a, c in zip(x0, x2, strict=True)]
            acc = [b.lincomb("phys.raw_acc",
                             [(b.signed_angle((a - 2 * m + c) & 0xFFFFFFFF), 31, acc_c, f_ac)])
                   for a, m, c in zip(x0, x1, x2, strict=True)]
            f_tau = self.f("torque")
            torque = [b.lincomb("phys.torque_mean", [(t1, f_tau, half, f_half),
                                                     (t2, f_tau, half, f_half)])
                      for t1, t2 in zip(state.torque_1, state.torque_2, strict=True)]
        else:
            T = self.k.period
            rate = [(a - c) / (2.0 * T) for a, c in zip(x0, x2, strict=True)]
            acc = [(a - 2.0 * m + c) / T**2 for a, m, c in zip(x0, x1, x2, strict=True)]
            torque = [0.5 * (t1 + t2) for t1, t2 in zip(state.torque_1, state.torque_2,
                                                        strict=True)]
            for site, values in (("phys.raw_rate", rate), ("phys.raw_acc", acc),
                                 ("phys.torque_mean", torque)):
                for v in values:
                    b.record(site, v)
        sample = self.raw_residual_and_regressor(x1, rate, acc, torque,
                                                 self.f("phys.torque_mean"))
        return self.estimator.update(state, *sample)

    def holds_outlier(self, state: PhysicalState, x0, gap: int) -> bool:
        """The law's input gate (the float ``PhysicalAdaptiveController.holds_outlier``): with
        the estimator's raw history x1, x2 and s = gap + 1 periods since x1, a sample some
        angle of which is off the line, |x0 - (s + 1) x1 + s x2| > s SPIKE_ACCELERATION T^2
        (``estimator.outlier``; wrapped binary angles, an integer compare, no site), is a
        sensor outlier taken
        as a lost step (nothing computed, nothing stored: the torque held, the next step
        bridges), while gap < SPIKE_HOLD_MAX; an outlier at gap = SPIKE_HOLD_MAX is a jump
        that stays: the histories are seeded from it (``primed`` = 0, as a resume). Never on
        the path start (not primed), a resume or the step after a seed, nor after more than
        SPIKE_HOLD_MAX lost periods. Without an estimator (the nominal law) there is no raw
        history and no gate."""
        if self.estimator is None or not state.primed or state.seeded or gap > SPIKE_HOLD_MAX:
            return False
        x1, x2 = state.extra["raw"]
        off = self.off_line(x0, x1, x2, gap + 1)
        if off and gap == SPIKE_HOLD_MAX:
            state.primed = 0                     # a jump that stays: resume from it
            return False
        return off

    def off_line(self, x0, x1, x2, s: int) -> bool:
        """Whether some angle of x0, s periods after x1 (x2 one period before x1), is off
        their straight line by more than s SPIKE_ACCELERATION T^2: |x0 - (s + 1) x1 + s x2|
        (the float ``estimator.outlier``); in fixed point an integer compare of the wrapped
        binary-angle difference with s ``v_spike`` (no site)."""
        b = self.b
        if not b.fixed:
            return outlier(x0, x1, x2, s, self.k.period)
        limit = self.v_spike * s
        return any(abs(b.signed_angle((a - (s + 1) * m + s * c) & 0xFFFFFFFF)) > limit
                   for a, m, c in zip(x0, x1, x2, strict=True))

    def spiked(self, x0, x1, x2) -> bool:
        """Whether some angle's second difference x0 - 2 x1 + x2 passes SPIKE_ACCELERATION T^2
        (the float ``PhysicalEstimator.spiked``): ``off_line`` one period after x1."""
        return self.off_line(x0, x1, x2, 1)

    def raw_residual_and_regressor(self, angles, rate, acc, torque, f_torque):
        """r and Phi of the model (``BulkModel.nominal_residual``, ``regressor``) at the raw
        angles x with the rates and accelerations given ("phys.raw_rate", "phys.raw_acc")."""
        b, model, n = self.b, self.model, self.n
        f_rate, f_acc = self.f("phys.raw_rate"), self.f("phys.raw_acc")
        geometry = model.geometry(list(angles))
        rates = model.rates(geometry, rate, f_rate)
        radians = [self.zero] * n + [b.binary_to_rad("deflection", a) for a in angles[n:]]
        f_e = self.f("deflection")
        residual = model.nominal_residual(geometry, rates, rate, f_rate, acc, f_acc, radians,
                                          f_e, torque, f_torque)
        phi = model.regressor(geometry, rates, rate, f_rate, acc, f_acc, radians, f_e)
        return residual, phi

    def model_angles(self, q_sensor, filtered) -> list:
        """x = [q_k; eps_f,k] as the model's angles (binary angles in integers)."""
        b = self.b
        if not b.fixed:
            return list(q_sensor) + list(filtered)
        f_f = self.f("phys.deflection_filter")
        half_turns = [b.lincomb("phys.model_angle", [(v, f_f, INV_PI_Q31, 31)])
                      for v in filtered]
        return list(q_sensor) + [v & 0xFFFFFFFF for v in half_turns]

    def control(self, state: PhysicalState, q_sensor, endpoint, deflection, setpoint,
                setpoint_2, filtered, rate) -> list:
        """Steps 5-8 of the module docstring: the torque, clamped."""
        b, n, m, model = self.b, self.n, self.m, self.model
        f = self.f
        f_p, f_r = f("endpoint"), f("phys.rate")
        geometry = model.geometry(self.model_angles(q_sensor, filtered))
        jac = geometry.jacobian
        inv_t, f_it = self.c_inv_period
        minus_inv_t, _ = self.c_minus_inv_period
        f_j = f("phys.jacobian")
        # D p^d / T alone first: a sum of products of one format (products of different
        # formats in one accumulator would be aligned past 64 bits)
        path_rate = [b.lincomb("phys.path_rate", [(setpoint[i], f_p, inv_t, f_it),
                                                  (state.setpoint_1[i], f_p, minus_inv_t, f_it)])
                     for i in range(n)]
        f_pr = f("phys.path_rate")
        tip_rate = [b.lincomb("phys.tip_rate", [(path_rate[i], f_pr)]
                              + [(-jac[i][n + j], f_j, rate[j], f_r) for j in range(m)])
                    for i in range(n)]
        jq_inverse = model.jq_inverse(geometry)
        if jq_inverse is None:
            return self._fault(state)
        f_ji, f_tr = f("phys.jq_inverse.right"), f("phys.tip_rate")
        x_dot = [b.lincomb("phys.rate", [(jq_inverse[i][l], f_ji, tip_rate[l], f_tr)
                                         for l in range(n)]) for i in range(n)] + list(rate)
        rates = model.rates(geometry, x_dot, f_r)
        theta, f_th = state.theta_applied, f("est.theta_applied")
        mass, bias = model.mass_and_bias(geometry, rates, theta[0], theta[1 + 2 * m:], f_th)
        cart = model.cartesian(geometry, rates, mass, bias, jq_inverse)
        if cart is None:
            return self._fault(state)
        positions = [setpoint, state.setpoint_1, setpoint_2, endpoint, state.endpoint_1]
        bracket = [b.lincomb("bracket", [(positions[c][i], f_p, *self.c_bracket[c])
                                         for c in range(5)]) for i in range(n)]
        slow_rate = [b.lincomb("phys.slow_rate", [(positions[c][i], f_p, *self.c_slow_rate[c])
                                                  for c in range(5)]) for i in range(n)]
        f_ac, f_bp = f("phys.cartesian_mass"), f("phys.cartesian_damping")
        f_cb, f_br, f_sr = f("phys.cartesian_bias"), f("bracket"), f("phys.slow_rate")
        inertial = [b.lincomb("phys.inertial_torque",
                              [(cart.a_pp[i][j], f_ac, bracket[j], f_br) for j in range(n)])
                    for i in range(n)]
        damping = [b.lincomb("phys.damping_torque",
                             [(cart.b_pp[i][j], f_bp, slow_rate[j], f_sr) for j in range(n)])
                   for i in range(n)]
        f_it, f_dt = f("phys.inertial_torque"), f("phys.damping_torque")
        tau_bar = [b.lincomb("phys.tau_bar", [(inertial[i], f_it), (damping[i], f_dt),
                                              (cart.c_p[i], f_cb)]) for i in range(n)]
        if m:
            tau_fast = self.fast_part(state, cart, positions, deflection)
            if tau_fast is None:
                return self._fault(state)
        else:
            tau_fast = [0 * v for v in tau_bar]
        torque = []
        f_tb, f_tf = f("phys.tau_bar"), f("tau_fast")
        for i in range(n):
            total = b.lincomb("torque", [(tau_bar[i], f_tb), (tau_fast[i], f_tf)])
            torque.append(b.clamp("torque.limit", total, self.v_limits[i]))
        return torque

    def fast_part(self, state: PhysicalState, cart, positions, deflection):
        """(3.5), (3.8), (3.14) "path" variant: tau_hat; stores eps_path."""
        b, n, m = self.b, self.n, self.m
        f = self.f
        f_p, f_e, f_th = f("endpoint"), f("deflection"), f("est.theta_applied")
        theta = state.theta_applied
        stiffness_site = "phys.stiffness"
        ks = [b.lincomb(stiffness_site, [self.model.c_stiffness[j],
                                         (*self.model.c_stiffness[j], theta[1 + j], f_th)])
              for j in range(m)]
        spring_t2 = [(b.lincomb("phys.spring_t2", [self.c_spring_t2[j],
                                                   (*self.c_spring_t2[j], theta[1 + j], f_th)]),
                      f("phys.spring_t2")) for j in range(m)]
        gains = fast_gains(b, cart.e_ep, cart.e_ee, f("phys.mass_solve.right"), spring_t2,
                           self.v_one_spring, self.c_rhs1, self.c_rhs2)
        if gains is None:
            state.gain_faults = _count(state.gain_faults)
        else:
            state.gain1, state.gain2 = gains
        feedback = [b.lincomb("phys.feedback_acc",
                              [(positions[c + 1][i], f_p, *self.c_feedback[c]) for c in range(4)])
                    for i in range(n)]
        feedback_rate = [b.lincomb("phys.feedback_rate",
                                   [(positions[c + 1][i], f_p, *self.c_feedback_rate[c])
                                    for c in range(4)]) for i in range(n)]
        f_bp, f_fr = f("phys.cartesian_damping"), f("phys.feedback_rate")
        damping_force = [[b.lincomb("phys.damping_force",
                                    [(cart.b_pp[i][j], f_bp, feedback_rate[j], f_fr)
                                     for j in range(n)])] for i in range(n)]
        f_ac = f("phys.cartesian_mass")
        solution, ok = linalg.gauss_jordan_solve(b, "phys.slow_solve", cart.a_pp, f_ac,
                                                 damping_force, f("phys.damping_force"))
        if not ok:
            return None
        f_s, f_fa = f("phys.slow_solve.right"), f("phys.feedback_acc")
        path_acc = [b.lincomb("phys.path_acc", [(positions[c][i], f_p, *self.c_path[c])
                                                for c in range(3)]) for i in range(n)]
        f_pa, f_cb = f("phys.path_acc"), f("phys.cartesian_bias")
        f_ks = f(stiffness_site)
        offset, path = [], []
        acceleration = [b.lincomb("phys.feedback_total", [(feedback[i], f_fa),
                                                          (solution[i][0], f_s)])
                        for i in range(n)]
        f_ft = f("phys.feedback_total")
        for j in range(m):
            force = b.lincomb("phys.offset_force", [(cart.a_ep[j][i], f_ac, acceleration[i], f_ft)
                                                    for i in range(n)])
            # within +-OFFSET_FORCE_LIMIT (an integer compare on one format, no site)
            force = b.maximum(-self.v_offset_force, b.minimum(self.v_offset_force, force))
            # -force / Ks as force / (-Ks): Ks > 0, so its negation is a word
            offset.append(b.divide("phys.qs_offset", force, f("phys.offset_force"), -ks[j],
                                   f_ks))
            path_force = b.lincomb("phys.path_force",
                                   [(cart.a_ep[j][i], f_ac, path_acc[i], f_pa)
                                    for i in range(n)] + [(cart.c_e[j], f_cb)])
            path.append(b.divide("phys.path_deflection", path_force, f("phys.path_force"),
                                 -ks[j], f_ks))
        if state.steps == 0 or state.seeded:   # histories just filled from a measurement
            state.path_1, state.path_2 = list(path), list(path)
        else:                                  # at most PATH_SLEW per step
            path = [last + b.maximum(-self.v_path_slew, b.minimum(self.v_path_slew, new - last))
                    for last, new in zip(state.path_1, path, strict=True)]
        f_q, f_pd = f("phys.qs_offset"), f("phys.path_deflection")
        offset_1 = [b.lincomb("fast.offset", [(deflection[j], f_e), (-state.path_1[j], f_pd),
                                              (-offset[j], f_q)]) for j in range(m)]
        offset_2 = [b.lincomb("fast.offset", [(state.deflection_1[j], f_e),
                                              (-state.path_2[j], f_pd), (-offset[j], f_q)])
                    for j in range(m)]
        f_k1, f_k2, f_o = f("fast.gain1"), f("fast.gain2"), f("fast.offset")
        tau_fast = [b.lincomb("tau_fast",
                              [(state.gain1[i][j], f_k1, offset_1[j], f_o) for j in range(m)]
                              + [(state.gain2[i][j], f_k2, offset_2[j], f_o) for j in range(m)])
                    for i in range(n)]
        state.path_2, state.path_1 = state.path_1, path
        return tau_fast

    def _fault(self, state: PhysicalState) -> list:
        state.model_faults = _count(state.model_faults)
        state.path_2 = list(state.path_1)
        return list(state.torque_1)

