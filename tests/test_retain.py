"""The retained-state unit (firmware_templates/retain): the record a firmware restart reads
back, against independent oracles: its layout and CRC-32 against ``binascii.crc32`` over the
file's bytes, the plan hash against ``zlib.crc32`` over the words it names, the checks at
boot and the age rule against retain.h's requirement, and the retained words of the C
against their Python twin (``reference.fixed.retain``). The C runs under
-fsanitize=undefined,address with the project's warning flags."""

from __future__ import annotations

import binascii
import struct
import subprocess
import zlib
from pathlib import Path

import pytest

from reference.fixed import retain as retained_state

ROOT = Path(__file__).resolve().parents[1]
PLANS = {"physical": ROOT / "tests" / "golden" / "paper-two-link-physical" / "plan.json",
         "nominal": ROOT / "tests" / "golden" / "paper-two-link-nominal" / "plan.json",
         "paper": ROOT / "tests" / "golden" / "paper-two-link" / "plan.json"}
WARNINGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
            "-Werror"]
MAGIC, VERSION, HEAD = 0x4E544552, 1, 6


def _driver(folder: Path, out: Path) -> Path:
    sources = [ROOT / "tests" / "c" / "retain_driver.c", *sorted((folder / "core").glob("*.c")),
               folder / "protocol" / "can_protocol.c", folder / "retain" / "retain.c",
               folder / "retain" / "retain_file.c"]
    subprocess.run(["gcc", *WARNINGS, "-O1", "-g", "-fsanitize=undefined,address",
                    "-fno-sanitize-recover=all", "-I", folder / "core", "-I",
                    folder / "protocol", "-I", folder / "retain", "-o", out, *sources],
                   check=True, capture_output=True, text=True)
    return out


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Host folders of the shipped law, the nominal law and the paper's law (golden plans),
    and the driver built on each."""
    from hil.cli.main import main

    built = {}
    for law in ("physical", "nominal", "paper"):
        folder = tmp_path_factory.mktemp(f"retain-{law}") / "fw"
        assert main(["generate", "--target", "host", "--adaptation", law, "--plan", str(PLANS[law]),
                     "--out", str(folder)]) == 0
        built[law] = (folder, _driver(folder, folder / "retain_driver"))
    return built


def run(driver: Path, *args) -> dict[str, str]:
    done = subprocess.run([str(driver), *map(str, args)], capture_output=True, text=True,
                          check=True)
    return dict(line.split("=", 1) for line in done.stdout.splitlines())


def words_of(text: str) -> list[int]:
    return [int(w) for w in text.split()]


def slots(path: Path, count: int) -> list[dict]:
    """The file's two records as retain.h lays them out, read with struct."""
    data = path.read_bytes()
    size = 4 * (HEAD + count + 1)
    assert len(data) == 2 * size
    out = []
    for k in range(2):
        raw = data[k * size:(k + 1) * size]
        head = struct.unpack_from(f"<{HEAD}I", raw)
        out.append({"raw": raw, "magic": head[0], "version": head[1], "plan_hash": head[2],
                    "sequence": head[3], "step": head[4], "count": head[5],
                    "words": list(struct.unpack_from(f"<{count}i", raw, 4 * HEAD)),
                    "crc": struct.unpack_from("<I", raw, size - 4)[0]})
    return out


def test_the_record_is_its_words_and_a_zlib_crc32(generated, tmp_path):
    _, driver = generated["physical"]
    info = run(driver, "words")
    prior = words_of(info["retained"])
    count = len(prior)
    assert int(info["record_bytes"]) == 4 * (HEAD + count + 1)
    path = tmp_path / "state.retain"
    assert run(driver, "save", path, 850, 3) == {"boot": "empty", "sequence": "3"}
    records = sorted(slots(path, count), key=lambda r: r["sequence"])
    # two slots written in turn: the last record (sequence 3, after step 852) and the one
    # before it (sequence 2, step 851) survive
    assert [(r["sequence"], r["step"]) for r in records] == [(2, 851), (3, 852)]
    constants = words_of(info["constants"])
    plan_hash = zlib.crc32(struct.pack(f"<{len(constants) + 3}i", *constants,
                                       int(info["config_digest"]) - (1 << 32)
                                       if int(info["config_digest"]) >= 1 << 31
                                       else int(info["config_digest"]), count, VERSION))
    for r, k in zip(records, (1, 2), strict=True):
        assert (r["magic"], r["version"], r["count"]) == (MAGIC, VERSION, count)
        assert r["crc"] == binascii.crc32(r["raw"][:-4])
        assert r["plan_hash"] == plan_hash == int(info["plan_hash"])
        assert r["words"] == [w + 1000 * (k + 1) + i for i, w in enumerate(prior)]


