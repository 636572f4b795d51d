"""The roots of every error flexarm raises, so that callers (and the CLI's exit codes) need no
list of classes: a bad input the user can fix (exit 2) or a job that ran and failed (exit 1).

Each module keeps its own class (``ArmSpecError``, ``BuildError``, ...) under one of the two;
each also stays a ``ValueError`` or ``RuntimeError``, as before.
"""

from __future__ import annotations


class FlexarmError(Exception):
    """Anything flexarm raises on purpose."""


class BadInputError(FlexarmError, ValueError):
    """A spec, option, file or frame that is wrong: one line naming what, exit code 2."""


class RunFailedError(FlexarmError, RuntimeError):
    """A job that ran but failed (a build, an emulator, a firmware process, the guest): exit 1."""
