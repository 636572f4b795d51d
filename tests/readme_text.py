"""The README's commands as the README tests read them: its ```sh blocks, and every
``flexarm ...`` it mentions in prose, tables and blocks."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from hil.cli.main import COMMANDS

README = Path(__file__).resolve().parents[1] / "README.md"


def sh_blocks() -> list[str]:
    """The text of every ```sh block, in order."""
    return re.findall(r"```sh\n(.*?)```", README.read_text(), re.S)


def flexarm_mentions() -> list[list[str]]:
    """Every ``flexarm ...`` command line (comments dropped), as words after ``flexarm``."""
    found = []
    for match in re.finditer(r"(?:^|`|\s)flexarm ([a-z][^`\n|]*)", README.read_text()):
        line = match.group(1).split("#")[0].strip()
        words = shlex.split(line.replace("...", ""))
        if words and words[0] in COMMANDS:
            found.append(words)
    return found
