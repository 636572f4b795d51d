"""The ways a HIL run stops: :class:`HilError` and its kinds (a refused peer, a silent firmware).
"""

from __future__ import annotations

from reference.errors import RunFailedError


class HilError(RunFailedError):
    """A HIL run could not go on; the message names the step and frames at fault."""


class MismatchedPeer(HilError):
    """The firmware's configuration digest is not the plant's: they refuse each other."""


class FirmwareSilent(HilError):
    """The firmware did not answer a step whose inputs it received complete."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step
