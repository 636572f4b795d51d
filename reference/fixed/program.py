"""The adaptive controller (4.1)-(4.8) as the firmware computes it, on either backend.

This is the firmware's control step, written once: on ``FixedBackend`` it is the bit-exact
specification of the generated C (``ctrl_step``); on ``FloatBackend`` it is the same algorithm
in float64, which the scaling planner instruments and which equals
``reference.controllers.adaptive.AdaptiveController`` to rounding.

One step, in order (signal names in quotes are the scaling plan's entries):

1. Kinematics (2.3): absolute binary angles along the chain, sin/cos (Q1.30), the end-point
   "endpoint" = sum L_i (cos, sin) (phi for n = 3) and the deflections "deflection" (rad).
2. Regression (4.1)-(4.4): "regress_y" = D2 z / T, "regress_phi" =
   [T (tau_{k-1} + tau_{k-2}) / 2 (zoh) or T tau_{k-1} (printed); -(T Ks + Kd) eps_k
   + Kd eps_{k-1}; 1].
3. RLSE (4.6) with P updated on its upper triangle and mirrored (exactly symmetric), reset to
   P0 when a diagonal exceeds the threshold.
4. Fast gains (3.8), minimum-norm for every m <= n (erratum 3):
   K = E_ep^T (E_ep E_ep^T)^-1 R / T^2 with R1 = -(Z1_hat S + 2I), R2 = -(Z2_hat S - I),
   S = I + E_ee T^2 Ks ("fast.*"); a singular Gram matrix keeps the last good gains.
5. Control (4.7)-(4.8): "bracket" = [D2 p^d + (Z1_bar + 2I) e_{k-1} + (Z2_bar - I) e_{k-2}]/T^2,
   summed on p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (the same exact sum, no error terms).
   A^e = E^-1 and c^e = A^e (-Theta_c / T) enter only through A^e [bracket; 0] + c^e, so
   E^-1 is never formed: one solve E x = w, w = [bracket; 0] - Theta_c / T ("slow_rhs"), by
   Gaussian elimination with partial pivoting and back substitution ("slow.*"), gives
   x = [tau_slow; Ks eps_qs]
   ("slow.right"); a singular E is counted and solved with the last E that was not.
   "quasi_static_deflection" = Ks^-1 x_eps, "tau_fast" = K1 eps_k + K2 eps_{k-1} + (K1 + K2)
   eps_qs = K1 "fast.offset"_k + K2 "fast.offset"_{k-1} (offset = eps + eps_qs, exact) in one
   accumulator (the two large fast terms cancel), "torque" = tau_slow + tau_fast + excitation,
   clamped to the actuator limits.

Timing follows ``reference.controllers.base``: a step gets the sensors at t_i and p^d(t_{i+1})
and returns the torque held over [t_i, t_{i+1}). The first step primes the histories from its
own measurement (the arm at rest before t = 0).

Gap guard and resume (lost steps, see ``step``): every step carries its 16-bit step index s
(the CAN frames' step field). When s is not the last index + 1, g = s - last - 1 periods were
lost and the plant held the last torque over them: the missing samples of z = [p; eps] and
p^d are interpolated on a straight line between the last sample and this one (for e_{k-2},
eps_{k-2} and D2 p^d; integers truncated toward zero as C's /), the held torque becomes the
torque history, and the RLSE update (with its difference-based regressor) is skipped until
three consecutive samples exist again (two steps). ``resume`` (SAFE_STATE left) and a first
step whose index is not 0 (a restart in mid-path) seed the histories from the current
measurement and the setpoint as received, not from the path start; the estimate is kept
(resume) or Theta_0 (restart). Without a gap nothing of this runs: the step is the same, word
for word, as without the guard.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arm import ArmSpec
from ..controllers.adaptive import DEFAULT_EXCITATION_PERIODS, triangle_excitation
from ..controllers.gains import PolePlacement
from . import linalg
from .qformat import QFormat
from .words import ProgramWords, WordGroup

#: fixed formats that are not planned: sin/cos outputs and the regressor's constant 1
TRIG_FRAC = 30
#: step indices are the CAN frames' 16-bit step field: they wrap modulo 2^16
STEP_MASK = 0xFFFF
#: past samples the differences need (z_{k-1}, z_{k-2}): the RLSE updates only when the
#: history holds this many samples consecutive with the current one
HISTORY_DEPTH = 2


@dataclass
class ProgramConstants:
    """Every model constant the firmware holds, in real units (converted by the backend)."""

    n: int
    m: int
    link_lengths: list[float]          # per body, m
    regressor: str                     # "zoh" or "printed"
    torque_period: float               # T/2 (zoh) or T (printed)
    spring_regressor: list[float]      # -(T Ks_j + Kd_j)
    damping_regressor: list[float]     # Kd_j
    inv_period: float                  # 1/T
    inv_forgetting: float              # 1/gamma
    p0: float
    p_reset: float
    bracket_coefficients: list[float]  # on pd_k, pd_k1, pd_k2, e_k1, e_k2 (all / T^2)
    inv_stiffness: list[float]         # Ks^-1
    spring_t2: list[float]             # T^2 Ks
    fast_rhs1: tuple[float, float]     # (-Z1_hat / T^2, -2 / T^2)
    fast_rhs2: tuple[float, float]     # (-Z2_hat / T^2, 1 / T^2)
    excitation: list[list[float]]      # per joint, one period of samples, N m
    torque_limits: list[float]         # N m
    pd_start: list[float]              # p^d(0)
    holding_torque: list[float]        # N m
    theta0: list[list[float]]          # N x (N+1)
    chain_order: list[int] = field(default_factory=list)   # chain joint i is x[chain_order[i]]
    #: bodies (chain index) whose absolute angle is an end-point coordinate after (x, y)
    endpoint_angle_bodies: list[int] = field(default_factory=list)

    @property
    def size(self) -> int:
        return self.n + self.m


def program_constants(arm: ArmSpec, theta0, pd_start, holding_torque, period: float = 0.005,
                      poles: str = "formula", regressor: str = "zoh", forgetting: float = 0.8,
                      p0: float = 20.0, p_reset: float = 50.0,
                      excitation_amplitude: float = 50.0) -> ProgramConstants:
    """The constants of the adaptive program for an arm and the paper's options."""
    n, m = arm.n, arm.m
    stiffness, damping = arm.fictitious_stiffness, arm.fictitious_damping
    placement = PolePlacement.choose(poles, period)
    z_slow, z_fast = placement.slow, placement.fast
    inv_t2 = 1.0 / period**2
    g1, g2 = 2.0 - 2.0 * z_slow, z_slow**2 - 1.0            # Z1_bar + 2I, Z2_bar - I
    periods = DEFAULT_EXCITATION_PERIODS[:n]
    return ProgramConstants(
        n=n, m=m,
        link_lengths=[b.length for b in arm.bodies],
        regressor=regressor,
        torque_period=period / 2.0 if regressor == "zoh" else period,
        spring_regressor=[-(period * k + d) for k, d in zip(stiffness, damping, strict=True)],
        damping_regressor=list(damping),
        inv_period=1.0 / period,
        inv_forgetting=1.0 / forgetting,
        p0=p0, p_reset=p_reset,
        bracket_coefficients=[inv_t2, -2.0 * inv_t2, inv_t2, g1 * inv_t2, g2 * inv_t2],
        inv_stiffness=[1.0 / k for k in stiffness],
        spring_t2=[period**2 * k for k in stiffness],
        fast_rhs1=(2.0 * z_fast * inv_t2, -2.0 * inv_t2),      # Z1_hat = -2 z_fast
        fast_rhs2=(-(z_fast**2) * inv_t2, inv_t2),             # Z2_hat = z_fast^2
        excitation=[[triangle_excitation(k, p, excitation_amplitude) for k in range(p)]
                    for p in periods],
        torque_limits=[min(limit, 1e9) for limit in arm.torque_limits],
        pd_start=[float(v) for v in pd_start],
        holding_torque=[float(v) for v in holding_torque],
        theta0=np.asarray(theta0, dtype=float).tolist(),
        chain_order=[int(i) for i in np.argsort(arm.actual_index + arm.fictitious_index)],
        endpoint_angle_bodies=[len(arm.bodies) - 1] if n == 3 else [],
    )


