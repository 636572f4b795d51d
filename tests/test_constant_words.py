"""The firmware's constants digest covers every constant it holds: ``ctrl_constant_words``,
compiled from the generated core and run on the host (warning-free, under ASan and UBSan),
returns exactly the words of ``codegen.constant_words`` (taken from intermediate.json, the
independent side): ctrl.c's, trig.c's tables and, in the shipped mode with its estimator,
estimator.c's. A constant of each file (one that never enters the state: TORQUE_LIMIT; a trig
table; an estimator constant), changed by one LSB in the generated source, moves exactly its
own word and the digest; ``protocol_rx_init`` digests those words and then every protocol
macro and table, so one LSB of a protocol macro moves the digest too; the HAL then folds the
safe state's macros into it (``safe_state_digest``), so one of those moves it as well, in the
binary and in the plant's description alike. That the plant refuses
such a binary over the bus: tests/test_hil.py."""

from __future__ import annotations

import json
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
from sanitized_build import program

from codegen.constant_words import constant_table, constant_words, constants_digest
from codegen.generate import generate
from codegen.protocol import describe_protocol, state_digest
from codegen.safe_state import constant_macros as safe_state_macros
from codegen.safe_state import fold_digest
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


PRINT_DIGEST = """
#include <stdio.h>
#include "can_protocol.h"
#include "safe_state.h"
int main(void)
{
    protocol_rx rx;
    protocol_rx_init(&rx);
    safe_state_digest(&rx);
    printf("%lu\\n", (unsigned long)rx.constants_digest);
    return 0;
}
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("constants") / "fw"
    generate("paper-two-link", "host", out, ScalingPlan.load(GOLDEN_PLAN), adaptation="paper")
    return out


@pytest.fixture(scope="module")
def nominal_folder(tmp_path_factory) -> Path:
    """The shipped law's firmware (without its estimator): its own constants table."""
    out = tmp_path_factory.mktemp("constants-nominal") / "fw"
    generate("paper-two-link", "host", out,
             ScalingPlan.load(GOLDEN / "paper-two-link-nominal" / "plan.json"),
             adaptation="nominal")
    return out


@pytest.fixture(scope="module")
def estimator_folder(tmp_path_factory) -> Path:
    """The shipped mode with its estimator (a plan from one short run: only its constants
    matter here)."""
    from reference.fixed.plan import propose_plan

    plan = propose_plan(adaptation="physical", scenarios=(("paper path", {"duration": 0.3}),))
    out = tmp_path_factory.mktemp("constants-estimator") / "fw"
    generate("paper-two-link", "host", out, plan, adaptation="physical")
    return out


@dataclass(frozen=True)
class Scratch:
    """A test's own folder and the session's object folder (tests/sanitized_build.py)."""

    folder: Path
    objects: Path


@pytest.fixture
def scratch(tmp_path, object_cache) -> Scratch:
    return Scratch(tmp_path, object_cache)


def _run_c(folder: Path, scratch: Scratch, main: str, *units: str) -> str:
    """``main`` linked with the core's units and ``units`` (objects from the session's folder,
    tests/sanitized_build.py) and run; what it printed."""
    exe = scratch.folder / "print"
    (scratch.folder / "print.c").write_text(main)
    sources = [folder / "core" / name
               for name in ("ctrl.c", "ctrl_constant_words.c", "trig.c", "estimator.c")
               if (folder / "core" / name).is_file()]
    program([scratch.folder / "print.c", *sources, *map(Path, units)],
            [folder / d for d in ("core", "protocol", "safe_state")], FLAGS, exe,
            scratch.objects)
    return subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout


def c_words(folder: Path, scratch: Scratch) -> list[int]:
    return [int(line) for line in _run_c(folder, scratch, PRINT_WORDS).split()]


def c_constants_digest(folder: Path, scratch: Scratch) -> int:
    """STATUS page CONSTANTS of the firmware in ``folder``: protocol_rx_init's digest with the
    safe state's macros folded in (safe_state_digest), as the HAL main loops make it."""
    return int(_run_c(folder, scratch, PRINT_DIGEST,
                      str(folder / "protocol" / "can_protocol.c"),
                      str(folder / "safe_state" / "safe_state.c")))


def _protocol(intermediate: dict):
    return describe_protocol(intermediate["n"], intermediate["m"],
                             endpoint_frac=intermediate["formats"]["endpoint"],
                             torque_frac=intermediate["formats"]["torque"],
                             identity=intermediate)


