"""The typed, versioned intermediate (codegen/intermediate.py) and the programs' words.

Oracles: the golden folders' intermediate.json files (written by the untyped builder before
the intermediate was typed, and unchanged since: tests/test_codegen.py and
tests/test_physical_codegen.py compare them byte for byte) and the int32 range itself.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from codegen.constant_words import constant_table
from codegen.intermediate import (
    INTERMEDIATE_VERSION,
    Intermediate,
    IntermediateError,
    build_intermediate,
    read_json,
)
from hil.cli.main import main
from reference.cases import Scenario
from reference.fixed.backend import FloatBackend
from reference.fixed.controller import scenario_constants
from reference.fixed.program import AdaptiveProgram
from reference.fixed.words import ProgramWords, WordError, WordGroup

GOLDEN = Path(__file__).parent / "golden"
FOLDERS = ("paper-two-link", "paper-two-link-nominal")


def _file_form(folder: str) -> dict:
    data = json.loads((GOLDEN / folder / "intermediate.json").read_text())
    return {key: value for key, value in data.items() if key != "target"}


@pytest.mark.parametrize("folder", FOLDERS)
def test_a_golden_intermediate_reads_back_to_the_same_json(folder):
    """Paper and shipped law: load -> to_json is the file (keys, order and values)."""
    intermediate = Intermediate.load(GOLDEN / folder)
    assert json.dumps(intermediate.to_json()) == json.dumps(_file_form(folder))
    assert intermediate.version == INTERMEDIATE_VERSION
    assert intermediate.size == intermediate.n + intermediate.m


def test_the_paper_program_gives_the_golden_words(golden_plan):
    """AdaptiveProgram.firmware_words() holds what the golden file holds."""
    scenario = Scenario.load()
    intermediate = build_intermediate("paper-two-link", scenario.arm.source,
                                      scenario_constants(scenario), golden_plan, {})
    golden = _file_form("paper-two-link")
    data = intermediate.to_json()
    for key in ("constants", "held", "initial_state", "state_layout", "state_word_count",
                "trig", "formats", "signals", "chain_order"):
        assert data[key] == golden[key], key


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(version=0), "intermediate version 0, this flexarm reads version 1"),
    (lambda d: d.pop("version"), "intermediate version None"),
    (lambda d: d["constants"]["bracket"]["value"].__setitem__(0, 2**31),
     r"constants.bracket\[0\]: 2147483648 does not fit int32"),
    (lambda d: d["held"]["pivot_min"].update(slow=-2**31 - 1),
     "held.pivot_min.slow: -2147483649 does not fit int32"),
    (lambda d: d["trig"]["table"].__setitem__(1, 1.5),
     r"trig.table\[1\]: expected an integer"),
    (lambda d: d.update(state_word_count=1), "state_word_count 1 disagrees"),
    (lambda d: d.update(surprise=1), r"unknown \['surprise'\]"),
])
def test_a_bad_intermediate_is_an_error_naming_the_file_and_field(tmp_path, change, message):
    data = json.loads((GOLDEN / "paper-two-link" / "intermediate.json").read_text())
    change(data)
    path = tmp_path / "intermediate.json"
    path.write_text(json.dumps(data))
    with pytest.raises(IntermediateError, match=message) as caught:
        Intermediate.load(tmp_path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_every_reader_refuses_another_version(tmp_path, capsys):
    """build (and so verify), hil's wire format, the constants table: one line naming the
    file, exit 2 from the command line."""
    from hil.session import WireFormat

    folder = tmp_path / "fw"
    shutil.copytree(GOLDEN / "paper-two-link", folder)
    path = folder / "intermediate.json"
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "version": INTERMEDIATE_VERSION + 1}))
    with pytest.raises(IntermediateError, match=f"{path}: intermediate version 2"):
        read_json(folder)
    with pytest.raises(IntermediateError, match=f"{path}: intermediate version 2"):
        WireFormat.of_firmware(folder)
    with pytest.raises(IntermediateError, match="intermediate version 2"):
        constant_table({**data, "version": 2})
    assert main(["build", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "version 2" in err


def test_words_are_checked_where_they_are_made():
    with pytest.raises(WordError, match=r"spring_t2\[1\]: 2147483648 does not fit int32"):
        WordGroup.of_pairs([(1, 20), (2**31, 20)], "spring_t2")
    with pytest.raises(WordError, match="bracket: its words have different formats"):
        WordGroup.of_pairs([(1, 20), (2, 21)], "bracket")
    with pytest.raises(WordError, match=r"est.entry_gain.value\[0\]: -2147483649 does not fit"):
        ProgramWords.make({}, {}, {}, [], estimator={"entry_gain": {"value": [-2**31 - 1]}})
    with pytest.raises(WordError, match="held.p0: expected an integer"):
        ProgramWords.make({}, {"p0": 0.5}, {}, [])
    assert WordGroup.of_pairs([[(-2**31, 3), (2**31 - 1, 3)]], "edge").value == [[-2**31,
                                                                                2**31 - 1]]


def test_a_float_program_has_no_firmware_words(golden_plan):
    scenario = Scenario.load()
    program = AdaptiveProgram(FloatBackend(), scenario_constants(scenario))
    with pytest.raises(ValueError, match="FixedBackend"):
        program.firmware_words()


def test_a_plan_with_a_format_outside_the_word_is_refused(golden_plan):
    scenario = Scenario.load()
    entries = dict(golden_plan.entries)
    entries["endpoint"] = replace(entries["endpoint"], frac_bits=32)
    plan = replace(golden_plan, entries=entries)
    with pytest.raises(IntermediateError, match="plan.endpoint.frac_bits: 32 outside 0..31"):
        build_intermediate("paper-two-link", "x", scenario_constants(scenario), plan, {})


def test_the_shipped_law_with_its_estimator_reads_back(tmp_path):
    """adaptation physical: the estimator's description and raw-sample constants go through
    the file and back unchanged, every word checked."""
    from codegen.generate import generate
    from reference.fixed.plan import propose_plan

    plan = propose_plan(adaptation="physical", scenarios=(("paper path", {"duration": 0.3}),))
    written = generate("paper-two-link", "host", tmp_path, plan, adaptation="physical")
    loaded = Intermediate.load(tmp_path)
    assert loaded.adaptation == "physical" and loaded.words.estimator is not None
    assert set(loaded.words.estimator_constants) == {"fict_damping", "raw_rate", "raw_acc",
                                                     "half", "one_phi_bias", "spike_limit"}
    assert json.dumps(loaded.to_json()) == json.dumps(written)
    assert loaded.words.state_word_count == written["state_word_count"] == sum(
        len(np.zeros(shape).ravel()) for _, shape in written["state_layout"])
