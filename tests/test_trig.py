"""Tests for reference.fixed.trig: integer sine and cosine of binary angles.

The error oracle is numpy's double-precision sin/cos of the exact angle (their error, about
1e-16, is negligible against the 2**-30 output step).  The structural oracle
(:func:`spec_sin_cos`) re-implements the documented algorithm from the module's tables with
:func:`reference.fixed.qformat.round_shift` and an explicit octant table, independently of the
hand-inlined scalar code.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reference.fixed import qformat as q
from reference.fixed import trig as T

FAST = settings(max_examples=200, deadline=None)
LSB = 2.0**-30
REQUIRED = 2.0**-24  # the specification's bound, in value units
MEASURED_LSB = 0.7568  # the exhaustive maximum over the octant (the module's MAX_ERROR_LSB)

ANGLES = st.integers(0, 2**32 - 1)
ANY_PATTERN = st.integers(-(2**31), 2**32 - 1)  # int32 or uint32 bit patterns

EDGES = sorted(
    {(k * 2**29 + d) % 2**32 for k in range(9) for d in (-2, -1, 0, 1, 2)}
    | {0, 1, 2**30, 2**31, 3 * 2**30, 2**32 - 1, 2**31 - 1, 2**31 + 1, 2**30 - 1, 2**30 + 1}
)


# ---------------------------------------------------------------------------------------
# Oracles
# ---------------------------------------------------------------------------------------


def exact_sin_cos(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Double sin and cos of the binary angles ``a`` (uint32 patterns), in Q1.30 units."""
    signed = ((np.asarray(a, dtype=np.int64) + 2**31) & (2**32 - 1)) - 2**31
    x = signed * (math.pi / 2**31)  # exact integer times a double: relative error 2**-53
    return np.sin(x) * 2**30, np.cos(x) * 2**30


_OCTANT_TABLE = {  # octant -> (sin from (S, C), cos from (S, C)), as (index, sign)
    0: ((0, 1), (1, 1)),
    1: ((1, 1), (0, 1)),
    2: ((1, 1), (0, -1)),
    3: ((0, 1), (1, -1)),
    4: ((0, -1), (1, -1)),
    5: ((1, -1), (0, -1)),
    6: ((1, -1), (0, 1)),
    7: ((0, -1), (1, 1)),
}


def spec_sin_cos(a: int) -> tuple[int, int]:
    """The algorithm as the module docstring states it, via qformat.round_shift."""
    a %= 2**32
    o, r = divmod(a, 2**29)
    t = 2**29 - r if o % 2 else r
    if t == 2**29:
        sc = (T.HALF_SQRT2, T.HALF_SQRT2)
    else:
        k, u = divmod(t, 2**23)
        v = u // 2**8
        row = T.COEFFS[k * T.ROW:(k + 1) * T.ROW]
        outputs = []
        for start, lin, quad, cub, quart in (row[:5], row[5:]):
            p3 = cub + q.round_shift(v * quart, 23)
            p2 = quad + q.round_shift(v * p3, 8)
            p1 = lin + q.round_shift(u * p2, 30)
            # start holds V + 1: V 2^29 + 2^29 is the rounding's half
            outputs.append(2**30 + q.round_shift((start - 1) * 2**29 + u * p1, 30))
        sc = tuple(outputs)
    (si, ss), (ci, cs) = _OCTANT_TABLE[o]
    return ss * sc[si], cs * sc[ci]


def pi_machin(bits: int = 200) -> Fraction:
    """pi = 16 atan(1/5) - 4 atan(1/239), in integer fixed point with ``bits`` fraction bits."""

    def atan_inv(n: int) -> int:
        one = 1 << (bits + 10)
        total, term, k = 0, one // n, 0
        while term:
            total += term // (2 * k + 1) if k % 2 == 0 else -(term // (2 * k + 1))
            term //= n * n
            k += 1
        return total

    return Fraction(16 * atan_inv(5) - 4 * atan_inv(239), 1 << (bits + 10))


# ---------------------------------------------------------------------------------------
# Constants and bounds
# ---------------------------------------------------------------------------------------


def test_pi_literal() -> None:
    assert abs(T.PI - pi_machin()) < Fraction(1, 10**50)
    assert abs(float(T.PI) - math.pi) == 0.0


KAPPA = math.pi / 2**31  # radians per count


def _rows() -> np.ndarray:
    return np.asarray(T.COEFFS, dtype=np.int64).reshape(T.SEGMENTS, T.ROW)