@dataclass
class ProgramState:
    """All the controller's state: a plain record (int32 words in fixed point)."""

    theta_e: list[list]          # E estimate, N x N            ("theta_e")
    theta_c: list                # -T E c estimate, N           ("theta_c")
    covariance: list[list]       # P, (N+1) x (N+1)             ("covariance")
    last_good_e: list[list]      # last E the solve accepted, N x N ("theta_e")
    gain1: list[list]            # last good K1_hat, n x m      ("fast.gain1")
    gain2: list[list]            # last good K2_hat, n x m      ("fast.gain2")
    endpoint_1: list             # p_{k-1}                      ("endpoint")
    endpoint_2: list             # p_{k-2}
    deflection_1: list           # eps_{k-1}                    ("deflection")
    deflection_2: list           # eps_{k-2}
    setpoint_1: list             # p^d_k (the previous step's setpoint)
    setpoint_2: list             # p^d_{k-1}
    torque_1: list               # torque held over the last interval ("torque")
    torque_2: list               # ... and the one before
    excitation_phase: list       # per joint, 0 .. period-1
    primed: int = 0              # histories filled from the first measurement
    last_step: int = STEP_MASK   # index of the last step computed (16 bits; init: "step -1")
    consecutive: int = HISTORY_DEPTH  # consecutive samples held, 0..2 (the rest at t < 0: 2)
    steps: int = 0
    rlse_resets: int = 0
    inversion_faults: int = 0
    gain_faults: int = 0

    def words(self) -> dict[str, list]:
        """Every state value flattened, by field (for step-by-step comparison with the C)."""
        out = {}
        for name, value in self.__dict__.items():
            out[name] = list(np.ravel(np.asarray(value, dtype=object)))
        return out

    def flat(self) -> list:
        """All state words in the order of ``state_layout`` (the C's ``ctrl_state_words``)."""
        words = self.words()
        return [w for name, _ in state_layout(len(self.endpoint_1), len(self.deflection_1))
                for w in words[name]]


