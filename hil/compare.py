"""Comparing two runs: the paper metrics of each beside each other, and their differences.

A run is what ``hil.results.load_run`` reads (t, p, pd, eps, q, tau). Two runs are compared over
their common samples: both must have the same sample times there and the same dimensions; if one
is shorter (it diverged, say), the comparison covers the shorter one's samples and says so
(``Comparison.truncated``). All differences are B - A:

- end-point: the distance |p_B - p_A| of the position (x, y), mm, and each axis on its own;
  a third end-point coordinate (the orientation phi of a three-joint arm) is reported in mrad;
- deflection: each fictitious-joint angle, mrad;
- torque: each joint, N m.

For every quantity, ``max`` is the largest |difference| over the common samples and ``rms`` the
root mean square over them (for the end-point distance, of the distance; for the rest, of the
worst component, the one with the largest RMS). Nothing here prints or writes files.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reference.errors import BadInputError
from reference.metrics import paper_metrics

from .results import load_run
from .values import finite_or_none

#: sample times closer than this (s) are the same sample
TIME_TOLERANCE = 1e-9

METRIC_NAMES = ("max_ex_percent", "max_ey_percent", "oscillation_4_6_mrad",
                "oscillation_5_6_mrad")


class CompareError(BadInputError):
    """Two runs that cannot be compared; the message names the file and the array."""


@dataclass
class Stat:
    """Largest |difference| and RMS of one signal over the common samples."""

    max: float
    rms: float

    def as_json(self) -> dict:
        return {"max": finite_or_none(self.max), "rms": finite_or_none(self.rms)}


@dataclass
class Quantity:
    """One compared quantity: an overall figure and one per component."""

    unit: str
    overall: Stat | None                  # None when the quantity has no component (m = 0)
    components: dict[str, Stat] = field(default_factory=dict)

    def as_json(self) -> dict:
        return {"unit": self.unit,
                "max": finite_or_none(self.overall.max) if self.overall else None,
                "rms": finite_or_none(self.overall.rms) if self.overall else None,
                "components": {name: s.as_json() for name, s in self.components.items()}}


@dataclass
class Comparison:
    """Everything ``flexarm compare`` reports about runs A and B."""

    samples_a: int
    samples_b: int
    samples: int                          # the common samples compared
    t_end: float                          # time of the last common sample, s
    metrics_a: dict[str, float]
    metrics_b: dict[str, float]
    quantities: dict[str, Quantity]       # "endpoint", ["orientation"], "deflection", "torque"
    desired_max_mm: float                 # max |pd_B - pd_A| over the common samples

    @property
    def truncated(self) -> bool:
        return self.samples_a != self.samples_b

    @property
    def metrics_difference(self) -> dict[str, float]:
        return {k: self.metrics_b[k] - self.metrics_a[k] for k in METRIC_NAMES}

    @property
    def endpoint_max_mm(self) -> float:
        return self.quantities["endpoint"].overall.max

    def note(self, label_a: str = "A", label_b: str = "B") -> str | None:
        """A sentence on the samples left out, or None when both runs are the same length."""
        if not self.truncated:
            return None
        shorter, longer = ((label_a, label_b) if self.samples_a < self.samples_b
                           else (label_b, label_a))
        return (f"runs differ in length ({label_a}: {self.samples_a} samples, {label_b}: "
                f"{self.samples_b}): compared over the common {self.samples} samples "
                f"(0-{self.t_end:g} s); {shorter} ends early, the rest of {longer} is not compared "
                f"(the metrics are each run's own, over all its samples)")

    def as_json(self) -> dict:
        return {
            "samples_a": self.samples_a, "samples_b": self.samples_b,
            "common_samples": self.samples, "common_t_end": self.t_end,
            "truncated": self.truncated,
            "metrics_a": _clean(self.metrics_a), "metrics_b": _clean(self.metrics_b),
            "metrics_difference": _clean(self.metrics_difference),
            "differences": {name: q.as_json() for name, q in self.quantities.items()},
            "desired_path_max_difference_mm": finite_or_none(self.desired_max_mm),
        }


def load_pair(path_a: str | Path, path_b: str | Path) -> tuple[dict, dict]:
    """Read and check two run files; errors (``CompareError``) name the file and the array."""
    runs = []
    for path in (Path(path_a), Path(path_b)):
        try:
            run = load_run(path)
        except FileNotFoundError as exc:
            raise CompareError(str(exc)) from None
        except ValueError as exc:
            raise CompareError(str(exc).splitlines()[0]) from None
        except (TypeError, AttributeError):          # np.load gave one array (.npy), not a zip
            raise CompareError(f"{path}: not a run file (.npz): one array, not an archive "
                               f"of the run's arrays") from None
        check_run(run, str(path))
        runs.append(run)
    check_compatible(runs[0], runs[1], str(path_a), str(path_b))
    return runs[0], runs[1]


def check_run(run: dict, name: str) -> None:
    """The shapes of one run: t is N, p pd q tau are N x k, eps is N or N x m."""
    t = np.asarray(run["t"])
    if t.ndim != 1 or t.size == 0:
        raise CompareError(f"{name}: array t: expected a non-empty 1-D array of sample times, "
                           f"got shape {t.shape}")
    for key in ("p", "pd", "q", "tau", "eps"):
        value = np.asarray(run[key])
        allowed = (1, 2) if key == "eps" else (2,)
        if value.ndim not in allowed or value.shape[0] != t.size:
            expected = "N or N x m" if key == "eps" else "N x k"
            raise CompareError(f"{name}: array {key}: expected {expected} with N = {t.size} "
                               f"(the length of t), got shape {value.shape}")
        if not np.issubdtype(value.dtype, np.number):
            raise CompareError(f"{name}: array {key}: not numeric ({value.dtype})")
    if np.asarray(run["p"]).shape[1] != np.asarray(run["pd"]).shape[1]:
        raise CompareError(f"{name}: arrays p and pd: different widths "
                           f"{np.asarray(run['p']).shape[1]} and "
                           f"{np.asarray(run['pd']).shape[1]}")


def check_compatible(a: dict, b: dict, name_a: str = "A", name_b: str = "B") -> None:
    """Same dimensions, and the same sample times over the common samples."""
    for key in ("p", "q", "tau", "eps"):
        width_a, width_b = _width(a[key]), _width(b[key])
        if width_a != width_b:
            raise CompareError(f"{name_b}: array {key}: {width_b} columns, but {width_a} in "
                               f"{name_a}")
    ta, tb = np.asarray(a["t"], dtype=float), np.asarray(b["t"], dtype=float)
    n = min(ta.size, tb.size)
    mismatch = np.flatnonzero(~(np.abs(ta[:n] - tb[:n]) <= TIME_TOLERANCE))
    if mismatch.size:
        i = int(mismatch[0])
        raise CompareError(f"{name_b}: array t: sample {i} is at t = {tb[i]:.9g} s, but at "
                           f"t = {ta[i]:.9g} s in {name_a} (different sample times)")


def compare_runs(a: dict, b: dict, radius: float) -> Comparison:
    """Metrics of each run (each over all its own samples) and differences B - A."""
    check_run(a, "A")
    check_run(b, "B")
    check_compatible(a, b)
    n = min(len(a["t"]), len(b["t"]))
    quantities = {}
    p_diff = _prefix(b["p"], n) - _prefix(a["p"], n)
    quantities["endpoint"] = endpoint_difference(p_diff)
    if p_diff.shape[1] > 2:
        quantities["orientation"] = component_difference(1000.0 * p_diff[:, 2:], "mrad", "phi")
    quantities["deflection"] = component_difference(
        1000.0 * (_prefix(b["eps"], n) - _prefix(a["eps"], n)), "mrad", "eps")
    quantities["torque"] = component_difference(_prefix(b["tau"], n) - _prefix(a["tau"], n),
                                                "N m", "tau")
    pd_diff = 1000.0 * (_prefix(b["pd"], n)[:, :2] - _prefix(a["pd"], n)[:, :2])
    return Comparison(
        samples_a=len(a["t"]), samples_b=len(b["t"]), samples=n,
        t_end=float(np.asarray(a["t"])[n - 1]),
        metrics_a=run_metrics(a, radius), metrics_b=run_metrics(b, radius),
        quantities=quantities,
        desired_max_mm=float(np.max(np.linalg.norm(pd_diff, axis=1))))


def run_metrics(run: dict, radius: float) -> dict[str, float]:
    """The paper's figures of one run (``reference.metrics.paper_metrics``)."""
    return paper_metrics(np.asarray(run["t"]), np.asarray(run["p"]), np.asarray(run["pd"]),
                         np.asarray(run["eps"]), radius)


