"""What a campaign worker computes once and reuses for every case: the desired path's samples and
the composite law's model along it.

Neither depends on the case: the controllers' model is the nominal arm (the payload, Ks scale,
Kd and sensors are the plant's, which the controller does not know), so p^d(t) at the loop's
sample times and the composite law's cartesian model along the desired path (its parameters
"computed along the desired path", Section 4; ``reference.controllers.composite``) are the same
for every sample of a campaign. A worker keeps them (``PATH_TABLES``, ``PATH_MODELS``) and hands
each case the very arrays the first case computed, so every result is the same to the bit:

- :func:`tabled_path`: ``path(t)`` looked up by ``t`` (a copy of the row the first call made);
- :func:`shared_path_model`: the composite controller's ``DesiredPathModel`` replaced by one
  that looks up ``next(setpoint, second_difference)`` by its exact inputs (the previous state
  on the path and both arrays, byte for byte) and computes only what no case has asked yet.
"""

from __future__ import annotations

import numpy as np

#: worker-wide: path -> {t: p^d(t)}
PATH_TABLES: dict = {}
#: worker-wide: (arm, period, elbow, iterations) -> {(x_prev, setpoint, D2 p^d) bytes: (model,
#: x)}
PATH_MODELS: dict = {}
#: at most this many entries a table (a runaway use cannot fill the memory)
TABLE_LIMIT = 200_000


class TabledPath:
    """``path(t)`` for scalar ``t`` from a worker-wide table; other arguments go to ``path``."""

    def __init__(self, path, table: dict):
        self.path, self.table = path, table

    def __call__(self, t):
        if not isinstance(t, float):
            return self.path(t)
        row = self.table.get(t)
        if row is None:
            row = np.asarray(self.path(t))
            if len(self.table) < TABLE_LIMIT:
                self.table[t] = row
        return row.copy()

    def __getattr__(self, name):
        return getattr(self.path, name)


def tabled_path(path) -> TabledPath:
    """``path`` (a hashable desired path, e.g. ``reference.trajectory.CirclePath``) with its
    samples kept in the worker for every case that follows the same path."""
    return TabledPath(path, PATH_TABLES.setdefault(path, {}))


class SharedPathModel:
    """A ``DesiredPathModel`` whose ``next`` results are looked up by their exact inputs."""

    def __init__(self, inner, table: dict):
        self.inner, self.table = inner, table

    def start(self, setpoint: np.ndarray) -> None:
        self.inner.start(setpoint)

    def next(self, setpoint: np.ndarray, second_difference: np.ndarray):
        inner = self.inner
        key = (inner.x_prev.tobytes(), np.asarray(setpoint, dtype=float).tobytes(),
               np.asarray(second_difference, dtype=float).tobytes())
        hit = self.table.get(key)
        if hit is None:
            model = inner.next(setpoint, second_difference)
            if len(self.table) < TABLE_LIMIT:
                self.table[key] = (model, inner.x_prev.copy())
            return model
        model, x = hit
        inner.x_prev = x.copy()
        return model

    def __getattr__(self, name):
        return getattr(self.inner, name)


def shared_path_model(controller) -> None:
    """Give a ``CompositeController`` the worker's table of its path model (in place); other
    controllers are left as they are."""
    inner = getattr(controller, "path_model", None)
    if inner is None or isinstance(inner, SharedPathModel):
        return
    key = (inner.dyn.arm, float(inner.period), inner.elbow, int(inner.iterations))
    controller.path_model = SharedPathModel(inner, PATH_MODELS.setdefault(key, {}))
