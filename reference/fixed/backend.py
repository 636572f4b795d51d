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
- kinematic conversions of binary angles (``sin_cos``, ``binary_to_rad``, ``signed_angle``).
- ``maximum``, ``minimum`` and ``lookup(table, index)``: ``max``, ``min`` and ``table[index]``
  themselves.
"""

from __future__ import annotations

import math

from . import qformat, trig
from .qformat import SatCounter

Term = tuple


def _product_through_lincomb(self, site, a, fa, b, fb):
    """``lincomb(site, [(a, fa, b, fb)])``."""
    return self.lincomb(site, [(a, fa, b, fb)])


def _add_product_through_lincomb(self, site, value, fv, a, fa, b, fb):
    """``lincomb(site, [(value, fv), (a, fa, b, fb)])``."""
    return self.lincomb(site, [(value, fv), (a, fa, b, fb)])


def _lookup(table, index):
    """``table[index]``: an entry of a constant table at a state index (the excitation)."""
    return table[index]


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

    #: ``lincomb`` of one product, or of a value and a product, itself (the float program as
    #: it was)
    product = _product_through_lincomb
    add_product = _add_product_through_lincomb
    maximum, minimum = staticmethod(max), staticmethod(min)
    lookup = staticmethod(_lookup)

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
        self._word_min, self._word_max = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        self._bits_valid = qformat.MIN_WORD_BITS <= bits <= qformat.MAX_WORD_BITS

    def frac(self, site: str) -> int:
        try:
            return self.fracs[site]
        except KeyError:
            raise KeyError(f"scaling plan has no entry for signal {site!r}") from None

    def lincomb(self, site: str, terms) -> int:
        """``qformat.lincomb`` into ``site``'s format, the common case computed here.

        Here the terms are aligned and summed exactly in Python ints. One or two terms (most
        of the program's sums): every aligned term and partial sum that ``qformat.lincomb``
        checks against int64 is checked here too, in the same order. Three or more: in one
        pass, the sum kept at the finest fraction seen so far (rescaled when a finer term
        comes) beside the sum of magnitudes; when that stays in int64, so did every aligned
        term and every partial sum of ``qformat.lincomb``. Either way, with nothing out of
        int64 it saturates nothing either, and both are the same exact sum, rounded and
        saturated to the word by the same rule. Otherwise (an accumulator or alignment
        saturation, an empty sum) the call goes to ``qformat.lincomb`` itself, which counts
        it. The int64 test is ``bit_length() <= 63`` (cheaper than two comparisons with wide
        constants): it also sends -2^63 itself, which fits, to ``qformat.lincomb``, which gives
        the same result. ``tests/test_fixed_fast_path.py`` checks the two against each other.
        """
        try:
            fout = self.fracs[site]
        except KeyError:
            raise KeyError(f"scaling plan has no entry for signal {site!r}") from None
        count = len(terms)
        if count == 2:
            first, second = terms
            if len(first) == 4:
                a, fa, b, fb = first
                acc = a * b
                top = fa + fb
            else:
                acc, top = first
            if len(second) == 4:
                a, fa, b, fb = second
                value = a * b
                frac = fa + fb
            else:
                value, frac = second
            if frac != top:
                if frac > top:                   # the first term aligned to the second's
                    acc <<= frac - top
                    top = frac
                else:                            # the second aligned to the first's
                    value <<= top - frac
                    if value.bit_length() > 63:
                        return self._lincomb_exact(site, terms, fout)
            if acc.bit_length() > 63:
                return self._lincomb_exact(site, terms, fout)
            acc += value
            if acc.bit_length() > 63:
                return self._lincomb_exact(site, terms, fout)
        elif count == 1:
            term = terms[0]
            if len(term) == 4:
                a, fa, b, fb = term
                acc = a * b
                top = fa + fb
            else:
                acc, top = term
            if acc.bit_length() > 63:
                return self._lincomb_exact(site, terms, fout)
        elif count:
            # one pass: the sum kept exact at the largest fraction seen so far (rescaled when a
            # finer term comes), beside the sum of magnitudes; if that stays in int64, so did
            # every aligned term and every partial sum of qformat.lincomb
            acc = magnitude = 0
            top = None
            for term in terms:
                if len(term) == 4:
                    a, fa, b, fb = term
                    value = a * b
                    frac = fa + fb
                else:
                    value, frac = term
                if frac != top:
                    if top is None:
                        top = frac
                    elif frac > top:
                        acc <<= frac - top
                        magnitude <<= frac - top
                        top = frac
                    else:
                        value <<= top - frac
                acc += value
                magnitude += value if value >= 0 else -value
            if magnitude.bit_length() > 63:
                return self._lincomb_exact(site, terms, fout)
        else:
            return self._lincomb_exact(site, terms, fout)
        shift = top - fout
        if shift > 0:          # the rounding rule: floor(acc / 2^shift + 1/2), one wide shift
            try:
                acc = (acc + _HALF[shift]) >> shift
            except IndexError:
                acc = (acc + (1 << (shift - 1))) >> shift
        elif shift:
            acc <<= -shift
        if acc.bit_length() < self.bits:        # inside the word (-2^(bits-1) itself: below)
            return acc
        if acc > self._word_max:
            self.sat.hit(site)
            return self._word_max
        if acc < self._word_min:
            self.sat.hit(site)
            return self._word_min
        return acc

    def _lincomb_exact(self, site: str, terms, fout: int) -> int:
        """The specification itself (saturating accumulator, every event counted)."""
        return qformat.lincomb(terms, fout, bits=self.bits, site=site, sat=self.sat)

    # One-shape sums: ``lincomb`` of one product, or of a word and a product, without the term
    # list (the program's commonest sums: a step makes a few hundred). The same checks as
    # ``lincomb``'s one and two terms, the narrowing written out (a call to a shared one costs
    # what the missing list saves); whatever would saturate goes to the specification with the
    # same terms, which computes and counts it. A subclass that overrides ``lincomb`` (a
    # counting or specification backend) gets both as calls of its own ``lincomb``.

    def product(self, site: str, a: int, fa: int, b: int, fb: int) -> int:
        """``lincomb(site, [(a, fa, b, fb)])``: the same integer and saturation counts."""
        try:
            fout = self.fracs[site]
        except KeyError:
            raise KeyError(f"scaling plan has no entry for signal {site!r}") from None
        acc = a * b
        shift = fa + fb - fout
        if acc.bit_length() <= 63:
            if shift > 0:
                try:
                    rounded = (acc + _HALF[shift]) >> shift
                except IndexError:
                    rounded = (acc + (1 << (shift - 1))) >> shift
            else:
                rounded = acc << -shift
            if rounded.bit_length() < self.bits:
                return rounded
        return self._lincomb_exact(site, [(a, fa, b, fb)], fout)

    def add_product(self, site: str, value: int, fv: int, a: int, fa: int, b: int,
                    fb: int) -> int:
        """``lincomb(site, [(value, fv), (a, fa, b, fb)])``: the same integer and saturation
        counts."""
        try:
            fout = self.fracs[site]
        except KeyError:
            raise KeyError(f"scaling plan has no entry for signal {site!r}") from None
        word, acc, top = value, a * b, fa + fb
        if fv > top:                             # the product aligned to the word's fraction
            acc <<= fv - top
            top = fv
        elif fv < top:                           # the word aligned to the product's
            word <<= top - fv
        if word.bit_length() <= 63 and acc.bit_length() <= 63:
            acc += word
            if acc.bit_length() <= 63:
                shift = top - fout
                if shift > 0:
                    try:
                        acc = (acc + _HALF[shift]) >> shift
                    except IndexError:
                        acc = (acc + (1 << (shift - 1))) >> shift
                else:
                    acc <<= -shift
                if acc.bit_length() < self.bits:
                    return acc
        return self._lincomb_exact(site, [(value, fv), (a, fa, b, fb)], fout)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "lincomb" in cls.__dict__:
            for name in ("product", "add_product"):
                if name not in cls.__dict__:
                    setattr(cls, name, _THROUGH_LINCOMB[name])

    def divide(self, site: str, num: int, fnum: int, den: int, fden: int) -> int:
        """``qformat.qdiv`` into ``site``'s format; plain words with a non-zero divisor are
        divided here (the same truncated exact quotient), anything else by ``qdiv`` itself."""
        fout = self.frac(site)
        low, high = self._word_min, self._word_max
        if (den and type(num) is int and type(den) is int and low <= num <= high
                and low <= den <= high and 0 <= fnum <= 31 and 0 <= fden <= 31
                and 0 <= fout <= 31 and self._bits_valid):
            shift = fout + fden - fnum
            if shift >= 0:
                num <<= shift
            else:
                den <<= -shift
            quotient = abs(num) // abs(den)
            if (num < 0) != (den < 0):
                quotient = -quotient
            if quotient > high:
                self.sat.hit(site)
                return high
            if quotient < low:
                self.sat.hit(site)
                return low
            return quotient
        return qformat.qdiv(num, den, fnum, fden, fout, bits=self.bits, site=site, sat=self.sat)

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

    #: the largest of some words; an entry of a constant table (one operation each: the
    #: straight-line step, ``straight.py``, writes them without a decision on the words)
    maximum, minimum = staticmethod(max), staticmethod(min)
    lookup = staticmethod(_lookup)
    @staticmethod
    def scale_pow2(value: int, shift: int) -> int:
        """value 2^shift for a shift known only at run time: exact for shift >= 0, qformat's
        rounding rule (``qformat.round_shift``) below."""
        return value << shift if shift >= 0 else qformat.round_shift(value, -shift)

    def mac(self, acc: int, a: int, b: int, site: str) -> int:
        """int64 ``acc + a * b`` (``qformat.mac``), saturation counted at ``site``."""
        return qformat.mac(acc, a, b, site=site, sat=self.sat)

    #: a binary angle read as signed (Q0.31 half-turns), ``trig.signed_angle`` itself
    signed_angle = staticmethod(trig.signed_angle)
    #: Q1.30 sine and cosine of a binary angle (2^32 per turn), ``trig.sin_cos`` itself
    sin_cos = staticmethod(trig.sin_cos)
    #: binary angles added modulo 2^32, ``trig.add_angles`` itself
    add_angles = staticmethod(trig.add_angles)

    def binary_to_rad(self, site: str, angle: int) -> int:
        """Binary angle (2^32 per turn, read signed) to radians in ``site``'s format."""
        signed = trig.signed_angle(angle)                  # half-turns, Q0.31
        return self.lincomb(site, [(signed, 31, PI_Q29, 29)])


#: the one-shape sums of a subclass with a ``lincomb`` of its own: calls of that ``lincomb``
_THROUGH_LINCOMB = {"product": _product_through_lincomb,
                    "add_product": _add_product_through_lincomb}
#: 2^(s-1) for shifts s = 1, 2, ... (index 0 unused): the half that the rounding rule adds
_HALF = (0, *(1 << (s - 1) for s in range(1, 160)))
#: pi in Q2.29, the constant that turns half-turns into radians
PI_Q29 = round(math.pi * 2**29)
