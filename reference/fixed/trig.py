"""Integer sine and cosine of binary angles: the firmware's one definition, bit for bit.

The one job: map a joint angle held as a *binary angle* to its sine and cosine in Q1.30,
using only integer operations that the generated C mirrors operation for operation (the
forward kinematics of the arm: joint encoder angles plus strain-gauge deflections).  Pure
computation: no I/O, no global state.  The integer rules are those of :mod:`.qformat`.

Formats
-------
Input.  A binary angle is a 32-bit word in which ``2**32`` counts one full turn: the value
    ``a`` stands for ``a * 2*pi / 2**32`` radians.  The same bits may be read unsigned,
    ``[0, 2**32)`` (C ``uint32_t``), or signed, ``[-2**31, 2**31)`` (:func:`signed_angle`,
    i.e. ``[-pi, pi)``); both are accepted and mean the same angle.  Angle arithmetic wraps
    modulo ``2**32`` (:func:`add_angles`; in C ``uint32_t`` addition, which is defined).
Output.  ``sin_cos(a) = (s, c)``, int32 words in Q1.30 (value ``i / 2**30``), always in
    ``[-2**30, 2**30]``: +1.0 is representable and is hit exactly (``cos(0)``,
    ``sin(2**30)``, ...).  Nothing can saturate: every intermediate below is bounded a
    priori, so there are no saturation sites and no :class:`.qformat.SatCounter`.

Reduction (exact)
-----------------
The top three bits of ``a`` select the octant ``o = a >> 29``; ``r = a & (2**29 - 1)`` is
the offset inside it.  Even octants use ``t = r``, odd octants the mirror ``t = 2**29 - r``,
so ``t`` in ``[0, 2**29]`` is the reduced argument ``x = t * pi / 2**31`` in ``[0, pi/4]``
(``t`` is ``u = x / (pi/4)`` in Q29).  With ``S = sin x`` and ``C = cos x``::

    o        0    1    2    3    4    5    6    7
    sin a    S    C    C    S   -S   -C   -C   -S
    cos a    C    S   -S   -C   -C   -S    S    C

i.e. swap ``S, C`` when ``(o + 1) & 2``, negate the sine when ``o & 4``, negate the cosine
when ``(o + 2) & 4``.  All of this is exact (negating a value in ``[-2**30, 2**30]`` cannot
overflow), and the angle symmetries ``a -> -a``, ``a -> a + 2**30``, ``a -> 2**30 - a``,
``a -> a + 2**31`` all map to the same ``t``; so ``sin(-a) == -sin(a)``,
``cos(-a) == cos(a)``, ``sin(a + 2**30) == cos(a)``, ``sin(2**30 - a) == cos(a)`` and
``sin(a + 2**31) == -sin(a)`` hold bit for bit for every ``a``.  The only ``t`` at which
``S`` and ``C`` would be swapped between equal mathematical values is ``t = 2**29`` (odd
multiples of pi/4); there both are the constant :data:`HALF_SQRT2` (``sqrt(1/2)``
correctly rounded), which also keeps the polynomial's ``z`` below ``2**31`` (int32).

Polynomials
-----------
Taylor series in ``u = t / 2**29`` (``x = (pi/4) u``, ``z = u**2 < 1``)::

    sin x = u * (a0 + z*(a1 + z*(a2 + z*(a3 + z*(a4 + z*a5)))))
    cos x = 1 + z*(b1 + z*(b2 + z*(b3 + z*(b4 + z*(b5 + z*b6)))))

with ``a_k = (-1)**k (pi/4)**(2k+1) / (2k+1)!`` and ``b_k = (-1)**k (pi/4)**(2k) / (2k)!``.
The truncation error is below the first omitted term: ``7.0e-12`` (``2**-37``) for the sine,
``3.9e-13`` (``2**-41``) for the cosine.  Each coefficient is an int32 scaled by its own power
of two (:data:`SIN_FRAC`, :data:`COS_FRAC`: ``a_k ~ SIN_COEFFS[k] / 2**SIN_FRAC[k]``), chosen
as the largest scale (at most ``2**63``) at which the coefficient and every Horner partial sum
of that stage stays below ``2**31`` in magnitude, so each carries 30 or 31 significant bits.
The literals are the exact Taylor coefficients (from the 50-digit :data:`PI`) rounded to
nearest; :func:`derive_coefficients` recomputes them.  Evaluation (``rs(x, s)`` is the
project's rounding rule, ``(x >> s) + ((x >> (s - 1)) & 1)``, :func:`.qformat.round_shift`)::

    z = rs(t * t, 27)                                    # Q31, 0 <= z <= 2**31 - 8
    p = SIN_COEFFS[5]
    p = SIN_COEFFS[k] + rs(z * p, 31 + SIN_FRAC[k+1] - SIN_FRAC[k])   for k = 4, ..., 0
    S = rs(t * p, 29 + 31 - 30)                          # Q29 * Q31 -> Q30
    q = COS_COEFFS[5]                                    # b6
    q = COS_COEFFS[k] + rs(z * q, 31 + COS_FRAC[k+1] - COS_FRAC[k])   for k = 4, ..., 0
    C = 2**30 + rs(z * q, 31 + 32 - 30)                  # b0 = 1 exactly

Every multiplication is an int32 by an int32 (``t < 2**29``, ``0 <= z < 2**31``, each partial
sum ``|p|, |q| < 2**31``), so every product has magnitude below ``2**62`` and fits int64; every
shift is in 27..39.  ``S(0) = 0`` and ``C(0) = 2**30`` exactly; the cosine's tail ``z*q`` is
negative, and round half up of a negative value is never positive, so ``C <= 2**30``.

Error (measured)
----------------
Exhaustively, over all ``2**32`` inputs (C mirror, against double ``sin``/``cos`` of
``signed(a) * pi / 2**31``), the error of either output is at most 0.8583 LSB of Q1.30,
i.e. ``8.0e-10`` (about ``2**-30.2``), against the required ``2**-24``; the polynomial ``S``
alone reaches 0.858 LSB (near ``x = pi/4``), ``C`` alone 0.708 LSB, and each output uses both
through the octant swap.  Budget: final rounding 0.5 LSB, last Horner step and ``a0``/``b1``
quantisation <= 0.25 LSB each (sine) or <= 0.125 LSB each (cosine), ``z`` rounding
<= 0.08 LSB, truncation < 0.01 LSB.  ``s**2 + c**2`` is within ``2.12 * 2**30`` of ``2**60``
(about one LSB of ``s`` or ``c``).  Both outputs are monotonic on every quadrant (checked
exhaustively on the first; the others follow from the exact symmetries).

C mirror
--------
``uint32_t a``; ``o = a >> 29``; ``r = a & 0x1FFFFFFFu``; ``t = (o & 1u) ? 0x20000000u - r
: r`` (no wrap: ``r <= 2**29 - 1``).  If ``t == 0x20000000u`` then ``S = C = HALF_SQRT2``.
Otherwise ``t < 2**29``: ``h = (uint32_t)(((uint64_t)t * t) >> 26)`` and ``z = (h >> 1) +
(h & 1)`` (the rounding rule by 27 in 32-bit arithmetic, ``z < 2**31``), and each Horner step is
``p = COEF + rs((int64_t)z * p, SHIFT)`` where, every shift being at least 33, ``rs`` reads the
high word alone: ``hi = (int32_t)(x >> 32)``, ``rs(x, s) = (hi >> (s - 32)) + ((hi >> (s - 33))
& 1)``, which is ``(x >> s) + ((x >> (s - 1)) & 1)`` exactly.  The sine's last step (shift 30)
is ``h = (int32_t)((t * p) >> 29)``, ``S = (h >> 1) + (h & 1)`` (``|t p| < 2**60``).  Every
conversion to int32 is of a value in range (bounds above) and every int32 sum is bounded by
``2**31``, so nothing overflows; there is no left shift at all, and shift counts are constants
in 1..63.  The only implementation-defined step is the arithmetic right shift of a negative
value, which the firmware asserts as in :mod:`.qformat`.  Negation of results is ``-s`` on int32
values ``|s| <= 2**30``.  ``tests/test_trig_c.py`` checks the C bit-exact against
:func:`sin_cos_vec` on 1.5 million angles with gcc ``-std=c99 -Wall -Wextra -Wpedantic
-Wconversion -Wsign-conversion -Werror -fsanitize=undefined,address``.

:func:`sin_cos_vec` is the same computation on numpy int64 arrays, bit for bit.  The host-side
helpers :func:`rad_to_binary` / :func:`binary_to_rad` convert to and from radians and are never
executed in firmware.
"""

