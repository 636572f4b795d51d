"""Plans, intermediates and firmware folders record the arm they were made for (name and
``ArmSpec.digest()``); using one with another arm is a one-line error naming both, exit 2.
``flexarm verify`` gives no pass on a diverged, short or saturated closed loop."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest

from hil.cli.main import main
from hil.cli.verify import closed_loop_problem
from reference.arm import ArmSpecError, load_arm
from reference.fixed.plan import PlanError, ScalingPlan
from reference.loop import DivergenceError, Record

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "reference" / "arms" / "paper-two-link.toml"
GOLDEN_PLAN = ROOT / "tests" / "golden" / "paper-two-link" / "plan.json"


def lunar(tmp_path: Path) -> Path:
    """The paper's arm under 9.0 m/s^2: one number differs."""
    text = SHIPPED.read_text().replace("gravity = 9.81", "gravity = 9.0")
    assert text != SHIPPED.read_text()
    path = tmp_path / "lunar.toml"
    path.write_text(text.replace('name = "paper-two-link"', 'name = "lunar"'))
    return path


def test_the_digest_is_of_the_physics_not_of_the_file(tmp_path):
    copy = tmp_path / "my-arm.toml"
    # the same arm, reformatted: comments dropped, other file name
    copy.write_text("\n".join(line.split("#")[0].rstrip()
                              for line in SHIPPED.read_text().splitlines()) + "\n")
    assert load_arm(copy).digest() == load_arm("paper-two-link").digest()
    assert load_arm(lunar(tmp_path)).digest() != load_arm("paper-two-link").digest()
    digest = load_arm("paper-two-link").digest()
    assert len(digest) == 16 and int(digest, 16) >= 0


def plan_for(arm_path: Path, tmp_path: Path) -> Path:
    """The golden plan, recorded as made for ``arm_path``'s arm."""
    data = json.loads(GOLDEN_PLAN.read_text())
    data["arm"] = load_arm(arm_path).identity()
    path = tmp_path / "plan-for-other-arm.json"
    path.write_text(json.dumps(data))
    return path


def test_a_plan_remembers_its_arm_and_refuses_another(tmp_path):
    path = plan_for(lunar(tmp_path), tmp_path)
    plan = ScalingPlan.load(path)
    assert plan.arm["name"] == "lunar"
    assert ScalingPlan.from_json(plan.to_json()).arm == plan.arm
    plan.check_arm(load_arm(lunar(tmp_path)))                       # its own arm: fine
    with pytest.raises(PlanError, match=r"made for arm 'lunar' .* not for 'paper-two-link'"):
        plan.check_arm(load_arm("paper-two-link"))


@pytest.mark.parametrize("argv", [
    ["generate", "--target", "host", "--out", "{tmp}/fw"],
    ["simulate", "--case", "adaptive", "--arith", "fixed", "--out", "{tmp}/sim"],
    ["verify", "--target", "host", "--out", "{tmp}/verify"],
])
def test_commands_refuse_a_plan_of_another_arm(argv, tmp_path, capsys):
    plan = plan_for(lunar(tmp_path), tmp_path)            # a plan of the paper's law
    status = main([a.replace("{tmp}", str(tmp_path)) for a in argv]
                  + ["--plan", str(plan), "--adaptation", "paper"])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "'lunar'" in err and "'paper-two-link'" in err and str(plan) in err


@pytest.fixture(scope="module")
def host_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fw") / "host"
    assert main(["generate", "--target", "host", "--plan", str(GOLDEN_PLAN), "--adaptation",
                 "paper", "--out", str(folder)]) == 0
    return folder


def test_an_intermediate_records_the_arm_digest(host_folder):
    intermediate = json.loads((host_folder / "intermediate.json").read_text())
    assert intermediate["arm"]["digest"] == load_arm("paper-two-link").digest()
    saved = json.loads((host_folder / "plan.json").read_text())
    assert saved["arm"]["digest"] == load_arm("paper-two-link").digest()


def test_verify_refuses_a_firmware_folder_of_another_arm(host_folder, tmp_path, capsys):
    folder = tmp_path / "other"
    shutil.copytree(host_folder, folder)
    status = main(["verify", "--arm", str(lunar(tmp_path)), "--firmware", str(folder)])
    err = capsys.readouterr().err.strip()
    assert status == 2 and len(err.splitlines()) == 1
    assert f"firmware folder {folder} was made for arm 'paper-two-link'" in err
    assert "not for 'lunar'" in err


def test_verify_checks_the_folder_it_is_given(host_folder, capsys):
    assert main(["verify", "--firmware", str(host_folder)]) == 0
    # the 1,201-step closed loop and the gap guard's loop after it, every step compared
    compared = re.search(r"host: bit-exact (\d+)/(\d+) steps, 0 saturations",
                         capsys.readouterr().out)
    assert compared and compared[1] == compared[2] and int(compared[1]) > 1201


def record(steps: int, error=None) -> Record:
    run = Record()
    run.t = [0.005 * i for i in range(steps)]
    run.error = error
    return run


def test_a_closed_loop_that_diverged_stopped_short_or_saturated_is_no_reference():
    diverged = DivergenceError(1.74, "end-point error |p_d - p| (m)", 0.6)
    assert "diverged at t = 1.740 s" in closed_loop_problem(record(349, diverged), 1201, 0,
                                                            False)
    assert "stopped after 349 of 1201 steps" in closed_loop_problem(record(349), 1201, 0, False)
    assert "saturated 946 times" in closed_loop_problem(record(1201), 1201, 946, False)
    assert closed_loop_problem(record(1201), 1201, 946, True) is None
    assert closed_loop_problem(record(1201), 1201, 0, False) is None


def test_verify_fails_on_a_saturating_plan(tmp_path, capsys):
    data = json.loads(GOLDEN_PLAN.read_text())
    for entry in data["signals"]:
        if entry["name"] == "torque":          # Q1.30 torque: every N m beyond 2 saturates
            entry["frac_bits"] = 30
    plan = tmp_path / "narrow.json"
    plan.write_text(json.dumps(data))
    status = main(["verify", "--target", "host", "--plan", str(plan), "--adaptation", "paper",
                   "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 1 and "FAILED: the fixed-point closed loop" in out, out
    assert "host:" not in out                  # no verdict on the firmware


def test_a_scalar_where_a_list_is_expected_is_an_error(tmp_path):
    text = SHIPPED.read_text()
    assert "stiffness = [400.0]" in text
    path = tmp_path / "scalar.toml"
    path.write_text(text.replace("stiffness = [400.0]", "stiffness = 400.0"))
    with pytest.raises(ArmSpecError, match=r"link\[0\]\.flexible\.stiffness: expected a list "
                                           r"of numbers, got 400\.0"):
        load_arm(path)
    assert math.isfinite(load_arm(SHIPPED).bodies[1].fictitious_stiffness)