def state_layout(n: int, m: int) -> list[tuple[str, tuple[int, ...]]]:
    """(field, shape) of every state field, in declaration order (row-major within)."""
    size = n + m
    return [("theta_e", (size, size)), ("theta_c", (size,)),
            ("covariance", (size + 1, size + 1)), ("last_good_e", (size, size)),
            ("gain1", (n, m)), ("gain2", (n, m)),
            ("endpoint_1", (n,)), ("endpoint_2", (n,)),
            ("deflection_1", (m,)), ("deflection_2", (m,)),
            ("setpoint_1", (n,)), ("setpoint_2", (n,)),
            ("torque_1", (n,)), ("torque_2", (n,)), ("excitation_phase", (n,)),
            ("primed", ()), ("last_step", ()), ("consecutive", ()), ("steps", ()),
            ("rlse_resets", ()), ("inversion_faults", ()), ("gain_faults", ())]


class AdaptiveProgram:
    """The firmware's control step on a backend; constants converted once."""

    def __init__(self, backend, constants: ProgramConstants):
        self.b = backend
        #: a signal's format: the backend's own lookup (one call, not two: asked ~40 times a step)
        self.f = backend.frac
        self.k = constants
        self.n, self.m = constants.n, constants.m
        c = self._const
        self.c_lengths = [c("const.link_length", v) for v in constants.link_lengths]
        self.c_torque_period = c("const.torque_period", constants.torque_period)
        self.c_spring = [c("const.spring_regressor", v) for v in constants.spring_regressor]
        self.c_damping = [c("const.damping_regressor", v) for v in constants.damping_regressor]
        self.c_inv_period = c("const.inv_period", constants.inv_period)
        self.c_minus_two_inv_period = c("const.inv_period", -2.0 * constants.inv_period)
        self.c_minus_inv_period = c("const.inv_period", -constants.inv_period)
        self.c_inv_forgetting = c("const.inv_forgetting", constants.inv_forgetting)
        self.c_bracket = _bracket_on_positions(
            [c("const.bracket", v) for v in constants.bracket_coefficients])
        self.c_inv_stiffness = [c("const.inv_stiffness", v) for v in constants.inv_stiffness]
        self.c_spring_t2 = [c("const.spring_t2", v) for v in constants.spring_t2]
        self.c_rhs1 = [c("const.fast_rhs", v) for v in constants.fast_rhs1]
        self.c_rhs2 = [c("const.fast_rhs", v) for v in constants.fast_rhs2]
        # constants held directly in a signal's format
        self.v_p0 = self._in("covariance", constants.p0)
        self.v_p_reset = self._in("covariance", constants.p_reset)
        self.v_excitation = [[self._in("torque", v) for v in row] for row in constants.excitation]
        self.v_limits = [self._in("torque", v) for v in constants.torque_limits]
        self.v_one_phi = self._in("regress_phi", 1.0)
        self.v_one_spring = self._in("fast.spring", 1.0)
        self.v_one_denominator = self._in("rlse.denominator", 1.0)

    # -- constants -------------------------------------------------------------------------
    def _const(self, site: str, value: float):
        """A constant as (value, frac): float as is, or an integer in the site's format."""
        if not self.b.fixed:
            return value, None
        frac = self.b.frac(site)
        return _to_word(value, frac, self.b, site), frac

    def _in(self, site: str, value: float):
        """A value in the format of signal ``site``."""
        if not self.b.fixed:
            return value
        return _to_word(value, self.b.frac(site), self.b, site)

    def firmware_words(self) -> ProgramWords:
        """Every word the firmware holds (on a FixedBackend): the constant groups, the words
        held in a signal's format, the initial state and the state layout, each checked to
        fit int32 (``codegen.intermediate`` puts them into C)."""
        if not self.b.fixed:
            raise ValueError("firmware_words: needs a program on a FixedBackend")
        from .backend import PI_Q29

        group, pairs = WordGroup.of, WordGroup.of_pairs
        state = self.initial_state()
        constants = {
            "link_length": pairs(self.c_lengths, "link_length"),
            "torque_period": group(self.c_torque_period, "torque_period"),
            "spring_regressor": pairs(self.c_spring, "spring_regressor"),
            "damping_regressor": pairs(self.c_damping, "damping_regressor"),
            "inv_period": group(self.c_inv_period, "inv_period"),
            "minus_two_inv_period": group(self.c_minus_two_inv_period, "minus_two_inv_period"),
            "minus_inv_period": group(self.c_minus_inv_period, "minus_inv_period"),
            "inv_forgetting": group(self.c_inv_forgetting, "inv_forgetting"),
            "bracket": pairs(self.c_bracket, "bracket"),
            "inv_stiffness": pairs(self.c_inv_stiffness, "inv_stiffness"),
            "spring_t2": pairs(self.c_spring_t2, "spring_t2"),
            "fast_rhs1": pairs(self.c_rhs1, "fast_rhs1"),
            "fast_rhs2": pairs(self.c_rhs2, "fast_rhs2"),
            "pi_q29": WordGroup(PI_Q29, 29, "pi_q29"),
        }
        held = {
            "p0": self.v_p0, "p_reset": self.v_p_reset, "one_phi": self.v_one_phi,
            "one_spring": self.v_one_spring, "one_denominator": self.v_one_denominator,
            "torque_limit": self.v_limits, "excitation": self.v_excitation,
            "pivot_min": {site: linalg.pivot_threshold(self.f(f"{site}.left"))
                          for site in ("slow", "fast.gram_inverse")},
        }
        initial = {"theta_e": state.theta_e, "theta_c": state.theta_c,
                   "covariance": state.covariance, "setpoint": state.setpoint_1,
                   "torque": state.torque_1}
        return ProgramWords.make(constants, held, initial, state_layout(self.n, self.m))

    # -- state -----------------------------------------------------------------------------
    def initial_state(self) -> ProgramState:
        k, n, m, size = self.k, self.n, self.m, self.k.size
        theta_e = [[self._in("theta_e", v) for v in row[:size]] for row in k.theta0]
        theta_c = [self._in("theta_c", row[size]) for row in k.theta0]
        zero = 0.0 if not self.b.fixed else 0
        covariance = [[self.v_p0 if i == j else zero for j in range(size + 1)]
                      for i in range(size + 1)]
        pd = [self._in("endpoint", v) for v in k.pd_start]
        hold = [self._in("torque", v) for v in k.holding_torque]
        return ProgramState(
            theta_e=theta_e, theta_c=theta_c, covariance=covariance,
            last_good_e=[list(row) for row in theta_e],
            gain1=[[zero] * m for _ in range(n)], gain2=[[zero] * m for _ in range(n)],
            endpoint_1=[zero] * n, endpoint_2=[zero] * n,
            deflection_1=[zero] * m, deflection_2=[zero] * m,
            setpoint_1=list(pd), setpoint_2=list(pd),
            torque_1=list(hold), torque_2=list(hold),
            excitation_phase=[0] * n,
        )

    # -- the step --------------------------------------------------------------------------
    def kinematics(self, q_sensor, delta_sensor):
        """(2.3): end-point and deflections from joint and fictitious-joint sensor angles."""
        b = self.b
        f_trig = TRIG_FRAC if b.fixed else None
        absolute, cos_terms, sin_terms = [], [], []
        for angle, (length, f_len) in zip(_chain_angles(q_sensor, delta_sensor, self.k),
                                          self.c_lengths, strict=True):
            absolute.append(angle if not absolute else b.add_angles(absolute[-1], angle))
            s, c = b.sin_cos(absolute[-1])
            cos_terms.append((length, f_len, c, f_trig))
            sin_terms.append((length, f_len, s, f_trig))
        endpoint = [b.lincomb("endpoint", cos_terms), b.lincomb("endpoint", sin_terms)]
        endpoint += [b.binary_to_rad("endpoint", absolute[i])
                     for i in self.k.endpoint_angle_bodies]
        deflection = [b.binary_to_rad("deflection", a) for a in delta_sensor]
        return endpoint, deflection

    def step(self, state: ProgramState, q_sensor, delta_sensor, setpoint,
             step_index: int | None = None) -> list:
        """One control step; mutates ``state`` and returns the torque held over the period.

        ``step_index``: this step's 16-bit index (None: the last + 1, no gap). An index that
        is not the last + 1 is a gap (see the module docstring, "Gap guard")."""
        endpoint, deflection = self.kinematics(q_sensor, delta_sensor)
        index = (state.last_step + 1) & STEP_MASK if step_index is None \
            else step_index & STEP_MASK
        gap = (index - state.last_step - 1) & STEP_MASK       # periods lost before this step
        if not state.primed:
            if gap == 0 and state.steps == 0:   # the path start: at rest before t = 0
                self.prime(state, endpoint, deflection, None)
            else:                               # a resume or a restart in mid-path
                self.prime(state, endpoint, deflection, setpoint)
        elif gap:
            self.bridge(state, endpoint, deflection, setpoint, gap)
        state.last_step = index
        update = state.consecutive >= HISTORY_DEPTH
        state.consecutive = min(state.consecutive + 1, HISTORY_DEPTH)
        if update:
            self.regression_update(state, endpoint, deflection)

        if self.m:
            self.fast_gains(state)
        return self.control(state, endpoint, deflection, setpoint)

    def prime(self, state: ProgramState, endpoint, deflection, setpoint) -> None:
        """Fill the histories from the current measurement. ``setpoint`` None: the path start
        (the arm at rest before t = 0, p^d at the path start, the holding torque: consecutive
        samples); otherwise a resume: p^d history = the setpoint as received, and no sample
        before this one counts as consecutive (the RLSE waits two steps)."""
        state.endpoint_1, state.endpoint_2 = list(endpoint), list(endpoint)
        state.deflection_1, state.deflection_2 = list(deflection), list(deflection)
        if setpoint is None:
            state.consecutive = HISTORY_DEPTH
        else:
            state.setpoint_1, state.setpoint_2 = list(setpoint), list(setpoint)
            state.consecutive = 0
        state.primed = 1

    def bridge(self, state: ProgramState, endpoint, deflection, setpoint, gap: int) -> None:
        """``gap`` periods lost since the last step: the samples at k-1 and k-2 on the straight
        line from the last sample (k - gap - 1) to this one (k), the setpoints p^d_k, p^d_{k-1}
        on the line from the last received (p^d_{k-gap}) to this one (p^d_{k+1}); the plant held
        the last torque over the gap, so it is the torque history."""
        b, span = self.b, gap + 1
        last_z = state.endpoint_1 + state.deflection_1
        now_z = list(endpoint) + list(deflection)
        z_1 = [b.interpolate(a, c, gap, span) for a, c in zip(last_z, now_z, strict=True)]
        z_2 = [b.interpolate(a, c, gap - 1, span) for a, c in zip(last_z, now_z, strict=True)]
        n = self.n
        state.endpoint_1, state.deflection_1 = z_1[:n], z_1[n:]
        state.endpoint_2, state.deflection_2 = z_2[:n], z_2[n:]
        last_pd = state.setpoint_1
        state.setpoint_1 = [b.interpolate(a, c, gap, span)
                            for a, c in zip(last_pd, setpoint, strict=True)]
        state.setpoint_2 = [b.interpolate(a, c, gap - 1, span)
                            for a, c in zip(last_pd, setpoint, strict=True)]
        state.torque_2 = list(state.torque_1)
        state.consecutive = 0

    def resume(self, state: ProgramState) -> None:
        """Leave a safe state (the firmware's ctrl_resume): the next step seeds the histories
        from its measurement and setpoint; the estimate, P, gains and counters are kept."""
        state.primed = 0

    def regression_update(self, state: ProgramState, endpoint, deflection) -> None:
        """(4.1)-(4.4) regression from three consecutive samples, then the RLSE (4.6)."""
        b, n, m = self.b, self.n, self.m
        f = self.f
        f_p, f_e = f("endpoint"), f("deflection")
        inv_t, f_it = self.c_inv_period
        m2_inv_t, _ = self.c_minus_two_inv_period
        z_now = [(v, f_p) for v in endpoint] + [(v, f_e) for v in deflection]
        z_1 = [(v, f_p) for v in state.endpoint_1] + [(v, f_e) for v in state.deflection_1]
        z_2 = [(v, f_p) for v in state.endpoint_2] + [(v, f_e) for v in state.deflection_2]
        y = [b.lincomb("regress_y", [(a, fa, inv_t, f_it), (c1, f1, m2_inv_t, f_it),
                                     (c2, f2, inv_t, f_it)])
             for (a, fa), (c1, f1), (c2, f2) in zip(z_now, z_1, z_2, strict=True)]
        f_tau = f("torque")
        t_half, f_th = self.c_torque_period
        phi = []
        for i in range(n):
            terms = [(state.torque_1[i], f_tau, t_half, f_th)]
            if self.k.regressor == "zoh":
                terms.append((state.torque_2[i], f_tau, t_half, f_th))
            phi.append(b.lincomb("regress_phi", terms))
        for j in range(m):
            (spring, f_s), (damp, f_d) = self.c_spring[j], self.c_damping[j]
            phi.append(b.lincomb("regress_phi", [(deflection[j], f_e, spring, f_s),
                                                 (state.deflection_1[j], f_e, damp, f_d)]))
        phi.append(self.v_one_phi)
        self.rlse_update(state, phi, y)

    def control(self, state: ProgramState, endpoint, deflection, setpoint) -> list:
        """(4.7)-(4.8): the torque, clamped; then the histories shifted."""
        b, n, m = self.b, self.n, self.m
        f = self.f
        f_p, f_e, f_tau = f("endpoint"), f("deflection"), f("torque")
        # the bracket on the positions themselves (the errors' coefficients folded into those
        # of p^d, see _bracket_on_positions): five products of one format
        (c0, fc), (c1, _), (c2, _), (g1, _), (g2, _) = self.c_bracket
        bracket = [b.lincomb("bracket", [(setpoint[i], f_p, c0, fc),
                                         (state.setpoint_1[i], f_p, c1, fc),
                                         (state.setpoint_2[i], f_p, c2, fc),
                                         (endpoint[i], f_p, g1, fc),
                                         (state.endpoint_1[i], f_p, g2, fc)]) for i in range(n)]
        slow = self.slow_solve(state, bracket)
        f_x = f("slow.right")
        torque = []
        if m:
            qs = [b.product("quasi_static_deflection", slow[n + j], f_x, *self.c_inv_stiffness[j])
                  for j in range(m)]
            # K1 eps_k + K2 eps_{k-1} + (K1 + K2) eps_qs = K1 (eps_k + eps_qs)
            # + K2 (eps_{k-1} + eps_qs): the offsets are exact sums, and the two large products
            # still cancel in one accumulator
            f_qs, f_o = f("quasi_static_deflection"), f("fast.offset")
            offset1 = [b.lincomb("fast.offset", [(deflection[j], f_e), (qs[j], f_qs)])
                       for j in range(m)]
            offset2 = [b.lincomb("fast.offset", [(state.deflection_1[j], f_e), (qs[j], f_qs)])
                       for j in range(m)]
            f_k1, f_k2 = f("fast.gain1"), f("fast.gain2")
            tau_fast = [b.lincomb("tau_fast",
                                  [(state.gain1[i][j], f_k1, offset1[j], f_o) for j in range(m)]
                                  + [(state.gain2[i][j], f_k2, offset2[j], f_o)
                                     for j in range(m)])
                        for i in range(n)]
        else:
            tau_fast = [0 * v for v in slow[:n]]
        for i in range(n):
            phase = state.excitation_phase[i]
            total = b.lincomb("torque", [(slow[i], f_x),
                                         (tau_fast[i], f("tau_fast")),
                                         (b.lookup(self.v_excitation[i], phase), f_tau)])
            torque.append(b.clamp("torque.limit", total, self.v_limits[i]))
            state.excitation_phase[i] = (phase + 1) % len(self.v_excitation[i])

        state.endpoint_2, state.endpoint_1 = state.endpoint_1, endpoint
        state.deflection_2, state.deflection_1 = state.deflection_1, deflection
        state.setpoint_2, state.setpoint_1 = state.setpoint_1, list(setpoint)
        state.torque_2, state.torque_1 = state.torque_1, torque
        state.steps = _count(state.steps)
        return torque

    def slow_solve(self, state: ProgramState, bracket) -> list:
        """x = E^-1 w with w = [bracket; 0] - Theta_c / T: x = [tau_slow; Ks eps_qs] (4.7)-(4.8).

        A singular E (a pivot below ``linalg.PIVOT_MIN``) is counted in ``inversion_faults``
        and the last E the solve accepted is used instead.
        """
        b, n = self.b, self.n
        f = self.f
        minus_inv_t, f_it = self.c_minus_inv_period
        f_br, f_tc, f_th, f_w = f("bracket"), f("theta_c"), f("theta_e"), f("slow_rhs")
        rhs = [[b.lincomb("slow_rhs", ([(bracket[i], f_br)] if i < n else [])
                          + [(c, f_tc, minus_inv_t, f_it)])]
               for i, c in enumerate(state.theta_c)]
        solution, ok = linalg.gauss_jordan_solve(b, "slow", state.theta_e, f_th, rhs, f_w,
                                                 back_substitution=True)
        if ok:
            state.last_good_e = [list(row) for row in state.theta_e]
        else:
            state.inversion_faults = _count(state.inversion_faults)
            solution, ok = linalg.gauss_jordan_solve(b, "slow", state.last_good_e, f_th, rhs,
                                                     f_w, back_substitution=True)
            if not ok:                      # only if the initial estimate itself was singular
                solution = [[0 * row[0]] for row in rhs]
        return [row[0] for row in solution]

    def rlse_update(self, state: ProgramState, phi, y) -> None:
        """(4.6) with the reset rule; P on its upper triangle, mirrored, its diagonal first (a
        reset is decided there, before the rest is computed)."""
        b, size = self.b, self.k.size
        f = self.f
        f_phi, f_p, f_pp = f("regress_phi"), f("covariance"), f("rlse.p_phi")
        p_phi = linalg.matvec(b, "rlse.p_phi", state.covariance, f_p, phi, f_phi)
        phi_p_phi = b.lincomb("rlse.phi_p_phi", [(a, f_phi, c, f_pp)
                                                 for a, c in zip(phi, p_phi, strict=True)])
        one_d, f_d = self.v_one_denominator, f("rlse.denominator")
        denominator = b.lincomb("rlse.denominator", [(one_d, f_d),
                                                     (phi_p_phi, f("rlse.phi_p_phi"))])
        alpha = b.divide("rlse.alpha", one_d, f_d, denominator, f_d)
        f_alpha = f("rlse.alpha")
        gain = [b.product("rlse.gain", alpha, f_alpha, v, f_pp) for v in p_phi]
        f_th, f_tc, f_y, f_g = f("theta_e"), f("theta_c"), f("regress_y"), f("rlse.gain")
        error = []
        for i in range(size):                # the regressor's last entry is 1: theta_c alone
            terms = [(y[i], f_y), (-state.theta_c[i], f_tc)]
            terms += [(-state.theta_e[i][j], f_th, phi[j], f_phi) for j in range(size)]
            error.append(b.lincomb("rlse.error", terms))
        f_err = f("rlse.error")
        for i in range(size):
            row = state.theta_e[i]
            for j in range(size):
                row[j] = b.add_product("theta_e", row[j], f_th, error[i], f_err, gain[j], f_g)
            state.theta_c[i] = b.add_product("theta_c", state.theta_c[i], f_tc,
                                             error[i], f_err, gain[size], f_g)
        inv_gamma, f_ig = self.c_inv_forgetting
        covariance = state.covariance
        f_cu = f("covariance.update")
        minus_gain = [-g for g in gain]

        def updated(i: int, j: int):
            reduced = b.add_product("covariance.update", covariance[i][j], f_p,
                                    minus_gain[i], f_g, p_phi[j], f_pp)
            return b.product("covariance", reduced, f_cu, inv_gamma, f_ig)

        # the diagonal first: a reset (a diagonal above the threshold) makes the rest moot
        diagonal = [updated(i, i) for i in range(size + 1)]
        if b.maximum(diagonal) > self.v_p_reset:
            zero = 0 * self.v_p0
            state.covariance = [[self.v_p0 if i == j else zero for j in range(size + 1)]
                                for i in range(size + 1)]
            state.rlse_resets = _count(state.rlse_resets)
            return
        for i in range(size + 1):
            for j in range(i + 1, size + 1):
                covariance[i][j] = covariance[j][i] = updated(i, j)
            covariance[i][i] = diagonal[i]

    def fast_gains(self, state: ProgramState) -> None:
        """(3.8), minimum-norm: K = E_ep^T (E_ep E_ep^T)^-1 R / T^2 (see ``fast_gains``)."""
        n, m = self.n, self.m
        gains = fast_gains(self.b, [state.theta_e[n + j][:n] for j in range(m)],
                           [state.theta_e[n + j][n:] for j in range(m)], self.f("theta_e"),
                           self.c_spring_t2, self.v_one_spring, self.c_rhs1, self.c_rhs2)
        if gains is None:
            state.gain_faults = _count(state.gain_faults)
            return
        state.gain1, state.gain2 = gains


