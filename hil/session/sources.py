"""The plant side of a run, step by step: the :class:`StepSource` Protocol a run needs, the
closed-loop plant (:class:`ClosedLoopPlant`) and recorded inputs (:class:`RecordedInputs`, the
exchange benchmark).
"""

from __future__ import annotations

import copy
import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from reference.cases import Scenario
from reference.dynamics import ArmDynamics
from reference.fixed import trig
from reference.loop import Record, check_divergence, initial_state
from reference.plant import Measurement, Plant

from ..plant_c import stepper_for
from .wire import WireFormat, int32


@dataclass
class StepInputs:
    """The integer words of one step's input frames."""

    q: list[int]
    delta: list[int]
    p: list[int]


class StepSource(typing.Protocol):
    """What a run needs from its plant side, step by step: :class:`ClosedLoopPlant` (the
    closed loop) or :class:`RecordedInputs` (recorded inputs, the exchange benchmark)."""

    steps: int

    def warm_up(self) -> None:
        """Before the first step (e.g. compile the plant's kernels)."""

    def inputs(self, i: int) -> StepInputs:
        """The integer words of step ``i``'s input frames."""

    def apply(self, i: int, torque_words: Sequence[int]) -> str | None:
        """Step ``i``'s answer applied; a reason to stop (the plant diverged), else None."""

    def arrays(self) -> dict[str, np.ndarray]:
        """What the run recorded (``flexarm simulate``'s keys), empty without a plant."""


class ClosedLoopPlant:
    """``reference.plant.Plant`` of a scenario in the timing and encoding of ``reference.loop``.

    :meth:`inputs` reads the sensors at sample i (encoded as the frames carry them) and
    :meth:`apply` holds the torque over [t_i, t_{i+1}) and integrates (in C, ``hil.plant_c``,
    unless ``python_plant``: the same bits); ``record`` is what ``flexarm simulate`` records.
    Also used offline by ``flexarm replay``.
    """

    def __init__(self, scenario: Scenario, wire: WireFormat, steps: int | None = None, *,
                 python_plant: bool = False):
        o = scenario.options
        self.scenario = scenario
        self.wire = wire
        self.period = o.period
        self.steps = steps if steps is not None else int(round(o.duration / o.period)) + 1
        x0, self.holding = initial_state(scenario.plant_dyn, scenario.path(0.0),
                                         scenario.arm.path.elbow)
        self.plant = Plant(scenario.plant_dyn, x0, o.period, o.step, o.sensors)
        # the compiled plant (hil/plant_c: the same bits) unless ``python_plant``
        self.plant.stepper = None if python_plant else (
            self.plant.stepper or stepper_for(scenario.plant_dyn, o.step, self.plant.substeps))
        self.record = Record()
        self.meas = self.plant.measure()
        self.pd_now = scenario.path(0.0)
        # p_d(t_i) and p_d(t_i + T) of every step, one call each: an array of times gives
        # the floats of one call per time (tests/test_plant_c.py checks it)
        times = [i * self.period for i in range(self.steps)]
        self._path_now = scenario.path(np.array(times))
        self._path_next = scenario.path(np.array([t + self.period for t in times]))
        # ... and the words of the setpoint frames, p_d(t_i + T) in the end point's Q format
        to_fixed = wire.endpoint.to_fixed
        self._setpoint_words = [[to_fixed(v) for v in row] for row in self._path_next.tolist()]

    def warm_up(self) -> None:
        """Two throwaway steps on a copy, so that the first real steps pay no first-call
        costs (milliseconds in the guest: missed periods for a firmware on the wall clock)."""
        shared = (self._path_now, self._path_next, self._setpoint_words)  # read only: shared
        dry_run = copy.deepcopy(self, {id(table): table for table in shared})
        for i in range(2):
            dry_run.inputs(i)
            dry_run.apply(i, [self.wire.torque.to_fixed(float(v)) for v in self.holding])

    def _measure(self) -> Measurement:
        """``Plant.measure`` to the bit: with exact sensors (no noise, no quantum) the state's
        angles and the end point on Python floats (:func:`endpoint_floats`), else its own."""
        plant = self.plant
        if plant.sensors.noise_std or plant.sensors.angle_quantum:
            return plant.measure()
        angles = plant.x.copy()
        n = plant.dyn.n
        return Measurement(angles[:n], angles[n:],
                           np.array(endpoint_floats(plant.dyn, angles.tolist())))

    def inputs(self, i: int) -> StepInputs:
        if i:
            self.meas = self._measure()
        if i < self.steps:
            self.pd_now, setpoint = self._path_now[i], list(self._setpoint_words[i])
        else:
            t = i * self.period
            self.pd_now = self.scenario.path(t)
            setpoint = [self.wire.endpoint.to_fixed(float(v))
                        for v in self.scenario.path(t + self.period)]
        to_binary = trig.rad_to_binary
        return StepInputs([int32(to_binary(v)) for v in self.meas.q.tolist()],
                          [int32(to_binary(v)) for v in self.meas.delta.tolist()], setpoint)

    def apply(self, i: int, torque_words: Sequence[int]) -> str | None:
        """Records sample i with its torque and integrates one period; a divergence message."""
        tau = np.array([self.wire.torque.to_float(int(w)) for w in torque_words])
        r = self.record
        r.t.append(i * self.period)
        r.p.append(self.meas.p)
        r.pd.append(self.pd_now)
        r.q.append(self.meas.q)
        r.eps.append(self.meas.delta)
        r.tau.append(tau)
        r.error = check_divergence(i * self.period, self.meas, self.pd_now, tau)
        if r.error is not None:
            return str(r.error)
        if i + 1 < self.steps:
            self.plant.advance(tau)
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        return self.record.arrays() if self.record.t else {}


def endpoint_floats(dyn: ArmDynamics, x: list[float]) -> list[float]:
    """``dyn.endpoint(x)`` on Python floats, the same operations in the same order (the chain's
    angles summed in turn, then sum of L_i cos(phi_i) and of L_i sin(phi_i) body by body): the
    same bits (tests/test_session_plant.py), a fifth of numpy's time on three bodies.  (2.3)
    numpy's matmul sums up to three products in turn but longer rows in another order: more
    bodies go to ``dyn.endpoint`` itself."""
    if dyn.size > 3:
        return dyn.endpoint(np.array(x)).tolist()
    phi, angle = [], 0.0
    for j in dyn._scalar_chain_of:
        angle += x[j]
        phi.append(angle)
    tip_x = tip_y = 0.0
    for length, a in zip(dyn._scalar_lengths, phi, strict=True):
        tip_x += length * math.cos(a)
        tip_y += length * math.sin(a)
    return [tip_x, tip_y] if dyn.n == 2 else [tip_x, tip_y, phi[-1]]


class RecordedInputs:
    """Inputs recorded from a closed loop (``ProgramController.io``), replayed; no plant."""

    def __init__(self, q: np.ndarray, delta: np.ndarray, p: np.ndarray):
        self.q, self.delta, self.p = (np.asarray(a, dtype=np.int64) for a in (q, delta, p))
        self.steps = len(self.q)

    def inputs(self, i: int) -> StepInputs:
        return StepInputs([int32(v) for v in self.q[i]], [int32(v) for v in self.delta[i]],
                          [int(v) for v in self.p[i]])

    def warm_up(self) -> None:
        pass

    def apply(self, i: int, torque_words: Sequence[int]) -> str | None:
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        return {}
