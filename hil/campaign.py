"""Robustness campaigns: a TOML file of plant perturbations -> cases -> results.jsonl -> summary.

A campaign runs closed loops against plants that differ from the controller's model in ways the
controller does not know (payload at the tip, Ks scale, fictitious damping Kd, sensor noise and
quantisation), drawn Monte Carlo from the campaign's seed. This module is the campaign model:

- ``load_campaign`` / ``parse_campaign``: validate the TOML; errors name the file and the field
  (``campaign.toml: sweep.payload.max: must be >= min (1), got 0.5``);
- ``Campaign.cases``: the expansion, deterministic given the seed: sample i draws every swept
  parameter from its own stream (seed, i, parameter), so adding samples or parameters leaves the
  other draws unchanged; every case has a stable id hashed from what it runs;
- ``execute``: the cases not yet in ``DIR/results.jsonl`` on a local process pool (default) or an
  existing Dask cluster; each result is appended as one flushed JSON line as soon as it
  finishes; an exception becomes an ``error`` record with its traceback summary; Ctrl-C stops
  submitting and keeps what finished;
- ``summarize`` / ``format_summary`` / ``plot_summary``: counts and metric distributions per
  group (kind and variant, e.g. ``float/adaptive``), ``DIR/summary.json``, the printed table
  and ``DIR/summary.png``.

Case kinds are a registry (``KINDS``, ``register_kind``): ``float`` (the float controllers) and
``fixed`` (the fixed-point program with the campaign's scaling plan) are defined here; another
module adds a kind (HIL, fault injection) by calling ``register_kind`` at import and naming that
module in the campaign's ``plugins`` (``hil.bus_campaign`` adds ``hil`` and ``faults``). A kind
brings its config table, its variants per sample, a once-per-campaign ``prepare`` (run in the
parent; its result is passed to every case), the function that runs one case in a worker,
extra summary columns (optionally ``must_be`` checks, e.g. frames lost by the tester must be
0) and whether its cases need a CAN bus (``needs_bus``: the command then runs the campaign where
the bus is).
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import math
import multiprocessing
import os
import queue
import signal
import socket
import sys
import time
import tomllib
import traceback
import zlib
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from reference.arm import ArmSpec, ArmSpecError, load_arm, with_payload
from reference.cases import ADAPTATIONS, CASES, Options, Scenario
from reference.controllers.adaptive import REGRESSOR_CHOICES
from reference.controllers.composite import EPS_BAR_CHOICES
from reference.controllers.gains import POLE_CHOICES
from reference.dynamics import ArmDynamics
from reference.errors import BadInputError
from reference.loop import Record, run_closed_loop
from reference.metrics import paper_metrics
from reference.plant import SensorModel
from reference.trajectory import PROFILES

RESULTS_FILE, SUMMARY_FILE, CAMPAIGN_FILE, PLOT_FILE = (
    "results.jsonl", "summary.json", "campaign.json", "summary.png")

#: the figures ``reference.metrics.paper_metrics`` returns, in its order
PAPER_METRICS = ("max_ex_percent", "max_ey_percent", "oscillation_4_6_mrad",
                 "oscillation_5_6_mrad")
#: reported for every closed-loop case beside the paper metrics
ENDPOINT_METRIC = "max_endpoint_error_mm"
STATUSES = ("ok", "diverged", "error")
#: at most this many diverged and failed cases are listed per kind in summary.json
LIST_LIMIT = 100
TRACEBACK_CHARS = 4000


class CampaignError(BadInputError):
    """A campaign file, option or output folder that cannot be used; the message names it."""


# --------------------------------------------------------------------------- swept parameters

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
                    "min": _finite_or_none(self.low), "max": _finite_or_none(self.high)}
        return {"distribution": "choice", "values": list(self.values)}


def draw_stream(seed: int, sample: int, name: str) -> np.random.Generator:
    """The random stream of one parameter of one sample (independent of every other)."""
    return np.random.default_rng([seed, sample, zlib.crc32(name.encode())])


# --------------------------------------------------------------------------- kinds (registry)

@dataclass(frozen=True)
class Column:
    """One summary column of a kind: ``compute(records of one group)`` -> JSON-able value
    (a group is a kind and variant, e.g. ``float/adaptive``).

    With ``must_be`` set the campaign fails (exit 1) when the value differs (e.g. 0 crashes).
    """

    key: str
    header: str
    compute: Callable[[list[dict]], Any]
    must_be: Any = None
    width: int = 9


@dataclass(frozen=True)
class Case:
    """One closed-loop run: what is perturbed (``params``) and what runs (kind, variant)."""

    id: str
    kind: str
    sample: int
    variant: dict
    params: dict
    arm: ArmSpec
    options: dict
    metrics: tuple[str, ...]
    config: dict

    def describe(self) -> dict:
        """What a result line carries about its case."""
        return {"id": self.id, "kind": self.kind, "sample": self.sample,
                "variant": dict(self.variant), "params": dict(self.params)}


def _no_config(table: dict, where: str, base: Path) -> dict:
    if table:
        raise CampaignError(f"{where}.{sorted(table)[0]}: unknown key (this kind takes none)")
    return {}


@dataclass(frozen=True)
class Kind:
    """A case kind. ``run(case, shared)`` runs in a worker and returns the result fields
    (``status``: "ok" or "diverged", plus anything JSON-able); ``parse(table, where, base)``
    validates the kind's config table ``[NAME]``; ``variants(campaign)`` lists the runs per
    sample (e.g. one per controller); ``prepare(campaign, out)`` runs once in the parent when
    the kind has cases to run and its return value is passed to every case as ``shared``."""

    name: str
    run: Callable[[Case, Any], dict]
    parse: Callable[[dict, str, Path], dict] = _no_config
    variants: Callable[[Campaign], list[dict]] = lambda campaign: [{}]
    prepare: Callable[[Campaign, Path], Any] | None = None
    columns: tuple[Column, ...] = ()
    doc: str = ""
    needs_bus: bool = False            # its cases run on a SocketCAN bus (vcan)
    #: ``describe(records of one group)`` -> what the group is, for summary.json's ``about``
    #: (e.g. the injected fault and its expected behaviour); not a table column
    describe: Callable[[list[dict]], dict] | None = None
    #: ``case_config(config, variant)`` -> the part of the kind's config one variant's cases
    #: get (and whose change re-runs them); default: all of it
    case_config: Callable[[dict, dict], dict] | None = None


#: case kinds by name; add one with ``register_kind``
KINDS: dict[str, Kind] = {}


def needs_bus(campaign: Campaign) -> bool:
    """Whether some kind of the campaign runs its cases on a CAN bus."""
    return any(KINDS[name].needs_bus for name in campaign.kinds)


def register_kind(kind: Kind) -> Kind:
    """Add (or replace) a case kind. Its ``run`` must be a module-level function (workers
    import it by name)."""
    if not kind.name.isidentifier() or kind.name in _TOP_KEYS:
        raise ValueError(f"kind name {kind.name!r}: must be an identifier, not one of "
                         f"{', '.join(sorted(_TOP_KEYS))}")
    KINDS[kind.name] = kind
    return kind


# --------------------------------------------------------------------------- the campaign

@dataclass
class Campaign:
    """A validated campaign file."""

    name: str
    seed: int
    samples: int
    kinds: tuple[str, ...]
    arm: ArmSpec
    arm_ref: str                       # what load_arm / propose_plan take (name or path)
    options: dict                      # reference.cases.Options fields except sensors, payload
    metrics: tuple[str, ...]
    sweep: dict[str, Distribution]
    kind_config: dict[str, dict] = field(default_factory=dict)
    plugins: tuple[str, ...] = ()
    source: str = "campaign"

    def nominal_options(self) -> Options:
        """The controller's options: ideal sensors, no payload."""
        return Options(**self.options)

    def draw(self, sample: int) -> dict:
        """The swept parameters of one sample (nominal values where not swept)."""
        params: dict[str, Any] = {}
        for name, spec in SWEEP_PARAMS.items():
            dist = self.sweep.get(name)
            params[name] = (dist.draw(draw_stream(self.seed, sample, name)) if dist
                            else spec.nominal)
        params["sensor_seed"] = int(draw_stream(self.seed, sample, "sensor_seed")
                                    .integers(2**31 - 1))
        return params

    def cases(self) -> list[Case]:
        """Every case, sample by sample; within a sample, kind by kind, variant by variant."""
        arm_digest = _digest(repr((self.arm.gravity, self.arm.bodies, self.arm.path)))
        out = []
        for sample in range(self.samples):
            params = self.draw(sample)
            for kind_name in self.kinds:
                kind = KINDS[kind_name]
                whole = self.kind_config.get(kind_name, {})
                for variant in kind.variants(self):
                    config = kind.case_config(whole, variant) if kind.case_config else whole
                    digest = _digest(_canonical({
                        "kind": kind_name, "variant": variant, "sample": sample,
                        "params": params, "arm": arm_digest, "options": self.options,
                        "config": config}))
                    label = "-".join(str(v) for v in variant.values())
                    case_id = f"{kind_name}{'-' + label if label else ''}-{sample:04d}-" \
                              f"{digest[:10]}"
                    out.append(Case(case_id, kind_name, sample, dict(variant), dict(params),
                                    self.arm, dict(self.options), self.metrics, config))
        return out

    def as_json(self) -> dict:
        return {"name": self.name, "seed": self.seed, "samples": self.samples,
                "kinds": list(self.kinds), "arm": self.arm_ref, "arm_name": self.arm.name,
                "options": self.options, "metrics": list(self.metrics),
                "sweep": {k: v.as_json() for k, v in self.sweep.items()},
                "kind_config": self.kind_config, "plugins": list(self.plugins),
                "source": self.source}


