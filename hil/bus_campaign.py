"""Campaign kinds that run on the CAN bus: ``hil`` (nominal runs) and ``faults`` (injected faults).

A campaign plugin (``plugins = ["hil.bus_campaign"]`` in the campaign file) that registers two
kinds with :func:`hil.campaign.register_kind`, both with ``needs_bus`` set, so that
``flexarm campaign`` runs such a campaign where the bus is (here, or inside the User-Mode Linux
guest where the kernel has no CAN):

- ``hil``: the generated firmware against the Python plant over vcan (lockstep) on the sample's
  perturbed plant, compared word for word with the in-process fixed-point loop on that same
  plant (``torque identical``), with the tester's bookkeeping checked as for a fault run
  (frames lost 0, crashes 0, status frames as the firmware model predicts);
- ``faults``: one case per fault of the ``[[faults.fault]]`` list (``hil.faults``) and sample;
  the fault's outcome, whether the run matches the fault's written-down behaviour and the
  model's prediction, frames lost and crashes (both must be 0). The arm is not stopped when it
  diverges (the firmware stays under test for the whole run); the case is then ``diverged``.
  After a recovery from SAFE_STATE or a firmware restart the controller resumes from the
  measured state: ``recovery_error_mm`` is the worst end-point error from the first resume to
  the end of the run (column ``after resume mm``, the group's worst).

Both run the campaign's adaptive law (``[options] adaptation``, default the shipped law;
``"paper"``: the paper's RLSE law), in the firmware and in the tester's model of it.
``prepare`` (once per campaign, in the parent) chooses the scaling plan as the ``fixed`` kind
does and generates and builds the host firmware into ``DIR/firmware-KEY``. Each case takes a
free vcan interface (``vcan0``, ``vcan1``, ... whichever exist: one per worker) under a file
lock, runs in ``DIR/runs/CASE`` and keeps its logs there when it does not match its expectation
(``keep_logs = "failed"``, the default; ``"all"``, ``"none"``).
"""

from __future__ import annotations

import fcntl
import shutil
import tempfile
import time
import zlib
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np

from reference.dynamics import ArmDynamics

from . import campaign as campaigns
from .board.nodes import TARGETS, executable_of, node_factory
from .bus import interface_exists
from .campaign import (
    PLAN_KEYS,
    CampaignError,
    Column,
    Kind,
    case_scenario,
    closed_loop_fields,
    count_by,
    plant_arm,
    reduce_field,
    register_kind,
    run_against_plant,
    sum_field,
)
from .faults import FAULT_KINDS, FaultError, FaultModel, Injector, ThirdNode, check, parse_fault
from .firmware import DEFAULT_RECOVER_AFTER
from .firmware_program import reference_controller
from .session import ClosedLoopPlant, HilError, WireFormat, run_session
from .values import canonical, digest, finite_or_none

MAX_CHANNELS = 16
CHANNEL_WAIT_S = 600.0
LOCK_DIRS = (Path("/dev/shm"), Path(tempfile.gettempdir()))
KEEP_LOGS = ("failed", "all", "none")
STEP_TIMEOUT_S = 5.0
_COMMON_KEYS = {"duration", "step_timeout", "recover_after", "keep_logs", "target",
                "model_program", *PLAN_KEYS}
#: ``model_program``: what computes the tester's firmware model's integers (its torque and
#: state words): the firmware core in the tester's process (``hil.firmware_core``, default)
#: or the Python integer program (``reference.fixed``); the same words either way
MODEL_PROGRAMS = ("firmware", "python")


# --------------------------------------------------------------------------- configuration

def _parse_common(table: dict, where: str, base: Path, extra: set[str]) -> dict:
    unknown = sorted(set(table) - _COMMON_KEYS - extra)
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key (allowed: "
                            f"{', '.join(sorted(_COMMON_KEYS | extra))})")
    config = campaigns.parse_plan_config({k: v for k, v in table.items() if k in PLAN_KEYS},
                                         where, base)
    config["duration"] = (campaigns.number(table, "duration", where, positive=True)
                          if "duration" in table else None)
    config["step_timeout"] = (campaigns.number(table, "step_timeout", where, positive=True)
                              if "step_timeout" in table else STEP_TIMEOUT_S)
    config["recover_after"] = campaigns.integer(table, "recover_after", minimum=0, where=where,
                                                default=DEFAULT_RECOVER_AFTER)
    if config["recover_after"] > 65535:
        raise CampaignError(f"{where}.recover_after: must be <= 65535, got "
                            f"{config['recover_after']}")
    keep = table.get("keep_logs", "failed")
    if keep not in KEEP_LOGS:
        raise CampaignError(f"{where}.keep_logs: {keep!r} is not one of {', '.join(KEEP_LOGS)}")
    config["keep_logs"] = keep
    target = table.get("target", "host")
    if target not in TARGETS:
        raise CampaignError(f"{where}.target: {target!r} is not one of {', '.join(TARGETS)}")
    if target != "host":  # (absent for the host: the cases' keys stay as they were)
        config["target"] = target
    model_program = table.get("model_program", "firmware")
    if model_program not in MODEL_PROGRAMS:
        raise CampaignError(f"{where}.model_program: {model_program!r} is not one of "
                            f"{', '.join(MODEL_PROGRAMS)}")
    if model_program != "firmware":  # (absent for the default, as target)
        config["model_program"] = model_program
    return config


