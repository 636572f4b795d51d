"""Builds, and finds again, the cache that a User-Mode Linux guest boots from.

The cache holds Debian's UML kernel (``linux.uml``), its CAN modules, the
ptrace XSAVE shim (``xstate_shim.so``) and the guest's PID 1 (``guest-init``),
both compiled here from the C sources beside this file, plus ``manifest.json``.

Its directory is ``$FLEXARM_UML_CACHE/<version>`` (default root
``~/.cache/flexarm/uml``), where ``<version>`` is a digest of everything this
module puts into it (the C sources, the compiler flags, the kept modules), so
a changed shim gets a fresh cache instead of a stale one.  A build happens in
a temporary directory renamed into place at the end, under a file lock: an
interrupted or concurrent build never leaves a half cache behind.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from reference.errors import RunFailedError

CACHE_ROOT_ENV = "FLEXARM_UML_CACHE"
DEBIAN_PACKAGE = "user-mode-linux"

SOURCE_DIR = Path(__file__).resolve().parent
SHIM_SOURCE = SOURCE_DIR / "xstate_shim.c"
INIT_SOURCE = SOURCE_DIR / "guest_init.c"
SHIM_FLAGS = ("-O2", "-Wall", "-Wextra", "-fPIC", "-shared")
INIT_FLAGS = ("-O2", "-Wall", "-Wextra", "-static")

# Paths under usr/lib/uml/modules/<kernel release>/kernel/, in load order
# (can-raw, can-bcm and can-gw need can; vcan and vxcan need can-dev).
CAN_MODULES = (
    "net/can/can.ko",
    "net/can/can-raw.ko",
    "net/can/can-bcm.ko",
    "net/can/can-gw.ko",
    "drivers/net/can/dev/can-dev.ko",
    "drivers/net/can/vcan.ko",
    "drivers/net/can/vxcan.ko",
)

KERNEL_NAME = "linux.uml"
SHIM_NAME = "xstate_shim.so"
INIT_NAME = "guest-init"
MODULES_DIR_NAME = "modules"
MANIFEST_NAME = "manifest.json"
LOCK_NAME = ".lock"
STAGING_PREFIX = ".build-"


class GuestCacheError(RunFailedError):
    """The cache could not be built (download, extraction or compilation failed)."""


@dataclass(frozen=True)
class GuestCache:
    """A complete cache directory and the files a boot needs from it."""

    directory: Path
    manifest: dict[str, object]

    @property
    def kernel(self) -> Path:
        return self.directory / KERNEL_NAME

    @property
    def shim(self) -> Path:
        return self.directory / SHIM_NAME

    @property
    def init(self) -> Path:
        return self.directory / INIT_NAME

    @property
    def modules(self) -> tuple[Path, ...]:
        """The CAN modules, in the order the guest loads them."""
        names = self.manifest["modules"]
        assert isinstance(names, list)
        return tuple(self.directory / MODULES_DIR_NAME / name for name in names)


def cache_root() -> Path:
    """The directory that holds one cache per version (and the guests' run dirs)."""
    configured = os.environ.get(CACHE_ROOT_ENV)
    if configured:
        return Path(configured).expanduser().absolute()
    return Path.home() / ".cache" / "flexarm" / "uml"


def cache_version() -> str:
    """A digest of everything this module puts into a cache."""
    recipe = hashlib.sha256()
    for part in (
        DEBIAN_PACKAGE,
        *CAN_MODULES,
        *SHIM_FLAGS,
        *INIT_FLAGS,
        SHIM_SOURCE.read_text(),
        INIT_SOURCE.read_text(),
    ):
        recipe.update(part.encode() + b"\0")
    return recipe.hexdigest()[:16]


def cache_directory() -> Path:
    return cache_root() / cache_version()


def load_cache(directory: Path) -> GuestCache | None:
    """The cache in ``directory`` if it is complete, else None."""
    try:
        manifest = json.loads((directory / MANIFEST_NAME).read_text())
    except (OSError, ValueError):
        return None
    cache = GuestCache(directory, manifest)
    needed = (cache.kernel, cache.shim, cache.init, *cache.modules)
    return cache if all(path.is_file() for path in needed) else None


def ensure_cache(log: Callable[[str], None] | None = None) -> GuestCache:
    """Returns the cache for this version, building it first if it is missing.

    ``log`` receives one line per build step (nothing when the cache exists).
    """
    directory = cache_directory()
    cache = load_cache(directory)
    if cache is not None:
        return cache
    directory.parent.mkdir(parents=True, exist_ok=True)
    with _build_lock(directory.parent):
        cache = load_cache(directory)  # built by another process while we waited
        if cache is not None:
            return cache
        _remove_stale_staging(directory.parent)
        staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=directory.parent))
        staging.chmod(0o755)  # mkdtemp makes it private; the cache is for every user
        try:
            _build(staging, log or (lambda line: None))
            if directory.exists():  # an incomplete cache from an older, unlocked build
                shutil.rmtree(directory)
            staging.rename(directory)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    cache = load_cache(directory)
    if cache is None:
        raise GuestCacheError(f"the cache built in {directory} is incomplete")
    return cache


