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
so ``t`` in ``[0, 2**29]`` is the reduced argument ``x = t * pi / 2**31`` in ``[0, pi/4]``.
With ``S = sin x`` and ``C = cos x``::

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
correctly rounded).

Table and polynomials
---------------------
The octant is cut into :data:`SEGMENTS` = 64 segments of ``2**23`` counts: ``k = t >> 23``
(0..63), ``u = t & (2**23 - 1)`` the offset from the segment's start ``x_k = k pi / 256``.
With ``kappa = pi / 2**31`` (radians per count), ``s_k = sin x_k``, ``c_k = cos x_k``, Taylor
at ``x_k`` in ``u`` to the fourth power (the first omitted term is below ``(pi/256)**5 / 120
= 2.3e-12``, 0.0025 LSB of Q1.30)::

    S = s_k + u (c_k kappa + u (-s_k kappa**2/2 + u (-c_k kappa**3/6 + u s_k kappa**4/24)))
    C = c_k + u (-s_k kappa + u (-c_k kappa**2/2 + u ( s_k kappa**3/6 + u c_k kappa**4/24)))

:data:`COEFFS` holds, per segment, ``(V, A, B, C, D)`` for the sine, then the same for the
cosine: ``V`` the start value in Q31 minus ``2**31`` (so that ``cos 0 = 2**31`` fits an int32)
plus 1 (the half of the last rounding), ``B, C, D`` the Taylor coefficients above, each rounded
to nearest at its scale ``2**POLY_FRAC[i]`` (per count to the power ``i``; the largest scales
at which the products below fit), and ``A`` the linear coefficient at scale ``2**60`` chosen so
that the polynomial of segment ``k`` meets the next segment's start value at ``u = 2**23``
exactly: the pieces join without a step, which keeps the outputs monotonic.  Evaluation
(``rs(x, s) = (x >> s) + ((x >> (s - 1)) & 1)``, :func:`.qformat.round_shift`; ``v = u >> 8``,
the offset's top 15 bits, for the two small inner terms)::

    p3 = C + rs(v * D, 23)                  # int32 * int32 < 2**31: a 32-bit product
    p2 = B + rs(v * p3, 8)                  # likewise
    p1 = A + rs(u * p2, 30)                 # = (A 2**32 + 2**31 + 4u p2) >> 32, int64
    S  = 2**30 + rs((V - 1) 2**29 + u p1, 30)   # = (V 2**31 + 2**62 + 4u p1) >> 32: Q1.30

and the same for ``C`` with the cosine's words.  The two 64-bit sums are formed with ``4u``
(``u << 2``, below ``2**25``) and the table's words scaled by 4, so that each is narrowed by
32 bits: the same integers (``floor(4x / 2**32) = floor(x / 2**30)``), and the result is the
sum's high word (no 64-bit shift: on a 32-bit core a shift by 30 costs two or three
instructions, a shift by 32 none); ``p1``'s sum is read without being formed: ``A`` plus the
product's high word plus the top bit of its low word (``A 2**32 + 2**31`` has the low word
``2**31``, so that bit is the carry).  :data:`TABLE` is the table as the C holds it: per output
the low and high int32 words of ``V 2**31 + 2**62`` (the 64-bit sum the last product is added
to, with its rounding's half), then ``A, B, C, D``.
Four products per output, two of them 64-bit (one exact ``int32 x int32 -> int64`` product
costs about 20 instructions on a core without a long multiply, one ``MULS`` does a 32-bit one),
against thirteen 64-bit products for the degree-11/12 polynomials this replaces.  ``S(0) = 0``
and ``C(0) = 2**30`` exactly.

Bounds: ``u < 2**23``, ``v < 2**15``, ``|D| < 2**16``, ``|p3| < 2**16``, ``|p2| < 2**31``,
``|p1| < 2**31`` (checked over the table by ``tests/test_trig.py``), so ``|v D|, |v p3| <
2**31``, ``|4u p2|, |4u p1| < 2**56``, ``|A 2**32 + 2**31 + 4u p2| < 2**63`` (``|A| <
1.7e9``) and ``|V 2**31 + 4u p1| < 2**63``; the sum shifted by 32 is in ``[-2**30, 0]``.
Nothing can saturate.

Error (measured)
----------------
Exhaustively over every reduced argument ``t`` in ``[0, 2**29]`` (all ``2**32`` inputs
follow by the exact symmetries), against double ``sin``/``cos`` of ``t * pi / 2**31``: at most
:data:`MAX_ERROR_LSB` LSB of Q1.30 (the specification requires ``2**-24``).  Budget: final
rounding 0.5 LSB, the start values' Q31 rounding 0.25 LSB, the truncated ``v`` and the inner
roundings and truncation about 0.02 LSB.  ``S`` is non-decreasing and ``C`` non-increasing in
``t`` over the whole octant (checked exhaustively, the same run), hence both are monotonic on
every quadrant.

C mirror
--------
``uint32_t a``; ``o = a >> 29``; ``r = a & 0x1FFFFFFFu``; ``t = (o & 1u) ? 0x20000000u - r
: r`` (no wrap).  If ``t == 0x20000000u`` then ``S = C = HALF_SQRT2``.  Otherwise ``k = t >>
23``, ``u = (int32_t)(t & 0x7FFFFFu)``, ``v = u >> 8``; the 32-bit roundings are ``(x + 2**(s
- 1)) >> s`` (no overflow: ``|x| < 2**31 - 2**22``), the 64-bit ones add the product of
``u4 = u << 2`` to the table's two words and keep the high word (``>> 32``).  Every
conversion to int32 is of a value in range and every sum is bounded as above; the one left
shift is ``u << 2`` of a non-negative ``u < 2**23``.  The only implementation-defined step is the
arithmetic right shift of a negative value, which the firmware asserts as in :mod:`.qformat`.
``tests/test_trig_c.py`` checks the C bit-exact against :func:`sin_cos_vec` on 1.5 million
angles with gcc ``-std=c99 -Wall -Wextra -Wpedantic -Wconversion -Wsign-conversion -Werror
-fsanitize=undefined,address``.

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

SEGMENT_BITS = 6
"""The octant's segments: ``2**SEGMENT_BITS`` of them, each ``2**23`` counts (pi/256)."""
SEGMENTS = 1 << SEGMENT_BITS
U_BITS = 29 - SEGMENT_BITS  # the offset u inside a segment: 23 bits
V_SHIFT = 8                 # v = u >> 8: 15 bits, for the two 32-bit products
POLY_FRAC = (60, 90, 106, 137)
"""Scales of ``A, B, C, D``: ``2**POLY_FRAC[i]`` per count to the power ``i + 1``."""
# rounding shifts: v * D -> scale of C; v * p3 -> B; u * p2 -> A; the Q60 sum -> Q1.30
SHIFT_D = POLY_FRAC[3] - V_SHIFT - POLY_FRAC[2]   # 23
SHIFT_C = POLY_FRAC[2] - V_SHIFT - POLY_FRAC[1]   # 8
SHIFT_B = POLY_FRAC[1] - POLY_FRAC[0]             # 30
OUT_SHIFT = POLY_FRAC[0] - TRIG_FRAC_BITS         # 30
U_SHIFT = 32 - SHIFT_B   # 2: the 64-bit sums take u << 2 and words x 4, narrowed by 32
assert U_SHIFT == 32 - OUT_SHIFT
START_FRAC = 31                                   # V: Q31 start value minus 2**31, plus 1
ROW = 10                                          # coefficients per segment: sine's 5, cosine's 5
TABLE_ROW = 12                                    # table words per segment: sine's 6, cosine's 6

MAX_ERROR_LSB = 0.7568
"""The largest error of either output, in LSB of Q1.30 (exhaustive over the octant)."""


# ---------------------------------------------------------------------------------------
# Host-side constants
# ---------------------------------------------------------------------------------------


def _round_nearest(v: Fraction) -> int:
    """Nearest integer, ties away from zero (as :meth:`.qformat.QFormat.to_fixed`)."""
    magnitude = math.floor(abs(v) + Fraction(1, 2))
    return magnitude if v >= 0 else -magnitude


_FIXED = 160  # fraction bits of the host-side sin/cos of the segment starts


def _start_values(k: int) -> tuple[Fraction, Fraction]:
    """sin and cos of ``k pi / 256`` to within ``2**-150`` (Taylor in integers, host side)."""
    one = 1 << _FIXED
    x = _round_nearest(PI * k / 256 * one)
    sin_sum, cos_sum, term, n = 0, 0, one, 0     # term = x**n / n! (scaled)
    while term:
        if n % 2 == 0:
            cos_sum += term if n % 4 == 0 else -term
        else:
            sin_sum += term if n % 4 == 1 else -term
        n += 1
        term = term * x // one // n
    return Fraction(sin_sum, one), Fraction(cos_sum, one)


def _poly(v: int, u: int, words) -> int:
    """``p1`` of one output (see the module docstring) at offset ``u`` (``v = u >> 8``)."""
    _, a, b, c, d = words
    p3 = c + ((((v * d) >> (SHIFT_D - 1)) + 1) >> 1)
    p2 = b + ((((v * p3) >> (SHIFT_C - 1)) + 1) >> 1)
    return a + ((((u * p2) >> (SHIFT_B - 1)) + 1) >> 1)


def derive_coefficients() -> tuple[tuple[int, ...], int]:
    """Recompute ``(COEFFS, HALF_SQRT2)`` exactly from :data:`PI`.

    Per segment ``k``: the start values ``W = round(sin x_k 2**31)`` and ``round(cos x_k
    2**31)`` (``V = W - 2**31 + 1``); ``B, C, D`` the Taylor coefficients rounded to nearest at
    their scales; ``A`` such that the integer evaluation at ``u = 2**23`` gives exactly the
    next start value: ``A = 64 (W_{k+1} - W_k) - rs(2**23 p2(2**23), 30)``.  ``HALF_SQRT2``
    is ``floor(sqrt(2**59) + 1/2)``: ``isqrt`` gives the floor, and the square root of an
    integer that is not a perfect square is never a tie.
    """
    kappa = PI / 2**31
    starts = [_start_values(k) for k in range(SEGMENTS + 1)]
    w = [(_round_nearest(s * 2**START_FRAC), _round_nearest(c * 2**START_FRAC))
         for s, c in starts]
    span = 1 << U_BITS
    table: list[int] = []
    for k in range(SEGMENTS):
        s, c = starts[k]
        # derivatives of sin (then cos) at x_k divided by i!: sin: c, -s, -c, s; cos: -s, -c, s, c
        for out, signs in ((0, ((c, 1), (s, -1), (c, -1), (s, 1))),
                           (1, ((s, -1), (c, -1), (s, 1), (c, 1)))):
            coeffs = [_round_nearest(sign * value * kappa ** (i + 1) / math.factorial(i + 1)
                                     * 2 ** POLY_FRAC[i])
                      for i, (value, sign) in enumerate(signs)]
            words = [w[k][out] - 2**START_FRAC + 1, 0, *coeffs[1:]]
            words[1] = 64 * (w[k + 1][out] - w[k][out]) - _poly(span >> V_SHIFT, span, words)
            table += words
    n = 1 << (2 * TRIG_FRAC_BITS - 1)  # (2**30)**2 / 2
    root = math.isqrt(n)
    half_sqrt2 = root + 1 if (2 * root + 1) ** 2 < 4 * n else root
    return tuple(table), half_sqrt2


COEFFS, _HALF_SQRT2_DERIVED = derive_coefficients()
"""Per segment (``ROW`` values): the sine's ``V, A, B, C, D``, then the cosine's."""
assert _HALF_SQRT2_DERIVED == HALF_SQRT2


def _wide(coeffs) -> list[int]:
    """Per output ``(V, A, B, C, D)`` -> ``(V 2**31 + 2**62, A 2**32 + 2**31, B, C, D)``: the
    start value with the last rounding's half and 1.0 (``(W + 1) 2**29``), the linear
    coefficient with its rounding's half, as the 64-bit words the evaluation adds the
    products of ``4u`` to (each 4 times its value at scale ``2**60``, read by a shift of 32)."""
    v, a, b, c, d = coeffs
    return [(v * 2**(OUT_SHIFT - 1) + 2**(OUT_SHIFT + TRIG_FRAC_BITS)) << U_SHIFT,
            (a * 2**SHIFT_B + 2**(SHIFT_B - 1)) << U_SHIFT, b, c, d]


_WIDE = tuple(w for at in range(0, len(COEFFS), 5) for w in _wide(COEFFS[at:at + 5]))
_WIDE_ARRAY = np.asarray(_WIDE, dtype=np.int64).reshape(SEGMENTS, ROW)


def _int32_words(value: int) -> tuple[int, int]:
    """(low, high) int32 words of an int64 (the low word's bit pattern read as signed)."""
    low = value & 0xFFFFFFFF
    return low - (1 << 32) if low >= 1 << 31 else low, value >> 32


TABLE = tuple(word for at in range(0, len(_WIDE), 5)
              for word in (*_int32_words(_WIDE[at]), COEFFS[at + 1], *_WIDE[at + 2:at + 5]))
"""The table as trig.c holds it, ``TABLE_ROW`` int32 words per segment: for the sine, then the
cosine, the low and high words of ``V 2**31 + 2**62``, then ``A, B, C, D`` (``p1 = A +
rs(u p2, 30)`` is formed as ``A`` plus the high word of ``4u p2`` plus its low word's top bit:
the sum ``A 2**32 + 2**31 + 4u p2`` is never formed in 64 bits)."""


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

    Error <= :data:`MAX_ERROR_LSB` LSB against the exact values; see the module docstring for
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
        k = t >> 23
        u = t & 0x7FFFFF
        v = u >> 8
        u4 = u << 2
        at = k * 10
        sv, sa, sb, sc, sd, cv, ca, cb, cc, cd = _WIDE[at:at + 10]
        # shifts SHIFT_D, SHIFT_C with their halves; the wide words hold theirs (x 4: >> 32)
        s = (sv + u4 * ((sa + u4 * (sb + ((v * (sc + ((v * sd + 4194304) >> 23)) + 128) >> 8)))
                        >> 32)) >> 32
        c = (cv + u4 * ((ca + u4 * (cb + ((v * (cc + ((v * cd + 4194304) >> 23)) + 128) >> 8)))
                        >> 32)) >> 32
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


def _output_vec(row: IntArray, u: IntArray, v: IntArray) -> IntArray:
    """One output (wide words ``row[:, 0:5]``, see :func:`_wide`) at offsets ``u`` (``v = u >>
    8``)."""
    p = _rs_vec(v * row[:, 4], SHIFT_D)
    p += row[:, 3]
    p = _rs_vec(v * p, SHIFT_C)
    p += row[:, 2]
    u4 = u << U_SHIFT
    p *= u4
    p += row[:, 1]                           # A 2^32 + 2^31
    p >>= 32
    p *= u4
    p += row[:, 0]                           # V 2^31 + 2^62
    p >>= 32
    return p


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
    t[mid] = 0  # keeps the table index in range where the constant is used instead
    rows = _WIDE_ARRAY[t >> U_BITS]
    offset = t & ((1 << U_BITS) - 1)
    v = offset >> V_SHIFT
    s = _output_vec(rows[..., 0:5].reshape(-1, 5), offset.ravel(), v.ravel()).reshape(t.shape)
    c = _output_vec(rows[..., 5:10].reshape(-1, 5), offset.ravel(), v.ravel()).reshape(t.shape)
    s[mid] = HALF_SQRT2
    c[mid] = HALF_SQRT2
    swap = ((o + 1) & 2).astype(bool)
    s, c = np.where(swap, c, s), np.where(swap, s, c)
    np.negative(s, out=s, where=(o & 4).astype(bool))
    np.negative(c, out=c, where=((o + 2) & 4).astype(bool))
    return s, c


def kernel_constants() -> dict:
    """The constants of the sine/cosine kernel as ``trig.c`` needs them (output fraction
    bits, cos(pi/4), the segment table and its shifts)."""
    return {
        "frac": TRIG_FRAC_BITS, "half_sqrt2": HALF_SQRT2, "segments": SEGMENTS,
        "u_bits": U_BITS, "v_shift": V_SHIFT, "row": TABLE_ROW, "table": list(TABLE),
        "shift_d": SHIFT_D, "shift_c": SHIFT_C, "u_shift": U_SHIFT,
    }
