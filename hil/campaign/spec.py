"""The campaign file: ``load_campaign`` / ``parse_campaign`` validate the TOML (errors name the
file and the field) into a ``Campaign``, whose ``cases()`` is the deterministic expansion:
sample i draws every swept parameter from its own stream (seed, i, parameter), so adding
samples or parameters leaves the other draws unchanged; every case has a stable id hashed from
what it runs."""

from __future__ import annotations

import importlib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reference.arm import ArmSpec, ArmSpecError, load_arm
from reference.cases import ADAPTATIONS, Options, Scenario
from reference.controllers.adaptive import REGRESSOR_CHOICES
from reference.controllers.composite import EPS_BAR_CHOICES
from reference.controllers.gains import POLE_CHOICES
from reference.trajectory import PROFILES

from ..firmware_program import SHIPPED
from ..values import canonical, digest
from .fields import CampaignError, integer, number, string_list
from .kinds import KINDS, TOP_KEYS, Case
from .params import SWEEP_PARAMS, Distribution, draw_stream, parse_distribution

#: the figures ``reference.metrics.paper_metrics`` returns, in its order
PAPER_METRICS = ("max_ex_percent", "max_ey_percent", "oscillation_4_6_mrad",
                 "oscillation_5_6_mrad")
#: reported for every closed-loop case beside the paper metrics
ENDPOINT_METRIC = "max_endpoint_error_mm"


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

    @property
    def adaptation(self) -> str:
        """The adaptive law the campaign runs (float ``adaptive``, the integer program, the
        firmware): ``[options] adaptation``, which the parser sets to the shipped law when the
        file does not say; part of every case id (through ``options``), so that a result of
        another law is never taken for this one's."""
        return self.options["adaptation"]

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

    def arm_text(self) -> str:
        """The physics of the arm as text (gravity, bodies, path): what case ids, plan and
        firmware keys hash, so that the same arm under another name or file keeps them."""
        return repr((self.arm.gravity, self.arm.bodies, self.arm.path))

    def cases(self) -> list[Case]:
        """Every case, sample by sample; within a sample, kind by kind, variant by variant."""
        arm_digest = digest(self.arm_text())
        out = []
        for sample in range(self.samples):
            params = self.draw(sample)
            for kind_name in self.kinds:
                kind = KINDS[kind_name]
                whole = self.kind_config.get(kind_name, {})
                for variant in kind.variants(self):
                    config = kind.case_config(whole, variant) if kind.case_config else whole
                    case_digest = digest(canonical({
                        "kind": kind_name, "variant": variant, "sample": sample,
                        "params": params, "arm": arm_digest, "options": self.options,
                        "config": config}))
                    label = "-".join(str(v) for v in variant.values())
                    case_id = f"{kind_name}{'-' + label if label else ''}-{sample:04d}-" \
                              f"{case_digest[:10]}"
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
    plugins = string_list(data, "plugins", default=[])
    for module in plugins:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise CampaignError(f"plugins: cannot import {module!r}: {exc}") from None
    unknown = sorted(set(data) - TOP_KEYS - set(KINDS))
    if unknown:
        raise CampaignError(f"{unknown[0]}: unknown key (allowed: "
                            f"{', '.join(sorted(TOP_KEYS | set(KINDS)))})")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise CampaignError("name: expected a non-empty string")
    seed = integer(data, "seed", minimum=0)
    samples = integer(data, "samples", minimum=1)
    kinds = string_list(data, "kinds", default=["float"])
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
    options.setdefault("adaptation", SHIPPED)   # explicit: the case ids and plans name the law
    try:
        Scenario(arm, Options(**options))
    except ValueError as exc:
        raise CampaignError(f"options: {exc}") from None
    metrics = string_list(data, "metrics", default=list(PAPER_METRICS))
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
        sweep[key] = parse_distribution(value, SWEEP_PARAMS[key], f"sweep.{key}")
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
            out[key] = number(table, key, "options", positive=True)
    return out
