"""The shipped law's generated C: golden sources of the shipped mode (adaptation physical, the
default of ``generate``) and of its law without the estimator (nominal), no float, and bit-exact
with the FixedBackend program over a short closed loop with lost steps and a resume.

Golden files: tests/golden/paper-two-link-physical/ and tests/golden/paper-two-link-nominal/
hold the generated host folders for the plans stored beside them (the physical one is the
default plan of ``flexarm plan``). Regenerate them with
``FLEXARM_UPDATE_GOLDEN=1 python -m pytest tests/test_physical_codegen.py``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from codegen.generate import generate
from codegen.targets import TARGETS
from codegen.verify import recorded_inputs, verify_folder
from reference.cases import Scenario
from reference.fixed.backend import FixedBackend
from reference.fixed.physical.controller import PhysicalProgramController
from reference.fixed.plan import PlanError, ScalingPlan

GOLDEN_ROOT = Path(__file__).parent / "golden"
GOLDEN = GOLDEN_ROOT / "paper-two-link-nominal"
GOLDEN_PLAN = GOLDEN / "plan.json"


@pytest.fixture(scope="module")
def plan():
    return ScalingPlan.load(GOLDEN_PLAN)


def generated_files(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "plan.json" and "build" not in p.parts}


@pytest.mark.parametrize("adaptation", ["physical", "nominal"])
def test_generated_sources_match_the_golden_files(tmp_path, adaptation):
    golden = GOLDEN_ROOT / f"paper-two-link-{adaptation}"
    plan = ScalingPlan.load(golden / "plan.json")
    assert plan.adaptation == adaptation
    # the shipped mode is generate's default: no adaptation argument for it
    chosen = {} if adaptation == "physical" else {"adaptation": adaptation}
    intermediate = generate("paper-two-link", "host", tmp_path / "fw", plan, **chosen)
    assert intermediate["adaptation"] == adaptation
    assert (tmp_path / "fw" / "core" / "estimator.c").is_file() == (adaptation == "physical")
    files = generated_files(tmp_path / "fw")
    if os.environ.get("FLEXARM_UPDATE_GOLDEN"):
        for name, text in files.items():
            (golden / name).parent.mkdir(parents=True, exist_ok=True)
            (golden / name).write_text(text)
    stored = generated_files(golden)
    assert sorted(files) == sorted(stored)
    for name, text in files.items():
        assert text == stored[name], f"{name} differs from tests/golden (review the diff)"


def test_the_report_of_the_shipped_mode_counts_its_parts_beside_the_papers_law(tmp_path):
    golden = GOLDEN_ROOT / "paper-two-link-physical"
    generate("paper-two-link", "host", tmp_path, ScalingPlan.load(golden / "plan.json"))
    report = (tmp_path / "report.md").read_text()
    assert "the shipped mode (`physical`)" in report.splitlines()[2]
    rows = {tuple(cell.strip() for cell in line.strip("|").split("|")[:2]):
            [float(cell) for cell in line.strip("|").split("|")[2:4]]
            for line in report.splitlines() if line.startswith(("| physical |", "| paper "))}
    parts = ("kinematics", "model", "estimator inputs", "estimator", "control law")
    total = rows[("physical", "total")]
    assert all(rows[("physical", part)][1] > 0 for part in parts)   # every part computes
    assert sum(rows[("physical", part)][1] for part in parts) == pytest.approx(total[1], abs=3)
    # the paper's law as its Table 1 counts it for (2, 1) (erratum 8): 224 / 251
    assert rows[("paper (Table 1)", "total")] == [224, 251]


def test_a_plan_for_another_law_is_refused(tmp_path, plan):
    paper_plan = ScalingPlan.load(Path(__file__).parent / "golden" / "paper-two-link"
                                  / "plan.json")
    with pytest.raises(PlanError, match="adaptation paper, not nominal"):
        generate("paper-two-link", "host", tmp_path, paper_plan, adaptation="nominal")
    with pytest.raises(PlanError, match="adaptation nominal, not paper"):
        generate("paper-two-link", "host", tmp_path, plan, adaptation="paper")
    # without adaptation= the plan's own law runs (reference.fixed.plan.law_of), as on the CLI
    written = generate("paper-two-link", "host", tmp_path / "own", paper_plan)
    assert "adaptation" not in written and "regressor" in written  # the paper's intermediate
    assert ScalingPlan.load(tmp_path / "own" / "plan.json").adaptation == "paper"


def test_float_free_and_bit_exact_with_lost_steps_and_a_resume_on_host(tmp_path, plan):
    scenario = Scenario.load(duration=0.8)
    controller = PhysicalProgramController(scenario, FixedBackend(plan.fracs()))
    resume_at = 130

    def resume_before(i: int) -> None:
        if i + 1 == resume_at:
            controller.resume()

    record = scenario.run(controller, progress=resume_before,
                          lost_steps=(40, 80, 81, 126, 127, 128, 129))
    assert record.error is None
    assert 1 in controller.io.resume and controller.io.step[40] == 41
    nominal = PhysicalProgramController(scenario, FixedBackend(plan.fracs()))
    scenario.run(nominal)
    assert nominal.backend.sat.total() == 0
    folder = tmp_path / "fw"
    intermediate = generate("paper-two-link", "host", folder, plan, adaptation="nominal")
    for source in (folder / "core").iterdir():             # no float in the core
        code = re.sub(r"/\*.*?\*/", "", source.read_text(), flags=re.S)
        assert not re.search(r"\b(float|double)\b|\d\.\d", code), source.name
    result = verify_folder(folder, intermediate, TARGETS["host"], controller.constants,
                           plan.fracs(), *recorded_inputs([nominal.io, controller.io]))
    assert result.ok, result.line()
    assert result.compared == len(nominal.io.step) + len(controller.io.step)


def test_the_shipped_mode_with_its_estimator_is_bit_exact_on_host(tmp_path):
    from reference.fixed.physical.controller import LearningProgramController
    from reference.fixed.plan import propose_plan
    from reference.plant import SensorModel

    short = {"duration": 0.6}
    plan = propose_plan(adaptation="physical", scenarios=(
        ("paper path", short), ("payload 2 kg", {**short, "payload": 2.0}),
        ("12-bit encoders", {**short, "sensors": SensorModel(2 * np.pi / 2**12)})))
    scenario = Scenario.load(duration=0.6, payload=2.0)
    controller = LearningProgramController(scenario, FixedBackend(plan.fracs()))
    scenario.run(controller, lost_steps=(40, 80, 81))
    # the lost periods ask for more than joint 2's 200 N m (the float law too): clamped
    assert set(controller.backend.sat.as_dict()) <= {"torque.limit"}
    assert controller.estimate()[0] > 1.0          # the payload estimate is applied
    folder = tmp_path / "fw"
    intermediate = generate("paper-two-link", "host", folder, plan, adaptation="physical")
    assert intermediate["adaptation"] == "physical" and (folder / "core/estimator.c").is_file()
    result = verify_folder(folder, intermediate, TARGETS["host"], controller.constants,
                           plan.fracs(), *recorded_inputs([controller.io]))
    assert result.ok, result.line()


def test_generate_runs_the_plans_law_unless_told_and_refuses_another(tmp_path, capsys):
    from hil.cli.main import main

    paper_plan = GOLDEN_ROOT / "paper-two-link" / "plan.json"
    assert main(["generate", "--plan", str(paper_plan), "--out", str(tmp_path / "a")]) == 0
    assert '"adaptation": "paper"' in (tmp_path / "a" / "intermediate.json").read_text()
    capsys.readouterr()
    status = main(["generate", "--plan", str(paper_plan), "--adaptation", "physical",
                   "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err.strip()
    assert status == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(paper_plan) in err and "not physical" in err