@contextmanager
def _build_lock(root: Path) -> Iterator[None]:
    with open(root / LOCK_NAME, "a") as lock_file:
        fcntl.flock(lock_file, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock_file, fcntl.LOCK_UN)


def _remove_stale_staging(root: Path) -> None:
    """Removes what interrupted builds left (only the lock holder builds)."""
    for leftover in root.glob(STAGING_PREFIX + "*"):
        shutil.rmtree(leftover, ignore_errors=True)


def _build(staging: Path, log: Callable[[str], None]) -> None:
    started = time.monotonic()
    scratch = staging / "scratch"
    scratch.mkdir()
    log(f"downloading {DEBIAN_PACKAGE} with apt-get")
    deb = _download_deb(scratch)
    package_version = _run(["dpkg-deb", "-f", str(deb), "Version"]).strip()
    log(f"extracting {deb.name}")
    extracted = scratch / "extracted"
    _run(["dpkg-deb", "-x", str(deb), str(extracted)])
    kernel_release, module_tree = _find_module_tree(extracted)
    shutil.copy2(extracted / "usr" / "bin" / KERNEL_NAME, staging / KERNEL_NAME)
    (staging / MODULES_DIR_NAME).mkdir()
    module_names = []
    for relative in CAN_MODULES:
        source = module_tree / relative
        if not source.is_file():
            raise GuestCacheError(f"{DEBIAN_PACKAGE} {package_version} lacks {relative}")
        shutil.copy2(source, staging / MODULES_DIR_NAME / source.name)
        module_names.append(source.name)
    shutil.rmtree(scratch)
    log("compiling the XSAVE shim and the guest init")
    compiler = os.environ.get("CC", "gcc")
    _run([compiler, *SHIM_FLAGS, "-o", str(staging / SHIM_NAME), str(SHIM_SOURCE), "-ldl"])
    _run([compiler, *INIT_FLAGS, "-o", str(staging / INIT_NAME), str(INIT_SOURCE)])
    manifest = {
        "version": cache_version(),
        "package": DEBIAN_PACKAGE,
        "package_version": package_version,
        "kernel_release": kernel_release,
        "modules": module_names,
        "compiler": compiler,
        "built_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "build_seconds": round(time.monotonic() - started, 2),
    }
    (staging / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")


def _download_deb(work: Path) -> Path:
    """``apt-get download``, after ``apt-get update`` if the package lists lack it."""
    download = ["apt-get", "download", DEBIAN_PACKAGE]
    try:
        _run(download, cwd=work)
    except GuestCacheError as first_failure:
        try:
            _run(["apt-get", "update"])
        except GuestCacheError as update_failure:
            raise GuestCacheError(
                f"{first_failure}\nand the package lists could not be updated: {update_failure}"
            ) from update_failure
        _run(download, cwd=work)
    debs = sorted(work.glob(f"{DEBIAN_PACKAGE}_*.deb"))
    if len(debs) != 1:
        raise GuestCacheError(f"apt-get download left {len(debs)} .deb files in {work}")
    return debs[0]


def _find_module_tree(extracted: Path) -> tuple[str, Path]:
    releases = sorted((extracted / "usr" / "lib" / "uml" / "modules").glob("*/kernel"))
    if len(releases) != 1:
        raise GuestCacheError(f"expected one kernel release in the package, found {releases}")
    return releases[0].parent.name, releases[0]


def _run(command: list[str], cwd: Path | None = None) -> str:
    try:
        done = subprocess.run(
            command, cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL
        )
    except OSError as error:
        raise GuestCacheError(f"cannot run {command[0]}: {error}") from error
    if done.returncode != 0:
        raise GuestCacheError(
            f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()}"
        )
    return done.stdout