from __future__ import annotations

import math
from fractions import Fraction
from operator import index

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]

ANGLE_BITS = 32
"""Bits of a binary angle: ``2**ANGLE_BITS`` counts one full turn."""
ANGLE_MASK = (1 << ANGLE_BITS) - 1
TURN = 1 << ANGLE_BITS
HALF_TURN = 1 << (ANGLE_BITS - 1)
QUARTER_TURN = 1 << (ANGLE_BITS - 2)
OCTANT = 1 << (ANGLE_BITS - 3)

TRIG_FRAC_BITS = 30
"""Fraction bits of the sine and cosine outputs (Q1.30)."""
ONE = 1 << TRIG_FRAC_BITS

PI = Fraction("3.14159265358979323846264338327950288419716939937510")
"""pi to 50 decimals (error < 1e-50), for deriving the constants below (host side only)."""

HALF_SQRT2 = 759250125
"""sqrt(1/2) in Q1.30, rounded to nearest: sin and cos of an odd multiple of pi/4."""

_COUNTS_PER_RAD = HALF_TURN / math.pi  # binary-angle counts per radian (double, host side)

_Z_SHIFT = 27  # t (Q29) * t (Q29) = Q58 -> z in Q31
_Z_FRAC = 31
_T_FRAC = 29

# Sine: SIN_COEFFS[k] / 2**SIN_FRAC[k] ~ (-1)**k (pi/4)**(2k+1) / (2k+1)!, k = 0..5
# (Taylor, rounded to nearest at the given scale; see derive_coefficients()).
SIN_FRAC = (31, 34, 39, 45, 52, 60)
SIN_COEFFS = (
    1686629713,  # +(pi/4)          Q31
    -1387197337,  # -(pi/4)**3/3!    Q34
    1369108894,  # +(pi/4)**5/5!    Q39
    -1286910778,  # -(pi/4)**7/7!    Q45
    1411255586,  # +(pi/4)**9/9!    Q52
    -2025968632,  # -(pi/4)**11/11!  Q60
)

