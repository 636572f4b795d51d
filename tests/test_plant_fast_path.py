"""The plant's written-out paths for three joints against the loops they replace, to the bit.

``ArmDynamics._acceleration_3`` and ``reference.plant._rk4_3`` are the paper arm's (three
joints) forward dynamics and RK4 period written out for speed (the HIL plant's hot path); the
oracle is the general loop code (``_acceleration_loops``, ``_rk4_loops``) on the same floats,
which must give the very same bits, so that every record, figure and paper table stays put.
The loops themselves are checked against the Lagrangian model in ``tests/test_dynamics.py``.
"""

from __future__ import annotations

import math
import random

import pytest

from reference.arm import load_arm
from reference.dynamics import ArmDynamics
from reference.plant import _rk4_3, _rk4_loops


def bits(values) -> list[tuple[float, float]]:
    """Each float with its sign (so that 0.0 and -0.0 differ)."""
    return [(v, math.copysign(1.0, v)) for v in values]


def random_state(rng: random.Random, size: int, n: int):
    x = [rng.uniform(-4.0, 4.0) for _ in range(size)]
    v = [rng.uniform(-20.0, 20.0) for _ in range(size)]
    tau = [rng.uniform(-500.0, 500.0) for _ in range(n)]
    if rng.random() < 0.2:                       # signed zeros, as at rest
        x[rng.randrange(size)] = rng.choice([0.0, -0.0])
        v[rng.randrange(size)] = rng.choice([0.0, -0.0])
    return x, v, tau


@pytest.fixture(scope="module")
def paper_dyn() -> ArmDynamics:
    dyn = ArmDynamics(load_arm("paper-two-link"))
    assert dyn.size == 3
    return dyn


def test_written_out_acceleration_is_the_loops_to_the_bit(paper_dyn):
    rng = random.Random(5)
    for _ in range(20_000):
        x, v, tau = random_state(rng, 3, paper_dyn.n)
        got = paper_dyn.acceleration_list(x, v, tau)
        assert bits(got) == bits(paper_dyn._acceleration_loops(x, v, tau)), (x, v, tau)


def test_written_out_rk4_is_the_loops_to_the_bit(paper_dyn):
    rng = random.Random(6)
    for _ in range(500):
        x, v, tau = random_state(rng, 3, paper_dyn.n)
        h, substeps = rng.choice([(0.001, 5), (0.0005, 10), (0.005, 1)])
        fast = _rk4_3(paper_dyn.acceleration_list, x, v, tau, h, substeps)
        loops = _rk4_loops(paper_dyn._acceleration_loops, x, v, tau, h, substeps)
        assert [bits(part) for part in fast] == [bits(part) for part in loops], (x, v, tau)


def test_other_sizes_keep_the_loops():
    dyn = ArmDynamics(load_arm("three-link-two-flexible"))
    x, v, tau = random_state(random.Random(7), dyn.size, dyn.n)
    assert dyn.size != 3
    assert bits(dyn.acceleration_list(x, v, tau)) == bits(dyn._acceleration_loops(x, v, tau))
