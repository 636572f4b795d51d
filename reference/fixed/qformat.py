"""The one definition of the firmware's integer arithmetic.

Every integer operation the controller firmware performs is defined here, bit for bit.
The generated C mirrors these functions operation for operation; if the C and this module
disagree, the C is wrong. Pure computation: no I/O, no global state.

Rules, and why each was chosen
------------------------------
Words.  A signal is a signed word (int32 by default) read as ``i / 2**frac_bits``; the binary
    point is a per-signal constant (:class:`QFormat`), never stored in the value.  Word
    lengths 8..32 are supported for the word-length sweep: a ``bits``-bit word holds
    ``[-2**(bits-1), 2**(bits-1) - 1]`` but is still carried in an int32 in C, so only the
    saturation limits change.  Operands outside the word range raise ``ValueError``: the C
    types cannot hold them, so such a value is a modelling bug, not data.

Rounding.  There is ONE rule for narrowing a wide value ``x`` by ``s`` bits: round half up,
    ``floor(x / 2**s + 1/2)``; ``s == 0`` leaves ``x`` unchanged.  Its textbook form is
    "add ``2**(s-1)``, then arithmetic shift right by ``s``", but that addition overflows
    int64 when ``x`` is near ``INT64_MAX`` (a saturated accumulator), so the firmware
    evaluates the identical value as ``(x >> s) + ((x >> (s-1)) & 1)``, which cannot
    overflow.  Round half up is chosen because it is one shift and one add with no sign
    test, and its error is at most half an LSB (biased only on exact ties).  Ties
    therefore go up in both signs: ``3/2 -> 2``, ``-3/2 -> -1``.

Right shifts.  ``>>`` on a negative value is an arithmetic shift (floor division by
    ``2**s``), as in Python.  C99 leaves ``>>`` of a negative signed value
    implementation-defined; gcc and clang define it as arithmetic, the firmware relies on
    that and checks it at compile time (``_Static_assert(((int64_t)-3 >> 1) == -2, ...)``)
    and in its self-test.  The low-bit extraction ``& 1`` is done on ``(uint64_t)x`` in C,
    which is fully defined.  Shift counts are kept in ``0..63`` (larger is UB in C).

Left shifts.  C makes left-shifting a negative value undefined, so a left shift here is
    multiplication by ``2**s`` with saturation (:func:`shl`); the C pre-checks the bound
    and then multiplies.

Saturation.  Every narrowing to a word saturates to the word range, and every saturation
    is counted at its operation site in a :class:`SatCounter` passed explicitly to each
    operation (``site=..., sat=...``, both required keywords so that no site can forget to
    count).  Saturation rather than wrap-around because a clipped torque is a degraded
    controller while a wrapped one is a crashed arm; counting because a saturation that
    happens in operation must be visible.  The counter is touched only when saturating.
    An operation counts at most once per call at ``site``.

Products.  ``a * b`` is formed exactly in 64 bits (``|a|, |b| <= 2**31`` so
    ``|a*b| <= 2**62``), then narrowed once by ``fa + fb - fout`` bits with the rounding
    rule (or shifted left with saturation if that is negative).  One rounding per product.

Accumulation.  Dot products sum exact products in an int64 accumulator and round once at
    the end, because rounding each term first loses what matters when large terms cancel
    (two ~3900 N m terms cancelling to ~28 N m).  The accumulator saturates at the int64
    range after each addition, in index order, counted at ``site + ".acc"`` (C:
    ``__builtin_add_overflow``, on overflow take the bound with the sign of the addend).
    Saturation makes the sum order-dependent; the order is the list order, always.

Division.  Integer division is C's: truncation toward zero (``c_div``, ``c_mod``), never
    Python's floor ``//``.  Fixed-point division :func:`qdiv` returns
    ``trunc(exact quotient * 2**fout)`` saturated to the word: truncation, because it is what
    C ``/`` does and needs no extra correction step.  Division by zero has a defined
    result: the word maximum if the numerator is ``>= 0``, else the word minimum, counted at
    ``site + ".div0"``.

Constants.  :meth:`QFormat.to_fixed` (host side, for constants and test vectors) rounds to
    nearest with ties away from zero, saturating.  It is deliberately not the firmware
    narrowing rule: it is never executed in firmware, only its results are.

Vectorised variants (``*_vec``) work on numpy int64 arrays wherever every intermediate fits
    int64, agree with the scalar functions bit for bit and count the number of elements
    that saturated.  :func:`dot` uses Python ints (several products can exceed int64 before
    saturation is applied).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from operator import index

import numpy as np
import numpy.typing as npt

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1

MIN_WORD_BITS = 8
MAX_WORD_BITS = 32
MAX_FRAC_BITS = 31
MAX_SHIFT = 63

IntArray = npt.NDArray[np.int64]


# ---------------------------------------------------------------------------------------
# Saturation counter
# ---------------------------------------------------------------------------------------


class SatCounter(Mapping[str, int]):
    """Saturation events per operation site (read-only mapping: site name -> count).

    Only sites that saturated at least once appear; :meth:`count` returns 0 for the rest.
    """

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}

    def hit(self, site: str, n: int = 1) -> None:
        """Record ``n`` saturations at ``site``."""
        self._counts[site] = self._counts.get(site, 0) + n

    def count(self, site: str) -> int:
        """Saturations recorded at ``site`` (0 if none)."""
        return self._counts.get(site, 0)

    def total(self) -> int:
        """Saturations recorded at all sites."""
        return sum(self._counts.values())

    def as_dict(self) -> dict[str, int]:
        """A copy of the counts, sites in sorted order."""
        return dict(sorted(self._counts.items()))

    def reset(self) -> None:
        """Forget all counts."""
        self._counts.clear()

    def __getitem__(self, site: str) -> int:
        return self._counts[site]

    def __iter__(self) -> Iterator[str]:
        return iter(self._counts)

    def __len__(self) -> int:
        return len(self._counts)

    def __repr__(self) -> str:
        return f"SatCounter({self.as_dict()!r})"


# ---------------------------------------------------------------------------------------
# Word ranges and argument checks
# ---------------------------------------------------------------------------------------


def word_min(bits: int = 32) -> int:
    """Smallest value of a signed ``bits``-bit word."""
    _check_bits(bits)
    return -(1 << (bits - 1))


def word_max(bits: int = 32) -> int:
    """Largest value of a signed ``bits``-bit word."""
    _check_bits(bits)
    return (1 << (bits - 1)) - 1


def _check_bits(bits: int) -> None:
    if not MIN_WORD_BITS <= bits <= MAX_WORD_BITS:
        raise ValueError(f"word length {bits} not in {MIN_WORD_BITS}..{MAX_WORD_BITS}")


def _check_frac(*frac_bits: int) -> None:
    for f in frac_bits:
        if not 0 <= f <= MAX_FRAC_BITS:
            raise ValueError(f"frac_bits {f} not in 0..{MAX_FRAC_BITS}")


def _check_shift(s: int) -> None:
    if not 0 <= s <= MAX_SHIFT:
        raise ValueError(f"shift {s} not in 0..{MAX_SHIFT}")


def _word(x: int, bits: int) -> int:
    """``x`` as a Python int, which must lie in the ``bits``-bit word range."""
    v = index(x)
    if not -(1 << (bits - 1)) <= v <= (1 << (bits - 1)) - 1:
        raise ValueError(f"operand {v} outside the {bits}-bit word range")
    return v


def _int64(x: int) -> int:
    """``x`` as a Python int, which must lie in the int64 range."""
    v = index(x)
    if not INT64_MIN <= v <= INT64_MAX:
        raise ValueError(f"operand {v} outside the int64 range")
    return v


def _clamp(v: int, lo: int, hi: int, site: str, sat: SatCounter) -> int:
    """Saturate ``v`` to ``[lo, hi]``, counting one event at ``site`` if it was outside."""
    if v > hi:
        sat.hit(site)
        return hi
    if v < lo:
        sat.hit(site)
        return lo
    return v


def _clamp_word(v: int, bits: int, site: str, sat: SatCounter) -> int:
    return _clamp(v, -(1 << (bits - 1)), (1 << (bits - 1)) - 1, site, sat)


def _round_shift(x: int, s: int) -> int:
    """``floor(x / 2**s + 1/2)``, evaluated as the firmware does (no overflow)."""
    if s == 0:
        return x
    return (x >> s) + ((x >> (s - 1)) & 1)


def _scale_pow2(x: int, k: int) -> int:
    """``x * 2**k`` exactly for ``k >= 0``, rounded half up for ``k < 0`` (unbounded)."""
    return x << k if k >= 0 else _round_shift(x, -k)


def _trunc_div(a: int, b: int) -> int:
    """Quotient truncated toward zero, for unbounded ints, ``b != 0``."""
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


# ---------------------------------------------------------------------------------------
# Formats
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QFormat:
    """A signed ``bits``-bit word with ``frac_bits`` fraction bits: value = i / 2**frac_bits.

    ``str(QFormat(22))`` is ``"Q9.22"``: integer bits excluding the sign, then fraction
    bits.  Integer bits may be negative (e.g. ``Q-3.10`` for a 8-bit word with 10 fraction
    bits, a signal always smaller than 2**-3).
    """

    frac_bits: int
    bits: int = 32

    def __post_init__(self) -> None:
        _check_bits(self.bits)
        _check_frac(self.frac_bits)

    @property
    def int_bits(self) -> int:
        """Integer bits, excluding the sign bit."""
        return self.bits - 1 - self.frac_bits

    @property
    def resolution(self) -> float:
        """Value of one least significant bit."""
        return math.ldexp(1.0, -self.frac_bits)

    @property
    def min_int(self) -> int:
        return -(1 << (self.bits - 1))

    @property
    def max_int(self) -> int:
        return (1 << (self.bits - 1)) - 1

    @property
    def min_value(self) -> float:
        """Most negative representable value."""
        return math.ldexp(float(self.min_int), -self.frac_bits)

    @property
    def max_value(self) -> float:
        """Most positive representable value."""
        return math.ldexp(float(self.max_int), -self.frac_bits)

    def to_fixed(self, x: float, *, site: str = "to_fixed", sat: SatCounter | None = None) -> int:
        """Nearest word to ``x`` (ties away from zero), saturated; counted if ``sat`` given.

        Exact: ``|x| * 2**frac_bits`` is a double (scaling up by a power of two loses no
        bits); below 2**52 its fractional part is exact too and decides the rounding; larger
        values (saturated anyway) go through ``Fraction``.
        NaN raises ``ValueError``; infinities saturate.
        """
        if math.isnan(x):
            raise ValueError("cannot convert NaN to fixed point")
        if math.isinf(x):
            v = self.max_int + 1 if x > 0 else self.min_int - 1
        else:
            if abs(x) < math.ldexp(1.0, 52 - self.frac_bits):
                scaled = math.ldexp(abs(x), self.frac_bits)
                whole = math.floor(scaled)
                magnitude = whole + (scaled - whole >= 0.5)   # ties away from zero
            else:
                exact = abs(Fraction(x)) * (1 << self.frac_bits)
                magnitude = math.floor(exact + Fraction(1, 2))
            v = magnitude if x >= 0 else -magnitude
        if sat is None:
            return min(max(v, self.min_int), self.max_int)
        return _clamp(v, self.min_int, self.max_int, site, sat)

    def to_float(self, i: int) -> float:
        """The value a word ``i`` represents (exact in a double for ``bits <= 32``)."""
        return math.ldexp(float(_word(i, self.bits)), -self.frac_bits)

    def __str__(self) -> str:
        return f"Q{self.int_bits}.{self.frac_bits}"


# ---------------------------------------------------------------------------------------
# Narrowing, shifts, conversion
# ---------------------------------------------------------------------------------------


def saturate(x: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """An int64 value saturated to the ``bits``-bit word range (counted)."""
    _check_bits(bits)
    return _clamp_word(_int64(x), bits, site, sat)


def round_shift(x: int, s: int) -> int:
    """The rounding rule: int64 ``x`` narrowed by ``s`` bits, ``floor(x / 2**s + 1/2)``.

    No saturation (the result always fits int64).  C:
    ``s ? (x >> s) + (int64_t)(((uint64_t)x >> (s - 1)) & 1u) : x``.
    """
    _check_shift(s)
    return _round_shift(_int64(x), s)


def narrow(x: int, s: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """int64 ``x`` rounded by ``s`` bits (:func:`round_shift`), then saturated to the word."""
    _check_bits(bits)
    return _clamp_word(round_shift(x, s), bits, site, sat)


def shl(a: int, s: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """Word ``a`` times ``2**s`` (``0 <= s <= 63``), saturated to the word (counted).

    C never shifts a negative value left: it compares ``a`` against the word limits divided
    by ``2**s`` first, then multiplies.
    """
    _check_bits(bits)
    _check_shift(s)
    return _clamp_word(_word(a, bits) << s, bits, site, sat)


def convert(a: int, f_from: int, f_to: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """Word ``a`` from ``f_from`` to ``f_to`` fraction bits: rounding rule, saturation."""
    _check_bits(bits)
    _check_frac(f_from, f_to)
    return _clamp_word(_scale_pow2(_word(a, bits), f_to - f_from), bits, site, sat)


# ---------------------------------------------------------------------------------------
# Add, subtract, negate, absolute value, multiply
# ---------------------------------------------------------------------------------------


def add(a: int, b: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """``a + b`` of two words in the same format, exact in 64 bits, saturated."""
    _check_bits(bits)
    return _clamp_word(_word(a, bits) + _word(b, bits), bits, site, sat)


def sub(a: int, b: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """``a - b`` of two words in the same format, exact in 64 bits, saturated."""
    _check_bits(bits)
    return _clamp_word(_word(a, bits) - _word(b, bits), bits, site, sat)


def neg(a: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """``-a``, saturated: the word minimum maps to the word maximum (counted)."""
    _check_bits(bits)
    return _clamp_word(-_word(a, bits), bits, site, sat)


def abs_(a: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """``|a|``, saturated: the word minimum maps to the word maximum (counted)."""
    _check_bits(bits)
    return _clamp_word(abs(_word(a, bits)), bits, site, sat)


def mul(
    a: int, b: int, fa: int, fb: int, fout: int, *, bits: int = 32, site: str, sat: SatCounter
) -> int:
    """``a * b`` exact in int64, narrowed by ``fa + fb - fout`` bits (rounding rule, or a
    saturating left shift if negative), saturated to the word."""
    _check_bits(bits)
    _check_frac(fa, fb, fout)
    product = _word(a, bits) * _word(b, bits)
    return _clamp_word(_scale_pow2(product, fout - fa - fb), bits, site, sat)


# ---------------------------------------------------------------------------------------
# 64-bit accumulator
# ---------------------------------------------------------------------------------------


def acc_add(acc: int, x: int, *, site: str, sat: SatCounter) -> int:
    """int64 ``acc + x``, saturated to the int64 range (counted)."""
    return _clamp(_int64(acc) + _int64(x), INT64_MIN, INT64_MAX, site, sat)


def mac(acc: int, a: int, b: int, *, site: str, sat: SatCounter) -> int:
    """int64 ``acc + a * b`` for int32 ``a``, ``b``: exact product, saturating add."""
    return acc_add(acc, _word(a, 32) * _word(b, 32), site=site, sat=sat)


def dot(
    a_list: Sequence[int],
    b_list: Sequence[int],
    fa: int,
    fb: int,
    fout: int,
    *,
    bits: int = 32,
    site: str,
    sat: SatCounter,
) -> int:
    """``sum(a[i] * b[i])`` in a saturating int64 accumulator (index order, saturation counted
    at ``site + ".acc"``), then narrowed once by ``fa + fb - fout`` bits and saturated to the
    word (counted at ``site``).  An empty sum is 0."""
    _check_bits(bits)
    _check_frac(fa, fb, fout)
    if len(a_list) != len(b_list):
        raise ValueError(f"length mismatch: {len(a_list)} vs {len(b_list)}")
    if not a_list:
        return 0
    terms = [(_word(a, bits), fa, _word(b, bits), fb)
             for a, b in zip(a_list, b_list, strict=True)]
    return lincomb(terms, fout, bits=bits, site=site, sat=sat)


def lincomb(terms: Sequence[tuple], fout: int, *, bits: int = 32, site: str,
            sat: SatCounter) -> int:
    """A sum of products and single words in mixed formats, rounded once into ``fout``.

    Each term is ``(a, fa)`` (a word with ``fa`` fraction bits) or ``(a, fa, b, fb)`` (the
    exact product ``a * b`` with ``fa + fb`` fraction bits). Every term is aligned to the
    largest fraction ``F`` among the terms by multiplying it by ``2**(F - f)`` (saturated to
    int64, counted at ``site + ".align"``; C checks the bound, then multiplies), the terms are
    summed in list order in a saturating int64 accumulator (``site + ".acc"``), and the sum is
    narrowed by ``F - fout`` bits with the rounding rule (or scaled up, saturating, if
    negative) and saturated to the word (``site``). This is the firmware's one
    multiply-accumulate: it is what keeps large cancelling products exact until one rounding.
    Operands are not range-checked here (it is the hot path); callers hold words.
    """
    top = max(term[1] + term[3] if len(term) == 4 else term[1] for term in terms)
    acc = 0
    for term in terms:
        if len(term) == 4:
            value, frac = term[0] * term[2], term[1] + term[3]
        else:
            value, frac = term[0], term[1]
        if frac != top:
            value <<= top - frac
            if value > INT64_MAX or value < INT64_MIN:
                sat.hit(site + ".align")
                value = INT64_MAX if value > 0 else INT64_MIN
        acc += value
        if acc > INT64_MAX or acc < INT64_MIN:
            sat.hit(site + ".acc")
            acc = INT64_MAX if acc > 0 else INT64_MIN
    shift = top - fout
    if shift > 0:
        acc = (acc >> shift) + ((acc >> (shift - 1)) & 1)
    elif shift < 0:
        acc <<= -shift
    return _clamp(acc, -(1 << (bits - 1)), (1 << (bits - 1)) - 1, site, sat)


# ---------------------------------------------------------------------------------------
# Division
# ---------------------------------------------------------------------------------------


def c_div(a: int, b: int) -> int:
    """C99 ``a / b`` for int64 operands: truncation toward zero.

    The cases C leaves undefined raise: ``b == 0`` (``ZeroDivisionError``) and
    ``INT64_MIN / -1`` (``OverflowError``).
    """
    a, b = _int64(a), _int64(b)
    if b == 0:
        raise ZeroDivisionError("c_div by zero")
    q = _trunc_div(a, b)
    if q > INT64_MAX:
        raise OverflowError("INT64_MIN / -1 overflows int64")
    return q


def c_mod(a: int, b: int) -> int:
    """C99 ``a % b`` for int64 operands: ``a - b * c_div(a, b)``, sign of ``a``.

    Same undefined cases as :func:`c_div`.
    """
    q = c_div(a, b)
    return index(a) - index(b) * q


def div(num: int, den: int, *, bits: int = 32, site: str, sat: SatCounter) -> int:
    """int64 ``num / den`` truncated toward zero (C ``/``), saturated to the word.

    ``den == 0``: word maximum if ``num >= 0`` else word minimum, counted at
    ``site + ".div0"``.  ``INT64_MIN / -1`` saturates to the word maximum (the C tests for
    it before dividing).
    """
    _check_bits(bits)
    num, den = _int64(num), _int64(den)
    if den == 0:
        return _div_by_zero(num, bits, site, sat)
    return _clamp_word(_trunc_div(num, den), bits, site, sat)


def qdiv(
    a: int, b: int, fa: int, fb: int, fout: int, *, bits: int = 32, site: str, sat: SatCounter
) -> int:
    """Fixed-point ``a / b``: ``trunc(a * 2**(fout + fb - fa) / b)`` saturated to the word.

    The quotient is the exact rational quotient truncated toward zero.  C: if
    ``k = fout + fb - fa >= 0`` the numerator ``a * 2**k`` is formed in int64; when that
    would overflow int64 the quotient's magnitude is at least ``2**32``, so the result is
    the word bound with the quotient's sign (one saturation, counted at ``site``), which the
    C decides before shifting.  If ``k < 0`` the divisor is scaled instead,
    ``b * 2**-k`` (exact in int64), so no numerator bits are lost.  ``b == 0``: as
    :func:`div`, counted at ``site + ".div0"``.
    """
    _check_bits(bits)
    _check_frac(fa, fb, fout)
    a, b = _word(a, bits), _word(b, bits)
    if b == 0:
        return _div_by_zero(a, bits, site, sat)
    k = fout + fb - fa
    quotient = _trunc_div(a << k, b) if k >= 0 else _trunc_div(a, b << -k)
    return _clamp_word(quotient, bits, site, sat)


def _div_by_zero(num: int, bits: int, site: str, sat: SatCounter) -> int:
    sat.hit(site + ".div0")
    return (1 << (bits - 1)) - 1 if num >= 0 else -(1 << (bits - 1))


# ---------------------------------------------------------------------------------------
# Vectorised variants (numpy int64; identical to the scalar functions element by element)
# ---------------------------------------------------------------------------------------


def _word_array(a: npt.ArrayLike, bits: int) -> IntArray:
    arr = np.asarray(a)
    if arr.dtype.kind not in "iu":
        raise TypeError(f"expected an integer array, got dtype {arr.dtype}")
    # range check before the cast, so that e.g. uint64 values cannot wrap into range
    if arr.size and (int(arr.min()) < -(1 << (bits - 1)) or int(arr.max()) > (1 << (bits - 1)) - 1):
        raise ValueError(f"array has elements outside the {bits}-bit word range")
    return arr.astype(np.int64)


def _int64_array(a: npt.ArrayLike) -> IntArray:
    arr = np.asarray(a)
    if arr.dtype.kind != "i" or arr.dtype.itemsize > 8:
        raise TypeError(f"expected a signed integer array, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _clamp_word_vec(x: IntArray, bits: int, site: str, sat: SatCounter) -> IntArray:
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    n_saturated = int(np.count_nonzero((x > hi) | (x < lo)))
    if n_saturated:
        sat.hit(site, n_saturated)
    return np.clip(x, lo, hi)


def _round_shift_vec(x: IntArray, s: int) -> IntArray:
    if s == 0:
        return x.copy()
    return (x >> s) + ((x >> (s - 1)) & 1)


def _scale_pow2_vec(x: IntArray, k: int, bits: int) -> IntArray:
    """``_scale_pow2`` element-wise, for ``|x| <= 2**62``; a left shift is only exact where
    it stays in the word range, elsewhere it returns some value beyond the word bound of
    the right sign (so that the following saturation clips and counts it)."""
    if k <= 0:
        return _round_shift_vec(x, -k)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    hi_in = hi >> k  # largest x with x * 2**k <= hi
    lo_in = -((-lo) >> k)  # smallest x with x * 2**k >= lo
    return np.clip(x, lo_in - 1, hi_in + 1) * (1 << k)


def saturate_vec(x: npt.ArrayLike, *, bits: int = 32, site: str, sat: SatCounter) -> IntArray:
    """:func:`saturate` element-wise; counts saturated elements."""
    _check_bits(bits)
    return _clamp_word_vec(_int64_array(x), bits, site, sat)


def narrow_vec(x: npt.ArrayLike, s: int, *, bits: int = 32, site: str, sat: SatCounter) -> IntArray:
    """:func:`narrow` element-wise; counts saturated elements."""
    _check_bits(bits)
    _check_shift(s)
    return _clamp_word_vec(_round_shift_vec(_int64_array(x), s), bits, site, sat)


def convert_vec(
    a: npt.ArrayLike, f_from: int, f_to: int, *, bits: int = 32, site: str, sat: SatCounter
) -> IntArray:
    """:func:`convert` element-wise; counts saturated elements."""
    _check_bits(bits)
    _check_frac(f_from, f_to)
    scaled = _scale_pow2_vec(_word_array(a, bits), f_to - f_from, bits)
    return _clamp_word_vec(scaled, bits, site, sat)


def add_vec(
    a: npt.ArrayLike, b: npt.ArrayLike, *, bits: int = 32, site: str, sat: SatCounter
) -> IntArray:
    """:func:`add` element-wise; counts saturated elements."""
    _check_bits(bits)
    return _clamp_word_vec(_word_array(a, bits) + _word_array(b, bits), bits, site, sat)


def sub_vec(
    a: npt.ArrayLike, b: npt.ArrayLike, *, bits: int = 32, site: str, sat: SatCounter
) -> IntArray:
    """:func:`sub` element-wise; counts saturated elements."""
    _check_bits(bits)
    return _clamp_word_vec(_word_array(a, bits) - _word_array(b, bits), bits, site, sat)


def mul_vec(
    a: npt.ArrayLike,
    b: npt.ArrayLike,
    fa: int,
    fb: int,
    fout: int,
    *,
    bits: int = 32,
    site: str,
    sat: SatCounter,
) -> IntArray:
    """:func:`mul` element-wise; counts saturated elements."""
    _check_bits(bits)
    _check_frac(fa, fb, fout)
    product = _word_array(a, bits) * _word_array(b, bits)
    return _clamp_word_vec(_scale_pow2_vec(product, fout - fa - fb, bits), bits, site, sat)
