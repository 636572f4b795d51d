"""Tests for reference.fixed.qformat against exact rational arithmetic.

The oracle for every narrowing operation is computed independently with ``Fraction``:
``saturate(round_half_up(exact value * 2**fout))`` (or truncation for division), never by
calling the code under test.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reference.fixed import qformat as q
from reference.fixed.qformat import (
    INT32_MAX,
    INT32_MIN,
    INT64_MAX,
    INT64_MIN,
    QFormat,
    SatCounter,
)

FAST = settings(max_examples=150, deadline=None)
SITE = "t.site"

# ---------------------------------------------------------------------------------------
# Independent oracle
# ---------------------------------------------------------------------------------------


def lo_of(bits: int) -> int:
    return -(2 ** (bits - 1))


def hi_of(bits: int) -> int:
    return 2 ** (bits - 1) - 1


def round_half_up(v: Fraction) -> int:
    return math.floor(v + Fraction(1, 2))


def ref_saturate(v: int, bits: int) -> tuple[int, bool]:
    """(saturated value, whether it saturated)."""
    if v > hi_of(bits):
        return hi_of(bits), True
    if v < lo_of(bits):
        return lo_of(bits), True
    return v, False


def real(i: int, frac_bits: int) -> Fraction:
    return Fraction(i, 2**frac_bits)


def expected_counts(saturated: bool, site: str = SITE) -> dict[str, int]:
    return {site: 1} if saturated else {}


# ---------------------------------------------------------------------------------------
# Strategies
# ---------------------------------------------------------------------------------------

BITS = st.one_of(st.just(32), st.integers(8, 32))
FRAC = st.integers(0, 31)
INT64 = st.one_of(
    st.sampled_from([INT64_MIN, INT64_MIN + 1, -1, 0, 1, INT64_MAX - 1, INT64_MAX]),
    st.integers(INT64_MIN, INT64_MAX),
    st.integers(-1000, 1000),
)


def words(bits: int) -> st.SearchStrategy[int]:
    lo, hi = lo_of(bits), hi_of(bits)
    return st.one_of(
        st.sampled_from([lo, lo + 1, -1, 0, 1, hi - 1, hi]),
        st.integers(lo, hi),
        st.integers(-16, 16),
    )


@st.composite
def bits_and_words(draw: st.DrawFn, n: int) -> tuple[int, list[int]]:
    bits = draw(BITS)
    return bits, [draw(words(bits)) for _ in range(n)]


@st.composite
def bits_and_word_lists(draw: st.DrawFn, max_len: int = 8) -> tuple[int, list[int], list[int]]:
    bits = draw(BITS)
    n = draw(st.integers(0, max_len))
    a = draw(st.lists(words(bits), min_size=n, max_size=n))
    b = draw(st.lists(words(bits), min_size=n, max_size=n))
    return bits, a, b


# ---------------------------------------------------------------------------------------
# QFormat
# ---------------------------------------------------------------------------------------


def test_qformat_str_and_limits() -> None:
    assert str(QFormat(22)) == "Q9.22"
    assert str(QFormat(31)) == "Q0.31"
    assert str(QFormat(0)) == "Q31.0"
    assert str(QFormat(7, bits=8)) == "Q0.7"
    assert str(QFormat(10, bits=8)) == "Q-3.10"
    f = QFormat(15, bits=16)
    assert (f.min_int, f.max_int) == (-32768, 32767)
    assert f.resolution == 2.0**-15
    assert f.min_value == -1.0
    assert f.max_value == 32767 / 32768
    g = QFormat(22)
    assert (g.min_int, g.max_int) == (INT32_MIN, INT32_MAX)
    assert g.max_value == INT32_MAX / 2**22


def test_qformat_rejects_bad_parameters_and_is_frozen() -> None:
    for frac_bits, bits in [(-1, 32), (32, 32), (0, 7), (0, 33)]:
        with pytest.raises(ValueError):
            QFormat(frac_bits, bits=bits)
    with pytest.raises(dataclasses.FrozenInstanceError):
        QFormat(3).frac_bits = 4  # type: ignore[misc]


def test_to_fixed_ties_away_from_zero() -> None:
    f0 = QFormat(0)
    assert [f0.to_fixed(x) for x in (0.5, 1.5, 2.5, -0.5, -1.5, -2.5)] == [1, 2, 3, -1, -2, -3]
    f1 = QFormat(1)
    assert f1.to_fixed(0.25) == 1 and f1.to_fixed(-0.25) == -1
    assert f1.to_fixed(0.2499) == 0 and f1.to_fixed(-0.2499) == 0


def test_to_fixed_saturates_and_counts_when_asked() -> None:
    f = QFormat(15, bits=16)
    sat = SatCounter()
    assert f.to_fixed(1.0, site="k", sat=sat) == 32767
    assert f.to_fixed(-1.0, site="k", sat=sat) == -32768
    assert f.to_fixed(-2.0, site="k", sat=sat) == -32768
    assert f.to_fixed(math.inf, site="k", sat=sat) == 32767
    assert f.to_fixed(-math.inf) == -32768
    assert sat.as_dict() == {"k": 3}
    with pytest.raises(ValueError):
        f.to_fixed(math.nan)


@FAST
@given(
    x=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12),
    frac_bits=FRAC,
    bits=BITS,
)
def test_to_fixed_matches_exact_rounding(x: float, frac_bits: int, bits: int) -> None:
    scaled = abs(Fraction(x)) * 2**frac_bits
    magnitude = math.floor(scaled + Fraction(1, 2))
    want, _ = ref_saturate(magnitude if x >= 0 else -magnitude, bits)
    assert QFormat(frac_bits, bits).to_fixed(x) == want


@FAST
@given(data=st.data(), frac_bits=FRAC, bits=BITS)
def test_to_float_is_exact_and_round_trips(data: st.DataObject, frac_bits: int, bits: int) -> None:
    i = data.draw(words(bits))
    f = QFormat(frac_bits, bits)
    assert Fraction(f.to_float(i)) == real(i, frac_bits)
    assert f.to_fixed(f.to_float(i)) == i


# ---------------------------------------------------------------------------------------
# Rounding rule
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "s", "want"),
    [
        (3, 1, 2),  # +1.5 -> 2
        (-3, 1, -1),  # -1.5 -> -1 (half up, not away from zero)
        (1, 1, 1),  # +0.5 -> 1
        (-1, 1, 0),  # -0.5 -> 0
        (5, 1, 3),
        (-5, 1, -2),
        (6, 2, 2),  # 1.5
        (-6, 2, -1),  # -1.5
        (-7, 2, -2),  # -1.75
        (-5, 2, -1),  # -1.25
        (7, 0, 7),
        (-7, 0, -7),
        (INT64_MAX, 1, 2**62),  # textbook "add half" would overflow int64 here
        (INT64_MAX, 63, 1),
        (INT64_MIN, 63, -1),
        (INT64_MIN, 1, -(2**62)),
    ],
)
def test_round_shift_cases(x: int, s: int, want: int) -> None:
    assert q.round_shift(x, s) == want


@FAST
@given(x=INT64, s=st.integers(0, 63))
def test_round_shift_is_floor_plus_half(x: int, s: int) -> None:
    want = round_half_up(Fraction(x, 2**s))
    assert q.round_shift(x, s) == want
    if s > 0:  # the textbook form, evaluated in unbounded Python ints
        assert want == (x + 2 ** (s - 1)) >> s


def test_round_shift_rejects_bad_shift_and_operand() -> None:
    for s in (-1, 64):
        with pytest.raises(ValueError):
            q.round_shift(1, s)
    with pytest.raises(ValueError):
        q.round_shift(INT64_MAX + 1, 1)


@FAST
@given(x=INT64, s=st.integers(0, 63), bits=BITS)
def test_narrow_matches_exact(x: int, s: int, bits: int) -> None:
    sat = SatCounter()
    want, saturated = ref_saturate(round_half_up(Fraction(x, 2**s)), bits)
    assert q.narrow(x, s, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


@FAST
@given(x=INT64, bits=BITS)
def test_saturate_matches_clamp(x: int, bits: int) -> None:
    sat = SatCounter()
    want, saturated = ref_saturate(x, bits)
    assert q.saturate(x, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


# ---------------------------------------------------------------------------------------
# Shifts and conversion
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "s", "want", "saturated"),
    [
        (-3, 2, -12, False),
        (3, 2, 12, False),
        (-(2**29), 2, INT32_MIN, False),  # exactly INT32_MIN: no saturation
        (-(2**29) - 1, 2, INT32_MIN, True),
        (2**29, 2, INT32_MAX, True),  # 2**31 does not fit
        (2**29 - 1, 2, 2**31 - 4, False),
        (1, 40, INT32_MAX, True),
        (-1, 63, INT32_MIN, True),
        (0, 63, 0, False),
        (INT32_MIN, 0, INT32_MIN, False),
    ],
)
def test_shl_cases(a: int, s: int, want: int, saturated: bool) -> None:
    sat = SatCounter()
    assert q.shl(a, s, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


@FAST
@given(aw=bits_and_words(1), s=st.integers(0, 63))
def test_shl_matches_exact(aw: tuple[int, list[int]], s: int) -> None:
    bits, (a,) = aw
    sat = SatCounter()
    want, saturated = ref_saturate(a * 2**s, bits)
    assert q.shl(a, s, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


@FAST
@given(aw=bits_and_words(1), f_from=FRAC, f_to=FRAC)
def test_convert_matches_exact(aw: tuple[int, list[int]], f_from: int, f_to: int) -> None:
    bits, (a,) = aw
    sat = SatCounter()
    want, saturated = ref_saturate(round_half_up(real(a, f_from) * 2**f_to), bits)
    assert q.convert(a, f_from, f_to, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


def test_convert_ties_and_saturation() -> None:
    sat = SatCounter()
    assert q.convert(3, 1, 0, site=SITE, sat=sat) == 2  # 1.5 -> 2
    assert q.convert(-3, 1, 0, site=SITE, sat=sat) == -1  # -1.5 -> -1
    assert q.convert(-1, 31, 0, site=SITE, sat=sat) == 0  # -2**-31 -> 0
    assert sat.total() == 0
    assert q.convert(INT32_MIN, 0, 1, site=SITE, sat=sat) == INT32_MIN
    assert q.convert(1, 0, 31, site=SITE, sat=sat) == INT32_MAX  # 1.0 does not fit Q0.31
    assert sat.as_dict() == {SITE: 2}


# ---------------------------------------------------------------------------------------
# add, sub, neg, abs
# ---------------------------------------------------------------------------------------


@FAST
@given(aw=bits_and_words(2))
def test_add_sub_match_exact(aw: tuple[int, list[int]]) -> None:
    bits, (a, b) = aw
    for op, exact in ((q.add, a + b), (q.sub, a - b)):
        sat = SatCounter()
        want, saturated = ref_saturate(exact, bits)
        assert op(a, b, bits=bits, site=SITE, sat=sat) == want
        assert sat.as_dict() == expected_counts(saturated)


def test_add_sub_edges() -> None:
    sat = SatCounter()
    assert q.add(INT32_MAX, INT32_MIN, site="ok", sat=sat) == -1
    assert q.sub(-1, INT32_MAX, site="ok", sat=sat) == INT32_MIN
    assert sat.total() == 0
    assert q.add(INT32_MAX, 1, site="hi", sat=sat) == INT32_MAX
    assert q.add(INT32_MIN, -1, site="lo", sat=sat) == INT32_MIN
    assert q.sub(INT32_MIN, 1, site="lo", sat=sat) == INT32_MIN
    assert q.sub(0, INT32_MIN, site="hi", sat=sat) == INT32_MAX
    assert q.add(100, 100, bits=8, site="w8", sat=sat) == 127
    assert q.sub(-100, 100, bits=8, site="w8", sat=sat) == -128
    assert sat.as_dict() == {"hi": 2, "lo": 2, "w8": 2}


@FAST
@given(aw=bits_and_words(1))
def test_neg_abs_match_exact(aw: tuple[int, list[int]]) -> None:
    bits, (a,) = aw
    for op, exact in ((q.neg, -a), (q.abs_, abs(a))):
        sat = SatCounter()
        want, saturated = ref_saturate(exact, bits)
        assert op(a, bits=bits, site=SITE, sat=sat) == want
        assert sat.as_dict() == expected_counts(saturated)


def test_neg_abs_of_word_min_saturate_and_count() -> None:
    sat = SatCounter()
    assert q.neg(INT32_MIN, site="neg", sat=sat) == INT32_MAX
    assert q.abs_(INT32_MIN, site="abs", sat=sat) == INT32_MAX
    assert q.neg(-128, bits=8, site="neg8", sat=sat) == 127
    assert sat.as_dict() == {"abs": 1, "neg": 1, "neg8": 1}
    assert q.neg(INT32_MAX, site="x", sat=sat) == INT32_MIN + 1
    assert q.abs_(INT32_MIN + 1, site="x", sat=sat) == INT32_MAX
    assert q.abs_(-5, site="x", sat=sat) == 5
    assert sat.count("x") == 0


# ---------------------------------------------------------------------------------------
# mul
# ---------------------------------------------------------------------------------------


@FAST
@given(aw=bits_and_words(2), fa=FRAC, fb=FRAC, fout=FRAC)
def test_mul_matches_exact(aw: tuple[int, list[int]], fa: int, fb: int, fout: int) -> None:
    bits, (a, b) = aw
    sat = SatCounter()
    exact = real(a, fa) * real(b, fb) * 2**fout
    want, saturated = ref_saturate(round_half_up(exact), bits)
    assert q.mul(a, b, fa, fb, fout, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


def test_mul_edges() -> None:
    sat = SatCounter()
    assert q.mul(-1, INT32_MIN, 0, 0, 0, site="m", sat=sat) == INT32_MAX  # 2**31
    assert q.mul(INT32_MIN, INT32_MIN, 31, 31, 31, site="m", sat=sat) == INT32_MAX  # 1.0
    assert q.mul(-128, -128, 7, 7, 7, bits=8, site="m8", sat=sat) == 127
    assert sat.as_dict() == {"m": 2, "m8": 1}
    sat.reset()
    assert q.mul(INT32_MIN, INT32_MAX, 31, 31, 31, site="m", sat=sat) == INT32_MIN + 1
    assert q.mul(INT32_MIN, 1, 0, 0, 0, site="m", sat=sat) == INT32_MIN
    assert q.mul(3, 1, 1, 0, 0, site="m", sat=sat) == 2  # 1.5 -> 2
    assert q.mul(-3, 1, 1, 0, 0, site="m", sat=sat) == -1  # -1.5 -> -1
    assert q.mul(-1, 1, 31, 31, 0, site="m", sat=sat) == 0  # -2**-62 -> 0
    assert q.mul(127, 127, 7, 7, 7, bits=8, site="m8", sat=sat) == 126
    assert q.mul(3, 5, 0, 0, 4, site="m", sat=sat) == 240  # fout > fa + fb: exact left shift
    assert sat.total() == 0


def test_operands_outside_word_range_are_rejected() -> None:
    sat = SatCounter()
    with pytest.raises(ValueError):
        q.mul(INT32_MAX + 1, 1, 0, 0, 0, site=SITE, sat=sat)
    with pytest.raises(ValueError):
        q.add(128, 0, bits=8, site=SITE, sat=sat)
    with pytest.raises(ValueError):
        q.mul(1, 1, 32, 0, 0, site=SITE, sat=sat)
    with pytest.raises(ValueError):
        q.add(1, 1, bits=7, site=SITE, sat=sat)
    with pytest.raises(TypeError):
        q.add(1.5, 1, site=SITE, sat=sat)  # type: ignore[arg-type]
    assert sat.total() == 0


# ---------------------------------------------------------------------------------------
# 64-bit accumulator and dot
# ---------------------------------------------------------------------------------------


def test_mac_and_acc_add_saturate_int64() -> None:
    sat = SatCounter()
    assert q.mac(INT64_MAX - 1, 1, 1, site="acc", sat=sat) == INT64_MAX
    assert q.mac(INT64_MAX, -1, 1, site="acc", sat=sat) == INT64_MAX - 1
    assert q.mac(0, INT32_MIN, INT32_MIN, site="acc", sat=sat) == 2**62
    assert sat.total() == 0
    assert q.mac(INT64_MAX, 1, 1, site="acc", sat=sat) == INT64_MAX
    assert q.mac(INT64_MIN, -1, 1, site="acc", sat=sat) == INT64_MIN
    assert q.mac(2**62, INT32_MIN, INT32_MIN, site="acc", sat=sat) == INT64_MAX
    assert q.acc_add(INT64_MIN, INT64_MIN, site="acc", sat=sat) == INT64_MIN
    assert q.acc_add(INT64_MAX, INT64_MIN, site="acc", sat=sat) == -1
    assert sat.as_dict() == {"acc": 4}


def test_dot_accumulator_saturates_in_order() -> None:
    # products: 2**62, 2**62 (saturates at INT64_MAX), -(2**62 - 2**31) twice, -2**32.
    # exact sum 0; two's complement wrap-around would also give 0; saturation gives -1.
    a = [INT32_MIN, INT32_MIN, INT32_MIN, INT32_MIN, -(2**16)]
    b = [INT32_MIN, INT32_MIN, INT32_MAX, INT32_MAX, 2**16]
    sat = SatCounter()
    assert q.dot(a, b, 0, 0, 0, site="d", sat=sat) == -1
    assert sat.as_dict() == {"d.acc": 1}


def test_dot_accumulator_and_output_saturation_counted_separately() -> None:
    sat = SatCounter()
    result = q.dot([INT32_MIN, INT32_MIN], [INT32_MIN, INT32_MIN], 31, 31, 31, site="d", sat=sat)
    assert result == INT32_MAX
    assert sat.as_dict() == {"d": 1, "d.acc": 1}
    sat.reset()
    neg = q.dot([INT32_MIN] * 3, [INT32_MAX] * 3, 31, 31, 0, site="d", sat=sat)
    assert neg == -2  # accumulator pinned at INT64_MIN = -2 * 2**62
    assert sat.as_dict() == {"d.acc": 1}


def test_dot_rounds_once() -> None:
    sat = SatCounter()
    # 0.5 + 0.5: rounding each term gives 1 + 1 = 2, rounding the sum gives exactly 1.
    assert q.dot([1, 1], [1, 1], 1, 0, 0, site="d", sat=sat) == 1
    each = [q.mul(1, 1, 1, 0, 0, site="m", sat=sat) for _ in range(2)]
    assert sum(each) == 2
    # large terms cancelling: 3900.37 * 1.0 - 3872.11 * 1.0 in Q12.19 x Q1.30 -> Q12.19
    f_t, f_g = QFormat(19), QFormat(30)
    a = [f_t.to_fixed(3900.37), f_t.to_fixed(-3872.11)]
    b = [f_g.to_fixed(0.999999999), f_g.to_fixed(1.000000001)]
    exact = sum(real(x, 19) * real(y, 30) for x, y in zip(a, b, strict=True)) * 2**19
    assert q.dot(a, b, 19, 30, 19, site="d", sat=sat) == round_half_up(exact)
    assert sat.total() == 0


def test_dot_empty_and_length_mismatch() -> None:
    sat = SatCounter()
    assert q.dot([], [], 3, 4, 5, site="d", sat=sat) == 0
    with pytest.raises(ValueError):
        q.dot([1, 2], [1], 0, 0, 0, site="d", sat=sat)


@FAST
@given(lists=bits_and_word_lists(), fa=FRAC, fb=FRAC, fout=FRAC)
def test_dot_matches_exact(
    lists: tuple[int, list[int], list[int]], fa: int, fb: int, fout: int
) -> None:
    bits, a, b = lists
    # Oracle: the int64 accumulator saturates after each term (list order).
    acc, acc_saturations = 0, 0
    for x, y in zip(a, b, strict=True):
        acc += x * y
        if not INT64_MIN <= acc <= INT64_MAX:
            acc = INT64_MAX if acc > 0 else INT64_MIN
            acc_saturations += 1
    exact = Fraction(acc, 2 ** (fa + fb)) * 2**fout
    if acc_saturations == 0:
        assert exact == sum(real(x, fa) * real(y, fb) for x, y in zip(a, b, strict=True)) * (
            2**fout
        )
    want, saturated = ref_saturate(round_half_up(exact), bits)
    sat = SatCounter()
    assert q.dot(a, b, fa, fb, fout, bits=bits, site=SITE, sat=sat) == want
    counts = expected_counts(saturated)
    if acc_saturations:
        counts[SITE + ".acc"] = acc_saturations
    assert sat.as_dict() == counts


# ---------------------------------------------------------------------------------------
# Division
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "b", "quot", "rem"),
    [
        (7, 2, 3, 1),
        (-7, 2, -3, -1),
        (7, -2, -3, 1),
        (-7, -2, 3, -1),
        (6, 3, 2, 0),
        (-6, 3, -2, 0),
        (1, 2, 0, 1),
        (-1, 2, 0, -1),
        (INT64_MIN, 1, INT64_MIN, 0),
        (INT64_MIN, 2, -(2**62), 0),
        (INT64_MAX, -1, -INT64_MAX, 0),
        (INT64_MIN, INT64_MAX, -1, -1),
    ],
)
def test_c_div_c_mod_cases(a: int, b: int, quot: int, rem: int) -> None:
    assert q.c_div(a, b) == quot
    assert q.c_mod(a, b) == rem


@FAST
@given(a=INT64, b=INT64)
def test_c_div_c_mod_truncate_toward_zero(a: int, b: int) -> None:
    if b == 0 or (a == INT64_MIN and b == -1):
        return
    quot, rem = q.c_div(a, b), q.c_mod(a, b)
    assert quot == math.trunc(Fraction(a, b))
    assert a == b * quot + rem
    assert abs(rem) < abs(b)
    assert rem == 0 or (rem < 0) == (a < 0)


def test_c_div_undefined_cases_raise() -> None:
    with pytest.raises(ZeroDivisionError):
        q.c_div(5, 0)
    with pytest.raises(ZeroDivisionError):
        q.c_mod(5, 0)
    with pytest.raises(OverflowError):
        q.c_div(INT64_MIN, -1)
    with pytest.raises(ValueError):
        q.c_div(INT64_MAX + 1, 3)


def test_div_truncates_and_saturates() -> None:
    sat = SatCounter()
    assert q.div(-7, 2, site="v", sat=sat) == -3  # not floor (-4)
    assert q.div(7, -2, site="v", sat=sat) == -3
    assert q.div(2**40, 2**10, site="v", sat=sat) == 2**30
    assert sat.total() == 0
    assert q.div(INT64_MIN, -1, site="v", sat=sat) == INT32_MAX
    assert q.div(INT64_MIN, 1, site="v", sat=sat) == INT32_MIN
    assert q.div(40000, 1, bits=16, site="v16", sat=sat) == 32767
    assert sat.as_dict() == {"v": 2, "v16": 1}


def test_division_by_zero_has_defined_result() -> None:
    sat = SatCounter()
    assert q.div(7, 0, site="v", sat=sat) == INT32_MAX
    assert q.div(-7, 0, site="v", sat=sat) == INT32_MIN
    assert q.div(0, 0, site="v", sat=sat) == INT32_MAX
    assert q.qdiv(5, 0, 3, 4, 5, site="qd", sat=sat) == INT32_MAX
    assert q.qdiv(-5, 0, 3, 4, 5, site="qd", sat=sat) == INT32_MIN
    assert q.qdiv(0, 0, 3, 4, 5, site="qd", sat=sat) == INT32_MAX
    assert q.qdiv(-1, 0, 0, 0, 0, bits=16, site="qd", sat=sat) == -32768
    assert q.qdiv(1, 0, 0, 0, 0, bits=16, site="qd", sat=sat) == 32767
    assert sat.as_dict() == {"qd.div0": 5, "v.div0": 3}


def test_qdiv_edges() -> None:
    sat = SatCounter()
    assert q.qdiv(-7, 2, 0, 0, 0, site="qd", sat=sat) == -3
    assert q.qdiv(7, -2, 0, 0, 0, site="qd", sat=sat) == -3
    assert q.qdiv(1, 3, 0, 0, 31, site="qd", sat=sat) == 715827882  # trunc(2**31 / 3)
    assert q.qdiv(-1, 3, 0, 0, 31, site="qd", sat=sat) == -715827882
    assert q.qdiv(3, 1, 31, 0, 0, site="qd", sat=sat) == 0  # divisor scaled, k < 0
    assert q.qdiv(-(2**30), 2**30, 30, 30, 31, site="qd", sat=sat) == INT32_MIN  # -1.0 fits
    assert sat.total() == 0
    assert q.qdiv(1, 1, 0, 0, 31, site="qd", sat=sat) == INT32_MAX  # 1.0 in Q0.31
    assert q.qdiv(INT32_MIN, -1, 0, 0, 0, site="qd", sat=sat) == INT32_MAX
    # numerator a * 2**62 overflows int64: one saturation, sign of the quotient
    assert q.qdiv(INT32_MAX, 1, 0, 31, 31, site="qd", sat=sat) == INT32_MAX
    assert q.qdiv(INT32_MIN, -1, 0, 31, 31, site="qd", sat=sat) == INT32_MAX
    assert q.qdiv(-(2**30), INT32_MAX, 0, 31, 31, site="qd", sat=sat) == INT32_MIN
    assert sat.as_dict() == {"qd": 5}


@FAST
@given(aw=bits_and_words(2), fa=FRAC, fb=FRAC, fout=FRAC)
def test_qdiv_matches_exact(aw: tuple[int, list[int]], fa: int, fb: int, fout: int) -> None:
    bits, (a, b) = aw
    sat = SatCounter()
    if b == 0:
        want = hi_of(bits) if a >= 0 else lo_of(bits)
        assert q.qdiv(a, b, fa, fb, fout, bits=bits, site=SITE, sat=sat) == want
        assert sat.as_dict() == {SITE + ".div0": 1}
        return
    exact = real(a, fa) / real(b, fb) * 2**fout
    want, saturated = ref_saturate(math.trunc(exact), bits)
    assert q.qdiv(a, b, fa, fb, fout, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


@FAST
@given(num=INT64, den=INT64, bits=BITS)
def test_div_matches_exact(num: int, den: int, bits: int) -> None:
    sat = SatCounter()
    if den == 0:
        want = hi_of(bits) if num >= 0 else lo_of(bits)
        assert q.div(num, den, bits=bits, site=SITE, sat=sat) == want
        assert sat.as_dict() == {SITE + ".div0": 1}
        return
    want, saturated = ref_saturate(math.trunc(Fraction(num, den)), bits)
    assert q.div(num, den, bits=bits, site=SITE, sat=sat) == want
    assert sat.as_dict() == expected_counts(saturated)


# ---------------------------------------------------------------------------------------
# Saturation counter
# ---------------------------------------------------------------------------------------


def test_counter_is_zero_when_nothing_saturates() -> None:
    sat = SatCounter()
    q.mul(1000, -2000, 10, 10, 10, site="a", sat=sat)
    q.add(5, -7, site="b", sat=sat)
    q.dot([1, 2, 3], [4, 5, 6], 0, 0, 0, site="c", sat=sat)
    q.qdiv(1, 2, 0, 0, 4, site="d", sat=sat)
    q.convert(INT32_MIN, 4, 2, site="e", sat=sat)
    assert sat.total() == 0
    assert sat.as_dict() == {}
    assert len(sat) == 0
    assert sat.count("a") == 0
    assert "a" not in sat


def test_counter_counts_per_site() -> None:
    sat = SatCounter()
    q.add(INT32_MAX, 1, site="rlse.theta", sat=sat)
    q.add(INT32_MAX, 1, site="rlse.theta", sat=sat)
    q.add(INT32_MAX, 0, site="rlse.theta", sat=sat)  # no saturation
    q.mul(INT32_MIN, -1, 0, 0, 0, site="ctrl.tau", sat=sat)
    q.mul_vec([INT32_MIN, 0, INT32_MIN], [-1, 0, -1], 0, 0, 0, site="vec", sat=sat)
    assert sat.as_dict() == {"ctrl.tau": 1, "rlse.theta": 2, "vec": 2}
    assert sat["rlse.theta"] == 2
    assert sat.count("rlse.theta") == 2
    assert sat.count("nowhere") == 0
    assert sat.total() == 5
    assert sorted(sat) == ["ctrl.tau", "rlse.theta", "vec"]
    snapshot = sat.as_dict()
    sat.hit("rlse.theta")
    assert snapshot["rlse.theta"] == 2  # as_dict is a copy
    sat.reset()
    assert sat.total() == 0 and sat.as_dict() == {}


# ---------------------------------------------------------------------------------------
# Vectorised == scalar
# ---------------------------------------------------------------------------------------


def scalar_map(
    fn: Callable[..., int], *columns: list[int], **kwargs: int
) -> tuple[list[int], dict[str, int]]:
    sat = SatCounter()
    out = [fn(*args, site=SITE, sat=sat, **kwargs) for args in zip(*columns, strict=True)]
    return out, sat.as_dict()


def vector_call(
    fn: Callable[..., np.ndarray], *arrays: list[int], **kwargs: int
) -> tuple[list[int], dict[str, int]]:
    sat = SatCounter()
    out = fn(*(np.asarray(x, dtype=np.int64) for x in arrays), site=SITE, sat=sat, **kwargs)
    assert out.dtype == np.int64
    return out.tolist(), sat.as_dict()


@FAST
@given(lists=bits_and_word_lists(12), fa=FRAC, fb=FRAC, fout=FRAC)
def test_mul_vec_equals_scalar(
    lists: tuple[int, list[int], list[int]], fa: int, fb: int, fout: int
) -> None:
    bits, a, b = lists
    want = scalar_map(lambda x, y, **k: q.mul(x, y, fa, fb, fout, **k), a, b, bits=bits)
    got = vector_call(lambda x, y, **k: q.mul_vec(x, y, fa, fb, fout, **k), a, b, bits=bits)
    assert got == want


@FAST
@given(lists=bits_and_word_lists(12))
def test_add_sub_vec_equal_scalar(lists: tuple[int, list[int], list[int]]) -> None:
    bits, a, b = lists
    assert vector_call(q.add_vec, a, b, bits=bits) == scalar_map(q.add, a, b, bits=bits)
    assert vector_call(q.sub_vec, a, b, bits=bits) == scalar_map(q.sub, a, b, bits=bits)


@FAST
@given(lists=bits_and_word_lists(12), f_from=FRAC, f_to=FRAC)
def test_convert_vec_equals_scalar(
    lists: tuple[int, list[int], list[int]], f_from: int, f_to: int
) -> None:
    bits, a, _ = lists
    want = scalar_map(lambda x, **k: q.convert(x, f_from, f_to, **k), a, bits=bits)
    got = vector_call(lambda x, **k: q.convert_vec(x, f_from, f_to, **k), a, bits=bits)
    assert got == want


@FAST
@given(xs=st.lists(INT64, max_size=12), s=st.integers(0, 63), bits=BITS)
def test_narrow_saturate_vec_equal_scalar(xs: list[int], s: int, bits: int) -> None:
    want = scalar_map(lambda x, **k: q.narrow(x, s, **k), xs, bits=bits)
    assert vector_call(lambda x, **k: q.narrow_vec(x, s, **k), xs, bits=bits) == want
    assert vector_call(q.saturate_vec, xs, bits=bits) == scalar_map(q.saturate, xs, bits=bits)


def test_vec_counts_saturated_elements_and_rejects_bad_input() -> None:
    sat = SatCounter()
    out = q.add_vec([INT32_MAX, INT32_MIN, 1, INT32_MAX], [1, -1, 1, 1], site="v", sat=sat)
    assert out.tolist() == [INT32_MAX, INT32_MIN, 2, INT32_MAX]
    assert sat.as_dict() == {"v": 3}
    with pytest.raises(TypeError):
        q.add_vec(np.array([1.0]), np.array([1.0]), site="v", sat=sat)
    with pytest.raises(ValueError):
        q.add_vec([128], [0], bits=8, site="v", sat=sat)
    with pytest.raises(ValueError):  # would wrap to -1 if cast before the range check
        q.add_vec(np.array([2**64 - 1], dtype=np.uint64), [0], site="v", sat=sat)


# ---------------------------------------------------------------------------------------
# lincomb: the firmware's mixed-format multiply-accumulate
# ---------------------------------------------------------------------------------------

_word32 = st.integers(min_value=INT32_MIN, max_value=INT32_MAX)
_frac = st.integers(min_value=0, max_value=31)
_term = st.one_of(st.tuples(_word32, _frac), st.tuples(_word32, _frac, _word32, _frac))


def _lincomb_oracle(terms, fout: int) -> int:
    """Exact rational sum, each term aligned without loss, rounded half up, saturated."""
    top = max(t[1] + t[3] if len(t) == 4 else t[1] for t in terms)
    acc = 0
    for t in terms:
        value, frac = (t[0] * t[2], t[1] + t[3]) if len(t) == 4 else (t[0], t[1])
        aligned = value * 2 ** (top - frac)
        aligned = max(INT64_MIN, min(INT64_MAX, aligned))
        acc = max(INT64_MIN, min(INT64_MAX, acc + aligned))
    exact = Fraction(acc, 2**top) * 2**fout
    return max(INT32_MIN, min(INT32_MAX, math.floor(exact + Fraction(1, 2))))


@settings(max_examples=300, deadline=None)
@given(st.lists(_term, min_size=1, max_size=6), st.integers(min_value=0, max_value=31))
def test_lincomb_matches_exact_arithmetic(terms, fout):
    sat = SatCounter()
    assert q.lincomb(terms, fout, site="s", sat=sat) == _lincomb_oracle(terms, fout)


def test_lincomb_keeps_cancelling_products_exact():
    """Two ~3900 N m fast terms cancelling to ~28 N m: one rounding, at the end."""
    sat = SatCounter()
    k1, k2, eps1, eps2 = 3900 * 2**14 + 3, -3872 * 2**14 - 1, 2**31 - 5, 2**31 - 7
    got = q.lincomb([(k1, 14, eps1, 31), (k2, 14, eps2, 31)], 24, site="tau_fast", sat=sat)
    exact = Fraction(k1 * eps1 + k2 * eps2, 2**45) * 2**24
    assert got == math.floor(exact + Fraction(1, 2)) and sat.total() == 0


def test_lincomb_counts_word_saturation_at_its_site():
    sat = SatCounter()
    assert q.lincomb([(INT32_MAX, 0), (INT32_MAX, 0)], 0, site="torque", sat=sat) == INT32_MAX
    assert sat.as_dict() == {"torque": 1}


def test_to_fixed_equals_the_exact_rational_rounding() -> None:
    """The double-precision path of to_fixed is exact: it equals floor(|x| 2^f + 1/2) with
    the sign, formed in Fraction, on random values, exact ties, tiny and huge values."""
    import random
    from fractions import Fraction

    def exact(q: QFormat, x: float) -> int:
        magnitude = math.floor(abs(Fraction(x)) * (1 << q.frac_bits) + Fraction(1, 2))
        return min(max(magnitude if x >= 0 else -magnitude, q.min_int), q.max_int)

    rng = random.Random(2026)
    for frac in (0, 1, 15, 24, 31):
        q = QFormat(frac_bits=frac, bits=32)
        values = [0.0, -0.0, 5e-324, -5e-324, 1e300, -1e300, 2.0**52, -(2.0**53) - 2,
                  q.max_value, q.min_value, q.max_value + q.resolution / 2]
        for _ in range(3000):
            values.append(math.ldexp(rng.randint(-2**53, 2**53), rng.randint(-60, 20)))
            word = rng.randint(-2**31, 2**31)
            values += [math.ldexp(word + 0.5, -frac), math.ldexp(word, -frac - 1)]
        mismatches = [(x, q.to_fixed(x), exact(q, x)) for x in values
                      if q.to_fixed(x) != exact(q, x)]
        assert not mismatches, f"{q}: {mismatches[:3]}"
