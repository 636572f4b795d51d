"""Markers shared by every test file.

- ``@pytest.mark.needs("gcc", ...)``: the programs the test runs; a missing one fails the test
  under CI and skips it elsewhere, naming its Debian package (tests/needed_tools.py).
- ``@pytest.mark.runs_readme_command("hil --mode --steps --out")``: the test runs that README
  command (subcommand and options; the values may differ).  Every ``flexarm`` command the test
  or its fixtures start is recorded (in process through ``hil.cli.main``, or as a
  ``flexarm`` / ``python -m hil.cli.NAME`` subprocess); a test that passes without having run
  its command fails.  tests/test_readme_commands.py reads these markers to find the test of
  each README command that no tour block runs.

Fixtures shared by several test files, made once per session (each costs seconds):

- ``plan_cache`` (every test): the folder where the planner keeps its measurements for the
  session (``FLEXARM_PLAN_CACHE``), so that a plan asked for twice is measured once;

- ``compiler_cache`` (every test): the C compilers (gcc, cc, arm-none-eabi-gcc,
  riscv64-unknown-elf-gcc) called through ccache with one cache folder for the session, so
  that the same source compiled with the same flags in several files (the golden firmware of
  each worker, the demo's targets, ...) is compiled once; a different source, flag or
  compiler is compiled as usual, a failing compile is never cached. The README tour's login
  shells do not see it (they compile as a user does);

- ``object_cache``: the folder of objects ``tests/sanitized_build.py`` compiles once per
  content (flags, the unit's bytes, its include folders' headers) for the tests that link host
  programs from generated C under the sanitizers, so that the same generated unit in several
  tests' folders is compiled once (ccache misses there: the preprocessed text carries each
  folder's absolute path);

- ``golden_plan``: the plan of tests/golden/paper-two-link; ``golden_closed_loop``: the paper
  arm's fixed-point closed loop with it (the scenario and its integer inputs, ``io``);
- ``paper_scenario``: the paper arm with the paper's adaptive law (``--adaptation paper``, the
  integer program's float twin); ``proposed_plan``: the plan proposed for the paper's law
  (``adaptation="paper"``) on the default scenario;
- ``golden_host_firmware``, ``golden_m4_firmware``: the paper arm's host and Cortex-M4 firmware
  of the paper's law generated with the golden plan and built, once (tests/test_hil.py,
  tests/test_pil.py and, through ``FLEXARM_HIL_FIRMWARE`` / ``FLEXARM_HIL_M4_FIRMWARE``, the
  guest suite in tests/hil_guest/: none of them tests the build, which tests/test_hil.py's
  reuse tests and tests/test_codegen.py do); a test that changes a file copies the folder first;
- ``demo_run``: ``flexarm demo --out DIR`` run once (tests/test_demo.py checks every stage,
  tests/test_faults.py the CI-size fault campaign the demo ran: the one full run of
  campaigns/faults-small.toml outside the README tour; tests/test_readme_tour.py's block that
  resumes that campaign).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import needed_tools
import pytest
from readme_text import same_command

import hil.cli.main

GOLDEN_PLAN = Path(__file__).parent / "golden" / "paper-two-link" / "plan.json"


def _shared_folder(request, tmp_path_factory, name: str) -> Path:
    """A folder of this run that every pytest-xdist worker sees (beside the workers' own
    ``popen-gwN`` base folders; this process's own one when not under xdist). What is kept in
    it is written whole or not at all (a temporary name, then ``os.replace``)."""
    if hasattr(request.config, "workerinput"):        # a worker (not a command it started)
        folder = tmp_path_factory.getbasetemp().parent / name
        folder.mkdir(exist_ok=True)
        return folder
    return tmp_path_factory.mktemp(name)


@pytest.fixture(scope="session", autouse=True)
def plan_cache(request, tmp_path_factory):
    """The planner's measurements kept for the session (codegen/plan_cache.py, keyed by arm
    digest, options, scenarios, law and source): the commands the tests start as processes
    share them through this folder. The README tour's login shells do not see it (a clean
    environment): they measure as a user does."""
    from codegen.plan_cache import PLAN_CACHE_ENV

    before = os.environ.get(PLAN_CACHE_ENV)
    os.environ[PLAN_CACHE_ENV] = str(_shared_folder(request, tmp_path_factory, "plan-cache"))
    yield Path(os.environ[PLAN_CACHE_ENV])
    if before is None:
        del os.environ[PLAN_CACHE_ENV]
    else:
        os.environ[PLAN_CACHE_ENV] = before


#: the compilers the tests and the commands they start call by name (a Makefile's CC, ...)
CACHED_COMPILERS = ("gcc", "cc", "arm-none-eabi-gcc", "riscv64-unknown-elf-gcc")
#: the file that marks a folder of such scripts
SHIM_MARK = ".flexarm-compiler-cache"


@pytest.fixture(scope="session", autouse=True)
def compiler_cache(request, tmp_path_factory):
    """A folder put first on PATH holding, for each of ``CACHED_COMPILERS`` found on this
    machine, a script of that name that runs the real compiler (its absolute path) through
    ccache (pyproject.toml's test extra brings it) with the session's cache folder; the
    scripts name everything by absolute path, so they work under any PATH a test gives (a
    PATH of links to this machine's tools, the guest's). Without ccache nothing changes.
    The current folder is not hashed (``hash_dir = false``: a firmware generated into two
    folders is one compile; its debug information names the first folder)."""
    ccache = Path(sys.executable).with_name("ccache")
    before = os.environ.get("PATH", "")
    if not ccache.is_file():
        yield None
        return
    cache = _shared_folder(request, tmp_path_factory, "ccache")
    shims = cache / "bin"
    shims.mkdir(exist_ok=True)
    (shims / SHIM_MARK).touch()
    partial = cache / f".ccache.conf.{os.getpid()}"
    partial.write_text("hash_dir = false\nmax_size = 2G\n")
    os.replace(partial, cache / "ccache.conf")
    # the real compilers: never another session's scripts (a test run started by a test)
    real_path = os.pathsep.join(entry for entry in before.split(os.pathsep)
                                if not (Path(entry) / SHIM_MARK).exists())
    for name in CACHED_COMPILERS:
        real = shutil.which(name, path=real_path)
        if real is None:
            continue
        shim = shims / name
        partial = shims / f".{name}.{os.getpid()}"
        partial.write_text(f"#!/bin/sh\nCCACHE_DIR='{cache}' CCACHE_CONFIGPATH="
                           f"'{cache}/ccache.conf' exec '{ccache}' '{real}' \"$@\"\n")
        partial.chmod(0o755)
        os.replace(partial, shim)
    os.environ["PATH"] = f"{shims}{os.pathsep}{before}"
    yield cache
    os.environ["PATH"] = before


@pytest.fixture(scope="session")
def object_cache(request, tmp_path_factory) -> Path:
    """The session's folder of compiled test objects (tests/sanitized_build.py), shared by the
    pytest-xdist workers."""
    return _shared_folder(request, tmp_path_factory, "objects")


@pytest.fixture(scope="session")
def golden_plan():
    from reference.fixed.plan import ScalingPlan

    return ScalingPlan.load(GOLDEN_PLAN)


@pytest.fixture(scope="session")
def golden_closed_loop(golden_plan):
    from reference.cases import Scenario
    from reference.fixed.backend import FixedBackend
    from reference.fixed.controller import ProgramController

    scenario = Scenario.load()
    controller = ProgramController(scenario, FixedBackend(golden_plan.fracs()))
    scenario.run(controller)
    return scenario, controller.io


@pytest.fixture(scope="session")
def paper_scenario():
    from reference.cases import Scenario

    # the integer program is the paper's law: its float twin is --adaptation paper
    return Scenario.load(adaptation="paper")


@pytest.fixture(scope="session")
def proposed_plan():
    from reference.fixed.plan import propose_plan

    return propose_plan(adaptation="paper")


@pytest.fixture(scope="session")
def golden_host_firmware(tmp_path_factory) -> Path:
    """The paper arm's host firmware folder (golden plan), generated and built."""
    from hil.firmware_build import prepare_firmware

    folder, _ = prepare_firmware("paper-two-link", tmp_path_factory.mktemp("golden-host") /
                                 "firmware", GOLDEN_PLAN, echo=lambda _line: None)
    return folder


@pytest.fixture(scope="session")
def golden_m4_firmware(tmp_path_factory) -> Path:
    """The paper arm's Cortex-M4 firmware folder (golden plan), generated and built
    (``needs`` arm-none-eabi-gcc: a test that uses it fails under CI without it)."""
    from pil_firmware import build_cortex_m4

    needed_tools.program("arm-none-eabi-gcc")
    return build_cortex_m4(tmp_path_factory.mktemp("golden-m4") / "fw")


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory) -> tuple[int, str, Path]:
    """``flexarm demo --out DIR`` (in process, as tests/test_demo.py ran it): its exit status,
    what it printed, DIR."""
    out = tmp_path_factory.mktemp("demo")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = hil.cli.main.main(["demo", "--out", str(out)])
    return status, printed.getvalue(), out


