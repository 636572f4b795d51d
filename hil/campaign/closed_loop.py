"""The two built-in kinds, each one closed loop against the case's perturbed plant: ``float``
(the float controllers of ``reference.cases``) and ``fixed`` (the fixed-point program with the
campaign's scaling plan, chosen once by ``campaign_plan``, run by the generated firmware core,
``hil.firmware_core``, or by the Python program: the same words); the helpers the bus kinds
share (``plant_arm``, ``case_scenario``, ``run_against_plant``, ``closed_loop_fields``,
``parse_plan_config``, ``firmware_folder``)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from reference.arm import ArmSpec, perturbed_plant
from reference.cases import CASES, Options, Scenario
from reference.dynamics import ArmDynamics
from reference.loop import Record, run_closed_loop
from reference.metrics import paper_metrics
from reference.plant import SensorModel

from ..plant_c import install as install_compiled_plant
from ..values import canonical, digest, finite_or_none
from .columns import positive_count, sum_field
from .fields import CampaignError, integer, number, string_list
from .kinds import Case, Column, Kind, register_kind
from .reuse import shared_path_model, tabled_path
from .spec import ENDPOINT_METRIC, Campaign


def plant_arm(arm: ArmSpec, params: dict) -> ArmSpec:
    """The plant of a case: Ks scaled, Kd replaced (when swept), the payload at the tip."""
    return perturbed_plant(arm, params.get("payload") or 0.0, params.get("stiffness_scale", 1.0),
                           params.get("damping"))


def case_scenario(case: Case) -> Scenario:
    """The controller's scenario: the nominal arm, the case's options and sensors."""
    p = case.params
    sensors = SensorModel(p.get("angle_quantum", 0.0), p.get("noise_std", 0.0),
                          p.get("sensor_seed", 0))
    return Scenario(case.arm, Options(**case.options, sensors=sensors,
                                      payload=p.get("payload", 0.0)))


def run_against_plant(case: Case, controller) -> tuple[Record, Scenario]:
    """One closed loop of ``controller`` against the case's perturbed plant (the path's
    samples and the composite law's path model kept in the worker: ``reuse``)."""
    install_compiled_plant()  # the same bits, faster (spawned workers start without it)
    scenario = case_scenario(case)
    o = scenario.options
    plant = ArmDynamics(plant_arm(case.arm, case.params))
    shared_path_model(controller)
    record = run_closed_loop(plant, controller, tabled_path(scenario.path), o.duration,
                             o.period, o.step,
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
            "value": finite_or_none(diverged.value)},
        "metrics": {k: finite_or_none(figures[k]) for k in metrics},
        ENDPOINT_METRIC: finite_or_none(worst),
        "samples": len(arrays["t"]),
    }


#: the result field: how many joint torques the actuator clamp cut in the run (the float laws'
#: ``ActuatorClamp``, the integer program's ``torque.limit`` saturations)
CLAMPS = "torque_clamps"
#: the integer program's saturation site of the actuator clamp
CLAMP_SITE = "torque.limit"


#: the float and fixed kinds' columns: the actuator clamp at the arm's torque_limit
CLAMP_COLUMNS = (Column(CLAMPS, "clamps", sum_field(CLAMPS), width=7),
                 Column("clamped_cases", "clamped", positive_count(CLAMPS), width=7))


def run_float_case(case: Case, shared) -> dict:
    """The float controller ``case.variant['controller']`` against the perturbed plant."""
    scenario = case_scenario(case)
    controller = scenario.make_controller(case.variant["controller"])
    record, scenario = run_against_plant(case, controller)
    fields = closed_loop_fields(record, case.arm.path.radius, case.metrics)
    rlse = getattr(controller, "rlse", None)
    fields["rlse_resets"] = rlse.resets if rlse is not None else None
    fields["saturations"] = None
    actuator = getattr(controller, "actuator", None)
    fields[CLAMPS] = actuator.clamps if actuator is not None else None
    return fields


def run_fixed_case(case: Case, shared) -> dict:
    """The fixed-point adaptive program (the firmware's arithmetic) of the campaign's law
    (``adaptation``: the shipped law unless ``[options] adaptation = "paper"``) with its plan:
    run by the generated firmware core in this process (``hil.firmware_core``, bit-exact to
    the Python program) where ``prepare_fixed`` built one and it loads here, else by the
    Python integer program (``[fixed] program = "python"`` asks for it)."""
    from ..firmware_core import CoreUnavailable, FirmwareController, load_core

    if shared.get("firmware"):
        try:
            core = load_core(shared["firmware"])
        except (CoreUnavailable, OSError):
            core = None              # e.g. a Dask worker on another machine: the Python program
        if core is not None:
            controller = FirmwareController(case_scenario(case), core, shared["fracs"],
                                            shared["bits"])
            with core.lock:
                record, _ = run_against_plant(case, controller)
                counts = {"rlse_resets": core.fault_count(),
                          "saturations": core.saturation_total(),
                          "saturation_sites": core.saturation_sites()}
            return fixed_fields(case, shared, record, counts, FIRMWARE_PROGRAM)
    return run_fixed_case_python(case, shared)