_TOP_KEYS = {"name", "seed", "samples", "kinds", "arm", "metrics", "plugins", "options",
             "sweep"}
_OPTION_TYPES = {"profile": str, "regressor": str, "poles": str, "eps_bar": str,
                 "adaptation": str, "period": float, "step": float, "duration": float,
                 "path_duration": float}
_OPTION_CHOICES = {"profile": PROFILES, "regressor": REGRESSOR_CHOICES, "poles": POLE_CHOICES,
                   "eps_bar": EPS_BAR_CHOICES, "adaptation": ADAPTATIONS}


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign TOML file; errors start with the file name."""
    path = Path(path)
    if not path.is_file():
        raise CampaignError(f"{path}: no such campaign file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from None
    return parse_campaign(data, str(path), base=path.parent)


def parse_campaign(data: dict, source: str = "campaign", base: Path | None = None) -> Campaign:
    """Validate a parsed campaign document; ``base`` resolves relative file names."""
    try:
        return _parse(data, source, Path(base or "."))
    except CampaignError as exc:
        raise CampaignError(f"{source}: {exc}") from None


def _parse(data: dict, source: str, base: Path) -> Campaign:
    plugins = _string_list(data, "plugins", default=[])
    for module in plugins:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise CampaignError(f"plugins: cannot import {module!r}: {exc}") from None
    unknown = sorted(set(data) - _TOP_KEYS - set(KINDS))
    if unknown:
        raise CampaignError(f"{unknown[0]}: unknown key (allowed: "
                            f"{', '.join(sorted(_TOP_KEYS | set(KINDS)))})")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise CampaignError("name: expected a non-empty string")
    seed = _integer(data, "seed", minimum=0)
    samples = _integer(data, "samples", minimum=1)
    kinds = _string_list(data, "kinds", default=["float"])
    if not kinds:
        raise CampaignError("kinds: expected at least one kind")
    for index, kind in enumerate(kinds):
        if kind not in KINDS:
            raise CampaignError(f"kinds[{index}]: {kind!r} is not a registered kind (known: "
                                f"{', '.join(sorted(KINDS))}; more come from plugins)")
    if len(set(kinds)) != len(kinds):
        raise CampaignError("kinds: a kind is listed twice")
    arm_value = data.get("arm", "paper-two-link")
    if not isinstance(arm_value, str) or not arm_value:
        raise CampaignError("arm: expected a shipped arm name or a path to an arm TOML")
    arm_ref = arm_value
    if arm_value.endswith(".toml") or (base / arm_value).exists():
        arm_ref = str(base / arm_value)
    try:
        arm = load_arm(arm_ref)
    except ArmSpecError as exc:
        raise CampaignError(f"arm: {exc}") from None
    options = _parse_options(data.get("options", {}))
    try:
        Scenario(arm, Options(**options))
    except ValueError as exc:
        raise CampaignError(f"options: {exc}") from None
    metrics = _string_list(data, "metrics", default=list(PAPER_METRICS))
    for index, metric in enumerate(metrics):
        if metric not in PAPER_METRICS:
            raise CampaignError(f"metrics[{index}]: {metric!r} is not a paper metric "
                                f"({', '.join(PAPER_METRICS)})")
    sweep_table = data.get("sweep", {})
    if not isinstance(sweep_table, dict):
        raise CampaignError("sweep: expected a table of parameters")
    sweep = {}
    for key, value in sweep_table.items():
        if key not in SWEEP_PARAMS:
            raise CampaignError(f"sweep.{key}: unknown parameter (allowed: "
                                f"{', '.join(SWEEP_PARAMS)})")
        sweep[key] = _parse_distribution(value, SWEEP_PARAMS[key], f"sweep.{key}")
    if arm.m == 0:
        for key in ("stiffness_scale", "damping"):
            if key in sweep:
                raise CampaignError(f"sweep.{key}: arm {arm.name} has no fictitious joint")
    kind_config = {}
    for kind_name in sorted(set(kinds) | (set(data) & set(KINDS))):
        table = data.get(kind_name, {})
        if not isinstance(table, dict):
            raise CampaignError(f"{kind_name}: expected a table")
        kind_config[kind_name] = KINDS[kind_name].parse(table, kind_name, base)
    return Campaign(name, seed, samples, tuple(kinds), arm, arm_ref, options, tuple(metrics),
                    sweep, kind_config, tuple(plugins), source)


def _parse_options(table) -> dict:
    if not isinstance(table, dict):
        raise CampaignError("options: expected a table")
    out = {}
    for key, value in table.items():
        where = f"options.{key}"
        if key in ("sensors", "payload"):
            raise CampaignError(f"{where}: set by the campaign's [sweep] "
                                f"({'noise_std, angle_quantum' if key == 'sensors' else key})")
        if key not in _OPTION_TYPES:
            raise CampaignError(f"{where}: unknown option (allowed: "
                                f"{', '.join(_OPTION_TYPES)})")
        if _OPTION_TYPES[key] is str:
            if value not in _OPTION_CHOICES[key]:
                raise CampaignError(f"{where}: {value!r} is not one of "
                                    f"{', '.join(_OPTION_CHOICES[key])}")
            out[key] = value
        else:
            out[key] = _number(table, key, "options", positive=True)
    return out


def _parse_distribution(value, spec: ParamSpec, where: str) -> Distribution:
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
        return Distribution("fixed", value=within(_number(value, "value", where), "value"))
    if kind == "choice":
        values = value["values"] if "values" in value else None
        if not isinstance(values, list) or not values:
            raise CampaignError(f"{where}.values: expected a non-empty list of numbers")
        numbers = tuple(within(_number({"values": v}, "values", where), "values")
                        for v in values)
        return Distribution("choice", values=numbers)
    if kind in ("uniform", "loguniform"):
        low = within(_number(value, "min", where), "min")
        high = _number(value, "max", where)
        if kind == "loguniform" and not low > 0:
            raise CampaignError(f"{where}.min: must be > 0 for a loguniform distribution, "
                                f"got {low:g}")
        if not high >= low:
            raise CampaignError(f"{where}.max: must be >= min ({low:g}), got {high:g}")
        return Distribution(kind, low=low, high=high)
    mean = _number(value, "mean", where)
    std = _number(value, "std", where, nonnegative=True)
    if "min" in value:
        low = within(_number(value, "min", where), "min")
    elif spec.strict:
        raise CampaignError(f"{where}.min: required for a normal distribution (draws are "
                            f"clipped to it; must be {bound})")
    else:
        low = spec.lower
    high = _number(value, "max", where) if "max" in value else math.inf
    if not high >= low:
        raise CampaignError(f"{where}.max: must be >= min ({low:g}), got {high:g}")
    return Distribution("normal", low=low, high=high, mean=mean, std=std)


def _number(table: dict, key: str, where: str, *, positive=False, nonnegative=False) -> float:
    name = f"{where}.{key}" if where else key
    if key not in table:
        raise CampaignError(f"{name}: missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CampaignError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise CampaignError(f"{name}: must be finite, got {value}")
    if positive and not value > 0:
        raise CampaignError(f"{name}: must be > 0, got {value:g}")
    if nonnegative and not value >= 0:
        raise CampaignError(f"{name}: must be >= 0, got {value:g}")
    return value


def _integer(table: dict, key: str, *, minimum: int, where: str = "",
             default: int | None = None) -> int:
    name = f"{where}.{key}" if where else key
    if key not in table:
        if default is None:
            raise CampaignError(f"{name}: missing")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise CampaignError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return value


def _string_list(table: dict, key: str, *, default: list[str], where: str = "") -> list[str]:
    name = f"{where}.{key}" if where else key
    value = table.get(key, default)
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise CampaignError(f"{name}: expected a list of strings, got {value!r}")
    return list(value)


# --------------------------------------------------------------------------- running one case

def plant_arm(arm: ArmSpec, params: dict) -> ArmSpec:
    """The plant of a case: Ks scaled, Kd replaced (when swept), the payload at the tip."""
    scale, damping = params.get("stiffness_scale", 1.0), params.get("damping")
    bodies = tuple(
        body if body.actuated else replace(
            body, fictitious_stiffness=body.fictitious_stiffness * scale,
            fictitious_damping=body.fictitious_damping if damping is None else damping)
        for body in arm.bodies)
    plant = replace(arm, bodies=bodies)
    return with_payload(plant, params["payload"]) if params.get("payload") else plant


def case_scenario(case: Case) -> Scenario:
    """The controller's scenario: the nominal arm, the case's options and sensors."""
    p = case.params
    sensors = SensorModel(p.get("angle_quantum", 0.0), p.get("noise_std", 0.0),
                          p.get("sensor_seed", 0))
    return Scenario(case.arm, Options(**case.options, sensors=sensors,
                                      payload=p.get("payload", 0.0)))


def run_against_plant(case: Case, controller) -> tuple[Record, Scenario]:
    """One closed loop of ``controller`` against the case's perturbed plant."""
    scenario = case_scenario(case)
    o = scenario.options
    plant = ArmDynamics(plant_arm(case.arm, case.params))
    record = run_closed_loop(plant, controller, scenario.path, o.duration, o.period, o.step,
                             o.sensors, case.arm.path.elbow,
                             start=scenario.start_for(controller))
    return record, scenario