def fast_gains(b, e_ep, e_ee, f_e, spring_t2, one_spring, rhs1_constants, rhs2_constants):
    """(3.8), minimum-norm for every m <= n (erratum 3): K = E_ep^T (E_ep E_ep^T)^-1 R / T^2
    with R1 = -(Z1_hat S + 2I), R2 = -(Z2_hat S - I), S = I + E_ee T^2 Ks ("fast.*").

    ``e_ep`` (m x n) and ``e_ee`` (m x m) in format ``f_e``; ``spring_t2``: T^2 Ks_j as
    (value, frac) pairs; ``one_spring``: 1 in "fast.spring"; the right-hand sides' constants
    as ((gain, frac), (offset, frac)). Returns (K1_hat, K2_hat), or None when the Gram matrix
    is singular (the caller keeps its last good gains)."""
    n, m = len(e_ep[0]), len(e_ep)
    f = b.frac
    f_th = f_e
    f_s = f("fast.spring")
    spring = [[b.lincomb("fast.spring",
                         ([(one_spring, f_s)] if i == j else [])
                         + [(e_ee[i][j], f_th, *spring_t2[j])])
               for j in range(m)] for i in range(m)]
    (r1_gain, f_r), (r1_offset, _) = rhs1_constants
    (r2_gain, _), (r2_offset, _) = rhs2_constants
    rhs1 = [[b.lincomb("fast.rhs1", [(spring[i][j], f_s, r1_gain, f_r)]
                       + ([(r1_offset, f_r)] if i == j else []))
             for j in range(m)] for i in range(m)]
    rhs2 = [[b.lincomb("fast.rhs2", [(spring[i][j], f_s, r2_gain, f_r)]
                       + ([(r2_offset, f_r)] if i == j else []))
             for j in range(m)] for i in range(m)]
    gram = [[b.lincomb("fast.gram", [(e_ep[i][l], f_th, e_ep[j][l], f_th)
                                     for l in range(n)])
             for j in range(m)] for i in range(m)]
    gram_inverse, ok = linalg.gauss_jordan_inverse(b, "fast.gram_inverse", gram,
                                                   f("fast.gram"))
    if not ok:
        return None
    f_gi = f("fast.gram_inverse.right")
    solve = [[b.lincomb("fast.solve", [(e_ep[l][i], f_th, gram_inverse[l][j], f_gi)
                                       for l in range(m)])
              for j in range(m)] for i in range(n)]
    f_w, f_r1, f_r2 = f("fast.solve"), f("fast.rhs1"), f("fast.rhs2")
    gain1 = [[b.lincomb("fast.gain1", [(solve[i][l], f_w, rhs1[l][j], f_r1)
                                       for l in range(m)])
              for j in range(m)] for i in range(n)]
    gain2 = [[b.lincomb("fast.gain2", [(solve[i][l], f_w, rhs2[l][j], f_r2)
                                       for l in range(m)])
              for j in range(m)] for i in range(n)]
    return gain1, gain2


