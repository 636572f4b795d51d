"""The README's commands as the README tests read them: its ```sh blocks, and every
``flexarm ...`` command it shows, in those blocks or as inline code (`flexarm ...`) in prose
and tables.  Nothing is dropped: a mention whose subcommand does not exist is returned like
any other, so that the tests can name it."""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
#: a command in a shell line, after a path such as .venv/bin/, up to a pipe, ; or &&
SHELL_COMMAND = re.compile(r"(?:^|[\s/;&|(])flexarm ([^#\n|;&]*)")
#: inline code that is a command: `flexarm ...` (may run over a line break)
INLINE_COMMAND = re.compile(r"`(?:\S*/)?flexarm ([^`]*)`")


@dataclass(frozen=True)
class Mention:
    """One ``flexarm`` command of the README: its words after ``flexarm``, where it is."""

    words: tuple[str, ...]
    line: int
    block: int | None          # index among the ```sh blocks, None for inline code

    def __str__(self) -> str:
        return f"README.md:{self.line}: flexarm {' '.join(self.words)}"


def readme_text() -> str:
    return README.read_text()


def sh_blocks(text: str | None = None) -> list[str]:
    """The text of every ```sh block, in order."""
    return [body for kind, body in FENCE.findall(readme_text() if text is None else text)
            if kind == "sh"]


def _words(command: str) -> tuple[str, ...]:
    return tuple(shlex.split(command.split("|")[0].replace("...", "")))


def flexarm_mentions(text: str | None = None) -> list[Mention]:
    """Every ``flexarm ...`` command line of the README, in order of its lines."""
    text = readme_text() if text is None else text
    found = []
    block = -1
    prose = list(text)                        # the text with every fenced block blanked out
    for fence in FENCE.finditer(text):
        prose[fence.start():fence.end()] = re.sub(r"[^\n]", " ", fence.group(0))
        if fence.group(1) != "sh":
            continue
        block += 1
        first = text.count("\n", 0, fence.start(2)) + 1
        for offset, line in enumerate(fence.group(2).splitlines()):
            for match in SHELL_COMMAND.finditer(line):
                found.append(Mention(_words(match.group(1)), first + offset, block))
    prose = "".join(prose)
    for match in INLINE_COMMAND.finditer(prose):
        found.append(Mention(_words(match.group(1)), prose.count("\n", 0, match.start()) + 1,
                             None))
    return sorted((m for m in found if m.words), key=lambda m: m.line)


def options(words) -> set[str]:
    """The options of a command's words (``--name`` of ``--name=value``), ``--`` left out."""
    return {w.split("=")[0] for w in words if w.startswith("--") and w != "--"}


def verb(words) -> str:
    """The subcommand: ``vcan up`` and ``vcan run`` are two."""
    return " ".join(words[:2]) if words[0] == "vcan" else words[0]


def same_command(needed, ran) -> bool:
    """``ran`` is the command ``needed``: the same subcommand, at least the same options."""
    return verb(needed) == verb(ran) and options(needed) <= options(ran)
