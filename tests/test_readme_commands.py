"""Every ``flexarm`` command the README shows exists and is run: by a tour block (which
tests/test_readme_tour.py runs as written) or by a test marked
``@pytest.mark.runs_readme_command(...)`` with its subcommand and options, which
tests/conftest.py fails if it passes without running that command.  Every test the README
names exists."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from readme_text import flexarm_mentions, readme_text, same_command

from hil.cli.main import COMMANDS

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent


def marked_tests() -> dict[str, list[tuple[str, ...]]]:
    """``path::test`` -> the commands of its ``runs_readme_command`` markers, from the sources."""
    found: dict[str, list[tuple[str, ...]]] = {}
    for path in sorted(TESTS.rglob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.FunctionDef):
                continue
            for decorator in node.decorator_list:
                if (isinstance(decorator, ast.Call) and isinstance(decorator.func, ast.Attribute)
                        and decorator.func.attr == "runs_readme_command"):
                    command = ast.literal_eval(decorator.args[0])
                    found.setdefault(f"{path.relative_to(REPO)}::{node.name}", []).append(
                        tuple(command.split()))
    return found


def unregistered(mentions) -> list[str]:
    return [f"{m}: no such subcommand" for m in mentions if m.words[0] not in COMMANDS]


def test_every_readme_command_names_a_registered_subcommand():
    mentions = flexarm_mentions()
    assert len(mentions) >= 40
    assert not unregistered(mentions), "\n".join(unregistered(mentions))


def test_a_misspelt_subcommand_in_prose_a_table_or_a_block_is_found():
    text = ("intro: flexarm puts things in place (prose, not a command)\n"
            "run `flexarm simluate --out x` first\n\n| `flexarm hil` | `flexarm vcna up` |\n\n"
            "```sh\nflexarm plan --out p.json\n.venv/bin/flexarm demoo --out d  # comment\n```\n")
    mentions = flexarm_mentions(text)
    assert [(m.line, m.words, m.block) for m in mentions] == [
        (2, ("simluate", "--out", "x"), None), (4, ("hil",), None), (4, ("vcna", "up"), None),
        (7, ("plan", "--out", "p.json"), 0), (8, ("demoo", "--out", "d"), 0)]
    assert unregistered(mentions) == ["README.md:2: flexarm simluate --out x: no such subcommand",
                                      "README.md:4: flexarm vcna up: no such subcommand",
                                      "README.md:8: flexarm demoo --out d: no such subcommand"]


def test_every_other_readme_command_is_run_by_a_block_or_a_marked_test():
    mentions = flexarm_mentions()
    toured = [m.words for m in mentions if m.block is not None and m.block >= 1]
    marked = marked_tests()
    uncovered = [str(m) for m in mentions
                 if not any(same_command(m.words, ran) for ran in toured)
                 and not any(same_command(m.words, command)
                             for commands in marked.values() for command in commands)]
    assert not uncovered, ("README commands that no tour block runs and no test is marked "
                           "@pytest.mark.runs_readme_command for:\n" + "\n".join(uncovered))


def test_every_test_the_readme_names_exists():
    text = readme_text()
    defined = {}
    for path in TESTS.rglob("test_*.py"):
        defined[str(path.relative_to(REPO))] = set(
            re.findall(r"^def (test_\w+)", path.read_text(), re.M))
    missing = []
    for path, name in re.findall(r"(tests/[\w/]+\.py)(?:::(\w+))?", text):
        if path not in defined and not (REPO / path).is_file():
            missing.append(path)
        elif name and name not in defined.get(path, set()):
            missing.append(f"{path}::{name}")
    every_test = set().union(*defined.values())
    missing += [name for name in re.findall(r"`(test_\w+)`", text) if name not in every_test]
    assert not missing, "tests the README names that do not exist: " + ", ".join(missing)


PROBE = '''
import subprocess, sys
import pytest
from hil.cli.main import main

@pytest.fixture(scope="module")
def planned():
    with pytest.raises(SystemExit):
        main(["plan", "--out", "x.json", "--help"])

@pytest.mark.runs_readme_command("plan --out")
def test_in_process(planned):
    pass

@pytest.mark.runs_readme_command("vcan run")
def test_subprocess():
    subprocess.run([sys.executable, "-m", "hil.cli.vcan", "run", "--help"], check=True,
                   capture_output=True)

@pytest.mark.runs_readme_command("plan --out")
def test_runs_nothing():
    pass

@pytest.mark.runs_readme_command("plan --out --override")
def test_runs_it_without_an_option(planned):
    pass
'''


def test_a_marked_test_that_does_not_run_its_command_fails(tmp_path):
    import os
    import subprocess
    import sys

    (tmp_path / "test_probe.py").write_text(PROBE)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "conftest", "-p", "no:cacheprovider",
         "--rootdir", str(tmp_path), "-c", os.devnull, str(tmp_path / "test_probe.py")],
        cwd=REPO, env=dict(os.environ, PYTHONPATH=str(TESTS)), capture_output=True, text=True,
        timeout=120)
    assert "2 failed, 2 passed" in done.stdout, done.stdout + done.stderr
    assert re.search(r"FAILED .*test_runs_nothing", done.stdout)
    assert ("marked as running the README's `flexarm plan --out --override`, but it ran "
            "flexarm plan --out x.json --help") in done.stdout
    assert "`flexarm plan --out`, but it ran no flexarm command" in done.stdout
