"""The integer adaptive program: equal to float in float, within a micrometre in 32-bit integers."""

from __future__ import annotations

import numpy as np
import pytest

from reference.fixed import linalg
from reference.fixed.backend import FixedBackend, FloatBackend
from reference.fixed.controller import ProgramController, scenario_constants
from reference.fixed.plan import PlanError, ScalingPlan, integer_bits
from reference.fixed.program import AdaptiveProgram
from reference.metrics import paper_metrics


@pytest.fixture(scope="module")
def float_run(paper_scenario):
    return paper_scenario.run("adaptive").arrays()


@pytest.fixture(scope="module")
def fixed_loop(paper_scenario, proposed_plan):
    controller = ProgramController(paper_scenario, FixedBackend(proposed_plan.fracs()))
    record = paper_scenario.run(controller)
    return controller, record


def metrics(run):
    return paper_metrics(run["t"], run["p"], run["pd"], run["eps"], 0.2)


def test_float_program_equals_the_float_adaptive_controller(paper_scenario, float_run):
    record = paper_scenario.run(ProgramController(paper_scenario, FloatBackend()))
    run = record.arrays()
    assert record.error is None
    assert np.max(np.abs(run["p"] - float_run["p"])) < 1e-9
    assert np.max(np.abs(run["tau"] - float_run["tau"])) < 1e-6
    np.testing.assert_allclose(run["theta"], float_run["theta"], atol=1e-9)


def test_32_bit_program_tracks_like_float(fixed_loop, float_run):
    controller, record = fixed_loop
    run = record.arrays()
    assert record.error is None and len(run["t"]) == 1201
    deviation_mm = 1000 * np.max(np.abs(run["p"] - float_run["p"]))
    assert deviation_mm < 0.01          # issue: < 0.1 mm; notes: > 0.01 mm means a scaling bug
    assert controller.backend.sat.total() == 0
    fixed_m, float_m = metrics(run), metrics(float_run)
    for key in ("max_ex_percent", "max_ey_percent"):
        assert abs(fixed_m[key] - float_m[key]) < 0.05
    assert controller.state.rlse_resets > 100      # the reset rule runs in integers too
    assert controller.state.inversion_faults == 0


def test_state_is_a_plain_record_of_int32_words(fixed_loop):
    controller, _ = fixed_loop
    for name, words in controller.state.words().items():
        for word in words:
            assert type(word) is int, name
            assert -2**31 <= word < 2**31, name


def test_replaying_the_integer_inputs_reproduces_every_torque(fixed_loop, proposed_plan,
                                                              paper_scenario):
    controller, _ = fixed_loop
    program = AdaptiveProgram(FixedBackend(proposed_plan.fracs()),
                              scenario_constants(paper_scenario))
    state = program.initial_state()
    io = controller.io
    for k in range(len(io.torque)):
        torque = program.step(state, io.q_sensor[k], io.delta_sensor[k], io.setpoint[k])
        assert torque == io.torque[k], f"step {k}"
    assert state.words() == controller.state.words()


def test_too_narrow_a_format_saturates_and_is_counted(paper_scenario, proposed_plan):
    narrow = proposed_plan.with_overrides({"torque": 25})        # Q6.25: |torque| < 64 N m
    controller = ProgramController(paper_scenario, FixedBackend(narrow.fracs()))
    paper_scenario.run(controller)
    counts = controller.backend.sat.as_dict()
    assert counts.get("torque", 0) > 0
    assert max(abs(t) for row in controller.io.torque for t in row) <= 2**31 - 1


def test_gauss_jordan_matches_numpy_and_flags_singular():
    rng = np.random.default_rng(3)
    fracs = {"inv.left": 27, "inv.right": 25, "inv.pivot_inverse": 27}
    for _ in range(20):
        matrix = rng.normal(size=(3, 3)) + 2 * np.eye(3)
        words = [[round(v * 2**29) for v in row] for row in matrix]
        fixed, ok = linalg.gauss_jordan_inverse(FixedBackend(fracs), "inv", words, 29)
        floating, ok_float = linalg.gauss_jordan_inverse(FloatBackend(), "inv",
                                                        matrix.tolist(), None)
        assert ok and ok_float
        np.testing.assert_allclose(np.array(floating), np.linalg.inv(matrix), atol=1e-12)
        np.testing.assert_allclose(np.array(fixed) / 2**25, np.linalg.inv(matrix), atol=1e-6)
    singular = [[2**29, 2**28, 0], [2**28, 2**27, 0], [0, 0, 2**29]]
    _, ok = linalg.gauss_jordan_inverse(FixedBackend(fracs), "inv", singular, 29)
    assert not ok


def test_plan_round_trips_and_names_bad_entries(proposed_plan, tmp_path):
    path = proposed_plan.save(tmp_path / "plan.json")
    loaded = ScalingPlan.load(path)
    assert loaded.fracs() == proposed_plan.fracs()
    theta_e = proposed_plan.entries["theta_e"]
    assert theta_e.int_bits + theta_e.frac_bits == 31
    bad = path.read_text().replace('"frac_bits": 31', '"frac_bits": 40', 1)
    (tmp_path / "bad.json").write_text(bad)
    with pytest.raises(PlanError, match=r"bad\.json: signals\[\d+\] \(.+\): frac_bits"):
        ScalingPlan.load(tmp_path / "bad.json")
    with pytest.raises(PlanError, match="no signal named 'nope'"):
        proposed_plan.with_overrides({"nope": 3})
    with pytest.raises(PlanError, match="no such plan file"):
        ScalingPlan.load(tmp_path / "missing.json")


def test_a_plan_missing_a_signal_is_an_error_naming_it(paper_scenario, proposed_plan):
    fracs = proposed_plan.fracs()
    del fracs["rlse.alpha"]
    controller = ProgramController(paper_scenario, FixedBackend(fracs))
    with pytest.raises(KeyError, match="rlse.alpha"):
        paper_scenario.run(controller)


def test_integer_bits_hold_the_magnitude():
    assert integer_bits(0.7) == 0 and integer_bits(1.0) == 1 and integer_bits(148.5) == 8
    assert integer_bits(256.0) == 9 and integer_bits(0.0) == 0


def test_a_singular_estimate_is_counted_and_solved_with_the_last_good_one(paper_scenario,
                                                                          proposed_plan):
    program = AdaptiveProgram(FixedBackend(proposed_plan.fracs()),
                              scenario_constants(paper_scenario))
    state = program.initial_state()
    bracket = [2**26, -(2**25)]                         # 0.5 and -0.25 m/s^2 in Q4.27
    good = program.slow_solve(state, bracket)
    assert state.last_good_e == state.theta_e and state.inversion_faults == 0
    last_good = [list(row) for row in state.theta_e]
    state.theta_e = [[0] * len(row) for row in state.theta_e]
    assert program.slow_solve(state, bracket) == good
    assert state.inversion_faults == 1 and state.last_good_e == last_good