def test_half_sqrt2_rederived() -> None:
    assert T.derive_coefficients()[1] == T.HALF_SQRT2
    assert abs(T.HALF_SQRT2 - 2**30 / math.sqrt(2)) <= 0.5


def test_table_start_values_are_sin_and_cos() -> None:
    """V + 2**31 - 1 is sin (cos) of the segment's start in Q31, rounded to nearest (double
    sin/cos as the oracle: their error, 2**-22 LSB of Q31, cannot move a rounding here)."""
    x = np.arange(T.SEGMENTS) * (math.pi / 256)
    rows = _rows()
    assert np.all(np.abs(rows[:, 0] + 2**31 - 1 - np.sin(x) * 2**31) <= 0.5 + 1e-6)
    assert np.all(np.abs(rows[:, 5] + 2**31 - 1 - np.cos(x) * 2**31) <= 0.5 + 1e-6)
    assert rows[0, 0] == -(2**31) + 1 and rows[0, 5] == 1      # sin 0 = 0, cos 0 = 1 exactly


def test_table_coefficients_are_taylor() -> None:
    """B, C, D are the Taylor coefficients at the start; A the derivative, up to the join."""
    x = np.arange(T.SEGMENTS) * (math.pi / 256)
    s, c = np.sin(x), np.cos(x)
    rows = _rows()
    expected = {  # column -> (exact value, scale)
        1: (c * KAPPA, 60), 2: (-s * KAPPA**2 / 2, 90), 3: (-c * KAPPA**3 / 6, 106),
        4: (s * KAPPA**4 / 24, 137),
        6: (-s * KAPPA, 60), 7: (-c * KAPPA**2 / 2, 90), 8: (s * KAPPA**3 / 6, 106),
        9: (c * KAPPA**4 / 24, 137)}
    assert T.POLY_FRAC == (60, 90, 106, 137)
    for column, (value, frac) in expected.items():
        tolerance = 100 if column in (1, 6) else 0.5 + 1e-6 * np.abs(value) * 2**frac
        assert np.all(np.abs(rows[:, column] - value * 2**frac) <= tolerance), column


def test_pieces_join_exactly() -> None:
    """Each segment's polynomial at u = 2**23 gives the next segment's start value (and the
    last one sqrt(1/2) in Q31), exactly, in the integers of the specification."""
    rows = _rows()
    ends = [round(2**31 / math.sqrt(2))]
    for k in range(T.SEGMENTS):
        for out, nxt in ((0, 0), (5, 5)):
            start, lin, quad, cub, quart = (int(w) for w in rows[k, out:out + 5])
            u, v = 2**23, 2**15
            p3 = cub + q.round_shift(v * quart, 23)
            p2 = quad + q.round_shift(v * p3, 8)
            p1 = lin + q.round_shift(u * p2, 30)
            value = (start - 1) * 2**29 + u * p1
            if k + 1 < T.SEGMENTS:
                assert value == (int(rows[k + 1, nxt]) - 1) * 2**29
            else:
                assert abs(value + 2**60 - ends[0] * 2**29) <= 2**29


def test_table_words_are_the_wide_coefficients() -> None:
    """trig.c's words: per output the low and high int32 words of V 2**31 + 2**62 (4 times the
    sum at scale 2**60, read by a shift of 32), then A, B, C, D (from the coefficients,
    independently of the module)."""
    words = np.asarray(T.TABLE, dtype=np.int64).reshape(T.SEGMENTS, 2, 6)
    for k, row in enumerate(_rows()):
        for out in range(2):
            start, lin, quad, cub, quart = (int(w) for w in row[5 * out:5 * out + 5])
            lo_s, hi_s, *rest = (int(w) for w in words[k, out])
            assert hi_s * 2**32 + (lo_s % 2**32) == 4 * ((start - 1) * 2**29 + 2**29 + 2**60)
            assert rest == [lin, quad, cub, quart]
            assert all(-(2**31) <= w < 2**31 for w in words[k, out])


def test_scales_are_maximal() -> None:
    """D and the partial sum p3 at the largest scale at which v * D and v * p3 stay below
    2**31 (v < 2**15); A and B as large as an int32 allows."""
    rows = np.abs(_rows())
    assert 2**15 <= rows[:, [4, 9]].max() < 2**16
    assert 2**14 <= rows[:, [3, 8]].max() < 2**16
    assert 2**30 <= rows[:, [2, 7]].max() < 2**31
    assert 2**30 <= rows[:, [1, 6]].max() < 2**31