# Cosine: COS_COEFFS[k] / 2**COS_FRAC[k] ~ (-1)**(k+1) (pi/4)**(2k+2) / (2k+2)!, k = 0..5,
# i.e. b1..b6 (b0 = 1 is added exactly as 2**30 at the end).
COS_FRAC = (32, 36, 42, 49, 56, 63)
COS_COEFFS = (
    -1324675879,  # -(pi/4)**2/2!    Q32
    1089502240,  # +(pi/4)**4/4!    Q36
    -1433727481,  # -(pi/4)**6/6!    Q42
    2021474722,  # +(pi/4)**8/8!    Q49
    -1773436073,  # -(pi/4)**10/10!  Q56
    1060794695,  # +(pi/4)**12/12!  Q63
)

# Horner shifts: z (Q31) * p (scale F[k+1]) -> scale F[k]
_SIN_SHIFTS = tuple(_Z_FRAC + SIN_FRAC[k + 1] - SIN_FRAC[k] for k in range(5))  # k = 0..4
_COS_SHIFTS = tuple(_Z_FRAC + COS_FRAC[k + 1] - COS_FRAC[k] for k in range(5))
_SIN_OUT_SHIFT = _T_FRAC + SIN_FRAC[0] - TRIG_FRAC_BITS  # 30
_COS_OUT_SHIFT = _Z_FRAC + COS_FRAC[0] - TRIG_FRAC_BITS  # 33


# ---------------------------------------------------------------------------------------
# Host-side constants
# ---------------------------------------------------------------------------------------


def _round_nearest(v: Fraction) -> int:
    """Nearest integer, ties away from zero (as :meth:`.qformat.QFormat.to_fixed`)."""
    magnitude = math.floor(abs(v) + Fraction(1, 2))
    return magnitude if v >= 0 else -magnitude


