"""Where the firmware templates are, and the one Jinja2 environment that renders them.

Besides Jinja2's own, the templates have two filters for the comments that describe a value:
``frac | q`` (the Q format of an int32 word with ``frac`` fraction bits: ``30 | q`` is
``Q1.30``) and ``words | real(frac)`` (the real value of a word or of lists of words:
``1073741824 | real(30)`` is ``1``; lists joined with ", ").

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
    except (ModuleNotFoundError, TypeError, OSError):
        pass  # OSError: an editable install's namespace path holds a finder hook, which
        #       MultiplexedPath rejects (NotADirectoryError); the checkout's folder is used
    for candidate in candidates:
        if (candidate / "core").is_dir():
            return candidate
    raise FileNotFoundError("firmware_templates/ not found beside the codegen package")


def environment(root: Path | None = None) -> jinja2.Environment:
    """Jinja2 with StrictUndefined (an unknown name is an error), C-friendly whitespace and
    the ``q`` and ``real`` filters."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(root or templates_root())),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.filters["q"] = q_format
    env.filters["real"] = real_value
    return env


def q_format(frac: int, bits: int = 32) -> str:
    """``Qi.f`` of a signed ``bits``-bit word with ``frac`` fraction bits (i = bits - 1 - f)."""
    return f"Q{bits - 1 - frac}.{frac}"


def real_value(words, frac: int) -> str:
    """The real value ``word / 2**frac`` of a word (6 significant digits), or of nested lists
    of words, joined with ", "."""
    if isinstance(words, list | tuple):
        return ", ".join(real_value(word, frac) for word in words)
    return f"{words / 2**frac:.6g}"