def test_every_intermediate_fits() -> None:
    """Worst-case |partial sum| of each stage over the whole segment (triangle inequality,
    +1 for each rounding), for every segment and both outputs."""
    u_max, v_max = 2**23 - 1, 2**15 - 1
    for row in _rows():
        for start, lin, quad, cub, quart in (row[:5], row[5:]):
            assert v_max * abs(int(quart)) < 2**31
            p3 = abs(int(cub)) + (v_max * abs(int(quart)) >> 23) + 1
            assert p3 < 2**16 and v_max * p3 < 2**31
            p2 = abs(int(quad)) + (v_max * p3 >> 8) + 1
            assert p2 < 2**31
            p1 = abs(int(lin)) + (u_max * p2 >> 30) + 1
            assert p1 < 2**31
            assert abs(int(start)) * 2**29 + u_max * p1 < 2**61
            # the C's 64-bit products and sum, of 4u and the words x 4 (trig.c), stay in int64
            assert 4 * u_max * p2 < 2**63
            wide_start = 4 * (int(start) * 2**29 + 2**60)        # V 2**31 + 2**62
            assert -(2**63) <= wide_start - 4 * u_max * p1
            assert wide_start + 4 * u_max * p1 < 2**63


# ---------------------------------------------------------------------------------------
# Accuracy
# ---------------------------------------------------------------------------------------


def _check_accuracy(a: np.ndarray) -> tuple[float, float]:
    s, c = T.sin_cos_vec(a)
    es, ec = exact_sin_cos(a)
    err_s = float(np.max(np.abs(s - es)))
    err_c = float(np.max(np.abs(c - ec)))
    assert max(err_s, err_c) * LSB <= REQUIRED
    assert err_s <= MEASURED_LSB
    assert err_c <= MEASURED_LSB
    assert int(s.max()) <= 2**30 and int(s.min()) >= -(2**30)
    assert int(c.max()) <= 2**30 and int(c.min()) >= -(2**30)
    return err_s, err_c


def test_error_dense_sweep() -> None:
    """Every 2**12-th angle over the whole turn, at two phases."""
    base = np.arange(0, 2**32, 2**12, dtype=np.int64)
    _check_accuracy(base)
    _check_accuracy(base + 2**11 + 7)


def test_error_near_reduction_boundaries() -> None:
    """Every angle within 2**14 of each octant boundary (reduced argument near 0 and pi/4)."""
    offsets = np.arange(-(2**14), 2**14 + 1, dtype=np.int64)
    a = ((np.arange(8, dtype=np.int64)[:, None] * 2**29 + offsets[None, :]) % 2**32).ravel()
    _check_accuracy(a)


def test_error_worst_region() -> None:
    """All reduced arguments in the top 2**18 of the octant, where the bound is attained."""
    _check_accuracy(np.arange(2**29 - 2**18, 2**29, dtype=np.int64))


def test_error_random() -> None:
    rng = np.random.default_rng(20240611)
    _check_accuracy(rng.integers(0, 2**32, 10**5, dtype=np.int64))


def test_pythagoras() -> None:
    rng = np.random.default_rng(7)
    a = np.concatenate([rng.integers(0, 2**32, 10**5, dtype=np.int64), np.array(EDGES)])
    s, c = T.sin_cos_vec(a)
    assert int(np.max(np.abs(s * s + c * c - 2**60))) <= 3 * 2**30


@pytest.mark.parametrize("start", [0, 2**29 - 2**16, 2**30 - 2**17])
def test_monotonic_first_quadrant(start: int) -> None:
    """Consecutive angles where the slopes are smallest (quarter turn) or the octant turns."""
    a = np.arange(start, start + 2**17 + 1, dtype=np.int64)
    s, c = T.sin_cos_vec(a)
    assert np.all(np.diff(s) >= 0)
    assert np.all(np.diff(c) <= 0)


@pytest.mark.parametrize("a", EDGES)
def test_edge_cases_accurate(a: int) -> None:
    s, c = T.sin_cos(a)
    x = T.binary_to_rad(a)
    assert abs(s - math.sin(x) * 2**30) <= MEASURED_LSB
    assert abs(c - math.cos(x) * 2**30) <= MEASURED_LSB


def test_exact_values() -> None:
    assert T.sin_cos(0) == (0, 2**30)
    assert T.sin_cos(2**30) == (2**30, 0)
    assert T.sin_cos(2**31) == (0, -(2**30))
    assert T.sin_cos(3 * 2**30) == (-(2**30), 0)
    h = T.HALF_SQRT2
    assert T.sin_cos(2**29) == (h, h)
    assert T.sin_cos(3 * 2**29) == (h, -h)
    assert T.sin_cos(5 * 2**29) == (-h, -h)
    assert T.sin_cos(7 * 2**29) == (-h, h)
    assert T.sin_cos(-(2**30)) == (-(2**30), 0)
    assert T.sin_cos(-(2**31)) == (0, -(2**30))
    # near zero: cos stays exactly 1.0 and never exceeds it
    assert T.sin_cos(1)[1] == 2**30
    assert T.sin_cos(2**32 - 1) == (-T.sin_cos(1)[0], 2**30)


