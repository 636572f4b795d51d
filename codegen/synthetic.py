"""Synthetic controllers of any size (n, m), for the paper's Table 2 sizes beyond planar arms.

The paper counts operations for (n, m) = (2, 1), (3, 3), (5, 3), (6, 6); a planar arm has at
most three end-point coordinates, so the larger sizes are synthetic: a chain of n actual joints
whose first m links are flexible (one fictitious joint each), an end-point of n coordinates
(tip x, y, then the absolute angles of the links after the second), and an initial estimate
Theta_0 from a random, well-conditioned, symmetric positive-definite inertia. The program and
its firmware are exactly those of a real arm; only the numbers are made up (seeded).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from reference.controllers.adaptive import DEFAULT_EXCITATION_PERIODS, triangle_excitation
from reference.controllers.gains import PolePlacement
from reference.fixed import trig
from reference.fixed.backend import FloatBackend
from reference.fixed.plan import ScalingPlan, plan_from_peaks
from reference.fixed.program import AdaptiveProgram, ProgramConstants
from reference.fixed.qformat import QFormat

TABLE2_SIZES = ((2, 1), (3, 3), (5, 3), (6, 6))


def synthetic_constants(n: int, m: int, seed: int = 0, period: float = 0.005) -> ProgramConstants:
    """Program constants of a synthetic (n, m) arm (m <= n)."""
    if not 2 <= n <= 6 or not 1 <= m <= n:
        raise ValueError(f"synthetic arm: need 2 <= n <= 6 and 1 <= m <= n, got ({n}, {m})")
    rng = np.random.default_rng(seed)
    size = n + m
    order = []
    for link in range(n):                   # chain: q_1, delta_1, q_2, delta_2, ..., q_n
        order.append(link)
        if link < m:
            order.append(n + link)
    chain_order = order
    bodies = len(chain_order)
    body_of_joint = {x: i for i, x in enumerate(chain_order)}
    endpoint_angle_bodies = [body_of_joint[j] for j in range(2, n)]
    root = rng.normal(size=(size, size))
    inertia = root @ root.T / size + np.diag(rng.uniform(2.0, 8.0, size))
    e = np.linalg.inv(inertia)
    c = rng.normal(0.0, 30.0, size)
    theta0 = np.hstack([e, (-period * e @ c)[:, None]])
    stiffness, damping = [400.0] * m, [0.2] * m
    placement = PolePlacement.choose("formula", period)
    z_slow, z_fast = placement.slow, placement.fast
    inv_t2 = 1.0 / period**2
    periods = [DEFAULT_EXCITATION_PERIODS[i % len(DEFAULT_EXCITATION_PERIODS)]
               for i in range(n)]
    constants = ProgramConstants(
        n=n, m=m,
        link_lengths=list(rng.uniform(0.1, 0.3, bodies)),
        regressor="zoh",
        torque_period=period / 2.0,
        spring_regressor=[-(period * k + d) for k, d in zip(stiffness, damping, strict=True)],
        damping_regressor=damping,
        inv_period=1.0 / period,
        inv_forgetting=1.25,
        p0=20.0, p_reset=50.0,
        bracket_coefficients=[inv_t2, -2 * inv_t2, inv_t2, (2 - 2 * z_slow) * inv_t2,
                              (z_slow**2 - 1) * inv_t2],
        inv_stiffness=[1.0 / k for k in stiffness],
        spring_t2=[period**2 * k for k in stiffness],
        fast_rhs1=(2.0 * z_fast * inv_t2, -2.0 * inv_t2),
        fast_rhs2=(-(z_fast**2) * inv_t2, inv_t2),
        excitation=[[triangle_excitation(k, p, 0.0) for k in range(p)] for p in periods],
        torque_limits=[300.0] * n,
        pd_start=[0.0] * n,                                 # set below: the rest pose
        holding_torque=list(c[:n]),                        # c_p: at rest
        theta0=theta0.tolist(),
        chain_order=chain_order,
        endpoint_angle_bodies=endpoint_angle_bodies,
    )
    q, delta = rest_pose(constants)
    endpoint, _ = AdaptiveProgram(FloatBackend(), constants).kinematics(q, delta)
    return replace(constants, pd_start=list(endpoint))


def rest_pose(constants: ProgramConstants) -> tuple[list[float], list[float]]:
    """Joint angles (seeded by the sizes) and the deflections of the model's equilibrium,
    eps = -Ks^-1 c_eps, where the holding torque c_p keeps the arm at rest."""
    n, m = constants.n, constants.m
    theta0 = np.array(constants.theta0)
    bias = -np.linalg.solve(theta0[:, :-1], theta0[:, -1]) / 0.005     # c = -E^-1 theta_c / T
    q = list(np.random.default_rng(100 * n + m).uniform(-1.0, 1.0, n))
    return q, [-bias[n + j] * constants.inv_stiffness[j] for j in range(m)]


def synthetic_inputs(constants: ProgramConstants, steps: int):
    """Sensor angles (rad) and setpoints for ``steps`` steps of the synthetic arm at rest in the
    equilibrium of its own model, the setpoint on the sensed end-point: the data agree with
    Theta_0, so the estimate stays well conditioned and every step runs the controller's full
    path (for counting instructions)."""
    q, delta = rest_pose(constants)
    return [(q, delta, list(constants.pd_start)) for _ in range(steps)]


def synthetic_plan(constants: ProgramConstants, inputs) -> ScalingPlan:
    """A scaling plan measured by running the float program on the synthetic inputs."""
    backend = FloatBackend()
    program = AdaptiveProgram(backend, constants)
    state = program.initial_state()
    for q, delta, setpoint in inputs:
        program.step(state, q, delta, setpoint)
    # at rest many signals are near zero; a floor of 1.0 keeps their formats from growing so
    # many fraction bits that aligning a single word to a product's fraction overflows int64
    peaks = {name: max(peak, 1.0) for name, peak in backend.peaks.items()}
    return plan_from_peaks(peaks, constants, scenarios=["synthetic, at rest"])


def integer_inputs(inputs, endpoint_frac: int):
    """The float inputs as the CAN frames carry them: binary angles and endpoint words."""
    q_sensor = [[trig.rad_to_binary(float(v)) for v in q] for q, _, _ in inputs]
    delta_sensor = [[trig.rad_to_binary(float(v)) for v in d] for _, d, _ in inputs]
    setpoint = [[QFormat(endpoint_frac).to_fixed(float(v)) for v in p] for _, _, p in inputs]
    return q_sensor, delta_sensor, setpoint
