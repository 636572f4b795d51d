"""The fixed kind on the generated firmware core (hil.firmware_core) against the Python integer
program (reference.fixed), the spec the C mirrors: every record field the same (status, every
metric, the saturation total, the counts by site, the clamps, the fault count), on nominal
plants and on a plan whose formats are too narrow, so that the law and the estimator saturate
at many sites and the loop diverges."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil import campaign as campaigns
from hil.campaign import closed_loop

GOLDEN_PLAN = Path(__file__).parent / "golden" / "paper-two-link-physical" / "plan.json"
#: fraction bits added to these signals (their integer bits taken away): words that overflow
NARROWED = {"tau_fast": 6, "est.raw_residual": 8, "est.raw_phi.payload": 5,
            "est.denominator": 6, "est.row_p_row": 6}


def fixed_campaign(plan: Path, samples: int = 2, duration: float = 1.0, **fixed):
    return campaigns.parse_campaign({
        "name": "core", "seed": 3, "samples": samples, "kinds": ["fixed"],
        "options": {"duration": duration}, "fixed": {"plan": str(plan), **fixed},
        "sweep": {"payload": {"distribution": "uniform", "min": 1.0, "max": 3.0},
                  "stiffness_scale": {"distribution": "uniform", "min": 0.7, "max": 1.3},
                  "noise_std": 1e-5, "angle_quantum": 3.834951969714103e-04}}, "core.toml")


def narrowed_plan(folder: Path) -> Path:
    plan = json.loads(GOLDEN_PLAN.read_text())
    for signal in plan["signals"]:
        bits = NARROWED.get(signal["name"], 0)
        signal["frac_bits"] += bits
        signal["int_bits"] -= bits
        signal["format"] = f"Q{signal['int_bits']}.{signal['frac_bits']}"
    path = folder / "narrowed-plan.json"
    path.write_text(json.dumps(plan))
    return path


def both_programs(campaign, out: Path) -> list[tuple[dict, dict]]:
    shared = closed_loop.prepare_fixed(campaign, out)
    assert shared["firmware"] is not None
    pairs = []
    for case in campaign.cases():
        core = closed_loop.run_fixed_case(case, shared)
        python = closed_loop.run_fixed_case_python(case, shared)
        assert (core.pop("integer_program"), python.pop("integer_program")) == (
            closed_loop.FIRMWARE_PROGRAM, closed_loop.PYTHON_PROGRAM)
        pairs.append((core, python))
    return pairs


def test_the_firmware_core_gives_the_python_programs_records(tmp_path):
    pairs = both_programs(fixed_campaign(GOLDEN_PLAN), tmp_path)
    for core, python in pairs:
        assert core == python
        assert core["status"] == "ok" and core["samples"] == 201
        assert core["saturations"] == sum(core["saturation_sites"].values())


def test_saturations_by_site_and_a_divergence_are_the_python_programs(tmp_path):
    pairs = both_programs(fixed_campaign(narrowed_plan(tmp_path)), tmp_path)
    for core, python in pairs:
        assert core == python
        sites = core["saturation_sites"]
        assert core["status"] == "diverged" and core["saturations"] == sum(sites.values())
        assert any(s.startswith("est.") for s in sites)       # the estimator's counters
        assert core["torque_clamps"] == sites.get("torque.limit", 0) > 0   # kind ``limit``
        assert any("." not in s for s in sites)                 # kind ``word``


def test_program_python_keeps_the_python_program_and_other_case_ids(tmp_path):
    firmware = fixed_campaign(GOLDEN_PLAN, samples=1)
    python = fixed_campaign(GOLDEN_PLAN, samples=1, program="python")
    assert {c.id for c in firmware.cases()}.isdisjoint(c.id for c in python.cases())
    shared = closed_loop.prepare_fixed(python, tmp_path)
    assert shared["firmware"] is None
    record = closed_loop.run_fixed_case(python.cases()[0], shared)
    assert record["integer_program"] == closed_loop.PYTHON_PROGRAM


def test_a_bad_program_is_a_bad_input():
    with pytest.raises(campaigns.CampaignError, match=r"core.toml: fixed.program: 'c' is not "
                                                      r"one of firmware, python"):
        fixed_campaign(GOLDEN_PLAN, program="c")
