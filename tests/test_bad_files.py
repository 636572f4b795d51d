"""Every bad file a user can hand to a command: exit 2 and one line naming the file and what is
wrong with it; no traceback, and no message that suggests loading pickles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.cli.main import main
from reference.loop import Record

STEPS = 20
CAMPAIGNS = Path(__file__).resolve().parents[1] / "campaigns"


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """A small run file with the keys and shapes of a two-link run."""
    path = tmp_path_factory.mktemp("runs") / "good.npz"
    record = Record()
    for i in range(STEPS):
        record.t.append(0.005 * i)
        record.p.append(np.array([0.7, 0.0]))
        record.pd.append(np.array([0.7, 0.0]))
        record.q.append(np.zeros(2))
        record.eps.append(np.zeros(1))
        record.tau.append(np.zeros(2))
    np.savez(path, **record.arrays())
    return path


def bad_npz(kind: str, folder, good) -> object:
    path = folder / f"{kind}.npz"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(good.read_bytes()[:300])
    elif kind == "garbage":
        path.write_bytes(np.random.default_rng(1).bytes(4000))
    elif kind == "pickled":
        np.savez(path, t=np.array([{"a": 1}], dtype=object), p=np.zeros(1))
    elif kind == "one-array":
        with path.open("wb") as file:
            np.save(file, np.zeros(3))
    return path


def one_line_error(capsys, status: int) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert status == 2, captured.out + err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err and "allow_pickle" not in err and "unsafe" not in err
    return err


@pytest.mark.parametrize("kind, why", [
    ("empty", "the file is empty"),
    ("truncated", "not a complete .npz archive"),
    ("garbage", "does not start with a zip header"),
    ("pickled", "pickled data), which are never loaded"),
    ("one-array", "one array (.npy)"),
])
def test_compare_names_a_bad_run_file(kind, why, tmp_path, good_run, capsys):
    bad = bad_npz(kind, tmp_path, good_run)
    status = main(["compare", str(bad), str(good_run), "--out", str(tmp_path / "out")])
    err = one_line_error(capsys, status)
    assert f"{bad}: not a run file (.npz)" in err and why in err, err


@pytest.mark.parametrize("content", [b"\xff\xfe\x00garbage\x80" * 50, b"hello world\nnot a log\n"])
def test_replay_names_a_log_it_cannot_read(content, tmp_path, capsys):
    log = tmp_path / "frames.log"
    log.write_bytes(content)
    err = one_line_error(capsys, main(["replay", str(log), "--out", str(tmp_path / "out")]))
    assert f"{log}: not a readable CAN log" in err


def test_replay_refuses_a_log_of_another_arm(tmp_path, capsys):
    """A two-link log (its STATUS CONFIG page says n = 2, m = 1) replayed on the three-link arm."""
    from codegen.protocol import ID_STATUS, describe_protocol

    protocol = describe_protocol(2, 1, endpoint_frac=28, torque_frac=20)
    config = protocol.encode_status("CONFIG", {"n": 2, "m": 1, "endpoint_frac": 28,
                                               "torque_frac": 20}, step=0, alive=0)
    log = tmp_path / "frames.log"
    log.write_text(f"(0.000000) vcan0 {ID_STATUS:03X}#{config.hex().upper()}\n")
    err = one_line_error(capsys, main(["replay", str(log), "--arm", "three-link-two-flexible",
                                       "--out", str(tmp_path / "out")]))
    assert "n = 2, m = 1" in err and "three-link-two-flexible (n = 3, m = 2)" in err


def test_verify_names_an_arm_whose_plan_cannot_be_made(capsys):
    """The paper's law diverges on the shipped three-link arm (its float program, in the
    planner): one line, exit 2, not a PlanError traceback."""
    err = one_line_error(capsys, main(["verify", "--arm", "three-link-two-flexible",
                                       "--adaptation", "paper", "--target", "host"]))
    assert "diverged" in err


@pytest.mark.parametrize("command", ["simulate", "sweep", "demo"])
def test_an_out_that_is_a_file_is_named_not_a_traceback(command, tmp_path, capsys):
    """--out naming an existing file: one line naming --out and the file, exit 2, the file
    left as it was (hil.cli.main.output_folder)."""
    taken = tmp_path / "taken"
    taken.write_text("not a folder\n")
    err = one_line_error(capsys, main([command, "--out", str(taken)]))
    assert f"--out: {taken} exists and is not a folder" in err
    assert taken.read_text() == "not a folder\n"


@pytest.mark.parametrize("name", ["taken", "taken/below"])
def test_a_campaign_out_that_cannot_be_a_folder_is_named(name, tmp_path, capsys):
    """campaign --out naming an existing file, or a folder below one: one line naming --out,
    exit 2, the file left as it was; no campaign file written anywhere."""
    taken = tmp_path / "taken"
    taken.write_text("not a folder\n")
    out = tmp_path / name
    err = one_line_error(capsys, main(["campaign", "--config",
                                       str(CAMPAIGNS / "robustness-small.toml"),
                                       "--out", str(out), "--dry-run"]))
    assert err.count("--out: ") == 1 and str(out) in err
    assert taken.read_text() == "not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
