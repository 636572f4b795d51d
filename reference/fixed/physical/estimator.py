"""The shipped mode's estimator after the raw sample, as the firmware computes it, on a backend.

The float definition is ``reference.controllers.physical.estimator.PhysicalEstimator`` (after
``raw_sample``) with its ``Supervisor``; ``EstimatorProgram`` is the same algorithm written
once over ``FloatBackend`` / ``FixedBackend`` (``reference.fixed.backend``), so that on the
fixed backend it is the bit-exact specification of ``firmware_templates/core/physical/
estimator.c.j2``. Its inputs are the raw residual r_k and regressor Phi_k at t_{k-1} that the
law's side computes ("est.raw_residual", "est.raw_phi.<group>"); its output is the theta the law
applies ("est.theta_applied", physical units).

Normalised coordinates (what makes a 32-bit covariance work). With W = diag(1 / row noise) and
S = diag(prior standard deviations), the estimator runs on

    u = S^-1 theta,   P_n = S^-1 P S^-1,   h_i = W_ii (F[Phi])_i S,   y_i = W_ii F[r]_i,

which is the float's weighted RLS exactly rewritten (gain P phi / (noise^2 + phi P phi) becomes
P_n h / (1 + h P_n h)). The prior is P_n = I, the bound "P below its prior" is max diag P_n <= 1,
and since P_n is positive semi-definite every |P_n,ij| <= 1: one format "est.covariance" (Q2.29:
1 with the plan's headroom of 2) holds all of it, the payload's kg^2 and the stiffness scale's
1 alike.
W and S are folded into the filters' input gains (a linear filter commutes with a constant
factor), so the filters' outputs are y and h directly, at no extra product.

One update (``update``), in order, as the float:
1. After a gap or a reseed, wait for three measured samples (``measured_run``), then restart the
   filters from zero and wait ``warmup`` samples.
2. Filters (``filters.py``): y and the structural entries of h (the payload column, the
   stiffness and damping of each fictitious row, the bias of each actual row; the other entries
   of Phi are 0 by construction, ``reference.controllers.physical.model.CorrectedModel``).
3. The a priori errors e_i = y_i - h_i u ("est.prediction_error") for the supervisor.
4. Weighted RLS one row at a time (Ioannou and Sun 1996, ch. 4.3, 4.11): P_n h
   ("est.p_row"), h P_n h ("est.row_p_row"), 1 + h P_n h ("est.denominator"), its reciprocal
   ("est.inverse_denominator", one division a row), the gain ("est.gain"), the row's error
   ("est.error"), u ("est.normalized_theta") and P_n on its upper triangle, mirrored (exactly
   symmetric, the float's symmetrisation).
5. Forgetting and the bound in one scaling: P_n / gamma, unless max diag P_n > gamma, then
   P_n / max diag ("est.covariance_factor": the constant 1 / gamma or one division).
6. Projection onto the box in the P_n^-1 metric (Ioannou and Sun 1996, ch. 8.5): while some
   u_i is outside its bounds, the one with the largest (bound_i - u_i)^2 / P_n,ii (compared as
   exact products excess_i^2 P_n,cc > excess_c^2 P_n,ii: no square root, no division, no
   rounding) moves to its bound and every u_k by P_n,ki / P_n,ii ("est.projection.ratio")
   times the same excess ("est.projection.excess", u's format with one more integer bit, so
   the difference of a bound and u is exact but for its last bit).
7. The supervisor (``supervisor.py``).

``start`` is the update from the static equations at rest (filters in steady state at the raw
values, no warm-up, the supervisor seeded); ``gap`` and ``reseed`` make the estimator wait for
three measured samples (the law side bridges its own histories).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ...controllers.physical.estimator import EstimatorSettings
from ...controllers.physical.supervisor import SupervisorSettings
from ..qformat import QFormat
from . import filters
from .supervisor import (
    CONST_SCALE,
    CONST_SUPERVISOR,
    COST_FRAC_MAX,
    COST_TOP_BIT,
    SITE_APPLIED,
    SITE_COST,
    SITE_ENERGY,
    SupervisorConstants,
    SupervisorProgram,
    count,
)

#: the regressor's column groups, in theta's order (ParameterLayout)
GROUPS = ("payload", "stiffness", "damping", "bias")
SITE_RAW_RESIDUAL = "est.raw_residual"
SITE_RAW_PHI = {group: f"est.raw_phi.{group}" for group in GROUPS}
SITE_RESIDUAL = "est.residual"                      # y = W F[r]
SITE_PHI = {group: f"est.phi.{group}" for group in GROUPS}   # h = W F[Phi] S
SITE_PREDICTION_ERROR = "est.prediction_error"      # y - h u_{k-1}, per row (supervisor)
SITE_P_ROW = "est.p_row"
SITE_ROW_P_ROW = "est.row_p_row"
SITE_DENOMINATOR = "est.denominator"
SITE_INVERSE_DENOMINATOR = "est.inverse_denominator"
SITE_GAIN = "est.gain"
SITE_ERROR = "est.error"
SITE_THETA = "est.normalized_theta"                 # u = S^-1 theta
SITE_COVARIANCE = "est.covariance"                  # P_n = S^-1 P S^-1
SITE_COVARIANCE_FACTOR = "est.covariance_factor"
SITE_EXCESS = "est.projection.excess"
SITE_RATIO = "est.projection.ratio"
SITE_THETA_APPLIED = SITE_APPLIED
CONST_FILTER = "const.est.filter"
#: the filters' input gains, one group per channel kind (residual rows, each regressor group)
CONST_INPUT_GAIN = {kind: f"const.est.input_gain.{kind}" for kind in ("residual", *GROUPS)}
CONST_NORM = "const.est.norm"
#: measured_run: consecutive measured samples needed before the filters restart
MEASURED_RUN = 3


@dataclass(frozen=True)
class RegressorEntry:
    """One structural entry of Phi: its row, its column (theta index) and its group."""

    row: int
    column: int
    group: str


def regressor_entries(n: int, m: int) -> list[RegressorEntry]:
    """The entries of Phi that are not 0 by construction, in the order the program holds them:
    the payload column (every row), the stiffness and the damping of fictitious joint j (row
    n + j), the bias of actual joint i (row i; raw value 1)."""
    size = n + m
    return ([RegressorEntry(i, 0, "payload") for i in range(size)]
            + [RegressorEntry(n + j, 1 + j, "stiffness") for j in range(m)]
            + [RegressorEntry(n + j, 1 + m + j, "damping") for j in range(m)]
            + [RegressorEntry(i, 1 + 2 * m + i, "bias") for i in range(n)])


def compact_regressor(n: int, m: int, dense) -> list:
    """The structural entries of a dense (n+m) x (1+2m+n) Phi, in ``regressor_entries`` order;
    a ValueError if an entry that must be 0 is not."""
    entries = regressor_entries(n, m)
    held = {(e.row, e.column) for e in entries}
    for i, row in enumerate(dense):
        for j, value in enumerate(row):
            if (i, j) not in held and value != 0:
                raise ValueError(f"raw_phi[{i}][{j}] = {value!r}: not a structural entry of Phi")
    return [dense[e.row][e.column] for e in entries]


@dataclass
class EstimatorConstants:
    """Every constant of the estimator and supervisor, in real units."""

    n: int
    m: int
    pole: float                    # a = exp(-w_f T)
    forgetting: float              # gamma
    warmup: int
    row_noise: list[float]         # per row of the joint-space model, N m
    scale: list[float]             # S: the prior standard deviations, theta = S u
    lower: list[float]             # the box on u (theta's box / S)
    upper: list[float]
    supervisor: SupervisorConstants

    @property
    def size(self) -> int:
        """p = 1 + 2m + n parameters."""
        return 1 + 2 * self.m + self.n

    def entries(self) -> list[RegressorEntry]:
        return regressor_entries(self.n, self.m)

    def residual_norms(self) -> list[float]:
        """W_ii: the residual channel's factor."""
        return [1.0 / v for v in self.row_noise]

    def entry_norms(self) -> list[float]:
        """W_rr S_cc: the factor of each regressor entry's channel."""
        return [self.scale[e.column] / self.row_noise[e.row] for e in self.entries()]

    def input_gains(self) -> tuple[list[float], list[float]]:
        """(1 - a)^2 times the channel factors: residual channels, regressor entries."""
        g = (1.0 - self.pole) ** 2
        return ([g * v for v in self.residual_norms()], [g * v for v in self.entry_norms()])


