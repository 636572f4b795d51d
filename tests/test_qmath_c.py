"""core/qmath.h against reference/fixed/qformat.py, operation by operation, at the extremes.

Random and extreme operands (INT32_MIN, products that overflow an int64 sum, alignments that
overflow, zero divisors) go through the C (compiled with UBSan and ASan) and through the Python
definition; values and saturation counts must agree exactly, including the specialised
q_dot / q_acc_dot / q_add_product / q_convert, which must equal q_lincomb of the same terms.
"""

from __future__ import annotations

import random
import subprocess
from pathlib import Path

import pytest

from codegen.render import templates_root
from reference.fixed import qformat as q

EXTREMES = [q.INT32_MIN, q.INT32_MIN + 1, -1, 0, 1, q.INT32_MAX - 1, q.INT32_MAX, 3, -3]


#: the 64/32 division each build runs: the host's own, two 32-bit divisions by 16-bit digits
#: (the Cortex-M4, M33, RV32 and i386 builds), the digits from a reciprocal with no divide at
#: all (the Cortex-M0+ build)
DIVISIONS = {"native": [], "div32": ["-DQMATH_DIV64=0"],
             "div16": ["-DQMATH_DIV64=0", "-DQMATH_DIV32=0"]}


@pytest.fixture(scope="module", params=list(DIVISIONS))
def driver(request, tmp_path_factory):
    """The driver as built for this host, and with each 32-bit core's division."""
    folder = tmp_path_factory.mktemp("qmath")
    binary = folder / f"qmath_driver_{request.param}"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O1", "-g",
                    "-fsanitize=undefined,address", "-fno-sanitize-recover=all",
                    *DIVISIONS[request.param],
                    f"-I{templates_root() / 'core'}", str(Path(__file__).parent / "c" /
                                                          "qmath_driver.c"),
                    "-o", str(binary)], check=True)
    return binary


def word(rng: random.Random) -> int:
    return rng.choice(EXTREMES) if rng.random() < 0.3 else rng.randint(q.INT32_MIN, q.INT32_MAX)


def python_counts(sat: q.SatCounter, site: str = "s") -> tuple[int, int, int, int]:
    return (sat.count(site), sat.count(site + ".acc"), sat.count(site + ".align"),
            sat.count(site + ".div0"))


def cases(seed: int = 7, count: int = 3000):
    rng = random.Random(seed)
    for _ in range(count):
        kind = rng.choice("LDSPQC")
        fout = rng.randint(0, 31)
        if kind == "L":
            terms = []
            for _ in range(rng.randint(1, 6)):
                if rng.random() < 0.4:
                    terms.append((word(rng), rng.randint(0, 31)))
                else:
                    terms.append((word(rng), rng.randint(0, 31), word(rng), rng.randint(0, 31)))
            text = f"L {len(terms)} {fout} " + " ".join(
                f"{t[0]} 1 {t[1]} 0" if len(t) == 2 else f"{t[0]} {t[2]} {t[1] + t[3]} 0"
                for t in terms)
            sat = q.SatCounter()
            yield text, (q.lincomb(terms, fout, site="s", sat=sat), *python_counts(sat))
        elif kind in "DS":      # S: q_acc_dot over strided rows, two parts in one accumulator
            fa, fb = rng.randint(0, 31), rng.randint(0, 31)
            pairs = [(word(rng), word(rng)) for _ in range(rng.randint(1, 6))]
            text = f"{kind} {len(pairs)} {fa + fb} {fout} " + " ".join(f"{a} {b}"
                                                                       for a, b in pairs)
            sat = q.SatCounter()
            value = q.lincomb([(a, fa, b, fb) for a, b in pairs], fout, site="s", sat=sat)
            yield text, (value, *python_counts(sat))
        elif kind == "P":
            x, fx = word(rng), rng.randint(0, 31)
            a, fa, b, fb = word(rng), rng.randint(0, 31), word(rng), rng.randint(0, 31)
            neg = rng.randint(0, 1)
            if rng.random() < 0.5:
                fout = fx            # the shape of the Theta, P and Gauss-Jordan updates
            text = f"P {x} {fx} {a} {b} {fa + fb} {neg} {fout}"
            sat = q.SatCounter()
            value = q.lincomb([(x, fx), (-a if neg else a, fa, b, fb)], fout, site="s", sat=sat)
            yield text, (value, *python_counts(sat))
        elif kind == "C":
            x, f_from = word(rng), rng.randint(0, 31)
            sat = q.SatCounter()
            value = q.lincomb([(x, f_from)], fout, site="s", sat=sat)
            yield f"C {x} {f_from} {fout}", (value, *python_counts(sat))
        else:
            a, fa, b, fb = word(rng), rng.randint(0, 31), word(rng), rng.randint(0, 31)
            if rng.random() < 0.1:
                b = 0
            elif rng.random() < 0.5:         # quotients near 2^31 and 2^32, divisors of any size
                b = rng.choice((1, -1)) * rng.randint(1, 2**rng.randint(1, 31))
                fout = max(0, min(31, fa - fb + 31 + (b.bit_length() - a.bit_length())
                                  + rng.randint(-2, 2)))
            sat = q.SatCounter()
            value = q.qdiv(a, b, fa, fb, fout, site="s", sat=sat)
            yield f"Q {a} {fa} {b} {fb} {fout}", (value, *python_counts(sat))


