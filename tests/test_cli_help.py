"""Every subcommand has --help with examples, and every `flexarm` command in the README names a
registered subcommand whose options exist."""

from __future__ import annotations

import re

import pytest
from readme_text import flexarm_mentions

from hil.cli.main import COMMANDS, build_parser, main


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_examples(command, capsys):
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text and f"flexarm {command}" in text


def test_every_readme_command_parses():
    commands = flexarm_mentions()
    assert len(commands) >= 20
    parser = build_parser()
    seen = set()
    for mention in commands:
        words = [w for w in mention.words if w not in ("CMD",)
                 and not re.fullmatch(r"[A-Z][A-Z_.]*", w) or w.startswith("-")]
        seen.add(words[0])
        if "--" in words:                          # `flexarm vcan run -- CMD`
            words = words[: words.index("--")]
        try:
            parser.parse_args(_fill_placeholders(words))
        except SystemExit as exc:                  # pragma: no cover - names the line
            raise AssertionError(f"{mention}: does not parse") from exc
    assert seen >= {"demo", "simulate", "plan", "generate", "build", "verify", "hil", "campaign"}


def _fill_placeholders(words: list[str]) -> list[str]:
    """Options that need a value get one where the README shows a placeholder."""
    out = []
    for i, word in enumerate(words):
        out.append(word)
        if word in ("--out", "--config", "--plan", "--target", "--case") and (
                i + 1 == len(words) or words[i + 1].startswith("-")):
            out.append({"--target": "host", "--case": "adaptive"}.get(word, "x"))
    if words[0] in ("build", "replay") and len(words) == 1:
        out.append("x")
    if words[0] in ("simulate", "plan", "generate", "hil", "campaign") and "--out" not in words:
        out += ["--out", "x"]
    if words[0] == "campaign" and "--config" not in words:
        out += ["--config", "x"]
    if words[0] == "compare" and len(words) < 3:
        out += ["a.npz", "b.npz"]
    return out