def estimator_constants(n: int, m: int, damping0, period: float,
                        estimator: EstimatorSettings | None = None,
                        supervisor: SupervisorSettings | None = None) -> EstimatorConstants:
    """The constants for an arm of n actual and m fictitious joints with nominal fictitious
    damping ``damping0`` (Kd0, m values; the damping change's lower bound is -Kd0)."""
    s = estimator or EstimatorSettings()
    sup = supervisor or SupervisorSettings()
    damping0 = [float(v) for v in np.ravel(damping0)]
    if len(damping0) != m:
        raise ValueError(f"damping0: expected {m} values, got {len(damping0)}")
    scale = ([s.prior_std_payload] + [s.prior_std_stiffness] * m + [s.prior_std_damping] * m
             + [s.prior_std_bias] * n)
    lower = ([s.payload_range[0]] + [s.stiffness_range[0]] * m + [-d for d in damping0]
             + [-s.bias_range] * n)
    upper = ([s.payload_range[1]] + [s.stiffness_range[1]] * m + [s.damping_range] * m
             + [s.bias_range] * n)
    return EstimatorConstants(
        n=n, m=m, pole=filters.filter_pole(s.filter_rate, period), forgetting=s.forgetting,
        warmup=s.warmup,
        row_noise=[s.row_noise_actual] * n + [s.row_noise_fictitious] * m,
        scale=scale,
        lower=[v / k for v, k in zip(lower, scale, strict=True)],
        upper=[v / k for v, k in zip(upper, scale, strict=True)],
        supervisor=SupervisorConstants(sup.averaging, sup.engage, sup.release, sup.blend_rate,
                                       list(scale)))


