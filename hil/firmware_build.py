"""The firmware folder a HIL run or campaign uses: generated for its target and plan, built,
and reused when nothing changed (the generated sources byte for byte, and the binary's SHA-256
as recorded beside it at build time: ``build/firmware.sha256``, sha256sum's format).

The firmware runs the shipped adaptive law unless told ``adaptation="paper"`` (the plan must
be for the same law).  ``prepare_firmware`` is what ``flexarm hil``, the bus campaign kinds
and the board bench call.
"""

from __future__ import annotations

import filecmp
import hashlib
import shutil
import tempfile
import time
from pathlib import Path

from codegen.build import BuildError, build
from codegen.generate import generate
from reference.cases import Options, Scenario
from reference.fixed.plan import ScalingPlan, propose_plan

from .board.nodes import executable_of
from .firmware_program import LAW_NAMES, SHIPPED, check_adaptation


def prepare_firmware(arm: str, folder: Path, plan_path: Path | None,
                     echo=print, options: Options | None = None,
                     target: str = "host",
                     adaptation: str | None = None) -> tuple[Path, ScalingPlan]:
    """Generates the firmware of ``target`` (host, cortex-m4) running the adaptive law
    ``adaptation`` (``hil.firmware_program.ADAPTATIONS``; None: the law of ``plan_path`` when
    given, else the shipped law) into ``folder`` and builds it; reuses an unchanged build.
    ``options``: the controller's (``reference.cases.Options``; default: the defaults).  A bad
    plan (``PlanError``: unreadable, for another arm or another adaptation) is a bad input; a
    build that fails is a ``BuildError`` (a failed run)."""
    reused = folder / "plan.json"
    if plan_path is not None:
        plan = ScalingPlan.load(plan_path)
        echo(f"plan: {plan_path}")
    else:
        plan = ScalingPlan.load(reused) if reused.is_file() else None
        if plan is not None and plan.adaptation == (adaptation or SHIPPED):
            echo(f"plan: reusing {reused}")
        else:
            adaptation = check_adaptation(adaptation or SHIPPED)
            echo(f"plan: proposing one for the {LAW_NAMES[adaptation]} (float program over "
                 f"the planner's scenarios) ...")
            plan = propose_plan(arm, options or Scenario.load(arm).options,
                                adaptation=adaptation)
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".firmware-", dir=folder.parent))
    try:
        # PlanError: a plan for another arm or another adaptation
        generate(arm, target, staging, plan, options, adaptation=adaptation)  # law_of
        executable = executable_of(folder, target)
        if executable.is_file() and _same_tree(staging, folder):
            if _binary_digest(executable) == _recorded_digest(executable):
                echo(f"firmware: reusing the build in {folder} (sources unchanged, binary "
                     f"digest {_binary_digest(executable)[:16]} as built)")
                return folder, plan
            echo(f"firmware: {executable} is not the binary built from these sources "
                 f"(its SHA-256 differs from {executable.name}.sha256): rebuilding")
        if folder.exists():
            shutil.rmtree(folder)
        staging.rename(folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    started = time.perf_counter()
    try:
        build(folder)
    except BuildError as exc:
        raise BuildError(f"firmware build failed: {exc}") from exc
    executable = executable_of(folder, target)
    _record_digest(executable)
    echo(f"firmware: generated and built {executable} "
         f"({time.perf_counter() - started:.1f} s)")
    return folder, plan


def _binary_digest(executable: Path) -> str:
    """SHA-256 of the built binary (hex)."""
    return hashlib.sha256(executable.read_bytes()).hexdigest()


def _recorded_digest(executable: Path) -> str | None:
    stamp = executable.with_name(executable.name + ".sha256")
    return stamp.read_text().split()[0] if stamp.is_file() else None


def _record_digest(executable: Path) -> None:
    """``build/firmware.sha256`` (sha256sum's format): what a reused build is checked by."""
    stamp = executable.with_name(executable.name + ".sha256")
    stamp.write_text(f"{_binary_digest(executable)}  {executable.name}\n")


def _same_tree(new: Path, old: Path) -> bool:
    """Every generated file of ``new`` exists in ``old`` with the same bytes (build/ aside)."""
    if not old.is_dir():
        return False
    names_new = {p.relative_to(new) for p in new.rglob("*") if p.is_file()}
    names_old = {p.relative_to(old) for p in old.rglob("*")
                 if p.is_file() and p.relative_to(old).parts[0] != "build"}
    if names_new != names_old:
        return False
    return all(filecmp.cmp(new / name, old / name, shallow=False) for name in names_new)
