"""The integer backend's fast paths against the specification they shortcut.

``FixedBackend.lincomb`` and ``FixedBackend.divide`` compute the common case themselves
(``reference/fixed/backend.py``) and hand everything else to ``qformat.lincomb`` /
``qformat.qdiv``, the bit-exact definition of the firmware's arithmetic. The oracle here is
that definition, called directly on the same operands: the result and every saturation count
must be the same, for random terms of every shape the program uses and for the extreme words
that make the accumulator or the alignment saturate.
"""

from __future__ import annotations

import random

import pytest

from reference.fixed import qformat
from reference.fixed.backend import FixedBackend, FloatBackend
from reference.fixed.qformat import INT32_MAX, INT32_MIN, INT64_MAX, SatCounter

SITE = "s"
CASES = 20_000
#: words drawn often: the extremes and small values (where saturation and ties live)
SPECIAL = (INT32_MIN, INT32_MIN + 1, -1, 0, 1, INT32_MAX - 1, INT32_MAX)


def random_word(rng: random.Random) -> int:
    kind = rng.random()
    if kind < 0.2:
        return rng.choice(SPECIAL)
    if kind < 0.4:
        return rng.randint(-1000, 1000)
    return rng.randint(INT32_MIN, INT32_MAX)


def random_terms(rng: random.Random, wide: bool = False) -> list[tuple]:
    """1 to 7 terms, singles and products; ``wide``: singles anywhere in int64 with up to 62
    fraction bits (the accumulator and the alignment then saturate often)."""
    out = []
    for _ in range(rng.randint(1, 7)):
        if rng.random() < 0.5:
            out.append((random_word(rng), rng.randint(0, 31), random_word(rng),
                        rng.randint(0, 31)))
        elif wide:
            out.append((rng.randint(-2**63, 2**63 - 1), rng.randint(0, 62)))
        else:
            out.append((random_word(rng), rng.randint(0, 31)))
    return out


def both_lincombs(term_list, fout: int, bits: int = 32):
    """(fast result, its counts), (specification result, its counts)."""
    backend = FixedBackend({SITE: fout}, bits=bits)
    fast = backend.lincomb(SITE, term_list)
    sat = SatCounter()
    exact = qformat.lincomb(term_list, fout, bits=bits, site=SITE, sat=sat)
    return (fast, backend.sat.as_dict()), (exact, sat.as_dict())


def test_lincomb_equals_the_specification():
    rng = random.Random(17)
    for _ in range(CASES):
        term_list, fout, bits = random_terms(rng), rng.randint(0, 31), rng.randint(8, 32)
        fast, exact = both_lincombs(term_list, fout, bits)
        assert fast == exact, (term_list, fout, bits)


def test_lincomb_equals_the_specification_on_wide_operands():
    """Singles up to int64 (beyond any word): the fast path must hand the saturating sums to
    the specification."""
    rng = random.Random(18)
    saturated = 0
    for _ in range(CASES):
        term_list, fout = random_terms(rng, wide=True), rng.randint(0, 31)
        fast, exact = both_lincombs(term_list, fout)
        assert fast == exact, (term_list, fout)
        saturated += any(site != SITE for site in exact[1])
    assert saturated > CASES // 10           # the saturating paths were exercised


@pytest.mark.parametrize("term_list, counted", [
    # (-2^31)^2 = 2^62, twice: 2^63 leaves int64 -> accumulator saturation
    ([(INT32_MIN, 0, INT32_MIN, 0), (INT32_MIN, 0, INT32_MIN, 0)], f"{SITE}.acc"),
    ([(INT32_MIN, 0, INT32_MIN, 0)] * 3, f"{SITE}.acc"),
    # a coarse word aligned 62 bits up leaves int64 -> alignment saturation
    ([(INT32_MAX, 0), (1, 31, 1, 31)], f"{SITE}.align"),
    ([(1, 31, 1, 31), (5, 2), (INT32_MIN, 0)], f"{SITE}.align"),
])
def test_saturating_sums_are_counted_as_the_specification_counts_them(term_list, counted):
    fast, exact = both_lincombs(term_list, 0)
    assert fast == exact
    assert fast[1].get(counted, 0) >= 1