@pytest.mark.needs("gcc")
def test_the_firmware_sends_the_words_of_its_description(folder, scratch):
    intermediate = json.loads((folder / "intermediate.json").read_text())
    expected = constant_words(intermediate)
    assert c_words(folder, scratch) == expected
    assert len(expected) > 100
    names = {entry.name for entry in constant_table(intermediate)}
    assert {"TRIG_TABLE", "TRIG_HALF_SQRT2"} <= names
    protocol = _protocol(intermediate)
    assert len(protocol.constant_words()) > 256        # the macros and the CRC-8 table
    assert (protocol.constants_digest
            == fold_digest(state_digest(expected + protocol.constant_words()))
            == constants_digest(intermediate) == c_constants_digest(folder, scratch))


PRINT_WINDOWS = """
#include <stdio.h>
#include <stdlib.h>
#include "ctrl.h"
/* ctrl_constant_words_from at every first in 0..count for capacities 1, 7 and 32, each window
 * in a heap buffer of exactly its capacity (ASan: no write past it): one line per window */
int main(void)
{
    static const size_t capacities[3] = { 1u, 7u, 32u };
    size_t c;
    size_t first;
    size_t i;
    for (c = 0u; c < 3u; ++c) {
        for (first = 0u; first <= CTRL_CONSTANT_WORDS; ++first) {
            int32_t *window = malloc(capacities[c] * sizeof *window);
            size_t count;
            if (window == NULL) {
                return 4;
            }
            count = ctrl_constant_words_from(window, first, capacities[c]);
            printf("%lu:", (unsigned long)count);
            for (i = 0u; i < capacities[c] && first + i < count; ++i) {
                printf(" %ld", (long)window[i]);
            }
            printf("\\n");
            free(window);
        }
    }
    return 0;
}
"""


@pytest.mark.needs("gcc")
def test_a_window_of_the_words_is_the_description_s_slice(folder, scratch):
    """The protocol's and the retained state's digests stream the words through a small
    buffer (ctrl_constant_words_from): every window is the description's slice, and the
    count is the whole."""
    expected = constant_words(json.loads((folder / "intermediate.json").read_text()))
    lines = iter(_run_c(folder, scratch, PRINT_WINDOWS).splitlines())
    for capacity in (1, 7, 32):
        for first in range(len(expected) + 1):
            count, _, words = next(lines).partition(":")
            assert int(count) == len(expected)
            assert [int(w) for w in words.split()] == expected[first:first + capacity], \
                (capacity, first)


@pytest.mark.needs("gcc")
def test_the_shipped_law_sends_the_words_of_its_description(nominal_folder, scratch):
    intermediate = json.loads((nominal_folder / "intermediate.json").read_text())
    expected = constant_words(intermediate)
    assert c_words(nominal_folder, scratch) == expected
    names = {entry.name for entry in constant_table(intermediate)}
    assert {"BODY_MASS", "ROTATIONAL", "TORQUE_LIMIT", "FILTER"} <= names
    assert "THETA_E0" not in names                     # the paper law's constants are not there


@pytest.mark.needs("gcc")
def test_the_estimator_s_constants_are_sent_too(estimator_folder, scratch):
    intermediate = json.loads((estimator_folder / "intermediate.json").read_text())
    expected = constant_words(intermediate)
    assert c_words(estimator_folder, scratch) == expected
    units = {entry.name: entry.unit for entry in constant_table(intermediate)}
    assert {units[name] for name in ("RESIDUAL_GAIN", "ENTRY_GAIN_FRAC", "ROW_ENTRY", "SCALE",
                                     "FORGETTING", "F_EST_COVARIANCE")} == {"est"}
    assert units["TRIG_TABLE"] == "trig" and units["TORQUE_LIMIT"] == "ctrl"
    assert c_constants_digest(estimator_folder, scratch) == _protocol(intermediate) \
        .constants_digest


#: (fixture, file, the constant's first word in it, its name in the table): one of each kind
ONE_LSB = [("folder", "core/ctrl_constants.h", r"TORQUE_LIMIT\[CTRL_N\] = \{ (-?\d+),",
            "TORQUE_LIMIT"),
           ("folder", "core/trig.c", r"TRIG_TABLE\[\d+\] = \{[^\n]*\n\s*(-?\d+),", "TRIG_TABLE"),
           ("estimator_folder", "core/estimator.c", r"RESIDUAL_GAIN\[EST_ROWS\] = \{ (-?\d+),",
            "RESIDUAL_GAIN"),
           ("estimator_folder", "core/estimator.c", r"#define FORGETTING \((-?\d+)\)",
            "FORGETTING")]