def closed_loop_fields(record: Record, radius: float, metrics: Iterable[str]) -> dict:
    """status, divergence, the chosen paper metrics and the max end-point error of a run."""
    arrays = record.arrays()
    figures = paper_metrics(arrays["t"], arrays["p"], arrays["pd"], arrays["eps"], radius)
    error = np.asarray(arrays["pd"])[:, :2] - np.asarray(arrays["p"])[:, :2]
    worst = float(np.max(np.hypot(error[:, 0], error[:, 1]))) * 1000.0 if error.size else None
    diverged = record.error
    return {
        "status": "diverged" if diverged is not None else "ok",
        "divergence": None if diverged is None else {
            "time": diverged.time, "quantity": diverged.quantity,
            "value": _finite_or_none(diverged.value)},
        "metrics": {k: _finite_or_none(figures[k]) for k in metrics},
        ENDPOINT_METRIC: _finite_or_none(worst),
        "samples": len(arrays["t"]),
    }


def run_float_case(case: Case, shared) -> dict:
    """The float controller ``case.variant['controller']`` against the perturbed plant."""
    scenario = case_scenario(case)
    controller = scenario.make_controller(case.variant["controller"])
    record, scenario = run_against_plant(case, controller)
    fields = closed_loop_fields(record, case.arm.path.radius, case.metrics)
    rlse = getattr(controller, "rlse", None)
    fields["rlse_resets"] = rlse.resets if rlse is not None else None
    fields["saturations"] = None
    return fields