@dataclass
class EstimatorState:
    """All of the estimator's and supervisor's state (int32 words in fixed point)."""

    theta_normalized: list         # u, p                     ("est.normalized_theta")
    covariance: list               # P_n, p x p, symmetric    ("est.covariance")
    residual_1: list               # y_{k-1}, n + m           ("est.residual")
    residual_2: list               # y_{k-2}
    phi_1: list                    # h_{k-1}, structural entries ("est.phi.<group>")
    phi_2: list                    # h_{k-2}
    theta_applied: list            # what the law applies, p  ("est.theta_applied")
    cost_nominal: float | int = 0  # J_nom, read with cost_frac fraction bits (supervisor.py)
    cost_estimate: float | int = 0  # J_est, the same
    cost_frac: int = 0             # the costs' shared fraction (fixed point; 0 in float)
    using_estimate: int = 0
    measured_run: int = MEASURED_RUN   # consecutive measured samples, 0..3
    samples: int = 0               # filtered samples since the filters' restart, 0..warmup
    updates: int = 0               # least-squares updates (counter, saturates)
    switches: int = 0              # supervisor switches (counter, saturates)
    samples_on_estimate: int = 0   # (counter, saturates)

    def words(self) -> dict[str, list]:
        """Every state value flattened, by field (for step-by-step comparison with the C)."""
        return {name: list(np.ravel(np.asarray(value, dtype=object)))
                for name, value in self.__dict__.items()}

    def flat(self) -> list:
        """All state words in declaration order (the C's ``est_state_words``)."""
        return [w for words in self.words().values() for w in words]


def state_layout(n: int, m: int) -> list[tuple[str, tuple[int, ...]]]:
    """(field, shape) of every state field, in declaration order (row-major within)."""
    p, size, entries = 1 + 2 * m + n, n + m, len(regressor_entries(n, m))
    return [("theta_normalized", (p,)), ("covariance", (p, p)), ("residual_1", (size,)),
            ("residual_2", (size,)), ("phi_1", (entries,)), ("phi_2", (entries,)),
            ("theta_applied", (p,)), ("cost_nominal", ()), ("cost_estimate", ()),
            ("cost_frac", ()),
            ("using_estimate", ()), ("measured_run", ()), ("samples", ()), ("updates", ()),
            ("switches", ()), ("samples_on_estimate", ())]


