"""Imports run one way (the developers' guide): ``reference`` imports neither ``codegen`` nor
``hil``, ``codegen`` may import ``reference`` but not ``hil``. Read from the source with
``ast``, so a function-level import counts as much as one at the top. (A relative import
cannot leave its top-level package, so only absolute ones can cross.)"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"reference": {"codegen", "hil"}, "codegen": {"hil"}}


def imported_packages(source: str) -> set[str]:
    """The top-level package of every module ``source`` imports absolutely."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_run_one_way(package):
    wrong = sorted(f"{path.relative_to(ROOT)}: {sorted(crossing)}"
                   for path in sorted((ROOT / package).rglob("*.py"))
                   if (crossing := imported_packages(path.read_text()) & FORBIDDEN[package]))
    assert not wrong, f"{package}/ imports what it must not: {wrong}"


def test_the_rule_sees_an_import_inside_a_function():
    planted = "def f():\n    from codegen.render import x\n    import hil.cli, numpy\n"
    assert imported_packages(planted) & FORBIDDEN["reference"] == {"codegen", "hil"}
