"""The console script behaves the same way everywhere: ``--version``; ``--out`` optional in
every subcommand with its default in the help; fuzz findings under its --out; the same count
said the same way by plan and generate; no ``-0.000``; build names what it built."""

from __future__ import annotations

import argparse
import json
from importlib.metadata import version
from pathlib import Path

import pytest

from hil.cli import fuzz as fuzz_cli
from hil.cli.compare import _number
from hil.cli.main import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_PLAN = ROOT / "tests" / "golden" / "paper-two-link" / "plan.json"


def test_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"flexarm {version('flexarm')}"


def subparsers() -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in build_parser()._actions
                  if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in ("build", "vcan")])
def test_out_is_optional_with_its_default_in_the_help(command):
    parser = subparsers()[command]
    out = next(a for a in parser._actions if "--out" in a.option_strings)
    assert not out.required, command
    assert "default" in (out.help or ""), (command, out.help)
    assert "[" not in (out.help or "") % {"default": out.default}


def test_no_default_is_shown_as_a_python_list():
    for command, parser in subparsers().items():
        for action in parser._actions:
            if action.help and "%(default)s" in action.help:
                assert not isinstance(action.default, list), (command, action.dest)


def test_fuzz_findings_go_under_its_out(tmp_path, monkeypatch, capsys):
    seen = {}
    monkeypatch.setattr(fuzz_cli.F, "build_all", lambda out, *a, **k: seen.setdefault("out", out)
                        and [])
    monkeypatch.setattr(fuzz_cli.F, "fuzz", lambda harnesses, **k: seen.update(k) or [])
    monkeypatch.setattr(fuzz_cli.F, "write_summary", lambda results, path: seen.update(
        summary=path))
    assert main(["fuzz", "--runs", "1", "--out", str(tmp_path)]) == 0
    assert seen["out"] == tmp_path and seen["save"] == tmp_path / "regressions"
    assert seen["summary"] == tmp_path / "fuzz.json"
    assert not any(str(p).startswith(str(ROOT / "tests")) for p in (seen["save"],))


def test_plan_and_generate_count_the_formats_the_same_way(tmp_path, capsys):
    signals = json.loads(GOLDEN_PLAN.read_text())["signals"]
    constants = sum(s["name"].startswith("const.") for s in signals)
    said = f"{len(signals)} Q formats ({len(signals) - constants} signals, {constants} " \
           f"constant groups)"
    assert main(["generate", "--plan", str(GOLDEN_PLAN), "--adaptation", "paper", "--out",
                 str(tmp_path / "fw")]) == 0
    assert said in capsys.readouterr().out
    assert main(["build", str(tmp_path / "fw")]) == 0
    built = capsys.readouterr().out
    assert "build/firmware (the firmware)" in built
    assert "build/verify (the verification harness)" in built


def test_a_figure_that_rounds_to_zero_has_no_sign():
    assert _number(-0.0004, 8, ".3f").strip() == "0.000"
    assert _number(-0.0004, 10, ".3f", "+").strip() == "0.000"
    assert _number(-0.5, 8, ".3f").strip() == "-0.500"
    assert _number(0.25, 10, ".3f", "+").strip() == "+0.250"


def test_campaigns_in_the_guest_show_progress_when_the_terminal_outside_does(monkeypatch):
    from hil.cli.campaign import forced_progress
    from hil.cli.hil import PROGRESS_ENV

    monkeypatch.delenv(PROGRESS_ENV, raising=False)
    assert forced_progress() is None
    monkeypatch.setenv(PROGRESS_ENV, "1")
    assert forced_progress() is True