def run_fixed_case(case: Case, shared) -> dict:
    """The fixed-point adaptive program (the firmware's arithmetic) with the campaign's plan."""
    from reference.fixed.backend import FixedBackend
    from reference.fixed.controller import ProgramController

    backend = FixedBackend(shared["fracs"], bits=shared["bits"])
    controller = ProgramController(case_scenario(case), backend)
    record, _ = run_against_plant(case, controller)
    fields = closed_loop_fields(record, case.arm.path.radius, case.metrics)
    fields["rlse_resets"] = int(controller.state.rlse_resets)
    fields["saturations"] = backend.sat.total()
    fields["saturation_sites"] = backend.sat.as_dict()
    return fields


def _parse_float(table: dict, where: str, base: Path) -> dict:
    unknown = sorted(set(table) - {"controllers"})
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key (allowed: controllers)")
    controllers = _string_list(table, "controllers", default=["adaptive"], where=where)
    if not controllers:
        raise CampaignError(f"{where}.controllers: expected at least one controller")
    for index, name in enumerate(controllers):
        if name not in CASES:
            raise CampaignError(f"{where}.controllers[{index}]: {name!r} is not one of "
                                f"{', '.join(CASES)}")
    return {"controllers": controllers}


#: the keys of a kind's table that choose its scaling plan (see ``parse_plan_config``)
PLAN_KEYS = ("bits", "headroom", "plan")


def _parse_fixed(table: dict, where: str, base: Path) -> dict:
    unknown = sorted(set(table) - set(PLAN_KEYS))
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key (allowed: bits, headroom, "
                            "plan)")
    return parse_plan_config(table, where, base)


def parse_plan_config(table: dict, where: str, base: Path) -> dict:
    """The plan keys of a kind's table: ``bits`` (8..32, default 32), ``headroom`` (>= 1),
    ``plan`` (a plan file relative to the campaign file; default: proposed once)."""
    from reference.fixed.plan import DEFAULT_HEADROOM, PlanError, ScalingPlan

    bits = _integer(table, "bits", minimum=8, where=where, default=32)
    if bits > 32:
        raise CampaignError(f"{where}.bits: word length must be in 8..32, got {bits}")
    headroom = _number(table, "headroom", where) if "headroom" in table else DEFAULT_HEADROOM
    if not headroom >= 1.0:
        raise CampaignError(f"{where}.headroom: must be >= 1, got {headroom:g}")
    config: dict[str, Any] = {"bits": bits, "headroom": headroom, "plan": None}
    if "plan" in table:
        if not isinstance(table["plan"], str) or not table["plan"]:
            raise CampaignError(f"{where}.plan: expected the path of a plan file")
        path = base / table["plan"]
        try:
            plan = ScalingPlan.load(path)
        except PlanError as exc:
            raise CampaignError(f"{where}.plan: {exc}") from None
        if plan.bits != bits:
            raise CampaignError(f"{where}.plan: {path} is for {plan.bits}-bit words, "
                                f"{where}.bits is {bits}")
        config["plan"] = str(path)
        config["plan_sha256"] = _digest(_canonical(plan.fracs()))
    return config


def prepare_fixed(campaign: Campaign, out: Path) -> dict:
    """The scaling plan, once per campaign (``campaign_plan``)."""
    plan, _ = campaign_plan(campaign, out, campaign.kind_config["fixed"])
    return {"fracs": plan.fracs(), "bits": plan.bits}


def campaign_plan(campaign: Campaign, out: Path, config: dict):
    """(plan, its file) for a kind's plan config (``parse_plan_config``): the configured file,
    else the plan an earlier run proposed from the same arm, options, bits and headroom
    (DIR/plan-KEY.json), else proposed now (about 6 s for 6 s runs) and saved there."""
    from reference.fixed.plan import ScalingPlan, propose_plan

    if config["plan"]:
        return ScalingPlan.load(config["plan"]), Path(config["plan"])
    key = _digest(_canonical({"arm": repr((campaign.arm.gravity, campaign.arm.bodies,
                                            campaign.arm.path)),
                              "options": campaign.options, "bits": config["bits"],
                              "headroom": config["headroom"]}))[:10]
    saved = out / f"plan-{key}.json"
    if saved.is_file():
        return ScalingPlan.load(saved), saved
    plan = propose_plan(campaign.arm_ref, campaign.nominal_options(), bits=config["bits"],
                        headroom=config["headroom"])
    plan.save(saved)
    return plan, saved


# --------------------------------------------------------------------------- summary columns

def count_status(status: str) -> Callable[[list[dict]], int]:
    """A column compute: how many records have ``status``."""
    return lambda records: sum(r.get("status") == status for r in records)


def sum_field(key: str) -> Callable[[list[dict]], int | float | None]:
    """A column compute: the sum of a numeric result field (None where no record has it)."""
    def compute(records: list[dict]):
        values = [r[key] for r in records if isinstance(r.get(key), int | float)]
        return sum(values) if values else None
    return compute


def count_by(key: str) -> Callable[[list[dict]], dict | None]:
    """A column compute: merged counts of a result field that is a dict of name -> count
    (e.g. the firmware's outcome per fault)."""
    def compute(records: list[dict]):
        merged: dict[str, int] = {}
        for r in records:
            for name, count in (r.get(key) or {}).items():
                merged[name] = merged.get(name, 0) + count
        return dict(sorted(merged.items())) if merged else None
    return compute


def _saturated_cases(records: list[dict]) -> int | None:
    values = [r["saturations"] for r in records if isinstance(r.get("saturations"), int)]
    return sum(v > 0 for v in values) if values else None


#: the columns of every kind, before the kind's own
BASE_COLUMNS = (
    Column("cases", "cases", lambda records: len(records), width=6),
    Column("ok", "ok", count_status("ok"), width=6),
    Column("diverged", "diverged", count_status("diverged"), width=8),
    Column("error", "error", count_status("error"), width=6),
    Column("saturations", "saturations", sum_field("saturations"), width=11),
    Column("saturated_cases", "sat. cases", _saturated_cases, width=10),
)