def set_target(campaign: campaigns.Campaign, target: str) -> None:
    """``flexarm campaign --target``: every bus kind of ``campaign`` runs on ``target``."""
    for kind, config in campaign.kind_config.items():
        if campaigns.KINDS[kind].needs_bus:
            config.pop("target", None)
            if target != "host":
                config["target"] = target


def parse_hil(table: dict, where: str, base: Path) -> dict:
    """``[hil]``: ``duration`` (s, default the campaign's), ``step_timeout`` (s),
    ``recover_after``, ``keep_logs``, ``target`` (``host``: the host build as a process,
    ``cortex-m4``: firmware.elf on the emulated board) and the plan keys (``bits``,
    ``headroom``, ``plan``)."""
    return _parse_common(table, where, base, set())


def parse_faults(table: dict, where: str, base: Path) -> dict:
    """``[faults]``: as ``[hil]``, plus ``[[faults.fault]]``: one table per fault
    (``hil.faults.parse_fault``), names unique."""
    config = _parse_common(table, where, base, {"fault"})
    faults = table.get("fault")
    if not isinstance(faults, list) or not faults:
        raise CampaignError(f"{where}.fault: expected one [[{where}.fault]] table per fault "
                            f"(kinds: {', '.join(FAULT_KINDS)})")
    names: set[str] = set()
    for index, entry in enumerate(faults):
        try:
            spec = parse_fault(entry, f"{where}.fault[{index}]")
        except FaultError as exc:
            raise CampaignError(str(exc)) from None
        if spec.name in names:
            raise CampaignError(f"{where}.fault[{index}].name: {spec.name!r} is used twice "
                                "(name the faults of one kind apart)")
        names.add(spec.name)
    config["faults"] = [dict(entry) for entry in faults]
    return config


# --------------------------------------------------------------------------- prepare

def prepare_bus(campaign: campaigns.Campaign, out: Path, kind: str) -> dict:
    """The plan (as the fixed kind chooses it) and the firmware of the kind's target built
    with it and the campaign's options, in ``out/firmware-KEY`` (an unchanged build is
    reused; the host target keeps its folder name)."""
    target = campaign.kind_config[kind].get("target", "host")
    plan, plan_path = campaigns.campaign_plan(campaign, out, campaign.kind_config[kind])
    folder = campaigns.firmware_folder(campaign, out, plan, plan_path, target,
                                       echo=lambda line: print(f"{kind}: {line}"))
    return {"firmware": str(folder), "plan": str(Path(plan_path).absolute()),
            "out": str(out.absolute())}


def prepare_hil(campaign, out):
    return prepare_bus(campaign, out, "hil")


def prepare_faults(campaign, out):
    return prepare_bus(campaign, out, "faults")


# --------------------------------------------------------------------------- the bus

@contextmanager
def bus_channel(wait_s: float = CHANNEL_WAIT_S) -> Iterator[str]:
    """A vcan interface no other case of this machine (or guest) is using: the first free
    one of ``vcan0`` .. ``vcan15`` that exist, held under an exclusive file lock."""
    names = [f"vcan{i}" for i in range(MAX_CHANNELS) if interface_exists(f"vcan{i}")]
    if not names:
        raise HilError("no vcan interface here: campaigns with hil or faults cases run where "
                       "the bus is (flexarm campaign finds it, or boots the UML guest)")
    folder = next((d for d in LOCK_DIRS if d.is_dir() and _writable(d)), None)
    if folder is None:
        raise HilError(f"no writable folder for the bus locks among {LOCK_DIRS}")
    folder = folder / "flexarm-bus-locks"
    folder.mkdir(exist_ok=True)
    give_up = time.monotonic() + wait_s
    while True:
        for name in names:
            handle = open(folder / f"{name}.lock", "w")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.close()
                continue
            try:
                yield name
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)
                handle.close()
            return
        if time.monotonic() > give_up:
            raise HilError(f"no free vcan interface among {', '.join(names)} within "
                           f"{wait_s:g} s")
        time.sleep(0.05)


