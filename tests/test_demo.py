"""`flexarm demo`, the README's first command: every stage runs and says where its files are."""

from __future__ import annotations

import json

import pytest

from codegen.targets import TARGETS


@pytest.mark.runs_readme_command("demo --out")
def test_demo_runs_every_stage_and_records_bit_exactness(demo_run):
    status, printed, tmp_path = demo_run  # tests/conftest.py: run once, its fault campaign
    # checked in detail by tests/test_faults.py
    # the exit status follows the verdict that report.md opens with (health, not completion):
    # 1 exactly when a line of its verdict table is red ("unhealthy") or a stage did not pass,
    # and then every red line of that table is among the last lines printed
    report = (tmp_path / "report.md").read_text()
    table = report[report.index("## Verdict"):report.index("Contents:")]
    rows = [line.split(" | ") for line in table.splitlines() if line.startswith("| ")][2:]
    red = [row[0].removeprefix("| ") for row in rows if row[1] == "unhealthy"]
    not_passed = [row for row in rows if row[0].startswith("| stage:") and row[1] != "passed"]
    assert status == (1 if red or not_passed else 0), printed
    # the shipped law end to end: no red line (no diverged run, fault runs included, no
    # mismatch, no failing check)
    assert red == [], printed
    tail = printed.splitlines()[-(len(red) + len(rows) + 1):]
    for what in red:
        assert any(line.startswith(f"[demo] unhealthy: {what}: ") for line in tail), what
    if status:
        assert printed.rstrip().splitlines()[-1].startswith("[demo] exit 1: the verdict is ")
    for stage in ("float closed loops", "scaling plan", "fixed-point loop", "firmware host",
                  "firmware i386", "firmware cortex-m4", "instructions per control step",
                  "HIL over vcan", "fault-injection campaign", "report", "done in"):
        assert f"[demo] {stage}" in printed
    verified = json.loads((tmp_path / "verify.json").read_text())["targets"]
    assert {entry["target"] for entry in verified} >= {"host", "i386"}
    assert all(entry["ok"] and entry["compared"] == 1201 for entry in verified)
    assert (tmp_path / "float" / "summary.json").is_file()
    assert (tmp_path / "firmware" / "host" / "report.md").is_file()
    hil = json.loads((tmp_path / "hil" / "summary.json").read_text())
    assert hil["steps"] == 1201 and hil["torque_identical_to_fixed_point"] is True
    # the shipped law end to end, and the report says so, the paper's law in float beside it
    assert hil["adaptation"] == "physical" and hil["word_mismatches"] == []
    assert json.loads((tmp_path / "plan.json").read_text())["adaptation"] == "physical"
    assert "adaptive law: the shipped law (physical)" in report
    assert "| float, paper's law (4.1)-(4.8) |" in report
    assert "adaptive (paper's law (RLSE, (4.1)-(4.8)))" in report
    assert (tmp_path / "hil" / "frames.log").stat().st_size > 100_000
    counted = json.loads((tmp_path / "bench.json").read_text())["sizes"][0]["instructions"]
    assert set(counted) == set(TARGETS)             # CI installs every toolchain
    assert all(value[0] > 1000 for value in counted.values())
    html = (tmp_path / "report.html").read_text()
    assert "bit-exact 1201/1201" in html and "data:image/png;base64," in html
    faults = json.loads((tmp_path / "campaigns" / "faults-small" / "summary.json").read_text())
    assert faults["passed"] is True
    assert "Campaign faults-small" in html and "every expected-behaviour check holds" in html
    stages = json.loads((tmp_path / "stages.json").read_text())["stages"]
    # float, plan, fixed point, one firmware stage per target, instructions, HIL, faults
    assert [s["status"] for s in stages] == ["passed"] * (len(TARGETS) + 6), stages
    assert html.index('id="verdict"') < html.index('id="paper-metrics"')
    for name, group in faults["groups"].items():  # a row per fault, its outcome beside it
        outcome = group["columns"].get("outcome")
        row = f"<code>{name}</code>"
        assert row in html, name
        if outcome:
            assert ", ".join(f"{k}: {v}" for k, v in outcome.items()) in html, name


@pytest.mark.needs("gcc", "make", "valgrind")
def test_instruction_counts_on_a_verified_build_equal_those_of_a_fresh_one(
        golden_host_firmware, golden_plan, tmp_path):
    """The demo's instruction stage with --adaptation paper counts on the firmware stages'
    builds (``folders``), with the shipped law on the harness alone (``code_size=False``): the
    same figures as a folder generated and built for the count, and the verified folder is
    left as it was (its inputs and outputs go to the bench folder)."""
    from codegen.bench import benchmark_size

    before = sorted((p.relative_to(golden_host_firmware), p.stat().st_mtime_ns)
                    for p in golden_host_firmware.rglob("*"))
    reused = benchmark_size(2, 1, ("host",), tmp_path / "reused", golden_plan,
                            folders={"host": golden_host_firmware}, code_size=False)
    assert sorted((p.relative_to(golden_host_firmware), p.stat().st_mtime_ns)
                  for p in golden_host_firmware.rglob("*")) == before
    fresh = benchmark_size(2, 1, ("host",), tmp_path / "fresh", golden_plan, code_size=False)
    assert not (tmp_path / "fresh" / "2-1" / "host" / "build" / "firmware").exists()
    assert reused.instructions == fresh.instructions and reused.instructions["host"][0] > 1000
    assert reused.operations == fresh.operations and reused.steps == fresh.steps == 1201
