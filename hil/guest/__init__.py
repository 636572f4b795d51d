"""A User-Mode Linux guest with real SocketCAN, for hosts whose kernel has no CAN.

``run_in_guest(argv)`` boots Debian's UML kernel with the host's ``/`` as its
root, loads the CAN modules, creates ``vcan0`` and runs ``argv`` there; the
kernel, the modules and two small C helpers live in a cache that
``ensure_cache()`` builds on first use (``apt-get download``, no install).
Why and how: shared/notes/vcan-without-kernel-can.md.
"""

from .cache import GuestCache, GuestCacheError, cache_directory, ensure_cache
from .runner import GuestError, run_in_guest

__all__ = [
    "GuestCache",
    "GuestCacheError",
    "GuestError",
    "cache_directory",
    "ensure_cache",
    "run_in_guest",
]
