"""core/trig.c against reference/fixed/trig.py, bit for bit, on a million angles.

The generated C (compiled with UBSan and ASan) computes sine and cosine of random angles, of
every angle near the octant boundaries and of a dense sweep; each must equal ``sin_cos_vec``.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.generate import generate
from reference.fixed import trig
from reference.fixed.plan import ScalingPlan

GOLDEN_PLAN = Path(__file__).parent / "golden" / "paper-two-link" / "plan.json"


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trig")
    generate("paper-two-link", "host", folder / "fw", ScalingPlan.load(GOLDEN_PLAN),
             adaptation="paper")
    binary = folder / "trig_driver"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion",
                    "-Wsign-conversion", "-Werror", "-O2", "-g",
                    "-fsanitize=undefined,address", "-fno-sanitize-recover=all",
                    f"-I{folder / 'fw' / 'core'}", str(folder / "fw" / "core" / "trig.c"),
                    str(Path(__file__).parent / "c" / "trig_driver.c"), "-o", str(binary)],
                   check=True)
    return binary


def angles() -> np.ndarray:
    rng = np.random.default_rng(11)
    edges = (np.arange(9, dtype=np.int64)[:, None] * 2**29
             + np.arange(-2000, 2001, dtype=np.int64)[None, :]).ravel() % 2**32
    sweep = np.arange(0, 2**32, 2**32 // 2**19 + 7, dtype=np.int64)
    random = rng.integers(0, 2**32, size=2**19, dtype=np.int64)
    return np.concatenate([edges, sweep, random]).astype(np.uint32)


def test_c_sin_cos_equals_the_python_definition(driver):
    a = angles()
    completed = subprocess.run([str(driver)], input=a.astype("<u4").tobytes(),
                               capture_output=True, check=True)
    got = np.frombuffer(completed.stdout, dtype="<i4").reshape(-1, 2)
    s, c = trig.sin_cos_vec(a.astype(np.int64))
    assert len(got) == len(a)
    mismatch = np.nonzero((got[:, 0] != s) | (got[:, 1] != c))[0]
    assert mismatch.size == 0, (f"angle {int(a[mismatch[0]])}: C {tuple(got[mismatch[0]])}, "
                                f"Python {(int(s[mismatch[0]]), int(c[mismatch[0]]))}")
