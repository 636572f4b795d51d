"""The plant parameters a campaign sweeps (``SWEEP_PARAMS``: payload, Ks scale, Kd, sensor
noise and quantum) and how each is drawn (``Distribution``, one random stream per sample and
parameter, ``draw_stream``), with the validation of a ``[sweep]`` entry."""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from ..values import finite_or_none
from .fields import CampaignError, number


@dataclass(frozen=True)
class ParamSpec:
    """A plant parameter the controller does not know; ``nominal`` when it is not swept."""

    name: str
    unit: str
    nominal: float | None
    lower: float = 0.0            # draws must be >= lower (> lower when ``strict``)
    strict: bool = False
    doc: str = ""


SWEEP_PARAMS = {p.name: p for p in (
    ParamSpec("payload", "kg", 0.0, doc="point mass at the tip (plant only)"),
    ParamSpec("stiffness_scale", "", 1.0, strict=True,
              doc="factor on every fictitious-joint stiffness Ks of the plant"),
    ParamSpec("damping", "N m s/rad", None,
              doc="fictitious-joint damping Kd of the plant (nominal: the arm's)"),
    ParamSpec("noise_std", "rad", 0.0, doc="Gaussian noise on every measured angle"),
    ParamSpec("angle_quantum", "rad", 0.0, doc="quantisation step of every measured angle"),
)}

#: which keys each distribution takes (required first, then optional)
DISTRIBUTIONS = {
    "fixed": (("value",), ()),
    "uniform": (("min", "max"), ()),
    "loguniform": (("min", "max"), ()),
    "normal": (("mean", "std"), ("min", "max")),
    "choice": (("values",), ()),
}


@dataclass(frozen=True)
class Distribution:
    """How one swept parameter is drawn; normal draws are clipped to [min, max]."""

    kind: str
    value: float = 0.0
    low: float = -math.inf
    high: float = math.inf
    mean: float = 0.0
    std: float = 0.0
    values: tuple[float, ...] = ()

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "fixed":
            return self.value
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        if self.kind == "normal":
            return float(min(max(rng.normal(self.mean, self.std), self.low), self.high))
        return float(self.values[int(rng.integers(len(self.values)))])

    def as_json(self) -> dict:
        if self.kind == "fixed":
            return {"distribution": "fixed", "value": self.value}
        if self.kind in ("uniform", "loguniform"):
            return {"distribution": self.kind, "min": self.low, "max": self.high}
        if self.kind == "normal":
            return {"distribution": "normal", "mean": self.mean, "std": self.std,
                    "min": finite_or_none(self.low), "max": finite_or_none(self.high)}
        return {"distribution": "choice", "values": list(self.values)}


def draw_stream(seed: int, sample: int, name: str) -> np.random.Generator:
    """The random stream of one parameter of one sample (independent of every other)."""
    return np.random.default_rng([seed, sample, zlib.crc32(name.encode())])


def parse_distribution(value, spec: ParamSpec, where: str) -> Distribution:
    """One ``[sweep]`` entry: a number (fixed) or a table naming its distribution."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = {"distribution": "fixed", "value": value}
    if not isinstance(value, dict):
        raise CampaignError(f"{where}: expected a number or a table with a distribution")
    kind = value.get("distribution", "fixed" if set(value) == {"value"} else None)
    if kind not in DISTRIBUTIONS:
        raise CampaignError(f"{where}.distribution: {'missing' if kind is None else repr(kind)}"
                            f" (one of {', '.join(DISTRIBUTIONS)})")
    required, optional = DISTRIBUTIONS[kind]
    allowed = {"distribution", *required, *optional}
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key for a {kind} distribution "
                            f"(allowed: {', '.join(sorted(allowed))})")
    bound = f"{'>' if spec.strict else '>='} {spec.lower:g}"

    def within(number: float, key: str) -> float:
        ok = number > spec.lower if spec.strict else number >= spec.lower
        if not ok:
            raise CampaignError(f"{where}.{key}: must be {bound}, got {number:g}")
        return number

    if kind == "fixed":
        return Distribution("fixed", value=within(number(value, "value", where), "value"))
    if kind == "choice":
        values = value["values"] if "values" in value else None
        if not isinstance(values, list) or not values:
            raise CampaignError(f"{where}.values: expected a non-empty list of numbers")
        numbers = tuple(within(number({"values": v}, "values", where), "values")
                        for v in values)
        return Distribution("choice", values=numbers)
    if kind in ("uniform", "loguniform"):
        low = within(number(value, "min", where), "min")
        high = number(value, "max", where)
        if kind == "loguniform" and not low > 0:
            raise CampaignError(f"{where}.min: must be > 0 for a loguniform distribution, "
                                f"got {low:g}")
        if not high >= low:
            raise CampaignError(f"{where}.max: must be >= min ({low:g}), got {high:g}")
        return Distribution(kind, low=low, high=high)
    mean = number(value, "mean", where)
    std = number(value, "std", where, nonnegative=True)
    if "min" in value:
        low = within(number(value, "min", where), "min")
    elif spec.strict:
        raise CampaignError(f"{where}.min: required for a normal distribution (draws are "
                            f"clipped to it; must be {bound})")
    else:
        low = spec.lower
    high = number(value, "max", where) if "max" in value else math.inf
    if not high >= low:
        raise CampaignError(f"{where}.max: must be >= min ({low:g}), got {high:g}")
    return Distribution("normal", low=low, high=high, mean=mean, std=std)
