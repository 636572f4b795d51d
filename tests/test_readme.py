"""The README's first two commands, and that CI runs exactly its test command."""

from __future__ import annotations

from pathlib import Path

from readme_text import sh_blocks

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    blocks = sh_blocks()
    assert blocks, "README.md must start with a ```sh block of two commands"
    return [line for line in blocks[0].splitlines() if line.strip()]


def test_readme_starts_with_setup_demo_and_test_commands():
    setup, tests = readme_commands()[:2]
    assert "pip install -e" in setup and "flexarm demo" in setup
    assert "pytest" in tests


def test_ci_runs_exactly_the_readme_test_command():
    test_command = readme_commands()[1]
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert ci_lines[-1] == test_command
