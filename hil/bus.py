"""Getting a SocketCAN bus for HIL runs: an existing vcan, one from ``ip link``, or the UML guest.

:func:`choose_bus` decides, and says why:

- ``"native"``: the kernel has SocketCAN and the interface exists;
- ``"ip-link"``: the kernel has SocketCAN and ``ip link add ... type vcan`` made it;
- ``"uml"``: otherwise; the HIL run must then happen inside the User-Mode Linux
  guest (:mod:`hil.guest`), where the kernel has CAN and ``vcan0`` exists, so
  the same choice made again in there answers ``"native"``.

:func:`ensure_bus` is the same choice as a context manager that removes an
interface it created, and :func:`run_on_bus` runs a command wherever the
bus is.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Literal

from hil.guest import run_in_guest

BusPath = Literal["native", "ip-link", "uml"]

CAP_NET_ADMIN = 12


@dataclass(frozen=True)
class BusChoice:
    """Where the CAN traffic of a HIL run goes, and why."""

    path: BusPath
    channel: str
    reason: str

    def describe(self) -> str:
        """For the CLI: 'using User-Mode Linux guest (kernel has no CAN: errno 97)'."""
        what = {
            "native": f"using existing {self.channel}",
            "ip-link": f"using {self.channel} created with ip link",
            "uml": "using User-Mode Linux guest",
        }[self.path]
        return f"{what} ({self.reason})"


def socketcan_error() -> OSError | None:
    """Why this kernel cannot open a raw CAN socket, or None when it can."""
    try:
        probe = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as error:
        return error
    probe.close()
    return None


def kernel_has_socketcan() -> bool:
    return socketcan_error() is None


def interface_exists(name: str) -> bool:
    try:
        socket.if_nametoindex(name)
    except OSError:
        return False
    return True


def may_administer_network() -> bool:
    """Whether this process holds CAP_NET_ADMIN (root usually does)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_NET_ADMIN & 1)
    except OSError:
        pass
    return os.geteuid() == 0


def try_create_vcan(name: str) -> bool:
    """``ip link add dev NAME type vcan`` and set it up, where that is permitted.

    False (and nothing left behind) when the kernel has no CAN, ``ip`` is
    missing, this process may not administer the network, or ``ip`` fails.
    """
    ip = shutil.which("ip")
    if ip is None or not kernel_has_socketcan() or not may_administer_network():
        return False
    added = _quiet_run([ip, "link", "add", "dev", name, "type", "vcan"])
    if not added:
        return False
    if _quiet_run([ip, "link", "set", "up", name]):
        return True
    _quiet_run([ip, "link", "delete", "dev", name])
    return False


def delete_interface(name: str) -> None:
    ip = shutil.which("ip")
    if ip is not None:
        _quiet_run([ip, "link", "delete", "dev", name])


def _quiet_run(command: list[str]) -> bool:
    done = subprocess.run(command, stdin=subprocess.DEVNULL, capture_output=True, check=False)
    return done.returncode == 0


def choose_bus(channel: str = "vcan0", *, allow_create: bool = True) -> BusChoice:
    """Picks native, ip-link or uml for ``channel``; ``allow_create`` permits ``ip link add``."""
    error = socketcan_error()
    if error is not None:
        return BusChoice("uml", channel, f"kernel has no CAN: errno {error.errno}")
    if interface_exists(channel):
        return BusChoice("native", channel, f"{channel} exists")
    if allow_create and try_create_vcan(channel):
        return BusChoice("ip-link", channel, f"{channel} was missing")
    return BusChoice(
        "uml",
        channel,
        f"kernel has CAN but {channel} is missing and this process cannot create it",
    )


@contextmanager
def ensure_bus(channel: str = "vcan0", *, allow_create: bool = True) -> Iterator[BusChoice]:
    """:func:`choose_bus` for the duration of a block; an interface it created is then deleted.

    On ``"uml"`` the bus exists only inside the guest: run the HIL code there
    (:func:`run_on_bus` or :func:`hil.guest.run_in_guest`).
    """
    choice = choose_bus(channel, allow_create=allow_create)
    try:
        yield choice
    finally:
        if choice.path == "ip-link":
            delete_interface(channel)


def run_on_bus(
    argv: Sequence[str],
    channel: str = "vcan0",
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
) -> tuple[BusChoice, subprocess.CompletedProcess]:
    """Runs ``argv`` where ``channel`` exists, here or in the UML guest; output is captured."""
    with ensure_bus(channel) as choice:
        if choice.path == "uml":
            done = run_in_guest(argv, env=env, cwd=cwd, timeout=timeout, interfaces=(channel,))
        else:
            done = subprocess.run(
                argv,
                env=env,
                cwd=cwd,
                timeout=timeout,
                stdin=subprocess.DEVNULL,
                capture_output=True,
            )
    return choice, done