register_kind(Kind("float", run_float_case, parse=_parse_float,
                   variants=lambda c: [{"controller": n}
                                       for n in c.kind_config["float"]["controllers"]],
                   doc="float controllers (reference.cases) against the perturbed plant"))
register_kind(Kind("fixed", run_fixed_case, parse=_parse_fixed, prepare=prepare_fixed,
                   doc="the fixed-point adaptive program with the campaign's scaling plan"))


# --------------------------------------------------------------------------- the results store

class ResultStore:
    """``DIR/results.jsonl``: one JSON object per finished case, appended and flushed."""

    def __init__(self, path: Path):
        self.path = path
        self.unreadable = 0

    def load(self) -> dict[str, dict]:
        """The latest record per case id (a line cut off by a kill is skipped and counted)."""
        records: dict[str, dict] = {}
        self.unreadable = 0
        if not self.path.is_file():
            return records
        with self.path.open() as handle:
            for line in handle:
                if not line.strip():
                    continue
                try:
                    record = json.loads(line)
                    records[record["id"]] = record
                except (json.JSONDecodeError, KeyError, TypeError):
                    self.unreadable += 1
        return records

    def __enter__(self) -> ResultStore:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = self.path.open("a")
        if self.path.stat().st_size:
            with self.path.open("rb") as tail:
                tail.seek(-1, os.SEEK_END)
                if tail.read(1) != b"\n":          # a line cut off by a kill: end it
                    self._handle.write("\n")
        return self

    def append(self, record: dict) -> None:
        self._handle.write(json.dumps(record, default=_jsonable, allow_nan=False) + "\n")
        self._handle.flush()

    def __exit__(self, *exc) -> None:
        self._handle.close()


# --------------------------------------------------------------------------- execution

def run_case(run: Callable[[Case, Any], dict], case: Case, shared) -> dict:
    """Run one case in a worker: its result record, or an ``error`` record with the traceback
    summary when it raises. Never raises (except BaseExceptions such as KeyboardInterrupt)."""
    started = time.perf_counter()
    try:
        fields = dict(run(case, shared))
        if fields.get("status", "ok") not in ("ok", "diverged"):
            raise ValueError(f"kind {case.kind}: status {fields.get('status')!r} is not ok or "
                             "diverged")
        fields.setdefault("status", "ok")
        fields = json.loads(json.dumps(_clean(fields), default=_jsonable, allow_nan=False))
    except Exception as exc:           # noqa: BLE001 - recorded, never dropped
        fields = {"status": "error", "error": error_fields(exc)}
    return {**case.describe(), **{k: v for k, v in fields.items() if k not in _RESERVED},
            "seconds": round(time.perf_counter() - started, 4),
            "worker": f"{socket.gethostname()}:{os.getpid()}", "code": code_fingerprint(run)}


#: record keys a kind's fields cannot override
_RESERVED = {"id", "kind", "sample", "variant", "params", "seconds", "worker", "code"}