def test_a_valid_record_young_enough_is_restored_else_the_prior(generated, tmp_path):
    _, driver = generated["physical"]
    prior = words_of(run(driver, "words")["retained"])
    newest = [w + 3000 + i for i, w in enumerate(prior)]
    path = tmp_path / "state.retain"
    run(driver, "save", path, 850, 3)
    restored = run(driver, "boot", path, 852 + retained_state.MAX_AGE_STEPS)
    assert (restored["boot"], restored["first"], restored["found_step"]) == (
        "pending", "restored", "852")
    assert words_of(restored["retained"]) == newest
    old = run(driver, "boot", path, 853 + retained_state.MAX_AGE_STEPS)
    assert (old["first"], words_of(old["retained"])) == ("too-old", prior)
    assert run(driver, "boot", path, 0)["first"] == "too-old"   # the path started again
    # step indices wrap at 2^16 as the frames' step field
    wrapped = tmp_path / "wrapped.retain"
    run(driver, "save", wrapped, 65530, 1)
    assert run(driver, "boot", wrapped, 10)["first"] == "restored"
    assert retained_state.young_enough(65530, 10) and not retained_state.young_enough(852, 1053)


def _patch(path: Path, offset: int, data: bytes) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset:offset + len(data)] = data
    path.write_bytes(bytes(raw))


def test_a_torn_or_foreign_record_is_never_loaded(generated, tmp_path):
    _, driver = generated["physical"]
    prior = words_of(run(driver, "words")["retained"])
    count = len(prior)
    size = 4 * (HEAD + count + 1)
    path = tmp_path / "state.retain"
    run(driver, "save", path, 850, 3)
    newest = max(range(2), key=lambda k: slots(path, count)[k]["sequence"])
    older = 1 - newest
    # one byte of the newest record's words flipped (a reset in the middle of its write):
    # the other slot, one step older, is loaded
    _patch(path, newest * size + 4 * HEAD + 5, b"\xa5")
    torn = run(driver, "boot", path, 860)
    assert (torn["first"], torn["found_step"]) == ("restored", "851")
    assert words_of(torn["retained"]) == [w + 2000 + i for i, w in enumerate(prior)]
    _patch(path, older * size + 4 * HEAD, b"\x00\x00\x00\x80")
    assert (run(driver, "boot", path, 860)["boot"]) == "bad-crc"

    def rewritten(name: str, field: int, value: int) -> Path:
        """A fresh record whose head word ``field`` is ``value``, its CRC recomputed."""
        other = tmp_path / name
        run(driver, "save", other, 850, 3)
        for k in range(2):
            raw = bytearray(other.read_bytes()[k * size:(k + 1) * size])
            struct.pack_into("<I", raw, 4 * field, value)
            struct.pack_into("<I", raw, size - 4, binascii.crc32(bytes(raw[:-4])))
            _patch(other, k * size, bytes(raw))
        return other

    expected = {"other-plan": (2, 0x12345678), "other-version": (1, VERSION + 1),
                "empty": (0, 0)}
    for verdict, (field, value) in expected.items():
        booted = run(driver, "boot", rewritten(f"{verdict}.retain", field, value), 860)
        assert (booted["boot"], booted["first"], words_of(booted["retained"])) == (
            verdict, verdict, prior)


def test_storage_that_cannot_be_mapped_is_a_one_line_error(generated, tmp_path):
    _, driver = generated["physical"]
    done = subprocess.run([str(driver), "boot", str(tmp_path / "no" / "such"), "1"],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "no/such" in done.stderr
    resized = tmp_path / "short.retain"
    resized.write_bytes(b"\x01" * 7)        # another size: resized, no magic in it
    assert run(driver, "boot", resized, 1)["boot"] == "empty"
    assert resized.stat().st_size == 2 * int(run(driver, "words")["record_bytes"])


@pytest.mark.parametrize("law", ["physical", "nominal", "paper"])
def test_the_retained_words_are_the_python_twin(generated, law):
    """The C's retained words of the initial state are ``reference.fixed.retain``'s, in its
    order; the nominal law keeps nothing (``nothing-kept``)."""
    from hil.firmware_program import firmware_program
    from reference.cases import Scenario
    from reference.fixed.plan import ScalingPlan

    folder, driver = generated[law]
    words = words_of(run(driver, "words")["retained"])
    program = firmware_program(Scenario.load(), ScalingPlan.load(folder / "plan.json"))
    state = program.initial_state()
    assert words == retained_state.retained_words(state)
    assert (len(words) == 0) == (law == "nominal")
    if words:   # a restore then reads back what it was given
        pattern = [w + 7 * i + 1 for i, w in enumerate(words)]
        retained_state.restore(state, pattern)
        assert retained_state.retained_words(state) == pattern
    path = folder / "state.retain"
    run(driver, "save", path, 10, 1)
    booted = run(driver, "boot", path, 11)
    assert booted["first"] == ("nothing-kept" if law == "nominal" else "restored")
