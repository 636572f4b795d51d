"""The one table of system tools and the Debian packages that bring them, and the tools each
firmware target needs, derived from :data:`codegen.targets.TARGETS`.

The table is the file ``system_packages.tsv`` beside this module (tab-separated: tool,
packages, what needs it). ``tools/install-system-packages`` reads the same file with bash
alone and installs every package on it, so a fresh machine installs its system packages
before any Python package exists, and the list a message names (the demo's skipped stages,
a test's missing tool, an emulator that is not installed) is the list that was installed.

| who | uses |
|---|---|
| ``tools/install-system-packages``, ``.ci/run`` | every package of the table |
| :mod:`hil.requirements` (the demo) | :data:`PACKAGES`, :func:`target_tools` |
| :mod:`codegen.emulator` | :attr:`codegen.targets.Machine.package` (from :data:`PACKAGES`) |
| ``tests/needed_tools.py`` | :data:`PACKAGES` |
"""

from __future__ import annotations

from pathlib import Path

TABLE = Path(__file__).with_name("system_packages.tsv")


def read_table(path: Path = TABLE) -> dict[str, tuple[str, str]]:
    """``{tool: (packages, needed by)}`` in file order; packages space-separated."""
    table = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        cells = line.split("\t")
        if len(cells) != 3 or not all(cell.strip() for cell in cells):
            raise ValueError(f"{path}:{number}: expected tool, packages, needed by "
                             f"(tab-separated), got {line!r}")
        table[cells[0]] = (cells[1], cells[2])
    return table


#: tool -> the Debian package(s) that bring it (space-separated)
PACKAGES: dict[str, str] = {tool: packages for tool, (packages, _) in read_table().items()}


def package_of(tool: str) -> str:
    """The Debian package(s) of ``tool`` (the tool's own name when the table lacks it)."""
    return PACKAGES.get(tool, tool)


def all_packages() -> list[str]:
    """Every package of the table, once each, in order (what the install script installs)."""
    return list(dict.fromkeys(p for packages in PACKAGES.values() for p in packages.split()))


def target_tools(target) -> tuple[str, ...]:
    """The programs building and running ``target`` (a :class:`codegen.targets.Target`) needs:
    its compiler (``gcc -m32`` for a ``-m32`` build, which needs gcc-multilib), make, and the
    emulator of an emulated target."""
    tools = ["gcc", "make", "gcc -m32"] if "-m32" in target.cflags else [target.cc, "make"]
    if target.machine is not None:
        tools.append(target.machine.qemu)
    return tuple(tools)