class EstimatorProgram:
    """The estimator and supervisor after the raw sample, on a backend; constants converted
    once. See the module docstring for the algorithm and its signals."""

    def __init__(self, backend, constants: EstimatorConstants):
        self.b = backend
        self.k = constants
        self.n, self.m, self.p = constants.n, constants.m, constants.size
        self.entries = constants.entries()
        self.rows = [[index for index, e in enumerate(self.entries) if e.row == row]
                     for row in range(self.n + self.m)]
        for row in self.rows:                # ascending columns: the float's summation order
            row.sort(key=lambda index: self.entries[index].column)
        c = self.const
        two_a, minus_a2 = filters.recursion_coefficients(constants.pole)
        self.c_two_pole, self.c_minus_pole_squared = c(CONST_FILTER, two_a), c(CONST_FILTER,
                                                                                 minus_a2)
        residual_gains, entry_gains = constants.input_gains()
        self.c_residual_gain = [c(CONST_INPUT_GAIN["residual"], v) for v in residual_gains]
        self.c_entry_gain = [c(CONST_INPUT_GAIN[e.group], v)
                             for e, v in zip(self.entries, entry_gains, strict=True)]
        self.c_residual_norm = [c(CONST_NORM, v) for v in constants.residual_norms()]
        self.c_entry_norm = [c(CONST_NORM, v) for v in constants.entry_norms()]
        self.v_lower = [self.held(SITE_THETA, v) for v in constants.lower]
        self.v_upper = [self.held(SITE_THETA, v) for v in constants.upper]
        self.v_one_covariance = self.held(SITE_COVARIANCE, 1.0)
        self.v_forgetting = self.held(SITE_COVARIANCE, constants.forgetting)
        self.v_inverse_forgetting = self.held(SITE_COVARIANCE_FACTOR, 1.0 / constants.forgetting)
        self.v_one_denominator = self.held(SITE_DENOMINATOR, 1.0)
        self.v_one_factor = self.held(SITE_COVARIANCE_FACTOR, 1.0)
        self.supervisor = SupervisorProgram(backend, constants.supervisor, self.const)
        if backend.fixed and self.f(SITE_RESIDUAL) != self.f(SITE_PREDICTION_ERROR):
            raise ValueError(f"plan: {SITE_RESIDUAL} and {SITE_PREDICTION_ERROR} must share a "
                             f"format (the supervisor adds their squares)")

    # -- constants -------------------------------------------------------------------------
    def const(self, site: str, value: float):
        """A constant as (value, frac): float as is, or a word of the constant group ``site``."""
        if not self.b.fixed:
            return value, None
        frac = self.b.frac(site)
        return QFormat(frac, self.b.bits).to_fixed(value, site=site + ".const",
                                                    sat=self.b.sat), frac

    def held(self, site: str, value: float):
        """A value in the format of signal ``site``."""
        return self.const(site, value)[0]

    def f(self, site: str):
        return self.b.frac(site)

    def entry_site(self, index: int, raw: bool = False) -> str:
        group = self.entries[index].group
        return SITE_RAW_PHI[group] if raw else SITE_PHI[group]

    # -- state -----------------------------------------------------------------------------
    def initial_state(self) -> EstimatorState:
        """Before ``start``: u = 0, P_n = I (the prior), nothing applied."""
        zero = 0 if self.b.fixed else 0.0
        p, size, count_entries = self.p, self.n + self.m, len(self.entries)
        return EstimatorState(
            theta_normalized=[zero] * p,
            covariance=[[self.v_one_covariance if i == j else zero for j in range(p)]
                        for i in range(p)],
            residual_1=[zero] * size, residual_2=[zero] * size,
            phi_1=[zero] * count_entries, phi_2=[zero] * count_entries,
            theta_applied=[zero] * p, cost_nominal=zero, cost_estimate=zero)

    @staticmethod
    def learning(state: EstimatorState, warmup: int) -> bool:
        """Whether the last update used a filtered sample (not waiting after a gap)."""
        return state.measured_run >= MEASURED_RUN and state.samples >= warmup

    def wants_sample(self, state: EstimatorState) -> bool:
        """Whether the next ``update`` reads its raw residual and regressor (the law side may
        skip computing them otherwise: the first two samples after a gap)."""
        return state.measured_run >= MEASURED_RUN - 1

    # -- the calls -------------------------------------------------------------------------
    def start(self, state: EstimatorState, raw_residual, raw_phi, learn: bool = True) -> list:
        """At rest for all t < 0: the filters in steady state at the raw values (no warm-up),
        one least-squares update on them, the supervisor seeded (if ``learn``). Returns the
        theta applied."""
        b = self.b
        raw_phi = self._compact(raw_phi)
        self._observe(raw_residual, raw_phi)
        f_rr = self.f(SITE_RAW_RESIDUAL)
        residual = [b.lincomb(SITE_RESIDUAL, [(v, f_rr, w, f_w)])
                    for v, (w, f_w) in zip(raw_residual, self.c_residual_norm, strict=True)]
        phi = [b.lincomb(self.entry_site(i), [(v, self.f(self.entry_site(i, raw=True)), w, f_w)])
               for i, (v, (w, f_w)) in enumerate(zip(raw_phi, self.c_entry_norm, strict=True))]
        state.residual_1, state.residual_2 = list(residual), list(residual)
        state.phi_1, state.phi_2 = list(phi), list(phi)
        state.samples, state.measured_run = self.k.warmup, MEASURED_RUN
        self.least_squares(state, residual, phi)
        if learn:
            error = self.prediction_errors(state, residual, phi)          # a posteriori
            self.supervisor.seed(state, state.theta_normalized, self.f(SITE_THETA), residual,
                                 error, self.f(SITE_RESIDUAL))
        return self.applied(state, learn)

    def gap(self, state: EstimatorState) -> None:
        """Samples were lost: wait for three measured consecutive samples (theta, P kept)."""
        state.measured_run = 0

    def reseed(self, state: EstimatorState) -> None:
        """Resuming from a safe state: as ``gap`` (the law side re-seeds its histories)."""
        state.measured_run = 0

    def update(self, state: EstimatorState, raw_residual, raw_phi, learn: bool = True) -> list:
        """One sample (raw r_k and Phi_k at t_{k-1}); returns the theta the law applies."""
        b, k = self.b, self.k
        if state.measured_run < MEASURED_RUN:       # after a gap: three measured samples
            state.measured_run += 1
            if state.measured_run < MEASURED_RUN:
                return self.applied(state, learn)
            zero = 0 if b.fixed else 0.0
            state.residual_1 = [zero] * len(state.residual_1)
            state.residual_2 = [zero] * len(state.residual_2)
            state.phi_1, state.phi_2 = [zero] * len(state.phi_1), [zero] * len(state.phi_2)
            state.samples = 0
        raw_phi = self._compact(raw_phi)
        self._observe(raw_residual, raw_phi)
        residual, phi = self.filter(state, raw_residual, raw_phi)
        state.samples = min(state.samples + 1, k.warmup)
        if state.samples < k.warmup:
            return self.applied(state, learn)
        error = self.prediction_errors(state, residual, phi)               # a priori
        if not learn:
            return self.applied(state, learn)
        self.least_squares(state, residual, phi)
        return self.supervisor.update(state, state.theta_normalized, self.f(SITE_THETA),
                                      residual, error, self.f(SITE_RESIDUAL))

    def applied(self, state: EstimatorState, learn: bool) -> list:
        """What the law applies while the supervisor is not updated: the last applied theta,
        or 0 (the nominal law) when not learning at all."""
        if learn:
            return list(state.theta_applied)
        return [0 * v for v in state.theta_applied]

    # -- the parts -------------------------------------------------------------------------
    def _compact(self, raw_phi) -> list:
        if len(raw_phi) and isinstance(raw_phi[0], (list, tuple, np.ndarray)):
            return compact_regressor(self.n, self.m, raw_phi)
        if len(raw_phi) != len(self.entries):
            raise ValueError(f"raw_phi: expected {len(self.entries)} structural entries or "
                             f"a dense {self.n + self.m} x {self.p} matrix")
        return list(raw_phi)

    def _observe(self, raw_residual, raw_phi) -> None:
        """Float backend: record the inputs' peaks under their sites (the plan sizes them)."""
        if self.b.fixed:
            return
        for v in raw_residual:
            self.b.record(SITE_RAW_RESIDUAL, float(v))
        for i, v in enumerate(raw_phi):
            self.b.record(self.entry_site(i, raw=True), float(v))

    def filter(self, state: EstimatorState, raw_residual, raw_phi):
        """y = W F[r] and h = W F[Phi] S, one push per channel; the state shifted."""
        b = self.b
        two_a, f_c = self.c_two_pole
        minus_a2, _ = self.c_minus_pole_squared
        f_y, f_rr = self.f(SITE_RESIDUAL), self.f(SITE_RAW_RESIDUAL)
        residual = [filters.push(b, SITE_RESIDUAL, last, before, f_y, value, f_rr, gain, f_g,
                                 two_a, minus_a2, f_c)
                    for last, before, value, (gain, f_g) in zip(
                        state.residual_1, state.residual_2, raw_residual, self.c_residual_gain,
                        strict=True)]
        phi = []
        for i, (last, before, value, (gain, f_g)) in enumerate(zip(
                state.phi_1, state.phi_2, raw_phi, self.c_entry_gain, strict=True)):
            site = self.entry_site(i)
            phi.append(filters.push(b, site, last, before, self.f(site), value,
                                    self.f(self.entry_site(i, raw=True)), gain, f_g, two_a,
                                    minus_a2, f_c))
        state.residual_2, state.residual_1 = state.residual_1, list(residual)
        state.phi_2, state.phi_1 = state.phi_1, list(phi)
        return residual, phi

    def row_terms(self, row: int, phi, values, f_values, negate: bool = False) -> list:
        """The products h_row,c values_c over the row's structural entries (ascending c)."""
        sign = -1 if negate else 1
        return [(phi[i], f_entry, sign * values[column], f_values)
                for i, f_entry, column in self._row_entries[row]]

    @functools.cached_property
    def _row_entries(self) -> list[list[tuple]]:
        """Per row of H: (entry index, the entry's format, its column) of its structural
        entries, looked up once (the plan's formats do not change)."""
        return [[(i, self.f(self.entry_site(i)), self.entries[i].column) for i in indices]
                for indices in self.rows]

    def prediction_errors(self, state: EstimatorState, residual, phi) -> list:
        """e_i = y_i - h_i u per row ("est.prediction_error")."""
        f_y, f_u = self.f(SITE_RESIDUAL), self.f(SITE_THETA)
        return [self.b.lincomb(SITE_PREDICTION_ERROR, [(y, f_y)] + self.row_terms(
            row, phi, state.theta_normalized, f_u, negate=True))
            for row, y in enumerate(residual)]

    def least_squares(self, state: EstimatorState, residual, phi) -> None:
        """Weighted RLS one row at a time; forgetting; P_n kept below I; projection."""
        b, p = self.b, self.p
        f_p, f_u, f_y = self.f(SITE_COVARIANCE), self.f(SITE_THETA), self.f(SITE_RESIDUAL)
        f_pr, f_hph, f_d = self.f(SITE_P_ROW), self.f(SITE_ROW_P_ROW), self.f(SITE_DENOMINATOR)
        f_inv, f_g, f_e = self.f(SITE_INVERSE_DENOMINATOR), self.f(SITE_GAIN), self.f(SITE_ERROR)
        u, cov = state.theta_normalized, state.covariance
        for row, target in enumerate(residual):
            p_row = [b.lincomb(SITE_P_ROW, self.row_terms(row, phi, cov[k], f_p))
                     for k in range(p)]
            row_p_row = b.lincomb(SITE_ROW_P_ROW, self.row_terms(row, phi, p_row, f_pr))
            denominator = b.lincomb(SITE_DENOMINATOR, [(self.v_one_denominator, f_d),
                                                       (row_p_row, f_hph)])
            inverse = b.divide(SITE_INVERSE_DENOMINATOR, self.v_one_denominator, f_d,
                               denominator, f_d)
            gain = [b.product(SITE_GAIN, v, f_pr, inverse, f_inv) for v in p_row]
            error = b.lincomb(SITE_ERROR, [(target, f_y)]
                              + self.row_terms(row, phi, u, f_u, negate=True))
            u = [b.add_product(SITE_THETA, u[k], f_u, gain[k], f_g, error, f_e)
                 for k in range(p)]
            for i in range(p):
                minus_gain = -gain[i]
                for j in range(i, p):
                    cov[i][j] = cov[j][i] = b.add_product(
                        SITE_COVARIANCE, cov[i][j], f_p, minus_gain, f_g, p_row[j], f_pr)
        self.scale_covariance(cov)
        state.theta_normalized = self.project(u, cov)
        state.updates = count(state.updates)

    def scale_covariance(self, cov) -> None:
        """P_n / gamma, or P_n / max diag when that exceeds gamma (P_n <= I), in place."""
        b, f_p, f_s = self.b, self.f(SITE_COVARIANCE), self.f(SITE_COVARIANCE_FACTOR)
        largest = b.maximum(cov[i][i] for i in range(self.p))
        if largest > self.v_forgetting:
            factor = b.divide(SITE_COVARIANCE_FACTOR, self.v_one_factor, f_s, largest, f_p)
        else:
            factor = self.v_inverse_forgetting
        for i in range(self.p):
            for j in range(i, self.p):
                cov[i][j] = cov[j][i] = b.product(SITE_COVARIANCE, cov[i][j], f_p, factor, f_s)

    def project(self, u, cov) -> list:
        """u onto the box in the metric of P_n^-1 (see the module docstring, step 6)."""
        b, p = self.b, self.p
        f_u, f_p, f_x = self.f(SITE_THETA), self.f(SITE_COVARIANCE), self.f(SITE_EXCESS)
        f_r = self.f(SITE_RATIO)
        lower, upper = self.v_lower, self.v_upper
        u = list(u)
        for _ in range(p):
            outside = [k for k in range(p) if u[k] < lower[k] or u[k] > upper[k]]
            if not outside:
                break
            chosen, chosen_excess = None, None
            for k in outside:
                bound = lower[k] if u[k] < lower[k] else upper[k]
                excess = b.lincomb(SITE_EXCESS, [(bound, f_u), (-u[k], f_u)])
                # excess_k^2 / P_kk > excess_c^2 / P_cc as exact products (C: 96 bits)
                if chosen is None or (excess * excess * cov[chosen][chosen]
                                      > chosen_excess * chosen_excess * cov[k][k]):
                    chosen, chosen_excess = k, excess
            i = chosen
            bound = lower[i] if u[i] < lower[i] else upper[i]
            for k in range(p):
                if k != i:
                    ratio = b.divide(SITE_RATIO, cov[k][i], f_p, cov[i][i], f_p)
                    u[k] = b.lincomb(SITE_THETA, [(u[k], f_u), (ratio, f_r, chosen_excess, f_x)])
            u[i] = bound
        return [min(max(v, lo), hi) for v, lo, hi in zip(u, lower, upper, strict=True)]

    # -- reading the state -----------------------------------------------------------------
    def theta(self, state: EstimatorState) -> np.ndarray:
        """theta = S u, real units."""
        return np.array(self.k.scale) * self.real(state.theta_normalized, SITE_THETA)

    def covariance(self, state: EstimatorState) -> np.ndarray:
        """P = S P_n S, real units."""
        s = np.array(self.k.scale)
        return s[:, None] * self.real(state.covariance, SITE_COVARIANCE) * s[None, :]

    def theta_applied(self, state: EstimatorState) -> np.ndarray:
        return self.real(state.theta_applied, SITE_THETA_APPLIED)

    def costs(self, state: EstimatorState) -> tuple[float, float]:
        """(J_nom, J_est), real."""
        scale = 2.0 ** -state.cost_frac
        return float(state.cost_nominal) * scale, float(state.cost_estimate) * scale

    def real(self, words, site: str) -> np.ndarray:
        values = np.array(words, dtype=float)
        return values * 2.0 ** -self.f(site) if self.b.fixed else values


