"""The simulated arm: classical RK4 (h = 1 ms) under a zero-order hold over T = 5 ms, and sensors.

The state is x = [q; delta] and its rate. Between samples the actuator torque is held
constant (zero-order hold); each sampling period is integrated with T / h classical RK4 steps of
(2.1)-(2.2). Sensors return the joint encoder angles q, the fictitious-joint deflections delta
(strain gauges) and the end-point p = f(q, delta) computed from them; ideal by default, with
quantisation and Gaussian noise as options.

The period's integration is the Python one (:func:`python_period`) unless the caller hands
the plant a stepping backend (``Plant(stepper=...)``, or a factory for every plant made from
then on: :func:`use_stepper_factory`), which must give the same state to the bit;
``hil/plant_c`` is such a backend.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .dynamics import ArmDynamics

#: one sampling period: ``stepper(x, x_dot, tau) -> (x, x_dot)``, new float64 arrays, the
#: state of :func:`python_period` to the bit
Stepper = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
#: ``factory(dyn, step, substeps)``: the stepper of a plant, or None for the Python one
StepperFactory = Callable[[ArmDynamics, float, int], "Stepper | None"]

_stepper_factory: StepperFactory | None = None


def use_stepper_factory(factory: StepperFactory | None) -> StepperFactory | None:
    """Every :class:`Plant` made from now on without its own ``stepper`` asks ``factory``
    for one (None: the Python integration); returns the factory it replaces."""
    global _stepper_factory
    previous, _stepper_factory = _stepper_factory, factory
    return previous


@dataclass(frozen=True)
class Measurement:
    """One sensor sample: q and delta as measured, p computed from them (2.3)."""

    q: np.ndarray
    delta: np.ndarray
    p: np.ndarray


@dataclass(frozen=True)
class SensorModel:
    """Ideal sensors by default; ``angle_quantum`` (rad per count) and ``noise_std`` (rad)."""

    angle_quantum: float = 0.0
    noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if self.angle_quantum < 0 or self.noise_std < 0:
            raise ValueError("sensor: angle_quantum and noise_std must be >= 0")


class Plant:
    """The arm integrated in simulated time, one sampling period at a time."""

    def __init__(self, dyn: ArmDynamics, x0: np.ndarray, period: float = 0.005,
                 step: float = 0.001, sensors: SensorModel | None = None,
                 stepper: Stepper | None = None):
        substeps = period / step
        if not (substeps > 0.5 and abs(substeps - round(substeps)) < 1e-9):
            raise ValueError(f"period {period} s is not a whole number of RK4 steps of {step} s")
        self.dyn = dyn
        self.period = period
        self.step_size = step
        self.substeps = int(round(substeps))
        self.x = np.array(x0, dtype=float)
        self.x_dot = np.zeros_like(self.x)
        self.time = 0.0
        self.sensors = sensors or SensorModel()
        self._rng = np.random.default_rng(self.sensors.seed)
        if stepper is None and _stepper_factory is not None:
            stepper = _stepper_factory(dyn, step, self.substeps)
        #: the period's integration when not :func:`python_period` (see the module's docstring)
        self.stepper = stepper

    def advance(self, tau: np.ndarray) -> None:
        """Integrate one sampling period with tau held constant (ZOH), classical RK4."""
        if self.stepper is not None:
            self.x, self.x_dot = self.stepper(self.x, self.x_dot, tau)
        else:
            self.x, self.x_dot = python_period(self.dyn, self.x, self.x_dot, tau,
                                               self.step_size, self.substeps)
        self.time += self.period

    def measure(self) -> Measurement:
        """The sensors' reading of the current state."""
        angles = self.x.copy()
        if self.sensors.noise_std:
            angles = angles + self._rng.normal(0.0, self.sensors.noise_std, angles.shape)
        if self.sensors.angle_quantum:
            angles = np.round(angles / self.sensors.angle_quantum) * self.sensors.angle_quantum
        n = self.dyn.n
        return Measurement(angles[:n], angles[n:], self.dyn.endpoint(angles))


