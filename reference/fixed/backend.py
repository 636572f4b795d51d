"""The two arithmetics the controller program runs on: instrumented float and Q-format integer.

The adaptive controller is written once (``reference.fixed.program``) against the small set of
operations below. ``FloatBackend`` runs it in float64 and records the largest magnitude every
named signal takes (the scaling planner's measurements); ``FixedBackend`` runs it in integers,
each signal in the Q format its scaling plan gives, with the rules of ``qformat`` (exact 64-bit
products, one round-half-up narrowing per result, saturation counted at the signal's site, C
division). The generated C mirrors ``FixedBackend`` operation for operation.

Every operation names the signal it produces (``site``); the signal's format is looked up from
the plan by that name. Operations:

- ``lincomb(site, terms)``: sum of products and single values, exact in a saturating 64-bit
  accumulator, rounded once into ``site``'s format. A term is ``(a, fa)`` or
  ``(a, fa, b, fb)``; each is aligned to the largest fraction among the terms (a left shift
  done as a saturating multiplication by a power of two), then summed in list order.
- ``divide(site, num, fnum, den, fden)``: C division, truncation toward zero, zero divisor
  defined (see ``qformat.qdiv``).
- ``clamp(site, value, limit)``: saturate to +-limit (an integer in the value's format).
- ``interpolate(a, b, num, den)``: a + (b - a) num / den for 0 <= num < den (a missing
  sample on the line between two others; the gap guard): exact in float, C division
  (truncation toward zero) in integers; the result lies between a and b, so nothing saturates.
- kinematic conversions of binary angles (``sin_cos``, ``binary_to_rad``).
"""

from __future__ import annotations

import math

from . import qformat, trig
from .qformat import SatCounter

Term = tuple


class FloatBackend:
    """float64 arithmetic; records max |value| per signal site for the scaling planner."""

    fixed = False

    def __init__(self):
        self.peaks: dict[str, float] = {}

    def frac(self, site: str) -> None:
        return None

    def record(self, site: str, value: float) -> None:
        magnitude = abs(value)
        if magnitude > self.peaks.get(site, -1.0):
            self.peaks[site] = magnitude

    def lincomb(self, site: str, terms) -> float:
        total = 0.0
        for term in terms:
            total += term[0] * term[2] if len(term) == 4 else term[0]
        self.record(site, total)
        return total

    def divide(self, site: str, num, fnum, den, fden) -> float:
        value = num / den if den != 0 else math.copysign(math.inf, num)
        self.record(site, value)
        return value

    def clamp(self, site: str, value: float, limit: float) -> float:
        return max(-limit, min(limit, value))

    @staticmethod
    def interpolate(a: float, b: float, num: int, den: int) -> float:
        return a + (b - a) * num / den

    def sin_cos(self, angle: float) -> tuple[float, float]:
        return math.sin(angle), math.cos(angle)

    @staticmethod
    def add_angles(a: float, b: float) -> float:
        return a + b

    def binary_to_rad(self, site: str, angle: float) -> float:
        """Sensor angle to radians: already radians in float (wrapped into [-pi, pi))."""
        value = (angle + math.pi) % (2.0 * math.pi) - math.pi
        self.record(site, value)
        return value


class FixedBackend:
    """Q-format integer arithmetic on Python ints, bit-exact specification of the C."""

    fixed = True

    def __init__(self, fracs: dict[str, int], bits: int = 32, sat: SatCounter | None = None):
        self.fracs = dict(fracs)
        self.bits = bits
        self.sat = sat if sat is not None else SatCounter()

    def frac(self, site: str) -> int:
        try:
            return self.fracs[site]
        except KeyError:
            raise KeyError(f"scaling plan has no entry for signal {site!r}") from None

    def lincomb(self, site: str, terms) -> int:
        return qformat.lincomb(terms, self.frac(site), bits=self.bits, site=site, sat=self.sat)

    def divide(self, site: str, num: int, fnum: int, den: int, fden: int) -> int:
        return qformat.qdiv(num, den, fnum, fden, self.frac(site), bits=self.bits, site=site,
                            sat=self.sat)

    def clamp(self, site: str, value: int, limit: int) -> int:
        if value > limit:
            self.sat.hit(site)
            return limit
        if value < -limit:
            self.sat.hit(site)
            return -limit
        return value

    @staticmethod
    def interpolate(a: int, b: int, num: int, den: int) -> int:
        """a + (b - a) num / den, the quotient truncated toward zero (C: ``interpolate``)."""
        return a + qformat.c_div((b - a) * num, den)

    def sin_cos(self, angle: int) -> tuple[int, int]:
        """Q1.30 sine and cosine of a binary angle (2^32 per turn)."""
        return trig.sin_cos(angle)

    @staticmethod
    def add_angles(a: int, b: int) -> int:
        return trig.add_angles(a, b)

    def binary_to_rad(self, site: str, angle: int) -> int:
        """Binary angle (2^32 per turn, read signed) to radians in ``site``'s format."""
        signed = trig.signed_angle(angle)                  # half-turns, Q0.31
        return self.lincomb(site, [(signed, 31, PI_Q29, 29)])


#: pi in Q2.29, the constant that turns half-turns into radians
PI_Q29 = round(math.pi * 2**29)