#: session fixtures whose commands count for the tests of every module that uses them
SHARED_RUNS = ("demo_run",)

#: every flexarm command started during the session: (test node id, fixture or None, words)
COMMANDS_RUN: list[tuple[str | None, str | None, tuple[str, ...]]] = []
_now = {"test": None, "fixtures": []}


def _record(words) -> None:
    words = tuple(str(w) for w in words)
    if words:
        fixture = _now["fixtures"][-1] if _now["fixtures"] else None
        COMMANDS_RUN.append((_now["test"], fixture, words))


def _flexarm_words(args) -> list[str] | None:
    """The words after ``flexarm`` of a subprocess that runs it, else None."""
    if isinstance(args, (str, bytes)) or not args:
        return None
    args = [str(a) for a in args]
    if Path(args[0]).name == "flexarm":
        return args[1:]
    if "-m" in args[:-1] and args[args.index("-m") + 1].startswith("hil.cli."):
        module, rest = args[args.index("-m") + 1].rsplit(".", 1)[1], args[args.index("-m") + 2:]
        return rest if module == "main" else [module, *rest]
    return None


def _install_recorder(monkeypatch: pytest.MonkeyPatch) -> None:
    build_parser = hil.cli.main.build_parser

    def recording_build_parser():
        parser = build_parser()
        parse_args = parser.parse_args

        def recording_parse_args(args=None, namespace=None):
            _record(sys.argv[1:] if args is None else args)
            return parse_args(args, namespace)

        parser.parse_args = recording_parse_args
        return parser

    popen_init = subprocess.Popen.__init__

    def recording_popen_init(self, args, *rest, **options):
        words = _flexarm_words(args)
        if words is not None:
            _record(words)
        popen_init(self, args, *rest, **options)

    monkeypatch.setattr(hil.cli.main, "build_parser", recording_build_parser)
    monkeypatch.setattr(subprocess.Popen, "__init__", recording_popen_init)


