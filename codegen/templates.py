"""Where the firmware templates are, and the one Jinja2 environment that renders them.

The templates ship as package data (``firmware_templates/`` beside the packages), so a wheel
install finds them as a checkout does.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import jinja2


def templates_root() -> Path:
    """The firmware_templates folder (beside the packages in a checkout or an install)."""
    candidates = [Path(__file__).resolve().parent.parent / "firmware_templates"]
    try:
        candidates.append(Path(str(resources.files("firmware_templates"))))
    except (ModuleNotFoundError, TypeError):
        pass
    for candidate in candidates:
        if (candidate / "core").is_dir():
            return candidate
    raise FileNotFoundError("firmware_templates/ not found beside the codegen package")


def environment(root: Path | None = None) -> jinja2.Environment:
    """Jinja2 with StrictUndefined (an unknown name is an error) and C-friendly whitespace."""
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(root or templates_root())),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