def division_cases(seed: int = 5, count: int = 4000):
    """q_udiv64_32's operands n < d 2^32: divisors at the edges of the 16-bit digits and of
    the reciprocal table's intervals (2^15 + 2^7 k after normalising) and random ones of
    every length; dividends at 0, just below d 2^32 and random. Expected: Python's n // d."""
    rng = random.Random(seed)
    edges = [1, 2, 3, 2**15 - 1, 2**15, 2**15 + 1, 2**16 - 1, 2**16, 2**16 + 1, 2**31 - 1,
             2**31, 2**31 + 1, 2**32 - 1, 2**32 - 2, 0xFFFF0000, 0x80007FFF, 0xFFFF8000]
    for _ in range(count):
        pick = rng.random()
        if pick < 0.3:
            d = rng.choice(edges)
        elif pick < 0.5:        # a table interval's edge, at any normalising shift
            d = (2**15 + 2**7 * rng.randint(0, 255) + rng.choice((-1, 0, 1))) << 16
            d = max(1, min(2**32 - 1, d >> rng.randint(0, 31)))
        else:
            d = rng.randint(1, 2**rng.randint(1, 32) - 1)
        top = d * 2**32 - 1
        n = rng.choice((0, top, top - rng.randint(0, 2**32), rng.randint(0, top),
                        rng.randint(0, 2**32 - 1)))
        yield f"U {n} {d}", (n // d, 0, 0, 0, 0)


def test_the_64_32_division_is_exact(driver):
    """q_udiv64_32 on every build's path, against Python's integer division (UBSan watching
    the 32-bit products of the reciprocal path)."""
    batch = list(division_cases())
    completed = subprocess.run([str(driver)], input="\n".join(t for t, _ in batch) + "\n",
                               capture_output=True, text=True, check=True)
    lines = completed.stdout.splitlines()
    assert len(lines) == len(batch)
    for (text, expected), line in zip(batch, lines, strict=True):
        got = tuple(int(v) for v in line.split())
        assert got == expected, f"{text}: C {got}, Python {expected}"


def test_qmath_equals_qformat_at_the_extremes(driver):
    batch = list(cases())
    completed = subprocess.run([str(driver)], input="\n".join(t for t, _ in batch) + "\n",
                               capture_output=True, text=True, check=True)
    lines = completed.stdout.splitlines()
    assert len(lines) == len(batch)
    saturating = 0
    for (text, expected), line in zip(batch, lines, strict=True):
        got = tuple(int(v) for v in line.split())
        assert got == expected, f"{text}: C {got}, Python {expected}"
        saturating += any(expected[1:])
    assert saturating > 300          # the extremes really exercised the saturation paths


MUL_ONE_PLUS_DRIVER = r"""
#include <stdio.h>
#include "qmath.h"
int main(void)
{
    long x;
    long j;
    int t;
    while (scanf("%ld %ld %d", &x, &j, &t) == 3) {
        uint32_t counter = 0u;
        int32_t r = q_mul_one_plus((int32_t)x, (int32_t)j, t, &counter);
        printf("%ld %lu\n", (long)r, (unsigned long)counter);
    }
    return 0;
}
"""


def test_mul_one_plus_equals_the_narrowed_product(tmp_path):
    """q_mul_one_plus(x, j, t) (the RLSE's division by the forgetting factor, 1 / gamma = 1 +
    j / 2^t) equals qformat's narrowing of the exact product x k by s = 30 bits, k = (2^t + j)
    2^(30 - t), value and saturation count, for every t and extreme x and j (UBSan, ASan)."""
    source = tmp_path / "mul_one_plus.c"
    source.write_text(MUL_ONE_PLUS_DRIVER)
    binary = tmp_path / "mul_one_plus"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O1",
                    "-fsanitize=undefined,address", "-fno-sanitize-recover=all",
                    f"-I{templates_root() / 'core'}", str(source), "-o", str(binary)],
                   check=True)
    rng = random.Random(3)
    batch = []
    for t in range(1, 16):
        for j in {0, 1, 2 ** t - 1, rng.randrange(2 ** t)}:
            batch += [(x, j, t) for x in EXTREMES + [word(rng) for _ in range(40)]]
    completed = subprocess.run([str(binary)], input="".join(f"{x} {j} {t}\n" for x, j, t in batch),
                               capture_output=True, text=True, check=True)
    got = [tuple(int(v) for v in line.split()) for line in completed.stdout.splitlines()]
    assert len(got) == len(batch)
    for (x, j, t), (value, count) in zip(batch, got, strict=True):
        sat = q.SatCounter()
        expected = q.narrow(x * ((2 ** t + j) << (30 - t)), 30, site="s", sat=sat)
        assert (value, count) == (expected, sat.count("s")), (x, j, t)