def derive_coefficients() -> tuple[tuple[int, ...], tuple[int, ...], int]:
    """Recompute ``(SIN_COEFFS, COS_COEFFS, HALF_SQRT2)`` exactly from :data:`PI`.

    Taylor coefficients of sin and cos of ``(pi/4) u`` in powers of ``u``, each scaled by
    ``2**SIN_FRAC[k]`` / ``2**COS_FRAC[k]`` and rounded to nearest (ties away from zero).
    ``HALF_SQRT2`` is ``floor(sqrt(2**59) + 1/2)``: ``isqrt`` gives the floor, and the square
    root of an integer that is not a perfect square is never a tie.
    """
    x = PI / 4
    sin_c = tuple(
        _round_nearest((-1) ** k * x ** (2 * k + 1) / math.factorial(2 * k + 1) * 2**f)
        for k, f in enumerate(SIN_FRAC)
    )
    cos_c = tuple(
        _round_nearest((-1) ** (k + 1) * x ** (2 * k + 2) / math.factorial(2 * k + 2) * 2**f)
        for k, f in enumerate(COS_FRAC)
    )
    n = 1 << (2 * TRIG_FRAC_BITS - 1)  # (2**30)**2 / 2
    root = math.isqrt(n)
    half_sqrt2 = root + 1 if (2 * root + 1) ** 2 < 4 * n else root
    return sin_c, cos_c, half_sqrt2


# ---------------------------------------------------------------------------------------
# Angles
# ---------------------------------------------------------------------------------------


def _angle(a: int) -> int:
    """``a`` as an unsigned binary angle; ``a`` must be an int32 or uint32 bit pattern."""
    v = index(a)
    if not -HALF_TURN <= v < TURN:
        raise ValueError(f"binary angle {v} outside [-2**31, 2**32)")
    return v & ANGLE_MASK


def add_angles(a: int, b: int) -> int:
    """``a + b`` modulo ``2**32``, in ``[0, 2**32)`` (C: ``uint32_t`` addition)."""
    return (_angle(a) + _angle(b)) & ANGLE_MASK


def signed_angle(a: int) -> int:
    """The binary angle ``a`` read as signed, in ``[-2**31, 2**31)`` (i.e. ``[-pi, pi)``)."""
    return ((_angle(a) + HALF_TURN) & ANGLE_MASK) - HALF_TURN


def rad_to_binary(x: float) -> int:
    """Nearest binary angle to ``x`` radians (ties up), wrapped into ``[0, 2**32)``.

    Host side.  Exact: the result is ``floor(x * 2**31 / PI + 1/2)`` modulo ``2**32``.  A
    double-precision estimate is used when it is provably far enough from a tie (its error
    is below ``|y| * 2**-50`` for ``y = x * 2**31 / pi``); otherwise, and for huge ``|x|``,
    the quotient is formed exactly with ``Fraction``.  NaN and infinities raise
    ``ValueError``.
    """
    if not math.isfinite(x):
        raise ValueError(f"cannot convert {x} to a binary angle")
    y = x * _COUNTS_PER_RAD
    if abs(y) < 2.0**40:
        n = math.floor(y)
        f = y - n  # exact
        if abs(f - 0.5) > abs(y) * 2.0**-50 + 2.0**-60:
            return (n + (f > 0.5)) & ANGLE_MASK
    return math.floor(Fraction(x) * HALF_TURN / PI + Fraction(1, 2)) & ANGLE_MASK


def binary_to_rad(a: int) -> float:
    """The binary angle ``a`` in radians, read as signed: in ``[-pi, pi)``.  Host side."""
    return signed_angle(a) * (math.pi / HALF_TURN)


# ---------------------------------------------------------------------------------------
# Sine and cosine
# ---------------------------------------------------------------------------------------