def endpoint_difference(p_diff_m: np.ndarray) -> Quantity:
    """The position difference (N x >= 2, m): the distance in the plane and each axis, in mm."""
    mm = 1000.0 * np.asarray(p_diff_m, dtype=float)[:, :2]
    distance = np.linalg.norm(mm, axis=1)
    components = {axis: _stat(mm[:, i]) for i, axis in enumerate("xy")}
    return Quantity("mm", _stat(distance), components)


def component_difference(diff: np.ndarray, unit: str, prefix: str) -> Quantity:
    """Per-component statistics of an N x k difference; overall: max of max, largest RMS."""
    diff = np.asarray(diff, dtype=float).reshape(len(diff), -1)
    components = {f"{prefix}{j + 1}": _stat(diff[:, j]) for j in range(diff.shape[1])}
    if not components:
        return Quantity(unit, None, {})
    overall = Stat(max(s.max for s in components.values()),
                   max(s.rms for s in components.values()))
    return Quantity(unit, overall, components)


def endpoint_deviation_mm(p_a: np.ndarray, p_b: np.ndarray) -> tuple[float, float, int]:
    """(max, RMS) of |p_B - p_A| in mm over the common samples, and how many there are."""
    n = min(len(p_a), len(p_b))
    stat = endpoint_difference(_prefix(p_b, n) - _prefix(p_a, n)).overall
    return stat.max, stat.rms, n


def _stat(values: np.ndarray) -> Stat:
    values = np.asarray(values, dtype=float)
    if not values.size:
        return Stat(float("nan"), float("nan"))
    return Stat(float(np.max(np.abs(values))), float(np.sqrt(np.mean(values**2))))


def _prefix(values, n: int) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values.reshape(len(values), -1)[:n]


def _width(values) -> int:
    values = np.asarray(values)
    return 1 if values.ndim == 1 else values.shape[1]


def _clean(metrics: dict[str, float]) -> dict[str, float | None]:
    return {key: finite_or_none(value) for key, value in metrics.items()}