def _writable(folder: Path) -> bool:
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


# --------------------------------------------------------------------------- one case

class FaultPlant(ClosedLoopPlant):
    """The closed-loop plant that records the arm's divergence and goes on (the firmware
    stays under test); it stops only when the state is no longer finite."""

    divergence = None  # the first (reference.loop.DivergenceError)

    def apply(self, i: int, torque_words) -> str | None:
        problem = super().apply(i, torque_words)
        if problem is None:
            return None
        if self.divergence is None:
            self.divergence = self.record.error
        self.record.error = None
        if not (np.all(np.isfinite(self.plant.x)) and np.all(np.isfinite(self.plant.x_dot))):
            return problem
        if i + 1 < self.steps:
            self.plant.advance([self.wire.torque.to_float(int(w)) for w in torque_words])
        return None


def _case_with_duration(case: campaigns.Case) -> campaigns.Case:
    duration = case.config.get("duration")
    return replace(case, options={**case.options, "duration": duration}) if duration else case


def _setup(case: campaigns.Case, shared: dict, plant_class=ClosedLoopPlant):
    """The case's firmware, wire format, plan, scenario (the plant perturbed) and plant."""
    from reference.fixed.plan import ScalingPlan

    folder = Path(shared["firmware"])
    wire = WireFormat.of_firmware(folder)
    plan = ScalingPlan.load(shared["plan"])
    scenario = case_scenario(case)
    scenario.plant_dyn = ArmDynamics(plant_arm(case.arm, case.params))
    source = plant_class(scenario, wire)
    return folder, wire, plan, scenario, source


def fixed_point_words(case: campaigns.Case, plan) -> np.ndarray:
    """The torque words of the in-process fixed-point loop (the plan's law) on the case's
    perturbed plant.

    The loop depends on the sample's plant and sensors, the options and the plan only, not on
    the fault: a sample's 23 cases of ``faults-full.toml`` (22 faults and its nominal HIL run)
    have one loop, which a worker runs once and keeps (the last ``REFERENCE_CACHE`` loops,
    read-only; cases come sample by sample)."""
    key = digest(canonical({"arm": repr(case.arm), "options": case.options,
                            "params": case.params, "adaptation": plan.adaptation,
                            "fracs": plan.fracs(), "bits": plan.bits}))
    words = _REFERENCE_WORDS.pop(key, None)
    if words is None:
        controller = reference_controller(case_scenario(case), plan)
        run_against_plant(case, controller)
        words = np.asarray(controller.io.arrays()["torque"])
        words.setflags(write=False)
    _REFERENCE_WORDS[key] = words
    while len(_REFERENCE_WORDS) > REFERENCE_CACHE:
        del _REFERENCE_WORDS[next(iter(_REFERENCE_WORDS))]
    return words


#: fixed-point loops a worker keeps (``fixed_point_words``), the most recently used last
REFERENCE_CACHE = 4
_REFERENCE_WORDS: dict[str, np.ndarray] = {}