def test_one_shape_sums_equal_the_specification():
    """``product`` and ``add_product`` (``lincomb`` of one product, of a word and a product,
    without the term list) against ``qformat.lincomb`` on the same terms: result and counts,
    on words and on wide words that make the alignment and the accumulator saturate."""
    rng = random.Random(20)
    saturated = 0
    for case in range(CASES):
        bits, fout = rng.randint(8, 32), rng.randint(0, 31)
        a, fa, b, fb = random_word(rng), rng.randint(0, 31), random_word(rng), rng.randint(0, 31)
        if case % 2:
            value, fv = rng.randint(-2**63, 2**63 - 1), rng.randint(0, 62)
        else:
            value, fv = random_word(rng), rng.randint(0, 31)
        for name, args, terms in (("product", (a, fa, b, fb), [(a, fa, b, fb)]),
                                  ("add_product", (value, fv, a, fa, b, fb),
                                   [(value, fv), (a, fa, b, fb)])):
            backend = FixedBackend({SITE: fout}, bits=bits)
            fast = getattr(backend, name)(SITE, *args)
            sat = SatCounter()
            exact = qformat.lincomb(terms, fout, bits=bits, site=SITE, sat=sat)
            assert (fast, backend.sat.as_dict()) == (exact, sat.as_dict()), (name, args, fout)
            saturated += any(site != SITE for site in sat.as_dict())
    assert saturated > CASES // 20           # the alignment/accumulator paths were exercised


def test_one_shape_sums_go_through_a_subclass_lincomb():
    """A backend that overrides ``lincomb`` (opcount's counting one, the bench's qformat-only
    one) sees ``product`` and ``add_product`` as calls of its ``lincomb``."""
    seen = []

    class Recording(FixedBackend):
        def lincomb(self, site, terms):
            seen.append((site, list(terms)))
            return super().lincomb(site, terms)

    backend = Recording({SITE: 4})
    assert backend.product(SITE, 3, 2, 5, 1) == FixedBackend({SITE: 4}).product(SITE, 3, 2, 5, 1)
    backend.add_product(SITE, 7, 4, 3, 2, 5, 1)
    assert seen == [(SITE, [(3, 2, 5, 1)]), (SITE, [(7, 4), (3, 2, 5, 1)])]
    floats = FloatBackend()
    assert floats.product(SITE, 1.5, None, -2.0, None) == floats.lincomb(SITE, [(1.5, None, -2.0,
                                                                                 None)])
    assert floats.add_product(SITE, 0.25, None, 1.5, None, 2.0, None) == 3.25


def test_word_saturation_is_counted_at_the_site():
    fast, exact = both_lincombs([(INT32_MAX, 0), (INT32_MAX, 0)], 0)
    assert fast == exact == (INT32_MAX, {SITE: 1})


def test_a_sum_at_the_int64_edge_is_exact_or_counted():
    """2^62 + (2^62 - 1) = INT64_MAX fits the accumulator; one more does not."""
    assert 2**62 + (2**31 - 1) * (2**31 + 1) == INT64_MAX
    edge = [(INT32_MIN, 31, INT32_MIN, 31), (2**31 - 1, 31, 2**31 + 1, 31)]
    fast, exact = both_lincombs(edge, 0)
    assert fast == exact == (2, {})                     # round(INT64_MAX / 2^62)
    fast, exact = both_lincombs([*edge, (1, 62)], 0)
    assert fast == exact == (2, {f"{SITE}.acc": 1})


def test_unknown_site_and_empty_sum_fail_as_before():
    backend = FixedBackend({SITE: 3})
    with pytest.raises(KeyError, match="no entry for signal 'nowhere'"):
        backend.lincomb("nowhere", [(1, 0)])
    with pytest.raises(ValueError):
        qformat.lincomb([], 3, site=SITE, sat=SatCounter())
    with pytest.raises(ValueError):
        backend.lincomb(SITE, [])


def test_divide_equals_the_specification():
    rng = random.Random(19)
    for _ in range(CASES):
        bits = rng.randint(8, 32)
        low, high = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        num = max(low, min(high, random_word(rng)))
        den = max(low, min(high, random_word(rng))) if rng.random() > 0.05 else 0
        fnum, fden, fout = rng.randint(0, 31), rng.randint(0, 31), rng.randint(0, 31)
        backend = FixedBackend({SITE: fout}, bits=bits)
        fast = backend.divide(SITE, num, fnum, den, fden)
        sat = SatCounter()
        exact = qformat.qdiv(num, den, fnum, fden, fout, bits=bits, site=SITE, sat=sat)
        assert (fast, backend.sat.as_dict()) == (exact, sat.as_dict()), (num, den, bits)


def test_divide_by_zero_and_bad_operands_as_the_specification():
    backend = FixedBackend({SITE: 10})
    assert backend.divide(SITE, -5, 3, 0, 4) == INT32_MIN
    assert backend.sat.as_dict() == {f"{SITE}.div0": 1}
    with pytest.raises(ValueError, match="outside the 32-bit word range"):
        backend.divide(SITE, 2**31, 0, 3, 0)
    with pytest.raises(ValueError, match="frac_bits 32"):
        backend.divide(SITE, 1, 32, 3, 0)