def _plus_one(path: Path, pattern: str) -> tuple[str, int]:
    """Adds 1 to the first group of ``pattern`` in ``path``; (the old text, the new value)."""
    text = path.read_text()
    found = re.search(pattern, text)
    changed = int(found.group(1)) + 1
    path.write_text(text[:found.start(1)] + str(changed) + text[found.end(1):])
    return text, changed


def _digest_with_macro_plus_one(folder: Path, scratch: Scratch, header: Path,
                                macro: str) -> tuple[int, int]:
    """The C CONSTANTS digest with ``#define macro (Nu)`` in ``header`` made N + 1 (the header
    put back after); (that digest, N + 1)."""
    text, changed = _plus_one(header, rf"#define {macro} \((\d+)u\)")
    try:
        return c_constants_digest(folder, scratch), changed
    finally:
        header.write_text(text)


@pytest.mark.needs("gcc")
@pytest.mark.parametrize("which,source,pattern,name", ONE_LSB, ids=[c[3] for c in ONE_LSB])
def test_one_lsb_of_a_constant_moves_its_word_and_the_digest(request, scratch, which, source,
                                                             pattern, name):
    folder = request.getfixturevalue(which)
    intermediate = json.loads((folder / "intermediate.json").read_text())
    text, changed = _plus_one(folder / source, pattern)
    try:
        got = c_words(folder, scratch)
        digest = c_constants_digest(folder, scratch)
    finally:
        (folder / source).write_text(text)
    expected = constant_words(intermediate)
    at = 0
    for entry in constant_table(intermediate):
        if entry.name == name:
            break
        at += len(entry.words)
    assert [i for i, (a, b) in enumerate(zip(got, expected, strict=True)) if a != b] == [at]
    assert got[at] == expected[at] + 1 == changed
    assert digest != constants_digest(intermediate)
    assert digest == fold_digest(state_digest(got + _protocol(intermediate).constant_words()))


@pytest.mark.needs("gcc")
@pytest.mark.parametrize("macro", ["PROTOCOL_SAFE_AFTER_MISSING", "PROTOCOL_STEP_WINDOW",
                                   "PROTOCOL_REJ_BAD_CRC"])
def test_one_lsb_of_a_protocol_macro_moves_the_digest(folder, scratch, macro):
    intermediate = json.loads((folder / "intermediate.json").read_text())
    digest, changed = _digest_with_macro_plus_one(folder, scratch,
                                                  folder / "protocol" / "can_protocol.h", macro)
    protocol = _protocol(intermediate)
    words = protocol.constant_words()
    at = [name for name, _ in protocol.constant_macros()].index(macro)
    assert words[at] + 1 == changed
    words[at] = changed
    assert digest != protocol.constants_digest
    assert digest == fold_digest(state_digest(constant_words(intermediate) + words))


@pytest.mark.needs("gcc")
@pytest.mark.parametrize("macro", ["SAFE_RAMP_PERIODS", "SAFE_FROZEN_PERIODS",
                                   "SAFE_FROZEN_MOTION_WORDS", "SAFE_DEFAULT_RECOVER_AFTER"])
def test_one_lsb_of_a_safe_state_macro_moves_the_digest(folder, scratch, monkeypatch, macro):
    """safe_state_config.h's macros are in the CONSTANTS digest: one of them changed by one in
    the generated header moves the binary's digest to the fold of the changed macros (the
    independent side: codegen.safe_state's list with that value changed), and the same change
    in codegen.safe_state (the one source) moves the plant's description to that very digest."""
    from codegen import safe_state

    intermediate = json.loads((folder / "intermediate.json").read_text())
    digest, changed = _digest_with_macro_plus_one(
        folder, scratch, folder / "safe_state" / "safe_state_config.h", macro)
    macros = safe_state_macros()
    at = [name for name, _ in macros].index(macro)
    assert macros[at][1] + 1 == changed
    macros[at] = (macro, changed)
    protocol = _protocol(intermediate)
    unfolded = state_digest(constant_words(intermediate) + protocol.constant_words())
    assert digest != protocol.constants_digest == fold_digest(unfolded)
    assert digest == fold_digest(unfolded, macros)
    monkeypatch.setattr(safe_state, "constant_macros", lambda: macros)
    assert _protocol(intermediate).constants_digest == digest