#: the record field ``integer_program``: which program computed a fixed case's integers
FIRMWARE_PROGRAM, PYTHON_PROGRAM = "firmware core", "python"


def run_fixed_case_python(case: Case, shared) -> dict:
    """The fixed kind's case on the Python integer program (``reference.fixed``)."""
    from reference.fixed.backend import FixedBackend
    from reference.fixed.plan import program_controller

    from ..firmware_program import fault_count

    backend = FixedBackend(shared["fracs"], bits=shared["bits"])
    controller = program_controller(shared["adaptation"])(case_scenario(case), backend)
    record, _ = run_against_plant(case, controller)
    counts = {"rlse_resets": fault_count(controller.state),
              "saturations": backend.sat.total(), "saturation_sites": backend.sat.as_dict()}
    return fixed_fields(case, shared, record, counts, PYTHON_PROGRAM)


def fixed_fields(case: Case, shared, record: Record, counts: dict, program: str) -> dict:
    """A fixed case's record fields from its run and the program's counters."""
    fields = closed_loop_fields(record, case.arm.path.radius, case.metrics)
    fields["adaptation"] = shared["adaptation"]
    fields.update(counts)
    fields[CLAMPS] = fields["saturation_sites"].get(CLAMP_SITE, 0)
    fields["integer_program"] = program
    return fields


def _parse_float(table: dict, where: str, base: Path) -> dict:
    unknown = sorted(set(table) - {"controllers"})
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key (allowed: controllers)")
    controllers = string_list(table, "controllers", default=["adaptive"], where=where)
    if not controllers:
        raise CampaignError(f"{where}.controllers: expected at least one controller")
    for index, name in enumerate(controllers):
        if name not in CASES:
            raise CampaignError(f"{where}.controllers[{index}]: {name!r} is not one of "
                                f"{', '.join(CASES)}")
    return {"controllers": controllers}


#: the keys of a kind's table that choose its scaling plan (see ``parse_plan_config``)
PLAN_KEYS = ("bits", "headroom", "plan")


#: ``[fixed] program``: who computes the integers (the same words either way)
FIXED_PROGRAMS = ("firmware", "python")


def _parse_fixed(table: dict, where: str, base: Path) -> dict:
    unknown = sorted(set(table) - {*PLAN_KEYS, "program"})
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key (allowed: bits, headroom, "
                            "plan, program)")
    config = parse_plan_config({k: v for k, v in table.items() if k != "program"}, where,
                               base)
    program = table.get("program", "firmware")
    if program not in FIXED_PROGRAMS:
        raise CampaignError(f"{where}.program: {program!r} is not one of "
                            f"{', '.join(FIXED_PROGRAMS)}")
    if program != "firmware":   # (absent for the default: the cases' ids stay as they were)
        config["program"] = program
    return config


def parse_plan_config(table: dict, where: str, base: Path) -> dict:
    """The plan keys of a kind's table: ``bits`` (8..32, default 32), ``headroom`` (>= 1),
    ``plan`` (a plan file relative to the campaign file; default: proposed once)."""
    from reference.fixed.plan import DEFAULT_HEADROOM, PlanError, ScalingPlan

    bits = integer(table, "bits", minimum=8, where=where, default=32)
    if bits > 32:
        raise CampaignError(f"{where}.bits: word length must be in 8..32, got {bits}")
    headroom = number(table, "headroom", where) if "headroom" in table else DEFAULT_HEADROOM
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
        config["plan_sha256"] = digest(canonical(plan.fracs()))
    return config


