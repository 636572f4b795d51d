"""The supervisor of the shipped mode over a backend: what the estimate may do to the law.

The float definition is ``reference.controllers.physical.supervisor`` (estimator-based
supervision with hysteresis, Morse 1996; Hespanha, Liberzon and Morse 2003). In the estimator's
normalised coordinates (``estimator.py``: rows weighted by W = 1 / row noise, theta = S u) the
two forgetting costs of the weighted a priori prediction errors are

    E_nom = |W r_nom|^2 = sum_i y_i^2,          E_est = sum_i (y_i - h_i u_{k-1})^2,
    J <- a J + (1 - a) E.

The estimate is engaged when J_est < engage J_nom and released when J_est > release J_nom
(exact products, no division); with J_nom = 0 the ratio counts as 1, as in the float. The
applied parameters follow the selected ones (S u, or 0) through a first-order lag, in physical
units,

    theta_applied <- theta_applied + b S u - b theta_applied    ("est.theta_applied"),

one exact sum of three products (b S is one constant per parameter), so an applied theta that
has reached its target stays there exactly.

The costs' range. J spans many decades between runs (about 1e-8 on the nominal arm with ideal
sensors, 10 with a 2 kg payload) and between samples (a cost seeded at rest can be 0), and only
the ratio J_est / J_nom matters; a fixed Q format would keep a few bits of the small ones. In
integers the two costs therefore share an exponent (a block floating point): both words are
read with ``cost_frac`` fraction bits (a state word), and after every change the pair is
renormalised so that the larger lies in [2^29, 2^30] (``normalise``: a left shift is exact, a
right shift rounds half up). The energies are exact 64-bit sums of squares, normalised the same
way; the average is formed at the smaller of the two fractions (the smaller term rounded to it,
as floating point aligns), so nothing saturates whatever the ratio.
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import qformat

SITE_ENERGY = "est.sup.energy"      # saturation counts only (an exact 64-bit sum)
SITE_COST = "est.sup.cost"          # saturation counts only (shared exponent)
SITE_APPLIED = "est.theta_applied"
CONST_SUPERVISOR = "const.est.supervisor"
CONST_SCALE = "const.est.theta_scale"
#: the larger normalised cost word lies in [2^(COST_TOP_BIT - 1), 2^COST_TOP_BIT]
COST_TOP_BIT = 30
#: the fraction of a zero pair (and the most a pair gets)
COST_FRAC_MAX = 62

#: event counters in the state saturate here (C: int32_t, no overflow)
COUNTER_MAX = 2**31 - 1


def count(counter: int, by: int = 1) -> int:
    """counter + by, saturating at COUNTER_MAX."""
    return min(counter + by, COUNTER_MAX)


def normalise(values, frac: int, scale=None, maximum=max,
              minimum=min) -> tuple[list[int], int]:
    """Non-negative integers (int64) read with ``frac`` fraction bits, rescaled by one power of
    two so that the largest lies in [2^29, 2^30] (its bit length 30, or 2^30 after rounding up);
    returns (words, frac). All zero: (zeros, COST_FRAC_MAX)."""
    top = maximum(values)
    if top <= 0:
        return [0] * len(values), COST_FRAC_MAX
    new_frac = minimum(frac + COST_TOP_BIT - top.bit_length(), COST_FRAC_MAX)
    return [(scale or rescale)(v, new_frac - frac) for v in values], new_frac


def rescale(value: int, shift: int) -> int:
    """value 2^shift: exact for shift >= 0, rounded half up (qformat's rule) below (the
    backend's ``scale_pow2`` is this function)."""
    return value << shift if shift >= 0 else qformat.round_shift(value, -shift)


@dataclass
class SupervisorConstants:
    """The supervisor's settings in real units, per parameter where it matters."""

    averaging: float               # a
    engage: float
    release: float
    blend: float                   # b
    scale: list[float]             # S: theta = S u (the prior standard deviations)

    def group(self) -> list[float]:
        """The values of the constant group CONST_SUPERVISOR."""
        return [self.averaging, 1.0 - self.averaging, self.engage, self.release, self.blend]

    def scales(self) -> list[float]:
        """The values of the constant group CONST_SCALE: S, and b S."""
        return [*self.scale, *(self.blend * s for s in self.scale)]


class SupervisorProgram:
    """The supervisor's part of an ``EstimatorProgram`` step, on the same backend and state
    (fields theta_applied, cost_nominal, cost_estimate, cost_frac, using_estimate, switches,
    samples_on_estimate)."""

    def __init__(self, backend, constants: SupervisorConstants, convert):
        self.b = backend
        self.k = constants
        group = [convert(CONST_SUPERVISOR, v) for v in constants.group()]
        self.c_averaging, self.c_one_minus_averaging, self.c_engage, self.c_release, \
            self.c_blend = group
        self.c_scale = [convert(CONST_SCALE, v) for v in constants.scale]
        self.c_blend_scale = [convert(CONST_SCALE, constants.blend * v) for v in constants.scale]

    def energies(self, residual, error, f_values):
        """(E_nom, E_est) with their fraction (fixed: exact sums of squares, normalised)."""
        b = self.b
        if not b.fixed:
            return [sum(v * v for v in residual), sum(v * v for v in error)], None
        sums = []
        for values in (residual, error):
            acc = 0
            for v in values:
                acc = b.mac(acc, v, v, SITE_ENERGY + ".acc")
            sums.append(acc)
        return normalise(sums, 2 * f_values, b.scale_pow2, b.maximum, b.minimum)

    def seed(self, state, theta_normalized, f_theta, residual, error, f_values):
        """Start from the static fit at rest: J = E (no averaging), and S u applied at once
        when it explains the rest better (J_nom > 0 and J_est < engage J_nom)."""
        b = self.b
        (state.cost_nominal, state.cost_estimate), frac = self.energies(residual, error,
                                                                         f_values)
        state.cost_frac = frac if b.fixed else 0
        if state.cost_nominal > 0 and self._ratio_below(state, self.c_engage):
            state.using_estimate = 1
            state.theta_applied = [b.lincomb(SITE_APPLIED, [(u, f_theta, s, f_s)])
                                   for u, (s, f_s) in zip(theta_normalized, self.c_scale,
                                                          strict=True)]

    def _ratio_above(self, state, threshold) -> bool:
        """J_est > threshold J_nom, exact (J_nom > 0)."""
        value, frac = threshold
        if not self.b.fixed:
            return state.cost_estimate > value * state.cost_nominal
        return state.cost_estimate << frac > value * state.cost_nominal

    def _ratio_below(self, state, threshold) -> bool:
        """J_est < threshold J_nom, exact (J_nom > 0)."""
        value, frac = threshold
        if not self.b.fixed:
            return state.cost_estimate < value * state.cost_nominal
        return state.cost_estimate << frac < value * state.cost_nominal

    def average(self, state, energies, f_energy) -> None:
        """J <- a J + (1 - a) E for both costs; fixed: at the smaller fraction, renormalised."""
        b = self.b
        (a, f_a), (one_minus_a, _) = self.c_averaging, self.c_one_minus_averaging
        costs = [state.cost_nominal, state.cost_estimate]
        if not b.fixed:
            state.cost_nominal, state.cost_estimate = (
                a * j + one_minus_a * e for j, e in zip(costs, energies, strict=True))
            return
        frac = b.minimum(state.cost_frac, f_energy)
        costs = [b.scale_pow2(j, frac - state.cost_frac) for j in costs]
        energies = [b.scale_pow2(e, frac - f_energy) for e in energies]
        averaged = [qformat.lincomb([(j, frac, a, f_a), (e, frac, one_minus_a, f_a)], frac,
                                    bits=b.bits, site=SITE_COST, sat=b.sat)
                    for j, e in zip(costs, energies, strict=True)]
        (state.cost_nominal, state.cost_estimate), state.cost_frac = normalise(
            averaged, frac, b.scale_pow2, b.maximum, b.minimum)

    def update(self, state, theta_normalized, f_theta, residual, error, f_values):
        """One sample: costs, engage/release, the lagged applied theta (returned)."""
        b, k = self.b, self.k
        energies, f_energy = self.energies(residual, error, f_values)
        self.average(state, energies, f_energy)
        positive = state.cost_nominal > 0            # else the ratio counts as 1
        if state.using_estimate and (self._ratio_above(state, self.c_release) if positive
                                     else 1.0 > k.release):
            state.using_estimate = 0
            state.switches = count(state.switches)
        elif not state.using_estimate and (self._ratio_below(state, self.c_engage) if positive
                                           else 1.0 < k.engage):
            state.using_estimate = 1
            state.switches = count(state.switches)
        f_ap = b.frac(SITE_APPLIED)
        blend, f_b = self.c_blend
        applied = []
        for i, current in enumerate(state.theta_applied):
            terms = [(current, f_ap)]
            if state.using_estimate:
                bs, f_bs = self.c_blend_scale[i]
                terms.append((theta_normalized[i], f_theta, bs, f_bs))
            terms.append((-current, f_ap, blend, f_b))
            applied.append(b.lincomb(SITE_APPLIED, terms))
        state.theta_applied = applied
        state.samples_on_estimate = count(state.samples_on_estimate, state.using_estimate)
        return list(applied)
