"""The shipped mode's estimator and supervisor as the integer program specifies them
(reference/fixed/physical/estimator.py) against the float estimator and supervisor
(reference/controllers/physical), on the raw residuals and regressors, gaps and reseeds
recorded from float closed loops of the physical mode (tests/physical_estimator_record.py):
the paper case with two gaps and a resume, a 2 kg payload the controller does not know, and
12-bit encoders."""

from __future__ import annotations

import numpy as np
import pytest
from physical_estimator_record import THREE_LINK, record, replay, replays

from reference.fixed.backend import FloatBackend
from reference.fixed.physical.estimator import EstimatorProgram, compact_regressor

#: FloatBackend against the float estimator: the same algorithm in normalised coordinates,
#: so only rounding differs (measured over the four runs: theta 8.2e-14, P 3.5e-13)
FLOAT_BOUND = {"theta": 1e-12, "covariance": 1e-10, "applied": 1e-12}
#: FixedBackend against float, in units of each parameter's range (upper - lower bound);
#: measured 1.8e-6 / 4.5e-7 (theta / applied, paper case), 5.2e-7 / 4.6e-7 (payload),
#: 1.9e-5 / 6.8e-8 (12-bit, the damping change), 1.7e-7 / 1.6e-7 (three links)
FIXED_BOUND = 5e-5
LABELS = [("paper-two-link", label) for label in
          ("paper case, gaps and a resume", "payload 2 kg", "12-bit encoders")] + [
    (THREE_LINK, "three-link, payload 2 kg, a gap")]


def ranges(constants) -> np.ndarray:
    return (np.array(constants.upper) - np.array(constants.lower)) * np.array(constants.scale)


def test_the_recorded_runs_hold_starts_gaps_and_reseeds():
    """The comparison below covers every call: one start per run, the gaps (two lost periods
    in one gap, one in the other) and the resume."""
    r = replays()
    kinds = {label: [call.kind for call in log] for label, log in r.logs.items()}
    paper, payload, coarse = kinds.values()
    assert paper.count("start") == payload.count("start") == coarse.count("start") == 1
    assert paper.count("gap") == 2 and paper.count("reseed") == 1
    assert payload.count("gap") == payload.count("reseed") == 0


@pytest.mark.parametrize(("arm", "label"), LABELS)
def test_float_program_is_the_float_estimator_and_supervisor(arm, label):
    r = replays(arm)
    worst = dict.fromkeys(["theta", "covariance", "applied"], 0.0)
    for call, (theta, covariance, applied, costs, using, _) in zip(r.logs[label],
                                                                    r.floats[label],
                                                                    strict=True):
        if not call.after:                   # gap, reseed: compared after the next update
            continue
        a = call.after
        worst["theta"] = max(worst["theta"], np.abs(theta - a["theta"]).max())
        worst["covariance"] = max(worst["covariance"],
                                  np.abs(covariance - a["covariance"]).max())
        worst["applied"] = max(worst["applied"], np.abs(applied - a["applied"]).max())
        np.testing.assert_allclose(costs, [a["cost_nominal"], a["cost_estimate"]],
                                   rtol=1e-9, atol=1e-20)
        assert using == a["using_estimate"]
    for name, bound in FLOAT_BOUND.items():
        assert worst[name] <= bound, (name, worst[name])


@pytest.mark.parametrize(("arm", "label"), LABELS)
def test_fixed_program_follows_the_float_without_saturating(arm, label):
    r = replays(arm)
    assert r.saturations[label] == {}
    span = ranges(r.constants)
    for (theta, _, applied, _, using, _), (f_theta, _, f_applied, f_costs, f_using, _) in zip(
            r.fixed[label], r.floats[label], strict=True):
        assert np.all(np.abs(theta - f_theta) <= FIXED_BOUND * span)
        assert np.all(np.abs(applied - f_applied) <= FIXED_BOUND * span)
        # the supervisor may decide otherwise only where its costs are rounding noise
        assert using == f_using or f_costs[0] < 1e-6