# ---------------------------------------------------------------------------------------
# Structure: symmetries, vector == scalar == specification
# ---------------------------------------------------------------------------------------


def _check_symmetries(a: np.ndarray) -> None:
    a = np.asarray(a, dtype=np.int64) % 2**32
    s, c = T.sin_cos_vec(a)
    sn, cn = T.sin_cos_vec((-a) % 2**32)
    assert np.array_equal(sn, -s) and np.array_equal(cn, c)
    sq, cq = T.sin_cos_vec((a + 2**30) % 2**32)
    assert np.array_equal(sq, c) and np.array_equal(cq, -s)
    sh, ch = T.sin_cos_vec((a + 2**31) % 2**32)
    assert np.array_equal(sh, -s) and np.array_equal(ch, -c)
    sm, cm = T.sin_cos_vec((2**30 - a) % 2**32)
    assert np.array_equal(sm, c) and np.array_equal(cm, s)


def test_symmetries_exact() -> None:
    rng = np.random.default_rng(3)
    _check_symmetries(np.array(EDGES))
    _check_symmetries(rng.integers(0, 2**32, 10**5, dtype=np.int64))
    _check_symmetries(np.arange(0, 2**32, 2**14, dtype=np.int64) + 3)


@FAST
@given(ANGLES)
def test_symmetries_scalar(a: int) -> None:
    s, c = T.sin_cos(a)
    assert T.sin_cos(-a % 2**32) == (-s, c)
    assert T.sin_cos(T.add_angles(a, 2**30)) == (c, -s)
    assert T.sin_cos(T.add_angles(a, 2**31)) == (-s, -c)


@FAST
@given(ANY_PATTERN)
def test_scalar_matches_specification(a: int) -> None:
    assert T.sin_cos(a) == spec_sin_cos(a)


def test_scalar_matches_specification_edges() -> None:
    for a in EDGES:
        assert T.sin_cos(a) == spec_sin_cos(a)


def test_vec_matches_scalar() -> None:
    rng = np.random.default_rng(11)
    a = np.concatenate([np.array(EDGES, dtype=np.int64), rng.integers(0, 2**32, 20000)])
    s, c = T.sin_cos_vec(a)
    assert s.dtype == np.int64 and c.dtype == np.int64
    for ai, si, ci in zip(a.tolist(), s.tolist(), c.tolist(), strict=True):
        assert T.sin_cos(ai) == (si, ci)


def test_vec_large_random_equals_specification_sample() -> None:
    """10**6 random angles: vector result equals scalar on a sample, and the dtypes agree."""
    rng = np.random.default_rng(5)
    a = rng.integers(0, 2**32, 10**6, dtype=np.int64)
    s, c = T.sin_cos_vec(a)
    for i in rng.choice(a.size, 2000, replace=False).tolist():
        assert (int(s[i]), int(c[i])) == T.sin_cos(int(a[i]))
    u32 = a.astype(np.uint32)
    s2, c2 = T.sin_cos_vec(u32)
    assert np.array_equal(s2, s) and np.array_equal(c2, c)
    i32 = u32.view(np.int32)
    s3, c3 = T.sin_cos_vec(i32)
    assert np.array_equal(s3, s) and np.array_equal(c3, c)
    s4, c4 = T.sin_cos_vec(a.astype(np.uint64))
    assert np.array_equal(s4, s) and np.array_equal(c4, c)


def test_vec_shape_and_empty() -> None:
    a = np.arange(12, dtype=np.int64).reshape(3, 4) * 2**28
    s, c = T.sin_cos_vec(a)
    assert s.shape == (3, 4) and c.shape == (3, 4)
    assert [int(v) for v in s.ravel()] == [T.sin_cos(int(v))[0] for v in a.ravel()]
    s, c = T.sin_cos_vec(np.array([], dtype=np.uint32))
    assert s.size == 0 and c.size == 0


def test_signed_and_unsigned_patterns_agree() -> None:
    for a in (1, 2**29, 2**31 - 1, 2**31, 3 * 2**30 + 5, 2**32 - 1):
        assert T.sin_cos(a) == T.sin_cos(a - 2**32 if a >= 2**31 else a)