@functools.cache
def code_fingerprint(run: Callable) -> str:
    """A digest of the code a case's result depends on: the ``reference`` package, this module
    and the module of the kind's ``run``. A resumed campaign whose finished results came from
    other code says so (the case ids name what runs, not the code that runs it)."""
    import reference

    files = sorted(Path(reference.__file__).parent.rglob("*.py"))
    files += [Path(__file__)]
    module = sys.modules.get(getattr(run, "__module__", ""))
    if module is not None and getattr(module, "__file__", None):
        files.append(Path(module.__file__))
    digest = hashlib.sha256()
    for path in dict.fromkeys(files):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def error_fields(exc: BaseException, where: str = "case") -> dict:
    """type, message and the last frames of the traceback (at most TRACEBACK_CHARS)."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    if len(text) > TRACEBACK_CHARS:
        text = "...\n" + text[-TRACEBACK_CHARS:]
    return {"type": type(exc).__name__, "message": str(exc), "where": where,
            "traceback": text}


def _worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops the campaign cleanly."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


class _LocalPool:
    """concurrent.futures process pool (spawned workers)."""

    def __init__(self, workers: int):
        self.workers = workers
        self.label = f"local pool, {workers} worker{'s' if workers != 1 else ''}"
        self.restarts = 0
        self.executor = self._new()

    def _new(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init)

    def start(self) -> None:
        """Spawn every worker now (so that start-up is not charged to the first cases)."""
        futures = [self.executor.submit(_warm, 0.05) for _ in range(self.workers)]
        for future in futures:
            future.result()

    def slots(self) -> int:
        return self.workers

    def submit(self, *args):
        try:
            return self.executor.submit(run_case, *args)
        except BrokenProcessPool:
            # a worker died (a case crashed the interpreter): the cases then in the pool are
            # recorded as errors by their futures; the campaign goes on in a new pool
            self.executor.shutdown(wait=False, cancel_futures=True)
            self.restarts += 1
            self.executor = self._new()
            return self.executor.submit(run_case, *args)

    def cancel(self, futures) -> None:
        for future in futures:
            future.cancel()

    def close(self, wait: bool = True) -> None:
        processes = list(getattr(self.executor, "_processes", {}).values())
        self.executor.shutdown(wait=wait, cancel_futures=True)
        if not wait:                       # interrupted: end our own workers, not just leave
            for process in processes:
                process.terminate()


class _DaskPool:
    """An existing dask.distributed cluster, reached at its scheduler address."""

    def __init__(self, address: str, timeout: float = 10.0):
        try:
            from distributed import Client
        except ImportError:
            raise CampaignError("--scheduler: dask.distributed is not installed "
                                "(pip install 'dask[distributed]')") from None
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"--scheduler: cannot reach {address}: {exc}") from None
        self.address = address
        self.label = f"dask cluster at {address}"

    def start(self) -> None:
        try:
            self.client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            self.client.close()
            raise CampaignError(f"--scheduler: no worker joined {self.address} within 60 s"
                                ) from None
        self.label += f", {len(self.client.nthreads())} workers"

    def slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def submit(self, *args):
        return self.client.submit(run_case, *args, pure=False)

    def cancel(self, futures) -> None:
        if futures:
            self.client.cancel(list(futures))

    def close(self, wait: bool = True) -> None:
        self.client.close()


@dataclass
class RunReport:
    """What one ``execute`` call did."""

    cases: int                         # in the campaign
    already: int                       # finished before this call (skipped)
    submitted: int = 0
    finished: int = 0
    counts: dict = field(default_factory=lambda: dict.fromkeys(STATUSES, 0))
    interrupted: bool = False
    executor: str = ""
    start_seconds: float = 0.0         # starting the pool's workers / reaching the cluster
    prepare_seconds: float = 0.0       # kinds' prepare (e.g. the scaling plan)
    run_seconds: float = 0.0           # first submission to last result
    pool_restarts: int = 0             # local pool: new pools after a worker died

    @property
    def cases_per_second(self) -> float:
        return self.finished / self.run_seconds if self.run_seconds > 0 else float("nan")


def pending_cases(cases: list[Case], done: dict[str, dict], retry_errors: bool = False
                  ) -> list[Case]:
    """The cases without a result (or with an error result, when retrying errors)."""
    return [c for c in cases if c.id not in done
            or (retry_errors and done[c.id].get("status") == "error")]


def cases_to_run(campaign: Campaign, out: Path, retry_errors: bool = False,
                 limit: int | None = None) -> list[Case]:
    """The cases an ``execute`` call with these arguments would run."""
    todo = pending_cases(campaign.cases(), ResultStore(out / RESULTS_FILE).load(),
                         retry_errors)
    return todo if limit is None else todo[:limit]


def prepare_kinds(campaign: Campaign, out: Path, todo: list[Case],
                  shared: dict | None = None) -> dict:
    """Every kind's ``prepare`` result (None without one) for the kinds in ``todo``; those
    already in ``shared`` (prepared elsewhere, e.g. on the host before a guest runs the
    cases) are kept."""
    shared = dict(shared or {})
    for kind_name in dict.fromkeys(c.kind for c in todo):
        if kind_name not in shared:
            kind = KINDS[kind_name]
            shared[kind_name] = kind.prepare(campaign, out) if kind.prepare else None
    return shared


def execute(campaign: Campaign, out: Path, *, workers: int | None = None,
            scheduler: str | None = None, retry_errors: bool = False, limit: int | None = None,
            progress: bool | None = None, connect_timeout: float = 10.0,
            shared: dict | None = None,
            stop_requested: Callable[[], bool] | None = None) -> RunReport:
    """Run the campaign's unfinished cases into ``out/results.jsonl``; resumable.

    Local process pool of ``workers`` (default ``os.cpu_count()``), or the Dask cluster at
    ``scheduler`` (reached within ``connect_timeout`` s). ``limit`` caps how many cases this
    call runs. ``shared``: kinds' ``prepare`` results made beforehand (``prepare_kinds``).
    Ctrl-C (or ``stop_requested()`` turning true) stops submitting, waits for the started
    cases (a second Ctrl-C abandons them) and returns with ``interrupted`` set; what finished
    is in the file either way. Pool workers are spawned: a script that calls this needs the
    ``if __name__ == "__main__":`` guard (the ``flexarm`` command and pytest have it).
    """
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    cases = campaign.cases()
    store = ResultStore(out / RESULTS_FILE)
    done = store.load()
    todo = pending_cases(cases, done, retry_errors)
    if limit is not None:
        todo = todo[:limit]
    write_campaign_file(campaign, cases, out)
    report = RunReport(len(cases), len(cases) - len(pending_cases(cases, done, retry_errors)))
    if not todo:
        return report

    started = time.perf_counter()
    shared = prepare_kinds(campaign, out, todo, shared)
    report.prepare_seconds = time.perf_counter() - started

    started = time.perf_counter()
    pool = (_DaskPool(scheduler, connect_timeout) if scheduler
            else _LocalPool(max(1, workers or os.cpu_count() or 1)))
    report.executor = pool.label
    finished: queue.Queue = queue.Queue()
    in_flight: dict = {}
    try:
        pool.start()
        report.executor = pool.label
        report.start_seconds = time.perf_counter() - started
        window = 2 * pool.slots()
        waiting = deque(todo)
        suspects: deque[Case] = deque()       # in the pool when a worker died: rerun alone
        with store, tqdm(total=len(todo), desc=f"campaign {campaign.name}", unit="case",
                         disable=None if progress is None else not progress,
                         file=sys.stderr) as bar:
            started = time.perf_counter()

            def submit(case: Case, alone: bool) -> None:
                future = pool.submit(KINDS[case.kind].run, case, shared[case.kind])
                in_flight[future] = case, alone
                report.submitted += not alone
                future.add_done_callback(finished.put)

            def submit_more() -> None:
                while waiting and len(in_flight) < window:
                    submit(waiting.popleft(), alone=False)
                if not waiting and suspects and not in_flight:
                    submit(suspects.popleft(), alone=True)

            def record(future) -> None:
                case, alone = in_flight.pop(future)
                if future.cancelled():
                    return
                try:
                    result = future.result()
                except BrokenProcessPool as exc:
                    if not alone:              # which case killed the worker? find out later
                        suspects.append(case)
                        return
                    result = {**case.describe(), "status": "error", "seconds": None,
                              "worker": None, "error": {
                                  **error_fields(exc, where="executor"),
                                  "message": f"the worker process died running this case "
                                             f"alone: {exc}"}}
                except Exception as exc:     # noqa: BLE001 - the worker or the transport
                    result = {**case.describe(), "status": "error",
                              "error": error_fields(exc, where="executor"), "seconds": None,
                              "worker": None}
                store.append(result)
                report.finished += 1
                report.counts[result["status"]] = report.counts.get(result["status"], 0) + 1
                bar.update()
                bar.set_postfix({k: v for k, v in report.counts.items() if v}, refresh=False)

            try:
                submit_more()
                while in_flight:
                    if stop_requested is not None and stop_requested():
                        raise KeyboardInterrupt
                    try:
                        future = finished.get(timeout=0.25)
                    except queue.Empty:
                        continue
                    if future in in_flight:
                        record(future)
                    submit_more()
                report.pool_restarts = getattr(pool, "restarts", 0)
            except KeyboardInterrupt:
                report.interrupted = True
                waiting.clear()
                suspects.clear()
                pool.cancel([f for f in in_flight if not f.done()])
                for future in [f for f in in_flight if f.cancelled()]:
                    del in_flight[future]
                started_cases = sum(not f.done() for f in in_flight)
                bar.write(f"interrupted: waiting for the {started_cases} started cases "
                          "(Ctrl-C again to abandon them)", file=sys.stderr)
                try:
                    while in_flight:
                        future = finished.get(timeout=60)
                        if future in in_flight:
                            record(future)
                except (KeyboardInterrupt, queue.Empty):
                    pass
            report.run_seconds = time.perf_counter() - started
    finally:
        pool.close(wait=not report.interrupted)
    return report


def write_campaign_file(campaign: Campaign, cases: list[Case], out: Path) -> Path:
    """DIR/campaign.json: the validated configuration and every case's id and parameters."""
    data = {**campaign.as_json(), "case_count": len(cases),
            "cases": [c.describe() for c in cases]}
    path = out / CAMPAIGN_FILE
    path.write_text(json.dumps(data, indent=1, default=_jsonable) + "\n")
    return path