#: the signals an ``EstimatorProgram`` produces or reads, for the plan
SIGNALS = (SITE_RAW_RESIDUAL, *SITE_RAW_PHI.values(), SITE_RESIDUAL, *SITE_PHI.values(),
           SITE_PREDICTION_ERROR, SITE_P_ROW, SITE_ROW_P_ROW, SITE_DENOMINATOR,
           SITE_INVERSE_DENOMINATOR, SITE_GAIN, SITE_ERROR, SITE_THETA, SITE_COVARIANCE,
           SITE_COVARIANCE_FACTOR, SITE_EXCESS, SITE_RATIO,
           SITE_THETA_APPLIED)


def constant_peaks(constants: EstimatorConstants) -> dict[str, float]:
    """Magnitudes of the estimator's constant groups (one format per group)."""
    residual_gains, entry_gains = constants.input_gains()
    two_a, minus_a2 = filters.recursion_coefficients(constants.pole)
    groups = {CONST_FILTER: [two_a, minus_a2],
              CONST_INPUT_GAIN["residual"]: residual_gains,
              **{CONST_INPUT_GAIN[group]: [g for e, g in zip(constants.entries(), entry_gains,
                                                             strict=True) if e.group == group]
                 for group in GROUPS},
              CONST_NORM: constants.residual_norms() + constants.entry_norms(),
              CONST_SUPERVISOR: constants.supervisor.group(),
              CONST_SCALE: constants.supervisor.scales()}
    return {name: max(abs(v) for v in values) for name, values in groups.items()}