def sin_cos(a: int) -> tuple[int, int]:
    """``(sin, cos)`` of binary angle ``a`` (int32 or uint32 bit pattern), in Q1.30.

    Error <= 0.86 LSB (``2**-30.2``) against the exact values; see the module docstring for
    the exact algorithm, which the C mirrors step for step.
    """
    if type(a) is not int:
        a = index(a)
    if not -2147483648 <= a < 4294967296:  # inlined _angle(): int32 or uint32 bit pattern
        raise ValueError(f"binary angle {a} outside [-2**31, 2**32)")
    a &= 0xFFFFFFFF
    o = a >> 29
    t = a & (OCTANT - 1)
    if o & 1:
        t = OCTANT - t
    if t == OCTANT:
        s = c = HALF_SQRT2
    else:
        # rs(x, s) = (x >> s) + ((x >> (s - 1)) & 1) is evaluated as ((x >> (s - 1)) + 1) >> 1,
        # the same integer (floor((floor(x / 2^(s-1)) + 1) / 2)) with one wide shift
        # z = rs(t * t, 27): Q31
        z = (((t * t) >> 26) + 1) >> 1
        a0, a1, a2, a3, a4, a5 = SIN_COEFFS
        # Horner, sine: shifts 39, 38, 37, 36, 34 (= _SIN_SHIFTS[4], ..., _SIN_SHIFTS[0])
        p = a4 + ((((z * a5) >> 38) + 1) >> 1)
        p = a3 + ((((z * p) >> 37) + 1) >> 1)
        p = a2 + ((((z * p) >> 36) + 1) >> 1)
        p = a1 + ((((z * p) >> 35) + 1) >> 1)
        p = a0 + ((((z * p) >> 33) + 1) >> 1)
        s = (((t * p) >> 29) + 1) >> 1
        b1, b2, b3, b4, b5, b6 = COS_COEFFS
        # Horner, cosine: shifts 38, 38, 38, 37, 35, then 33 into Q1.30
        q = b5 + ((((z * b6) >> 37) + 1) >> 1)
        q = b4 + ((((z * q) >> 37) + 1) >> 1)
        q = b3 + ((((z * q) >> 37) + 1) >> 1)
        q = b2 + ((((z * q) >> 36) + 1) >> 1)
        q = b1 + ((((z * q) >> 34) + 1) >> 1)
        c = ONE + ((((z * q) >> 32) + 1) >> 1)
    if (o + 1) & 2:
        s, c = c, s
    if o & 4:
        s = -s
    if (o + 2) & 4:
        c = -c
    return s, c


def _rs_vec(x: IntArray, s: int) -> IntArray:
    """The rounding rule on an int64 array, in place (``x`` is overwritten and returned)."""
    h = x >> (s - 1)
    h &= 1
    x >>= s
    x += h
    return x


def sin_cos_vec(a: npt.ArrayLike) -> tuple[IntArray, IntArray]:
    """:func:`sin_cos` element-wise on an integer array (int32/uint32 bit patterns).

    Returns two int64 arrays of the input's shape, bit-identical to the scalar function.
    """
    arr = np.asarray(a)
    if arr.dtype.kind not in "iu":
        raise TypeError(f"expected an integer array, got dtype {arr.dtype}")
    # range check before the cast, so that e.g. uint64 values cannot wrap into range
    if arr.size and (int(arr.min()) < -HALF_TURN or int(arr.max()) >= TURN):
        raise ValueError("array has elements outside [-2**31, 2**32)")
    u = arr.astype(np.int64)
    u &= ANGLE_MASK
    o = u >> 29
    t = u & (OCTANT - 1)
    odd = (o & 1).astype(bool)
    np.subtract(OCTANT, t, out=t, where=odd)
    mid = t == OCTANT
    t[mid] = 0  # keeps z in range where the constant is used instead
    z = _rs_vec(t * t, _Z_SHIFT)
    p = z * SIN_COEFFS[5]
    for k in range(4, -1, -1):
        p = _rs_vec(p, _SIN_SHIFTS[k])
        p += SIN_COEFFS[k]
        if k:
            p *= z
    p *= t
    s = _rs_vec(p, _SIN_OUT_SHIFT)
    q = z * COS_COEFFS[5]
    for k in range(4, -1, -1):
        q = _rs_vec(q, _COS_SHIFTS[k])
        q += COS_COEFFS[k]
        q *= z
    c = _rs_vec(q, _COS_OUT_SHIFT)
    c += ONE
    s[mid] = HALF_SQRT2
    c[mid] = HALF_SQRT2
    swap = ((o + 1) & 2).astype(bool)
    s, c = np.where(swap, c, s), np.where(swap, s, c)
    np.negative(s, out=s, where=(o & 4).astype(bool))
    np.negative(c, out=c, where=((o + 2) & 4).astype(bool))
    return s, c


def kernel_constants() -> dict:
    """The constants of the sine/cosine kernel as ``trig.c`` needs them (output fraction
    bits, cos(pi/4), the z shift, the Horner coefficients and shifts, the output shifts)."""
    return {
        "frac": TRIG_FRAC_BITS, "half_sqrt2": HALF_SQRT2, "z_shift": _Z_SHIFT,
        "sin_coeffs": list(SIN_COEFFS), "cos_coeffs": list(COS_COEFFS),
        "sin_shifts": list(_SIN_SHIFTS), "cos_shifts": list(_COS_SHIFTS),
        "sin_out_shift": _SIN_OUT_SHIFT, "cos_out_shift": _COS_OUT_SHIFT,
    }
