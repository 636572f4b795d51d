"""Tests for reference.controllers.rlse.RecursiveLeastSquares (4.6) and its reset rule."""

from __future__ import annotations

import numpy as np
import pytest

from reference.controllers.rlse import RecursiveLeastSquares

OUTPUTS, REGRESSORS = 3, 4


@pytest.fixture
def truth() -> np.ndarray:
    return np.random.default_rng(11).normal(size=(OUTPUTS, REGRESSORS)) * 3.0


def test_recovers_theta_noise_free(truth):
    rng = np.random.default_rng(12)
    rlse = RecursiveLeastSquares(np.zeros_like(truth), forgetting=0.8, p0=20.0,
                                 reset_threshold=50.0)
    for _ in range(300):
        phi = rng.normal(size=REGRESSORS)
        rlse.update(phi, truth @ phi)
    np.testing.assert_allclose(rlse.theta, truth, rtol=0, atol=1e-8)
    # persistently exciting data keeps P small: no reset was needed
    assert rlse.resets == 0
    assert np.max(np.diag(rlse.covariance)) < 50.0


def test_converges_with_noise_and_no_forgetting(truth):
    rng = np.random.default_rng(13)
    rlse = RecursiveLeastSquares(np.zeros_like(truth), forgetting=1.0, p0=20.0,
                                 reset_threshold=50.0)
    for _ in range(3000):
        phi = rng.normal(size=REGRESSORS)
        rlse.update(phi, truth @ phi + rng.normal(scale=1e-3, size=OUTPUTS))
    error = np.max(np.abs(rlse.theta - truth))
    assert error < 2e-4
    assert error > 0.0
    assert rlse.resets == 0


def test_matches_batch_weighted_least_squares(truth):
    """Without a reset, Theta_k minimises sum_l gamma^(k-l) |y_l - Theta phi_l|^2
    + gamma^(k-1) tr((Theta - Theta_0) P0^-1 (Theta - Theta_0)^T)  ((4.5), erratum 7), and
    P_k = (gamma R_k)^-1 with R_k the information matrix of that cost."""
    rng = np.random.default_rng(14)
    gamma, p0 = 0.9, 20.0
    theta0 = rng.normal(size=truth.shape)
    rlse = RecursiveLeastSquares(theta0, forgetting=gamma, p0=p0, reset_threshold=1e12)
    phis, ys = [], []
    for k in range(1, 9):
        phi = rng.normal(size=REGRESSORS)
        y = truth @ phi + rng.normal(scale=0.1, size=OUTPUTS)
        rlse.update(phi, y)
        phis.append(phi)
        ys.append(y)
        weights = gamma ** (k - 1 - np.arange(k))
        phi_mat, y_mat = np.array(phis), np.array(ys)
        prior = gamma ** (k - 1) / p0
        information = prior * np.eye(REGRESSORS) + (phi_mat.T * weights) @ phi_mat
        cross = prior * theta0 + (y_mat.T * weights) @ phi_mat
        expected = np.linalg.solve(information, cross.T).T
        np.testing.assert_allclose(rlse.theta, expected, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(rlse.covariance, np.linalg.inv(gamma * information),
                                   rtol=1e-10, atol=1e-12)
    assert rlse.resets == 0


def test_reset_fires_when_not_exciting(truth):
    rlse = RecursiveLeastSquares(truth, forgetting=0.8, p0=20.0, reset_threshold=50.0)
    zero = np.zeros(REGRESSORS)
    expected = 20.0
    for _ in range(4):                    # 20 / 0.8^k = 25, 31.25, 39.06, 48.83 <= 50
        rlse.update(zero, np.zeros(OUTPUTS))
        expected /= 0.8
        np.testing.assert_allclose(rlse.covariance, expected * np.eye(REGRESSORS), rtol=1e-14)
        assert rlse.resets == 0
    rlse.update(zero, np.zeros(OUTPUTS))  # 61.04 > 50: reset to P0
    assert rlse.resets == 1
    np.testing.assert_array_equal(rlse.covariance, 20.0 * np.eye(REGRESSORS))
    for _ in range(5):
        rlse.update(zero, np.zeros(OUTPUTS))
    assert rlse.resets == 2
    # phi = 0 carries no information: Theta is untouched
    np.testing.assert_array_equal(rlse.theta, truth)


def test_reset_on_one_diagonal_element():
    """Only the unexcited direction grows; the reset fires when its element exceeds 50."""
    rlse = RecursiveLeastSquares(np.zeros((1, 2)), forgetting=0.8, p0=20.0, reset_threshold=50.0)
    for step in range(1, 6):
        rlse.update(np.array([1.0, 0.0]), np.array([1.0]))
        assert rlse.resets == (1 if step == 5 else 0)
        if step < 5:
            assert rlse.covariance[1, 1] == pytest.approx(20.0 / 0.8**step)
            assert rlse.covariance[0, 0] < 5.0


def test_estimate_keeps_tracking_after_reset(truth):
    rng = np.random.default_rng(15)
    rlse = RecursiveLeastSquares(np.zeros_like(truth), forgetting=0.8, p0=20.0,
                                 reset_threshold=50.0)
    for _ in range(10):
        rlse.update(np.zeros(REGRESSORS), np.zeros(OUTPUTS))
    assert rlse.resets >= 1
    for _ in range(300):
        phi = rng.normal(size=REGRESSORS)
        rlse.update(phi, truth @ phi)
    np.testing.assert_allclose(rlse.theta, truth, rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    ("phi_len", "y_len"), [(REGRESSORS + 1, OUTPUTS), (REGRESSORS - 1, OUTPUTS),
                           (REGRESSORS, OUTPUTS + 1), (REGRESSORS, 1)],
)
def test_shape_errors(phi_len, y_len):
    rlse = RecursiveLeastSquares(np.zeros((OUTPUTS, REGRESSORS)))
    with pytest.raises(ValueError) as info:
        rlse.update(np.ones(phi_len), np.ones(y_len))
    message = str(info.value)
    assert "phi" in message and "y" in message
    assert str(REGRESSORS) in message and str(OUTPUTS) in message
    # nothing was updated
    np.testing.assert_array_equal(rlse.theta, 0.0)
    np.testing.assert_array_equal(rlse.covariance, 20.0 * np.eye(REGRESSORS))


def test_matrix_phi_rejected():
    rlse = RecursiveLeastSquares(np.zeros((OUTPUTS, REGRESSORS)))
    with pytest.raises(ValueError, match="phi"):
        rlse.update(np.ones((REGRESSORS, 1)), np.ones(OUTPUTS))


@pytest.mark.parametrize(
    "kwargs", [dict(forgetting=0.0), dict(forgetting=1.2), dict(p0=0.0),
               dict(p0=60.0, reset_threshold=50.0)],
)
def test_bad_options(kwargs):
    with pytest.raises(ValueError):
        RecursiveLeastSquares(np.zeros((OUTPUTS, REGRESSORS)), **kwargs)


def test_initial_state():
    theta0 = np.arange(12.0).reshape(OUTPUTS, REGRESSORS)
    rlse = RecursiveLeastSquares(theta0, p0=20.0)
    np.testing.assert_array_equal(rlse.theta, theta0)
    np.testing.assert_array_equal(rlse.covariance, 20.0 * np.eye(REGRESSORS))
    assert rlse.resets == 0
    theta0[0, 0] = 99.0                  # the estimator keeps its own copy
    assert rlse.theta[0, 0] == 0.0