def held_values(constants: EstimatorConstants) -> dict[str, float]:
    """Values that live in a signal's format, which its range must hold: the box (u), P_n's
    prior I and gamma, 1 / gamma, the denominator's 1, the applied theta's box (S times it)."""
    box = [abs(v) for v in constants.lower + constants.upper]
    theta_box = [abs(v) * s for v, s in zip(constants.lower + constants.upper,
                                            constants.scale * 2, strict=True)]
    return {SITE_THETA: max(box), SITE_COVARIANCE: 1.0, SITE_DENOMINATOR: 1.0,
            SITE_COVARIANCE_FACTOR: 1.0 / constants.forgetting,
            SITE_THETA_APPLIED: max(theta_box)}


def plan_entries(peaks: dict[str, float], constants: EstimatorConstants, bits: int = 32,
                 headroom: float = 2.0) -> dict:
    """The estimator's plan entries (``reference.fixed.plan`` rules): a measured signal gets
    the integer bits of peak x headroom (and of what it must hold), a constant group those of
    its largest magnitude; a signal never seen (the projection on a run that never left the
    box) is sized from what it must hold, or as Q0.31."""
    from ..plan import PlanEntry, integer_bits  # here: plan imports the programs

    held = held_values(constants)
    entries = {}
    for name in SIGNALS:
        peak = peaks.get(name, 0.0)
        needed = max(peak * headroom, held.get(name, 0.0) * 1.0001)
        int_bits = min(integer_bits(needed), bits - 1)
        entries[name] = PlanEntry(name, peak, headroom, int_bits, bits - 1 - int_bits, bits,
                                  "measured" if name in peaks else "held")
    # one format for each of these sets (the widest): the supervisor adds squares of y and e;
    # the entries of h meet in the same sums (P_n h, h u), where mixed fractions would align
    # full products to the largest fraction and overflow the accumulator
    for names in ((SITE_RESIDUAL, SITE_PREDICTION_ERROR), tuple(SITE_PHI.values())):
        tied = max((entries[name] for name in names), key=lambda e: e.int_bits)
        for name in names:
            entries[name] = PlanEntry(name, entries[name].peak, headroom, tied.int_bits,
                                      tied.frac_bits, bits, entries[name].source)
    theta = entries[SITE_THETA]
    int_bits = min(theta.int_bits + 1, bits - 1)
    entries[SITE_EXCESS] = PlanEntry(SITE_EXCESS, entries[SITE_EXCESS].peak, headroom, int_bits,
                                     bits - 1 - int_bits, bits, "tied")
    f_coefficient = bits - 1 - min(integer_bits(constant_peaks(constants)[CONST_FILTER]),
                                   bits - 1)
    for name, peak in constant_peaks(constants).items():
        int_bits = min(integer_bits(peak), bits - 1)
        entries[name] = PlanEntry(name, peak, 1.0, int_bits, bits - 1 - int_bits, bits,
                                  "constant")
    # an input gain's fraction makes x_k g's product as fine as the recursion's (y 2a): one
    # fraction in the filter's sum, no alignment (as fine as its magnitude allows)
    for kind, name in CONST_INPUT_GAIN.items():
        f_in = entries[SITE_RAW_RESIDUAL if kind == "residual" else SITE_RAW_PHI[kind]].frac_bits
        f_out = entries[SITE_RESIDUAL if kind == "residual" else SITE_PHI[kind]].frac_bits
        frac = min(f_out + f_coefficient - f_in, entries[name].frac_bits)
        if frac >= 0:
            entries[name] = PlanEntry(name, entries[name].peak, 1.0, bits - 1 - frac, frac,
                                      bits, "constant")
    return entries


