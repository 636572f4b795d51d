"""The closed-loop runner: steps the plant and a controller in the paper's timing convention.

At every sample t_i (i = 0 .. N-1) the sensors are read, the controller computes the torque held
over [t_i, t_{i+1}) from that measurement and the setpoint p_d(t_{i+1}), and the plant is
integrated over the period. Every sample is recorded; ``tau[i]`` is the torque held over
[t_i, t_{i+1}) (the last one is computed but not applied). ``lost_steps`` simulates lost
control steps without a bus: at those samples the controller is not called (it is told how
many periods it missed before its next call) and the plant holds the last torque. A run that
diverges stops with a ``DivergenceError`` naming the time and the quantity; the record up to
that point is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .controllers.base import Controller
from .dynamics import ArmDynamics
from .errors import RunFailedError
from .inverse_kinematics import quasi_static_deflection, solve_joints, static_equilibrium
from .plant import Plant, SensorModel

#: a run is declared diverged past these bounds
MAX_DEFLECTION_RAD = 1.0
MAX_ENDPOINT_ERROR_M = 0.5
MAX_TORQUE_NM = 1e6


class DivergenceError(RunFailedError):
    """The closed loop left its physical range; ``time`` and ``quantity`` say where."""

    def __init__(self, time: float, quantity: str, value: float):
        self.time, self.quantity, self.value = time, quantity, value
        super().__init__(f"diverged at t = {time:.3f} s: {quantity} = {value:.4g}")


@dataclass
class Record:
    """One run, one row per sample."""

    t: list = field(default_factory=list)
    p: list = field(default_factory=list)
    pd: list = field(default_factory=list)
    q: list = field(default_factory=list)
    eps: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    error: DivergenceError | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The record as arrays: t (N), p, pd, q (N x n), eps (N for m = 1, else N x m), tau."""
        eps = np.array(self.eps)
        if eps.ndim == 2 and eps.shape[1] == 1:
            eps = eps[:, 0]
        out = {"t": np.array(self.t), "p": np.array(self.p), "pd": np.array(self.pd),
               "q": np.array(self.q), "eps": eps, "tau": np.array(self.tau)}
        for key, value in self.extra.items():
            out[key] = np.asarray(value)[: len(self.t)]
        return out


#: where a run starts: ``endpoint`` at rest with the end-point on p^d(0) (every law but the
#: rigid collocated one holds that); ``rigid-ik`` at rest with the joints at the rigid inverse
#: kinematics of p^d(0) and the links sagging under gravity (what the rigid-IK collocated law
#: holds before the motion starts: the end-point below the path, the paper's static y error)
STARTS = ("endpoint", "rigid-ik")


def sagging_at_rigid_ik(dyn: ArmDynamics, start_point: np.ndarray, elbow: str = "up",
                        tol: float = 1e-13, max_iter: int = 200) -> np.ndarray:
    """x = [q; delta]: q the rigid inverse kinematics of ``start_point`` (delta = 0), delta the
    static deflection under gravity at that q, Ks delta + c_delta(q, delta) = 0 (2.1)."""
    guess = static_equilibrium(dyn, start_point, elbow=elbow)       # picks the branch
    q = solve_joints(dyn, start_point, np.zeros(dyn.m), guess)[: dyn.n]
    delta = np.zeros(dyn.m)
    for _ in range(max_iter):
        new = quasi_static_deflection(dyn, np.concatenate([q, delta]))
        if np.max(np.abs(new - delta)) < tol:
            return np.concatenate([q, new])
        delta = new
    raise RunFailedError(f"no static deflection found at the joints {np.round(q, 4).tolist()}")


def initial_state(dyn: ArmDynamics, start_point: np.ndarray, elbow: str = "up",
                  start: str = "endpoint"):
    """Rest in static equilibrium at the path's start (see ``STARTS``): joint state and
    holding torque."""
    if start == "rigid-ik":
        x0 = sagging_at_rigid_ik(dyn, start_point, elbow)
    elif start == "endpoint":
        x0 = static_equilibrium(dyn, start_point, elbow=elbow)
    else:
        raise ValueError(f"start: {start!r} is not one of {', '.join(STARTS)}")
    return x0, dyn.gravity_torque(x0)[: dyn.n]


def run_closed_loop(dyn: ArmDynamics, controller: Controller, setpoint, duration: float = 6.0,
                    period: float = 0.005, step: float = 0.001,
                    sensors: SensorModel | None = None, elbow: str = "up",
                    progress=None, start: str = "endpoint", lost_steps=()) -> Record:
    """Run ``duration`` seconds (duration / period + 1 samples, t = 0 included).

    ``setpoint(t)`` gives p_d(t); ``progress`` (optional) is called with each sample index;
    ``start``: one of ``STARTS``; ``lost_steps``: sample indices (not 0) at which the
    controller is not called.
    """
    lost = {int(i) for i in lost_steps}
    if 0 in lost:
        raise ValueError("lost_steps: sample 0 cannot be lost (the controller starts there)")
    samples = int(round(duration / period)) + 1
    x0, holding = initial_state(dyn, setpoint(0.0), elbow, start)
    plant = Plant(dyn, x0, period, step, sensors)
    record = Record()
    meas = plant.measure()
    controller.reset(meas, setpoint(0.0), holding)
    missed = 0
    for i in range(samples):
        t = i * period
        if i:
            meas = plant.measure()
        pd_now = setpoint(t)
        if i in lost:
            missed += 1
        else:
            if missed:
                controller.lost_steps(missed)
                missed = 0
            tau = controller.step(meas, setpoint(t + period))
        record.t.append(t)
        record.p.append(meas.p)
        record.pd.append(pd_now)
        record.q.append(meas.q)
        record.eps.append(meas.delta)
        record.tau.append(tau)
        record.error = check_divergence(t, meas, pd_now, tau)
        if record.error is not None:
            break
        if progress is not None:
            progress(i)
        if i + 1 < samples:
            plant.advance(tau)
    record.extra = controller.record()
    return record


def check_divergence(t, meas, pd, tau) -> DivergenceError | None:
    """The divergence at time ``t`` (end-point error, fictitious-joint angle or torque beyond
    its bound, or not finite), else None; the HIL plant applies the same rule."""
    if _within_bounds(meas, pd, tau):
        return None
    checks = [("end-point error |p_d - p| (m)", np.max(np.abs(pd - meas.p)),
               MAX_ENDPOINT_ERROR_M),
              ("fictitious-joint angle |eps| (rad)",
               np.max(np.abs(meas.delta)) if meas.delta.size else 0.0, MAX_DEFLECTION_RAD),
              ("torque |tau| (N m)", np.max(np.abs(tau)), MAX_TORQUE_NM)]
    for quantity, value, bound in checks:
        if not np.isfinite(value) or value > bound:
            return DivergenceError(t, quantity, float(value))
    return None


def _within_bounds(meas, pd, tau) -> bool:
    """Every value finite and within its bound (so :func:`check_divergence` finds nothing),
    on Python floats: the per-period common case without numpy's reductions.  A NaN fails
    every comparison and an infinity every bound, so both go to the full check."""
    want, got = np.asarray(pd, dtype=float), np.asarray(meas.p, dtype=float)
    if want.ndim != 1 or want.shape != got.shape:
        return False
    return (all(abs(a - b) <= MAX_ENDPOINT_ERROR_M
                for a, b in zip(want.tolist(), got.tolist(), strict=True))
            and all(abs(v) <= MAX_DEFLECTION_RAD for v in np.ravel(meas.delta).tolist())
            and all(abs(v) <= MAX_TORQUE_NM for v in np.ravel(tau).astype(float).tolist()))