def test_without_learning_the_nominal_law_is_applied_and_theta_follows_the_float():
    """learn=False (the nominal computed law alone): nothing is applied, the start's static
    update still moves theta, as in the float controller."""
    log, constants, _ = record(duration=0.5, learn=False, payload=2.0)
    outputs = replay(EstimatorProgram(FloatBackend(), constants), log, learn=False)
    for call, (theta, _, applied, *_) in zip(log, outputs, strict=True):
        if call.after:
            np.testing.assert_allclose(theta, call.after["theta"], atol=1e-12)
            assert np.all(applied == 0.0) and np.all(call.after["applied"] == 0.0)
    # the static update at rest saw the payload through the link's deflection alone (the
    # start's fit uses the fictitious rows: the torque held before t = 0 is not known), which
    # a payload and a softer link share: moved from the prior 0 toward the true 2 kg
    assert 0.1 * 2.0 < outputs[-1][0][0] < 2.0


def test_the_payload_is_learnt_on_both_backends():
    """The data are informative: with 2 kg at the tip both programs end near 2 kg."""
    r = replays()
    for program in (r.floats, r.fixed):
        assert program["payload 2 kg"][-1][0][0] == pytest.approx(2.0, rel=0.01)


def test_normalised_covariance_stays_in_one_format():
    """P_n = S^-1 P S^-1 lies in [0, 1] on its diagonal (the prior is I; the bound keeps it
    there) and every entry within [-1, 1]; its smallest diagonal (measured 4.9e-4 after 3 s)
    keeps more than 2^17 steps of its format."""
    r = replays()
    scale = np.array(r.constants.scale)
    lsb = 2.0 ** -r.plan["est.covariance"]
    for outputs in r.fixed.values():
        for _, covariance, *_ in outputs:
            normalised = covariance / np.outer(scale, scale)
            diagonal = np.diag(normalised)
            assert np.all(diagonal > 2**17 * lsb) and np.all(diagonal <= 1.0 + 4 * lsb)
            assert np.abs(normalised).max() <= 1.0 + 4 * lsb
            np.testing.assert_array_equal(normalised, normalised.T)


def test_a_regressor_entry_that_must_be_zero_is_refused():
    phi = np.zeros((3, 5))
    phi[0, 3] = 1.0                          # bias of joint 0 on row 0: structural
    assert compact_regressor(2, 1, phi)[5] == 1.0
    phi[2, 3] = 0.5                          # bias of joint 0 on the fictitious row: not
    with pytest.raises(ValueError, match=r"raw_phi\[2\]\[3\]"):
        compact_regressor(2, 1, phi)


def test_after_a_gap_the_two_samples_before_the_restart_are_not_read():
    """wants_sample is False on the two updates after a gap, whose inputs are ignored (the
    law's side may skip computing them); the third restarts the filters from its sample."""
    r = replays()
    log = r.logs["paper case, gaps and a resume"]
    program = EstimatorProgram(FloatBackend(), r.constants)
    state = program.initial_state()
    program.start(state, log[0].residual, log[0].phi)
    for call in log[1:20]:
        program.update(state, call.residual, call.phi)
    program.gap(state)
    wanted = []
    for _ in range(2):
        wanted.append(program.wants_sample(state))
        applied = program.update(state, np.full(3, 1e6), np.full(7, 1e6))     # not read
        assert applied == state.theta_applied
    wanted.append(program.wants_sample(state))
    assert wanted == [False, False, True]
    program.update(state, log[30].residual, log[30].phi)   # filters from zero: y_1 = g W r
    assert state.samples == 1
    np.testing.assert_allclose(state.residual_1, np.array(log[30].residual)
                               * (1 - r.constants.pole) ** 2 / np.array(r.constants.row_noise))
