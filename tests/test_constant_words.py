"""The firmware's constants digest covers every constant it holds: ``ctrl_constant_words``,
compiled from the generated core and run on the host (warning-free, under ASan and UBSan),
returns exactly the words of ``codegen.constant_words`` (taken from intermediate.json, the
independent side), and a constant that never enters the state (TORQUE_LIMIT), changed by one
LSB in the generated source, moves exactly its own word and the digest. That the plant refuses
such a binary over the bus: tests/test_hil.py."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from codegen.constant_words import constant_table, constant_words, constants_digest
from codegen.generate import generate
from codegen.protocol import describe_protocol, state_digest
from reference.fixed.plan import ScalingPlan

GOLDEN = Path(__file__).resolve().parent / "golden"
GOLDEN_PLAN = GOLDEN / "paper-two-link" / "plan.json"
FLAGS = ("-std=c99", "-O1", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion",
         "-Wsign-conversion", "-Werror", "-fsanitize=undefined,address",
         "-fno-sanitize-recover=all")
PRINT_WORDS = """
#include <stdio.h>
#include "ctrl.h"
int main(void)
{
    int32_t words[CTRL_CONSTANT_WORDS + 1];
    size_t count = ctrl_constant_words(words, CTRL_CONSTANT_WORDS);
    size_t i;
    if (count != CTRL_CONSTANT_WORDS) {
        return 3;
    }
    for (i = 0; i < count; ++i) {
        printf("%ld\\n", (long)words[i]);
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("constants") / "fw"
    generate("paper-two-link", "host", out, ScalingPlan.load(GOLDEN_PLAN), adaptation="paper")
    (out / "print_words.c").write_text(PRINT_WORDS)
    return out


@pytest.fixture(scope="module")
def nominal_folder(tmp_path_factory) -> Path:
    """The shipped law's firmware (without its estimator): its own constants table."""
    out = tmp_path_factory.mktemp("constants-nominal") / "fw"
    generate("paper-two-link", "host", out,
             ScalingPlan.load(GOLDEN / "paper-two-link-nominal" / "plan.json"),
             adaptation="nominal")
    (out / "print_words.c").write_text(PRINT_WORDS)
    return out


def c_words(folder: Path, tmp_path: Path) -> list[int]:
    exe = tmp_path / "print_words"
    subprocess.run(["gcc", *FLAGS, "-I", str(folder / "core"), str(folder / "print_words.c"),
                    str(folder / "core" / "ctrl.c"), str(folder / "core" / "trig.c"), "-o",
                    str(exe)], check=True, capture_output=True, text=True)
    done = subprocess.run([str(exe)], check=True, capture_output=True, text=True)
    return [int(line) for line in done.stdout.split()]


@pytest.mark.needs("gcc")
def test_the_firmware_sends_the_words_of_its_description(folder, tmp_path):
    intermediate = json.loads((folder / "intermediate.json").read_text())
    expected = constant_words(intermediate)
    assert c_words(folder, tmp_path) == expected
    assert len(expected) > 100
    protocol = describe_protocol(2, 1, endpoint_frac=intermediate["formats"]["endpoint"],
                                 torque_frac=intermediate["formats"]["torque"],
                                 identity=intermediate)
    assert protocol.constants_digest == state_digest(expected) == constants_digest(intermediate)


@pytest.mark.needs("gcc")
def test_the_shipped_law_sends_the_words_of_its_description(nominal_folder, tmp_path):
    intermediate = json.loads((nominal_folder / "intermediate.json").read_text())
    expected = constant_words(intermediate)
    assert c_words(nominal_folder, tmp_path) == expected
    names = {entry.name for entry in constant_table(intermediate)}
    assert {"BODY_MASS", "ROTATIONAL", "TORQUE_LIMIT", "FILTER"} <= names
    assert "THETA_E0" not in names                     # the paper law's constants are not there


@pytest.mark.needs("gcc")
def test_one_lsb_of_a_constant_outside_the_state_moves_its_word_and_the_digest(folder, tmp_path):
    intermediate = json.loads((folder / "intermediate.json").read_text())
    header = folder / "core" / "ctrl_constants.h"
    text = header.read_text()
    limits = re.search(r"TORQUE_LIMIT\[CTRL_N\] = \{ (-?\d+),", text)
    changed = int(limits.group(1)) + 1
    header.write_text(text[:limits.start(1)] + str(changed) + text[limits.end(1):])
    try:
        got = c_words(folder, tmp_path)
    finally:
        header.write_text(text)
    expected = constant_words(intermediate)
    at = 0
    for entry in constant_table(intermediate):
        if entry.name == "TORQUE_LIMIT":
            break
        at += len(entry.words)
    assert [i for i, (a, b) in enumerate(zip(got, expected, strict=True)) if a != b] == [at]
    assert got[at] == expected[at] + 1 == changed
    assert state_digest(got) != constants_digest(intermediate)