def prepare_fixed(campaign: Campaign, out: Path) -> dict:
    """The scaling plan, once per campaign (``campaign_plan``), and the host firmware
    generated with it (``core_folder``) whose core the cases run, unless ``[fixed] program =
    "python"`` or the core cannot run here (then the Python integer program runs, and one
    line says why)."""
    from ..firmware_core import unavailable_reason

    config = campaign.kind_config["fixed"]
    plan, _ = campaign_plan(campaign, out, config)
    shared = {"fracs": plan.fracs(), "bits": plan.bits, "adaptation": plan.adaptation,
              "firmware": None}
    if config.get("program", "firmware") == "firmware":
        reason = (f"the plan's words are {plan.bits}-bit (the firmware's are 32-bit)"
                  if plan.bits != 32 else None)
        folder = None
        if reason is None:
            folder = core_folder(campaign, out, plan)
            reason = unavailable_reason(folder, plan.bits)
        if reason is None:
            shared["firmware"] = str(folder)
        else:
            print(f"fixed: the Python integer program runs (same results, slower): {reason}",
                  flush=True)
    return shared


def firmware_key(campaign: Campaign, plan) -> str:
    """What a campaign's firmware is generated from (arm, options, law, plan), as a short key."""
    return digest(canonical({"arm": campaign.arm_text(), "options": campaign.options,
                             "adaptation": plan.adaptation,
                             "fracs": plan.fracs(), "bits": plan.bits}))[:10]


def core_folder(campaign: Campaign, out: Path, plan) -> Path:
    """The host firmware generated with the campaign's plan and options into
    ``out/firmware-core-KEY`` (generated afresh every time: about 1 s; not built with make:
    ``hil.firmware_core`` builds the core alone, into its cache)."""
    import shutil
    import tempfile

    from codegen.generate import generate

    key = firmware_key(campaign, plan)
    folder = (out / f"firmware-core-{key}").absolute()
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".firmware-core-", dir=out))
    try:
        generate(campaign.arm_ref, "host", staging, plan, campaign.nominal_options(),
                 adaptation=plan.adaptation)
        if folder.exists():
            shutil.rmtree(folder)
        staging.rename(folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder


def firmware_folder(campaign: Campaign, out: Path, plan, plan_path: Path, target: str,
                    echo=print) -> Path:
    """The firmware of ``target`` generated with the campaign's plan and options and built, in
    ``out/firmware-KEY`` (``out/firmware-TARGET-KEY`` for a board; an unchanged build is
    reused): the fixed kind's core and the bus kinds' firmware."""
    from ..firmware_build import prepare_firmware

    key = firmware_key(campaign, plan)
    name = f"firmware-{key}" if target == "host" else f"firmware-{target}-{key}"
    folder, _ = prepare_firmware(campaign.arm_ref, (out / name).absolute(), plan_path,
                                 echo=echo, options=campaign.nominal_options(), target=target,
                                 adaptation=plan.adaptation)
    return folder


def campaign_plan(campaign: Campaign, out: Path, config: dict):
    """(plan, its file) for a kind's plan config (``parse_plan_config``): the configured file
    (which must be for the campaign's law, ``Campaign.adaptation``), else the plan an earlier
    run proposed from the same arm, options, law, planner scenarios, bits and headroom
    (DIR/plan-KEY.json; a change of the planner's scenarios proposes a new one), else
    proposed now (6-30 s for 6 s runs) and saved there."""
    from reference.fixed.plan import ScalingPlan, plan_mismatch, plan_scenarios, propose_plan

    adaptation = campaign.adaptation
    if config["plan"]:
        plan = ScalingPlan.load(config["plan"])
        if plan.adaptation != adaptation:    # the campaign's law: [options] adaptation
            raise CampaignError(f"plan: {plan_mismatch(plan, adaptation)}")
        return plan, Path(config["plan"])
    scenarios = [repr(scenario) for scenario in plan_scenarios(adaptation, campaign.arm_ref)]
    key = digest(canonical({"arm": campaign.arm_text(), "options": campaign.options,
                            "adaptation": adaptation, "scenarios": scenarios,
                            "bits": config["bits"], "headroom": config["headroom"]}))[:10]
    saved = out / f"plan-{key}.json"
    if saved.is_file():
        return ScalingPlan.load(saved), saved
    plan = propose_plan(campaign.arm_ref, campaign.nominal_options(), bits=config["bits"],
                        headroom=config["headroom"], adaptation=adaptation)
    plan.save(saved)
    return plan, saved

register_kind(Kind("float", run_float_case, parse=_parse_float, columns=CLAMP_COLUMNS,
                   variants=lambda c: [{"controller": n}
                                       for n in c.kind_config["float"]["controllers"]],
                   doc="float controllers (reference.cases) against the perturbed plant"))
register_kind(Kind("fixed", run_fixed_case, parse=_parse_fixed, prepare=prepare_fixed,
                   must_not_saturate=True, columns=CLAMP_COLUMNS,
                   doc="the fixed-point adaptive program (the campaign's law, default the "
                       "shipped one) with the campaign's scaling plan"))
