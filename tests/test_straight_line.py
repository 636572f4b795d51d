"""The straight-line step (reference/fixed/straight.py) against the plain program it is traced from.

The oracle is the plain integer program itself (the bit-exact specification of the C), run on
a copy of the same state with the same inputs: every step's torque, every state word (the
C's ``ctrl_state_words`` order, ``state.flat()``) and every saturation count must be the same,
over closed loops of both laws (with lost steps and a resume), and from states with extreme
words and with a plan whose formats are too narrow, where the integer arithmetic saturates.
"""

from __future__ import annotations

import copy
import dataclasses
import random

import pytest

from reference.cases import Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.plan import program_controller, propose_plan
from reference.fixed.qformat import INT32_MAX, INT32_MIN
from reference.fixed.straight import StraightLineProgram


def recorded_inputs(law: str, plan):
    scenario = Scenario.load(adaptation=law) if law == "paper" else Scenario.load()
    controller_class = program_controller(law)
    controller = controller_class(scenario, FixedBackend(plan.fracs()))
    scenario.run(controller)
    io = controller.io
    return controller_class, controller.constants, list(zip(io.q_sensor, io.delta_sensor,
                                                            io.setpoint, strict=True))


def replay(program, inputs, events=None):
    """(torques, state words) of every step; ``events``: index -> "gap" (skip the index
    before this step) or "resume"."""
    state = program.initial_state()
    torques, words = [], []
    index = 0
    for i, (q, delta, pd) in enumerate(inputs):
        event = (events or {}).get(i)
        if event == "gap":
            index += 2
        elif event == "resume":
            program.resume(state)
        torques.append(list(program.step(state, q, delta, pd, index & 0xFFFF)))
        words.append(state.flat())
        index += 1
    return torques, words


def both(controller_class, constants, fracs, inputs, events=None):
    plain_backend, fast_backend = FixedBackend(fracs), FixedBackend(fracs)
    plain = controller_class.program_for(plain_backend, constants)
    fast = StraightLineProgram(controller_class.program_for(fast_backend, constants))
    expected = replay(plain, inputs, events), plain_backend.sat.as_dict()
    got = replay(fast, inputs, events), fast_backend.sat.as_dict()
    return expected, got, fast


@pytest.fixture(scope="module")
def paper_loop(golden_plan):
    return (golden_plan, *recorded_inputs("paper", golden_plan))


@pytest.fixture(scope="module")
def shipped_loop():
    plan = propose_plan(adaptation="physical")
    return (plan, *recorded_inputs("physical", plan))


@pytest.mark.parametrize("events", [None, {300: "gap", 301: "gap", 700: "resume"}])
def test_paper_law_closed_loop_is_the_plain_program(paper_loop, events):
    plan, controller_class, constants, inputs = paper_loop
    expected, got, fast = both(controller_class, constants, plan.fracs(), inputs, events)
    assert got == expected
    # the comparison means something only if most steps ran the straight-line code (with
    # the events, the replay is no longer the loop's: the RLSE saturates for 140 steps)
    assert fast.fast_steps > (0.9 if events is None else 0.5) * len(inputs), fast.stats()


@pytest.mark.parametrize("events", [None, {400: "gap", 900: "resume"}])
def test_shipped_law_closed_loop_is_the_plain_program(shipped_loop, events):
    plan, controller_class, constants, inputs = shipped_loop
    expected, got, fast = both(controller_class, constants, plan.fracs(), inputs[:500], events)
    assert got == expected
    assert fast.fast_steps > 0, fast.stats()


def test_narrow_formats_saturate_alike(paper_loop):
    """Every format 6 fraction bits finer than planned: sums, quotients and the torque clamp
    saturate, and the counts at every site are the plain program's."""
    plan, controller_class, constants, inputs = paper_loop
    fracs = {site: min(frac + 6, 31) for site, frac in plan.fracs().items()}
    (expected, expected_sat), (got, got_sat), fast = both(controller_class, constants, fracs,
                                                          inputs[:400])
    assert expected_sat, "the narrow plan was meant to saturate"
    assert (got, got_sat) == (expected, expected_sat)


