"""A non-editable install works from outside the source tree.

The wheel is built from this checkout and installed, without its dependencies, into a fresh
virtual environment that sees this environment's dependencies through a path entry (not the
editable flexarm, whose finder lives in a ``.pth`` file that a plain path entry does not run).
Then ``flexarm plan``, ``generate``, ``build``, ``verify --target host`` and ``hil`` run from
an empty folder, as a user of the wheel runs them.
"""

from __future__ import annotations

import os
import re
import shutil
import site
import subprocess
import sys
import venv
from pathlib import Path

import needed_tools
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The bin folder of a fresh venv holding the wheel of this checkout."""
    root = tmp_path_factory.mktemp("wheel")
    # built from a copy of the checkout's files, so that no stale build/ folder leaks into it
    source = root / "source"
    files = subprocess.run([needed_tools.program("git"), "ls-files", "-co", "--exclude-standard"],
                           cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.splitlines()
    for name in files:
        if (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "-w", str(root / "dist"), str(source)], check=True, timeout=300,
                   env=dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1"))
    wheel, = (root / "dist").glob("flexarm-*.whl")
    env_dir = root / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    # the venv's own site-packages (Debian's python lists three more dist-packages folders
    # in site.getsitepackages(), none of them the venv's purelib)
    target = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        check=True, capture_output=True, text=True).stdout.strip()
    # the dependencies of this environment, by path (the editable flexarm is not on it)
    (Path(target) / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--target", target, str(wheel)], check=True, timeout=300)
    (env_dir / "bin" / "flexarm").write_text(
        f"#!{python}\nfrom hil.cli.main import main\nraise SystemExit(main())\n")
    (env_dir / "bin" / "flexarm").chmod(0o755)
    return env_dir / "bin"


def run(bin_dir: Path, cwd: Path, *args: str, timeout: float = 300) -> str:
    done = subprocess.run([str(bin_dir / "flexarm"), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ, PYTHONPATH=""))
    assert done.returncode == 0, f"flexarm {' '.join(args)}:\n{done.stdout}\n{done.stderr}"
    return done.stdout + done.stderr


def test_the_installed_packages_come_from_the_wheel(installed, tmp_path):
    where = subprocess.run(
        [str(installed / "python"), "-c",
         "import codegen.templates as t, hil; print(t.templates_root()); print(hil.__file__)"],
        cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert all(str(REPO) not in line for line in where), where
    assert (Path(where[0]) / "core" / "qmath.h").is_file()


def test_generate_build_verify_and_hil_from_a_wheel(installed, tmp_path):
    run(installed, tmp_path, "plan", "--arm", "paper-two-link", "--out", "plan.json")
    run(installed, tmp_path, "generate", "--plan", "plan.json", "--target", "host", "--out", "fw")
    assert "built fw" in run(installed, tmp_path, "build", "fw")
    verified = run(installed, tmp_path, "verify", "--plan", "plan.json", "--target", "host",
                   "--out", "verify")  # the plan above: not proposed a second time
    assert re.search(r"host: bit-exact (\d+)/\1 steps, 0 saturations", verified), verified
    out = run(installed, tmp_path, "hil", "--firmware", "fw", "--out", "hil", timeout=900)
    assert "identical" in out, out