# --------------------------------------------------------------------------- summary

def distribution(values: Iterable) -> dict | None:
    """count, min, median, p95 and max of the finite values (None when there are none)."""
    numbers = np.array([v for v in values if isinstance(v, int | float) and math.isfinite(v)],
                       dtype=float)
    if not numbers.size:
        return None
    return {"count": int(numbers.size), "min": float(numbers.min()),
            "median": float(np.median(numbers)), "p95": float(np.percentile(numbers, 95)),
            "max": float(numbers.max())}


def group_name(kind: str, variant: dict) -> str:
    """How the summary groups cases: the kind, and its variant if any (``float/adaptive``)."""
    return f"{kind}/{'-'.join(str(v) for v in variant.values())}" if variant else kind


def _groups(campaign: Campaign, records: dict[str, dict]) -> dict[str, dict]:
    """group -> kind, planned case count and finished records, in the campaign's order."""
    groups: dict[str, dict] = {}
    for case in campaign.cases():
        entry = groups.setdefault(group_name(case.kind, case.variant), {
            "kind": case.kind, "variant": case.variant, "planned": 0, "rows": []})
        entry["planned"] += 1
        if case.id in records:
            entry["rows"].append(records[case.id])
    return groups


def _metric_value(record: dict, key: str):
    return record.get(key) if key == ENDPOINT_METRIC else (record.get("metrics") or {}).get(key)


def summarize(campaign: Campaign, records: dict[str, dict], report: RunReport | None = None
              ) -> dict:
    """The campaign's summary from its results (records of other campaigns are ignored).

    Per group (kind and variant): the columns (base, then the kind's own), the distribution of
    each metric over the ``ok`` cases and of the saturations per case, the diverged and failed
    cases; ``checks``: every ``must_be`` column; ``passed``: no error and every check holds.
    """
    grouped = _groups(campaign, records)
    ids = {r["id"] for g in grouped.values() for r in g["rows"]}
    cases = sum(g["planned"] for g in grouped.values())
    groups: dict[str, dict] = {}
    checks = []
    for name, g in grouped.items():
        kind, rows = KINDS[g["kind"]], g["rows"]
        ok = [r for r in rows if r.get("status") == "ok"]
        columns = {col.key: col.compute(rows) for col in (*BASE_COLUMNS, *kind.columns)}
        for col in kind.columns:
            if col.must_be is not None:
                checks.append({"group": name, "column": col.key, "value": columns[col.key],
                               "must_be": col.must_be,
                               "ok": columns[col.key] in (col.must_be, None)})
        code = code_fingerprint(kind.run)
        groups[name] = {
            "kind": g["kind"], "variant": g["variant"], "planned": g["planned"],
            "pending": g["planned"] - len(rows), "columns": columns,
            "headers": {col.key: col.header for col in (*BASE_COLUMNS, *kind.columns)},
            "about": kind.describe(rows) if kind.describe is not None and rows else None,
            "code": code,
            "results_from_other_code": sum(r.get("code") != code for r in rows),
            "metrics": {key: distribution(_metric_value(r, key) for r in ok)
                        for key in (*campaign.metrics, ENDPOINT_METRIC)},
            "saturations_per_case": distribution(r.get("saturations") for r in rows
                                                 if r.get("status") != "error"),
            "divergences": [{"id": r["id"], **(r.get("divergence") or {})}
                            for r in rows if r.get("status") == "diverged"][:LIST_LIMIT],
            "errors": [{"id": r["id"], "type": r["error"].get("type"),
                        "message": r["error"].get("message")}
                       for r in rows if r.get("status") == "error"][:LIST_LIMIT],
        }
    errors = sum(g["columns"]["error"] for g in groups.values())
    summary = {
        "campaign": campaign.name, "source": campaign.source, "seed": campaign.seed,
        "samples": campaign.samples, "arm": campaign.arm.name,
        "sweep": {k: v.as_json() for k, v in campaign.sweep.items()},
        "metrics_over": "ok cases", "cases": cases, "finished": len(ids),
        "pending": cases - len(ids),
        "stale_results": sum(1 for i in records if i not in ids),
        "results_from_other_code": sum(g["results_from_other_code"] for g in groups.values()),
        "groups": groups, "checks": checks,
        "passed": errors == 0 and all(c["ok"] for c in checks),
    }
    if report is not None:
        summary["last_run"] = {
            "executor": report.executor, "submitted": report.submitted,
            "finished": report.finished, "interrupted": report.interrupted,
            "pool_restarts": report.pool_restarts,
            "start_seconds": round(report.start_seconds, 3),
            "prepare_seconds": round(report.prepare_seconds, 3),
            "run_seconds": round(report.run_seconds, 3),
            "cases_per_second": _finite_or_none(round(report.cases_per_second, 4))}
    return summary


_METRIC_LABELS = {"max_ex_percent": "max|e_x| %", "max_ey_percent": "max|e_y| %",
                  "oscillation_4_6_mrad": "osc 4-6 s mrad",
                  "oscillation_5_6_mrad": "osc 5-6 s mrad",
                  ENDPOINT_METRIC: "max|p_d - p| mm"}


def format_summary(summary: dict) -> str:
    """The printed table: one row per group (every column), then the metric distributions."""
    groups = summary["groups"]
    columns: list[Column] = list(BASE_COLUMNS)
    for entry in groups.values():
        columns += [c for c in KINDS[entry["kind"]].columns
                    if c.key not in {x.key for x in columns}]
    width = max([16, *map(len, groups)])
    lines = [f"campaign {summary['campaign']}: {summary['finished']} of {summary['cases']} "
             f"cases finished, seed {summary['seed']}, arm {summary['arm']}",
             f"{'run':{width}s} " + " ".join(f"{c.header:>{c.width}s}" for c in columns)]
    for name, entry in groups.items():
        lines.append(f"{name:{width}s} " + " ".join(
            f"{_cell(entry['columns'].get(col.key)):>{col.width}s}" for col in columns))
    rows = []
    for name, entry in groups.items():
        dists = [(_METRIC_LABELS.get(key, key), dist) for key, dist in entry["metrics"].items()]
        dists.append(("saturations/case*", entry["saturations_per_case"]))
        rows += [f"{name:{width}s} {label:18s} " + " ".join(
                     f"{dist[s]:9.4g}" for s in ("min", "median", "p95", "max"))
                 for label, dist in dists if dist is not None]
    if rows:
        lines += ["", f"{'run':{width}s} {'metric (ok cases)':18s} {'min':>9s} {'median':>9s} "
                      f"{'p95':>9s} {'max':>9s}", *rows]
        if any("saturations/case*" in row for row in rows):
            lines.append("* saturations over the ok and diverged cases")
    for name, entry in groups.items():
        shown = entry["divergences"][:3]
        for d in shown:
            lines.append(f"{name}: {d['id']} diverged at t = {d.get('time', float('nan')):.3f} "
                         f"s ({d.get('quantity')})")
        if entry["columns"]["diverged"] > len(shown):
            lines.append(f"{name}: ... {entry['columns']['diverged'] - len(shown)} more "
                         "diverged (summary.json)")
        for e in entry["errors"][:5]:
            lines.append(f"{name}: {e['id']} error: {e['type']}: {e['message']}")
    if summary["results_from_other_code"]:
        lines.append(f"warning: {summary['results_from_other_code']} results were computed by "
                     "other code (reference/ or the kind's module changed since): use a new "
                     "--out to recompute them")
    for check in summary["checks"]:
        if not check["ok"]:
            lines.append(f"check failed: {check['group']} {check['column']} = "
                         f"{check['value']} (must be {check['must_be']})")
    return "\n".join(lines)