def test_rejects_out_of_range() -> None:
    for bad in (2**32, -(2**31) - 1, 2**40):
        with pytest.raises(ValueError):
            T.sin_cos(bad)
        with pytest.raises(ValueError):
            T.add_angles(bad, 0)
        with pytest.raises(ValueError):
            T.signed_angle(bad)
    with pytest.raises(ValueError):
        T.sin_cos_vec(np.array([2**32], dtype=np.int64))
    with pytest.raises(ValueError):
        T.sin_cos_vec(np.array([2**63], dtype=np.uint64))
    with pytest.raises(TypeError):
        T.sin_cos_vec(np.array([0.5]))
    with pytest.raises(TypeError):
        T.sin_cos(1.0)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------
# Angle helpers
# ---------------------------------------------------------------------------------------


def test_add_angles_wraps() -> None:
    assert T.ANGLE_BITS == 32
    assert T.add_angles(2**32 - 1, 1) == 0
    assert T.add_angles(2**31, 2**31) == 0
    assert T.add_angles(3 * 2**30, 2**30 + 5) == 5
    assert T.add_angles(-1, 1) == 0
    assert T.add_angles(-1, -1) == 2**32 - 2
    assert T.add_angles(0, -(2**31)) == 2**31


@FAST
@given(ANY_PATTERN, ANY_PATTERN)
def test_add_angles_is_modular(a: int, b: int) -> None:
    r = T.add_angles(a, b)
    assert 0 <= r < 2**32
    assert r == (a + b) % 2**32
    assert T.signed_angle(r) == T.signed_angle(T.signed_angle(a) + T.signed_angle(b) & (2**32 - 1))


def test_signed_angle() -> None:
    assert T.signed_angle(0) == 0
    assert T.signed_angle(2**31 - 1) == 2**31 - 1
    assert T.signed_angle(2**31) == -(2**31)
    assert T.signed_angle(2**32 - 1) == -1
    assert T.signed_angle(-5) == -5


@FAST
@given(ANY_PATTERN)
def test_signed_angle_range(a: int) -> None:
    v = T.signed_angle(a)
    assert -(2**31) <= v < 2**31
    assert (v - a) % 2**32 == 0


def test_rad_conversions() -> None:
    assert T.rad_to_binary(0.0) == 0
    assert T.rad_to_binary(math.pi / 2) == 2**30
    assert T.rad_to_binary(math.pi) == 2**31
    assert T.rad_to_binary(-math.pi) == 2**31
    assert T.rad_to_binary(-math.pi / 2) == 3 * 2**30
    assert T.rad_to_binary(2 * math.pi) == 0
    assert T.rad_to_binary(-1e-12) == 0  # rounds to zero, no wrap artefact
    assert T.rad_to_binary(-1e-9) == 2**32 - 1
    assert T.binary_to_rad(0) == 0.0
    assert T.binary_to_rad(2**31) == -math.pi
    assert T.binary_to_rad(2**30) == math.pi / 2
    assert T.binary_to_rad(2**32 - 1) < 0
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            T.rad_to_binary(bad)


@FAST
@given(ANGLES)
def test_rad_round_trip(a: int) -> None:
    x = T.binary_to_rad(a)
    assert -math.pi <= x < math.pi
    assert T.rad_to_binary(x) == a


@FAST
@given(st.floats(-100.0, 100.0, allow_nan=False))
def test_rad_to_binary_nearest(x: float) -> None:
    a = T.rad_to_binary(x)
    turns = Fraction(x) / (2 * T.PI)
    # a is the nearest count to x, modulo a turn
    d = (turns * 2**32 - a) % 2**32
    assert min(d, 2**32 - d) <= Fraction(1, 2)


def _exact_rad_to_binary(x: float) -> int:
    return math.floor(Fraction(x) * 2**31 / T.PI + Fraction(1, 2)) % 2**32


@FAST
@given(st.integers(-(2**40), 2**40), st.integers(-3, 3))
def test_rad_to_binary_near_ties(n: int, ulps: int) -> None:
    """Radians within a few ulp of a half count: the fast path must not decide these."""
    x = float((n + Fraction(1, 2)) * T.PI / 2**31)
    for _ in range(abs(ulps)):
        x = math.nextafter(x, math.copysign(math.inf, ulps))
    assert T.rad_to_binary(x) == _exact_rad_to_binary(x)


@FAST
@given(st.floats(-1e15, 1e15, allow_nan=False))
def test_rad_to_binary_exact_wide_range(x: float) -> None:
    assert T.rad_to_binary(x) == _exact_rad_to_binary(x)