def macro_name(site: str) -> str:
    """The C name of a site: "est.raw_phi.payload" -> "EST_RAW_PHI_PAYLOAD"."""
    return site.upper().replace(".", "_")


def firmware_constants(program: EstimatorProgram) -> dict:
    """Everything ``estimator.c.j2`` needs, as integers (a program on a FixedBackend): sizes,
    the regressor's structure, the formats of the signals, and every constant as the words the
    program holds (value(s) and fraction bits)."""
    if not program.b.fixed:
        raise ValueError("firmware_constants: needs a program on a FixedBackend")
    k, f = program.k, program.f
    if len({f(site) for site in SITE_PHI.values()}) != 1:
        raise ValueError("firmware_constants: the est.phi.* signals must share one format "
                         "(plan_entries ties them)")

    def pair(word_frac) -> dict:
        return {"value": word_frac[0], "frac": word_frac[1]}

    def group(words_fracs) -> dict:
        return {"value": [w for w, _ in words_fracs], "frac": [fr for _, fr in words_fracs]}

    sup = program.supervisor
    return {
        "n": k.n, "m": k.m, "params": k.size, "rows": k.n + k.m,
        "entries": [{"row": e.row, "column": e.column, "group": e.group}
                    for e in program.entries],
        "row_entries": program.rows,
        "warmup": k.warmup, "measured_run": MEASURED_RUN,
        "formats": {macro_name(site): f(site) for site in SIGNALS},
        "signals": [macro_name(site) for site in (*SIGNALS, SITE_ENERGY, SITE_COST)],
        "entry_signal": [macro_name(program.entry_site(i)) for i in range(len(program.entries))],
        "entry_raw_frac": [f(program.entry_site(i, raw=True))
                           for i in range(len(program.entries))],
        "two_pole": pair(program.c_two_pole),
        "minus_pole_squared": pair(program.c_minus_pole_squared),
        "residual_gain": group(program.c_residual_gain),
        "entry_gain": group(program.c_entry_gain),
        "residual_norm": group(program.c_residual_norm),
        "entry_norm": group(program.c_entry_norm),
        "lower": program.v_lower, "upper": program.v_upper,
        "one_covariance": program.v_one_covariance, "forgetting": program.v_forgetting,
        "inverse_forgetting": program.v_inverse_forgetting,
        "one_denominator": program.v_one_denominator, "one_factor": program.v_one_factor,
        "averaging": pair(sup.c_averaging),
        "one_minus_averaging": pair(sup.c_one_minus_averaging),
        "engage": pair(sup.c_engage), "release": pair(sup.c_release),
        "blend": pair(sup.c_blend),
        "scale": group(sup.c_scale), "blend_scale": group(sup.c_blend_scale),
        "one_above_release": int(1.0 > k.supervisor.release),
        "one_below_engage": int(1.0 < k.supervisor.engage),
        "cost_top_bit": COST_TOP_BIT, "cost_frac_max": COST_FRAC_MAX,
    }