def plot_summary(campaign: Campaign, records: dict[str, dict], path: Path) -> Path:
    """DIR/summary.png: a histogram per metric over the ok cases (one colour per group, shared
    bins, log-spaced when the values span more than two decades), and of the saturations per
    case where a kind counts them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grouped = _groups(campaign, records)
    panels = [(_METRIC_LABELS.get(k, k), {"ok"}, lambda r, k=k: _metric_value(r, k))
              for k in (*campaign.metrics, ENDPOINT_METRIC)]
    if any(isinstance(r.get("saturations"), int) for g in grouped.values() for r in g["rows"]):
        panels.append(("saturations per case (ok and diverged)", {"ok", "diverged"},
                       lambda r: r.get("saturations")))
    cols = min(3, len(panels))
    rows_n = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.2 * rows_n), squeeze=False)
    for ax, (label, statuses, value) in zip(axes.flat, panels, strict=False):
        series = {name: [v for v in (value(r) for r in g["rows"] if r.get("status") in statuses)
                         if isinstance(v, int | float) and math.isfinite(v)]
                  for name, g in grouped.items()}
        everything = np.array([v for values in series.values() for v in values], dtype=float)
        if everything.size:
            bins = min(30, max(5, everything.size // 4))
            low, high = everything.min(), everything.max()
            if low > 0 and high / low > 100:
                edges = np.geomspace(low, high, bins + 1)
                ax.set_xscale("log")
            else:
                edges = np.histogram_bin_edges(everything, bins=bins)
            for index, (name, values) in enumerate(series.items()):
                if values:                     # one colour per group in every panel
                    ax.hist(values, bins=edges, alpha=0.55, color=f"C{index}",
                            label=f"{name} ({len(values)})")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no data (run too short?)", ha="center", va="center",
                    transform=ax.transAxes, color="0.5")
        ax.set_xlabel(label)
        ax.set_ylabel("cases")
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    counts = {s: sum(r.get("status") == s for g in grouped.values() for r in g["rows"])
              for s in STATUSES}
    fig.suptitle(f"campaign {campaign.name}: {counts['ok']} ok, {counts['diverged']} diverged, "
                 f"{counts['error']} error (metrics over ok cases)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_summary(campaign: Campaign, out: Path, report: RunReport | None = None,
                  plots: bool = True, extra: dict | None = None) -> dict:
    """Summarise ``out/results.jsonl`` into ``out/summary.json`` (and ``out/summary.png``);
    ``extra``: more top-level entries (e.g. which bus the cases ran on)."""
    records = ResultStore(out / RESULTS_FILE).load()
    summary = {**summarize(campaign, records, report), **(extra or {})}
    if plots:
        summary["plot"] = plot_summary(campaign, records, out / PLOT_FILE).name
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2, default=_jsonable) + "\n")
    return summary


# --------------------------------------------------------------------------- benchmark

def bench_campaign(samples: int = 12, duration: float = 2.0, workers: int | None = None,
                   out: Path | None = None) -> dict:
    """Cases per second of the same float cases on the local pool (``workers``, default
    os.cpu_count()) and on a 2-worker Dask LocalCluster on loopback, side by side in one run;
    prints both (never asserted) and returns the figures. ``out``: where the temporary
    results go (default: the system's temporary folder)."""
    import tempfile

    from distributed import LocalCluster

    config = {"name": "bench", "seed": 1, "samples": samples, "kinds": ["float"],
              "options": {"duration": duration},
              "sweep": {"payload": {"distribution": "uniform", "min": 0.0, "max": 2.0}}}
    campaign = parse_campaign(config, "bench")
    figures: dict[str, tuple[RunReport, float]] = {}
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        report = execute(campaign, Path(tmp) / "pool", workers=workers, progress=False)
        figures["local pool"] = report, _mean_case_seconds(Path(tmp) / "pool")
        started = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster:
            cluster_start = time.perf_counter() - started
            report = execute(campaign, Path(tmp) / "dask", scheduler=cluster.scheduler_address,
                             progress=False)
        report.start_seconds += cluster_start
        figures["LocalCluster"] = report, _mean_case_seconds(Path(tmp) / "dask")
    print(f"campaign throughput: {samples} float adaptive cases of {duration:g} s simulated, "
          f"{os.cpu_count()} CPUs (start: workers spawned / cluster up and connected)")
    print(f"{'executor':14s} {'workers':>7s} {'cases':>6s} {'start (s)':>10s} {'run (s)':>8s} "
          f"{'s per case':>11s} {'cases/s':>8s}")
    for label, (r, per_case) in figures.items():
        count = r.executor.rsplit(",", 1)[-1].split()[0]
        print(f"{label:14s} {count:>7s} {r.finished:6d} {r.start_seconds:10.2f} "
              f"{r.run_seconds:8.2f} {per_case:11.3f} {r.cases_per_second:8.3f}")
    return {label: {"executor": r.executor, "cases": r.finished,
                    "start_seconds": r.start_seconds, "run_seconds": r.run_seconds,
                    "mean_case_seconds": per_case, "cases_per_second": r.cases_per_second}
            for label, (r, per_case) in figures.items()}


def _mean_case_seconds(out: Path) -> float:
    seconds = [r["seconds"] for r in ResultStore(out / RESULTS_FILE).load().values()
               if r.get("seconds")]
    return sum(seconds) / len(seconds) if seconds else float("nan")


# --------------------------------------------------------------------------- helpers

def _canonical(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=_jsonable)


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _finite_or_none(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _clean(value):
    """NaN and infinities -> None, numpy scalars -> Python, recursively (JSON-safe)."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        return ",".join(f"{k}:{v}" for k, v in value.items())
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