#: event counters in the state saturate here instead of wrapping (C: int32_t, no overflow)
COUNTER_MAX = 2**31 - 1


def _count(counter: int) -> int:
    return counter + 1 if counter < COUNTER_MAX else counter


def _chain_angles(q_sensor, delta_sensor, constants: ProgramConstants) -> list:
    """Sensor angles in chain order (base to tip), from x = [q; delta]."""
    x = list(q_sensor) + list(delta_sensor)
    return [x[i] for i in constants.chain_order]


def _to_word(value: float, frac: int, backend, site: str) -> int:
    """A real constant to ``frac`` fraction bits (``QFormat.to_fixed``), saturation counted."""
    return QFormat(frac, backend.bits).to_fixed(value, site=site + ".const", sat=backend.sat)


def _bracket_on_positions(coefficients: list) -> list:
    """(4.7)'s bracket coefficients on p^d_k, p^d_{k-1}, p^d_{k-2}, e_{k-1}, e_{k-2} moved onto
    p^d_k, p^d_{k-1}, p^d_{k-2}, p_k, p_{k-1} (e_{k-1} = p^d_{k-1} - p_k, e_{k-2} = p^d_{k-2} -
    p_{k-1}): sums and negations of the converted words, so the five still add up to exactly
    the same as before (zero) and the bracket is the same exact sum, without the errors. Each
    sum adds words of opposite signs (-2/T^2 and (2 - 2z)/T^2, 1/T^2 and (z^2 - 1)/T^2), so it
    stays a word of the same format."""
    (c0, fc), (c1, _), (c2, _), (g1, _), (g2, _) = coefficients
    if fc is not None and not (c1 <= 0 <= g1 and g2 <= 0 <= c2):
        raise ValueError("bracket coefficients: expected -2/T^2, (2 - 2z)/T^2 >= 0, 1/T^2 and "
                         "(z^2 - 1)/T^2 <= 0 (slow pole 0 <= z <= 1)")
    return [(c0, fc), (c1 + g1, fc), (c2 + g2, fc), (-g1, fc), (-g2, fc)]