def python_period(dyn: ArmDynamics, x: np.ndarray, x_dot: np.ndarray, tau: np.ndarray,
                  h: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """One sampling period, ``substeps`` RK4 steps of ``h`` under the held ``tau``.

    Runs on Python floats (``ArmDynamics.acceleration_list``): for a few bodies that is
    several times faster than numpy on 3-element arrays.
    """
    tau = [float(v) for v in tau]
    xs, vs = [float(a) for a in x], [float(a) for a in x_dot]
    rk4 = _rk4_3 if len(xs) == 3 else _rk4_loops
    xs, vs = rk4(dyn.acceleration_list, xs, vs, tau, h, substeps)
    return np.array(xs), np.array(vs)


def _rk4_loops(accel, x: list, v: list, tau: list, h: float, substeps: int) -> tuple[list, list]:
    """``substeps`` classical RK4 steps of step ``h`` with ``tau`` held (ZOH)."""
    half = 0.5 * h
    span = range(len(x))
    for _ in range(substeps):
        a1 = accel(x, v, tau)
        x2 = [x[i] + half * v[i] for i in span]
        v2 = [v[i] + half * a1[i] for i in span]
        a2 = accel(x2, v2, tau)
        x3 = [x[i] + half * v2[i] for i in span]
        v3 = [v[i] + half * a2[i] for i in span]
        a3 = accel(x3, v3, tau)
        x4 = [x[i] + h * v3[i] for i in span]
        v4 = [v[i] + h * a3[i] for i in span]
        a4 = accel(x4, v4, tau)
        x = [x[i] + h / 6.0 * (v[i] + 2 * v2[i] + 2 * v3[i] + v4[i]) for i in span]
        v = [v[i] + h / 6.0 * (a1[i] + 2 * a2[i] + 2 * a3[i] + a4[i]) for i in span]
    return x, v


def _rk4_3(accel, x: list, v: list, tau: list, h: float, substeps: int) -> tuple[list, list]:
    """:func:`_rk4_loops` for three joints, written out: the same operations on the same
    floats in the same order, so the same to the bit."""
    half = 0.5 * h
    sixth = h / 6.0
    x0, x1, x2 = x
    v0, v1, v2 = v
    for _ in range(substeps):
        a0, a1, a2 = accel([x0, x1, x2], [v0, v1, v2], tau)
        u0, u1, u2 = v0 + half * a0, v1 + half * a1, v2 + half * a2            # v2 of the loop
        b0, b1, b2 = accel([x0 + half * v0, x1 + half * v1, x2 + half * v2], [u0, u1, u2], tau)
        w0, w1, w2 = v0 + half * b0, v1 + half * b1, v2 + half * b2            # v3
        c0, c1, c2 = accel([x0 + half * u0, x1 + half * u1, x2 + half * u2], [w0, w1, w2], tau)
        y0, y1, y2 = v0 + h * c0, v1 + h * c1, v2 + h * c2                     # v4
        d0, d1, d2 = accel([x0 + h * w0, x1 + h * w1, x2 + h * w2], [y0, y1, y2], tau)
        x0, x1, x2 = (x0 + sixth * (v0 + 2 * u0 + 2 * w0 + y0),
                      x1 + sixth * (v1 + 2 * u1 + 2 * w1 + y1),
                      x2 + sixth * (v2 + 2 * u2 + 2 * w2 + y2))
        v0, v1, v2 = (v0 + sixth * (a0 + 2 * b0 + 2 * c0 + d0),
                      v1 + sixth * (a1 + 2 * b1 + 2 * c1 + d1),
                      v2 + sixth * (a2 + 2 * b2 + 2 * c2 + d2))
    return [x0, x1, x2], [v0, v1, v2]