def _deliverable_ctrl_c() -> None:
    """A run started in the background by a shell without job control (CI without a terminal,
    ``cmd &`` in a script) inherits SIGINT ignored; Python then installs no handler, and the
    commands the Ctrl-C tests start inherit the ignored signal too, so no Ctrl-C could reach
    them. Give this process Python's own handler, as a run in a terminal has it: its children
    then start with SIGINT at its default."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_configure(config):
    _deliverable_ctrl_c()
    config.addinivalue_line(
        "markers", "needs(*programs): system programs the test runs (tests/needed_tools.py)")
    config.addinivalue_line(
        "markers", "runs_readme_command(command): the README command this test runs")
    config._flexarm_recorder = pytest.MonkeyPatch()
    _install_recorder(config._flexarm_recorder)


#: session fixtures too costly to make once per pytest-xdist worker: every test that uses one
#: runs on the same worker, which makes it once
ONE_WORKER_FIXTURES = ("demo_run",)

#: the files whose tests take the longest, started first after the demo's group in this order,
#: so that no long file is left to the end while the other worker idles; every other file
#: follows in name order. CPU seconds (own + children) measured at ec9455a on 2026-12-17 under
#: xdist (the first third of a full run, then stopped): the tour's blocks 1-3 alone 200 s (its
#: 13 blocks run one after the other, in one group), test_codegen 154, test_cores 117 (part),
#: test_constant_words 105, test_bench_cli 103, test_campaign 32
LONGEST_FILES_FIRST = ("test_readme_tour.py", "test_codegen.py", "test_cores.py",
                       "test_constant_words.py", "test_bench_cli.py", "test_campaign.py")


@pytest.hookimpl(tryfirst=True)       # before xdist reads the groups from the markers
def pytest_collection_modifyitems(config, items):
    """The README's test command runs the tests on pytest-xdist workers (``-n auto --dist
    loadgroup``), one group of tests at a time per worker: the tests of one file form a group,
    so that each module-scoped fixture (a build per target, a campaign) is made by one worker
    only; the tests that use a ``ONE_WORKER_FIXTURES`` fixture, whatever their file, form one
    more (the demo's run, its fault campaign and the README tour block that resumes it), which
    a worker starts first (``--no-loadscope-reorder`` keeps this order): the longest group,
    it would otherwise be left to the end. Then the ``LONGEST_FILES_FIRST``, then the rest."""
    rank = {}
    for item in items:
        shared = [name for name in ONE_WORKER_FIXTURES
                  if name in getattr(item, "fixturenames", ())]
        file = item.nodeid.split("::")[0]
        group = shared[0] if shared else file
        item.add_marker(pytest.mark.xdist_group(group))
        name = Path(file).name
        rank[item] = (0 if shared else 1 + (LONGEST_FILES_FIRST.index(name)
                                            if name in LONGEST_FILES_FIRST
                                            else len(LONGEST_FILES_FIRST)))
    if hasattr(config, "workerinput"):      # every worker collects the same order
        items.sort(key=rank.__getitem__)    # stable: a file's tests keep their order


def pytest_unconfigure(config):
    config._flexarm_recorder.undo()


def pytest_runtest_setup(item):
    for mark in item.iter_markers("needs"):
        for name in mark.args:
            needed_tools.program(name)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _now["test"] = item.nodeid
    yield
    _now["test"] = None


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef, request):
    _now["fixtures"].append(fixturedef.argname)
    try:
        yield
    finally:
        _now["fixtures"].pop()


def commands_run_by(item) -> list[tuple[str, ...]]:
    """The commands started by the test ``item`` or by a fixture it uses (of its module, or one
    of ``SHARED_RUNS``)."""
    module = item.nodeid.split("::")[0]
    return [words for test, fixture, words in COMMANDS_RUN
            if test == item.nodeid or (fixture in item.fixturenames and test is not None
                                       and (test.split("::")[0] == module
                                            or fixture in SHARED_RUNS))]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.when != "call" or not report.passed:
        return
    ran = commands_run_by(item)
    for mark in item.iter_markers("runs_readme_command"):
        needed = tuple(mark.args[0].split())
        if not any(same_command(needed, words) for words in ran):
            report.outcome = "failed"
            report.longrepr = (
                f"marked as running the README's `flexarm {mark.args[0]}`, but it ran "
                + ("; ".join("flexarm " + " ".join(w) for w in ran) or "no flexarm command"))