def test_extreme_state_words_take_the_plain_program(paper_loop):
    """States with words at the int32 extremes (the RLSE's and the fast gains' sums saturate
    or the step takes paths never recorded): after each, both programs hold the same words,
    torques and counts."""
    plan, controller_class, constants, inputs = paper_loop
    rng = random.Random(17)
    plain_backend, fast_backend = FixedBackend(plan.fracs()), FixedBackend(plan.fracs())
    plain = controller_class.program_for(plain_backend, constants)
    fast = StraightLineProgram(controller_class.program_for(fast_backend, constants))
    state = plain.initial_state()
    for index, (q, delta, pd) in enumerate(inputs[:50]):      # a warm path tree
        fast.step(state, q, delta, pd, index)
    plain_backend.sat.reset()
    fast_backend.sat.reset()
    for trial in range(40):
        base = copy.deepcopy(state)
        for name in ("theta_e", "covariance", "gain1", "gain2"):
            rows = getattr(base, name)
            for row in rows:
                for j in range(len(row)):
                    if rng.random() < 0.4:
                        row[j] = rng.choice((INT32_MIN, INT32_MAX, INT32_MAX // 3, -1, 0))
        plain_state, fast_state = copy.deepcopy(base), copy.deepcopy(base)
        q, delta, pd = inputs[50 + trial]
        expected = plain.step(plain_state, q, delta, pd, 50 + trial)
        got = fast.step(fast_state, q, delta, pd, 50 + trial)
        assert list(got) == list(expected)
        assert fast_state.flat() == plain_state.flat()
        assert fast_backend.sat.as_dict() == plain_backend.sat.as_dict()
    assert plain_backend.sat.total() > 0, "the extreme words were meant to saturate"


@dataclasses.dataclass
class _ToyState:
    words: list
    last: int = 0


class _ToyProgram:
    """Sums of every shape the straight line rewrites: negated words (their coefficient
    flipped), zero and power-of-two coefficients (divided out), aligned terms (added after the
    shift), products of words, the same sum twice (computed once), comparisons of results the
    intervals decide, and a quotient."""

    def __init__(self, backend, k=None):
        self.b, self.k = backend, k

    def initial_state(self):
        return _ToyState([0] * 6)

    def step(self, state, q, delta, setpoint, step_index=None):
        b = self.b
        w = state.words
        a, c = q[0], q[1]
        s, co = b.sin_cos(b.add_angles(a, c))
        minus = -w[0]
        x = b.lincomb("toy.x", [(minus, 20, 1 << 12, 10), (w[1], 30), (0, 3, w[2], 27),
                                (s, 30, 1 << 20, 10)])
        y = b.lincomb("toy.y", [(x, 20, w[3], 20), (-minus, 20, -w[4], 20), (co, 30)])
        again = b.lincomb("toy.x", [(minus, 20, 1 << 12, 10), (w[1], 30), (0, 3, w[2], 27),
                                    (s, 30, 1 << 20, 10)])
        z = b.add_product("toy.z", w[5], 10, -x, 20, 1 << 20, 20)
        r = b.divide("toy.r", y, 20, w[3], 20)
        small = b.lincomb("toy.small", [(s, 30, 3, 0)])
        flag = 1 if small > (1 << 40) else 0          # decided by the intervals: no guard
        state.words = [x, y, again, z, r, flag + delta[0]]
        return [x + y, z]


def test_sum_rewriting_is_the_plain_backend():
    """The toy program's straight line against the plain program from random and extreme
    words (saturating sums, int64 accumulators out of range, zero divisors, -2^31 itself):
    the same torques, state words and saturation counts every step."""
    fracs = {"toy.x": 20, "toy.y": 20, "toy.z": 10, "toy.r": 12, "toy.small": 30}
    rng = random.Random(5)
    plain_backend, fast_backend = FixedBackend(fracs), FixedBackend(fracs)
    plain = _ToyProgram(plain_backend)
    fast = StraightLineProgram(_ToyProgram(fast_backend))
    extremes = (INT32_MIN, INT32_MAX, INT32_MIN + 1, 0, 1, -1, 1 << 30, -(1 << 30))
    plain_state, fast_state = plain.initial_state(), fast.initial_state()
    for index in range(600):
        # mostly moderate words (the paths recorded), every fifth step some from anywhere in
        # the word or at its ends; the step's own results are kept in between
        if index % 5 == 4:
            words = [rng.choice(extremes) if rng.random() < 0.5 else
                     rng.randint(INT32_MIN, INT32_MAX) for _ in range(6)]
        else:
            words = [rng.randint(-(1 << 20), 1 << 20) | 1 for _ in range(6)]
        plain_state.words, fast_state.words = list(words), list(words)
        q = [rng.randint(0, (1 << 32) - 1), rng.randint(-(1 << 31), (1 << 31) - 1)]
        delta = [rng.choice((0, 1, INT32_MAX))]
        expected = plain.step(plain_state, q, delta, [0], index)
        got = fast.step(fast_state, q, delta, [0], index)
        assert got == expected, index
        assert fast_state.words == plain_state.words, index
        assert fast_backend.sat.as_dict() == plain_backend.sat.as_dict(), index
    assert fast.fast_steps > 150, fast.stats()      # 216 of the 600
    assert plain_backend.sat.total() > 0, "the extreme words were meant to saturate"