def _run(case: campaigns.Case, shared: dict, spec, plant_class) -> dict:
    """One lockstep session with ``spec`` injected (None: none), checked; the record fields."""
    case = _case_with_duration(case)
    folder, wire, plan, scenario, source = _setup(case, shared, plant_class)
    config = case.config
    recover_after = config["recover_after"]
    run_dir = Path(shared["out"]) / "runs" / case.id
    if run_dir.exists():
        shutil.rmtree(run_dir)
    model, core = model_of(folder, wire, scenario, plan, config)
    started = time.perf_counter()
    with ExitStack() as stack:
        if core is not None:          # the core's one state is this session's model's
            stack.enter_context(core.lock)
        channel = stack.enter_context(bus_channel())
        third = stack.enter_context(ThirdNode(channel)) if spec and spec.kind == "flood" \
            else None
        injector = Injector(spec, wire.protocol, source.steps, model,
                            third_node_burst=third.send_burst if third is not None else None)
        target = config.get("target", "host")
        result = run_session(source, wire, executable_of(folder, target), run_dir,
                             channel=channel, step_timeout_s=config["step_timeout"],
                             recover_after=recover_after, tamper=injector.hook,
                             on_firmware=injector.on_firmware, model=model,
                             node=node_factory(target, "start"))
    session_s = time.perf_counter() - started
    injector.untampered(len(result.expected))  # (no fault: no hook counted the frames)
    reference = fixed_point_words(case, plan)
    verdict = check(spec, injector, model, result, reference, recover_after)
    arrays = source.record
    fields = closed_loop_fields(arrays, case.arm.path.radius, case.metrics) if arrays.t else {
        "status": "ok", "samples": 0}
    status = result.status
    keep = config["keep_logs"] == "all" or (config["keep_logs"] == "failed"
                                            and not verdict.matches)
    if not keep:
        shutil.rmtree(run_dir, ignore_errors=True)
    fields.update({
        "channel": channel, "target": config.get("target", "host"),
        "steps": result.steps_done, "steps_planned": result.steps_planned,
        "session_seconds": round(session_s, 3), "steps_per_s": round(result.steps_per_s, 1),
        **verdict.as_json(),
        "outcome_counts": {verdict.outcome: 1},
        "unanswered": int(result.steps_done - result.answered.sum()),
        "safe_entries": sum(int(r.get("safe_entries", 0)) for r in model.run_records()),
        "recoveries": sum(int(r.get("recoveries", 0)) for r in model.run_records()),
        "restarts": model.run,
        "firmware_rejected": {k: v for k, v in result.firmware_rejected().items() if v},
        "plant_rejected": {k: v for k, v in result.plant_rejected.items() if v},
        "saturations": status.get("saturations"),
        # per operation site, from the firmware model (word for word the firmware, whose
        # STATUS page carries the total only; both reset by a restart)
        "saturation_sites": model.program.b.sat.as_dict() if model.program is not None
        else None,
        "rlse_resets": status.get("rlse_resets"),
        # what computed the model's integers (the same words either way)
        "model_program": "firmware core" if core is not None else "python",
        "injections": dict(sorted(injector.counts.items())),
        "flood_sent": dict(injector.flood_sent) or None,
        "logs": str(run_dir) if keep else None,
    })
    return fields, result, reference, source, model


def model_of(folder: Path, wire, scenario, plan, config: dict):
    """(the session's ``FaultModel``, the firmware core it runs or None): its integer program
    is the firmware core of ``folder`` in this process (``config['model_program']``
    "firmware", the default, where it loads) or the Python program of ``plan``."""
    recover_after = config["recover_after"]
    if config.get("model_program", "firmware") == "firmware":
        return FaultModel.on_core(folder, wire.protocol, scenario, plan, recover_after)
    return FaultModel.with_controller(wire.protocol, scenario, plan, recover_after), None


def resume_steps(model: FaultModel) -> list[int]:
    """The plant steps at which the controller resumed in mid-path: the first step after
    one that ended SAFE_STATE, and the first step a restarted firmware process answered."""
    steps = {a.plant_step + 1 for a in model.answers if a.expected.recovered}
    for start in model.started_at[1:]:
        answered = [a.plant_step for a in model.answers if a.plant_step >= start]
        if answered:
            steps.add(min(answered))
    return sorted(steps)


def recovery_errors(record, resumes: list[int]) -> dict:
    """The end-point error |p^d - p| (mm) at each resume and the worst from the first resume
    to the end of the run (None without a resume): what a resume from the measured state
    must keep small (issue 12: under ``hil.report.RECOVERY_BOUND_MM``)."""
    samples = len(record.t)
    resumes = [k for k in resumes if k < samples]
    if not resumes:
        return {"resumes": 0, "at_resume_mm": None, "worst_after_mm": None,
                "worst_after_step": None}
    error = 1000.0 * np.hypot(*(np.asarray(record.pd)[:, :2] - np.asarray(record.p)[:, :2]).T)
    after = error[resumes[0]:]
    worst = int(np.argmax(after))
    return {"resumes": len(resumes), "steps": resumes,
            "at_resume_mm": finite_or_none(float(max(error[k] for k in resumes))),
            "worst_after_mm": finite_or_none(float(after[worst])),
            "worst_after_step": resumes[0] + worst}


def run_hil_case(case: campaigns.Case, shared: dict) -> dict:
    """A nominal lockstep HIL run on the case's plant against the fixed-point loop on it."""
    fields, result, reference, _, _ = _run(case, shared, None, ClosedLoopPlant)
    words = np.asarray(result.torque_words, dtype=np.int64)
    identical = len(words) == len(reference) and np.array_equal(words, reference)
    fields["torque_identical_to_fixed_point"] = bool(identical)
    return fields


def fault_config(config: dict, variant: dict) -> dict:
    """A fault case's config: the kind's settings and its own fault (so that changing one
    fault re-runs only that fault's cases)."""
    table = next(t for t in config["faults"] if t.get("name", t["kind"]) == variant["fault"])
    return {**{k: v for k, v in config.items() if k != "faults"}, "fault": table}


def run_fault_case(case: campaigns.Case, shared: dict) -> dict:
    """One fault (``case.config['fault']``) injected into a lockstep HIL run, checked."""
    spec = parse_fault(case.config["fault"], f"faults.fault {case.variant['fault']!r}")
    spec = spec.with_seed(int(np.random.default_rng(
        [spec.seed, case.params.get("sensor_seed", 0), zlib.crc32(spec.name.encode())]
    ).integers(2**31)))
    fields, _, _, source, model = _run(case, shared, spec, FaultPlant)
    fields["fault"] = {**spec.as_json(), "description": spec.describe()}
    fields["recovery"] = recovery_errors(source.record, resume_steps(model))
    fields["recovery_error_mm"] = fields["recovery"]["worst_after_mm"]
    error = source.divergence
    if error is not None:  # the arm left its bounds; the run went on
        fields["status"] = "diverged"
        fields["divergence"] = {"time": error.time, "quantity": error.quantity,
                                "value": finite_or_none(error.value)}
    return fields


# --------------------------------------------------------------------------- columns

def _all(key: str):
    def compute(records: list[dict]):
        values = [r[key] for r in records if isinstance(r.get(key), bool)]
        return all(values) if values else None
    return compute


def _crashes(records: list[dict]) -> int | None:
    """Crashes of either process, and cases whose tester raised (error records)."""
    if not records:
        return None
    return sum(int(r.get("crashes") or 0) for r in records) + sum(
        r.get("status") == "error" for r in records)


def _not_identical(records: list[dict]) -> int | None:
    values = [r.get("torque_identical_to_fixed_point") for r in records
              if r.get("status") != "error"]
    return sum(v is not True for v in values) if values else None


def _allowed(records: list[dict]) -> str | None:
    for r in records:
        if r.get("allowed_outcomes"):
            return "/".join(r["allowed_outcomes"])
    return None


def _describe_fault(records: list[dict]) -> dict:
    """The group's fault (as configured) and its written-down expected behaviour."""
    for r in records:
        if r.get("fault") and r.get("expected_behaviour"):
            return {"fault": r["fault"]["description"], "kind": r["fault"]["kind"],
                    "expected": r["expected_behaviour"],
                    "outcomes": "/".join(r.get("allowed_outcomes") or [])}
    return {}


def _max(key: str):
    return reduce_field(key, lambda values: round(float(max(values)), 3))


def _median(key: str):
    return reduce_field(key, lambda values: float(np.median(values)))


CHECK_COLUMNS = (
    Column("matches", "as expected", _all("matches"), must_be=True, width=11),
    Column("frames_lost", "frames lost", sum_field("frames_lost"), must_be=0, width=11),
    Column("crashes", "crashes", _crashes, must_be=0, width=7),
)

# a nominal run of the fixed law, perturbed by no fault: a saturation is a fault of the loop
register_kind(Kind(
    "hil", run_hil_case, parse=parse_hil, prepare=prepare_hil, needs_bus=True,
    must_not_saturate=True,
    columns=(Column("differ", "differ from fixed", _not_identical, must_be=0, width=17),
             *CHECK_COLUMNS,
             Column("steps_per_s", "steps/s", _median("steps_per_s"), width=7)),
    doc="the firmware over vcan against the fixed-point loop on the perturbed plant"))

register_kind(Kind(
    "faults", run_fault_case, parse=parse_faults, prepare=prepare_faults, needs_bus=True,
    variants=lambda c: [{"fault": t.get("name", t["kind"])}
                        for t in c.kind_config["faults"]["faults"]],
    columns=(Column("injected", "faults", sum_field("injected"), width=6),
             Column("outcome", "outcome", count_by("outcome_counts"), width=22),
             Column("expected", "expected", _allowed, width=17),
             *CHECK_COLUMNS,
             Column("unanswered", "held", sum_field("unanswered"), width=5),
             Column("safe_entries", "safe", sum_field("safe_entries"), width=4),
             Column("recoveries", "recov", sum_field("recoveries"), width=5),
             Column("recovery_error_mm", "after resume mm", _max("recovery_error_mm"),
                    width=15),
             Column("rejected", "rejected by the firmware", count_by("firmware_rejected"),
                    width=24)),
    describe=_describe_fault, case_config=fault_config,
    doc="one injected fault per case, checked against its written-down behaviour"))
