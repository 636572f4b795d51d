"""The planner keeps what it measured (reference/fixed/plan.py): a kept measurement is returned
only for the same arm physics, options, scenarios and law in this process, and through the
``FLEXARM_PLAN_CACHE`` folder (codegen/plan_cache.py) also only for the same reference source;
anything else is measured afresh."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from codegen import plan_cache
from reference.arm import load_arm
from reference.cases import Options, Scenario
from reference.fixed import plan as planner

#: one short scenario: each measurement is a 0.3 s closed loop
SHORT = (("paper path", {"duration": 0.3}),)
PAPER_ARM = Path(planner.__file__).resolve().parents[1] / "arms" / "paper-two-link.toml"


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """No measurement kept in this process; the cache folder (unset unless a test sets it) in
    ``tmp_path``; ``fresh.runs``: the closed loops run since."""
    monkeypatch.setattr(planner, "_PEAKS_KEPT", {})
    monkeypatch.setattr(planner, "peaks_store", plan_cache.FolderPeaksStore())
    monkeypatch.delenv(plan_cache.PLAN_CACHE_ENV, raising=False)
    runs = []
    run = Scenario.run

    def counting_run(self, *args, **kwargs):
        runs.append(self.options)
        return run(self, *args, **kwargs)

    monkeypatch.setattr(Scenario, "run", counting_run)
    return runs


def measure(arm="paper-two-link", options=None, scenarios=SHORT, adaptation="paper"):
    return planner.measure_peaks(arm, options or Options(), scenarios, adaptation=adaptation)


def test_the_same_request_is_measured_once_and_gives_the_same_peaks(fresh):
    first = measure()
    assert len(fresh) == 1
    first["theta_e"] = -1.0               # a caller's change does not reach what is kept
    again = measure()
    assert len(fresh) == 1 and again != first
    planner._PEAKS_KEPT.clear()           # measured afresh: the very same numbers
    assert measure() == again and len(fresh) == 2


@pytest.mark.parametrize("change", ["options", "scenarios", "law", "arm physics"])
def test_another_arm_options_scenarios_or_law_is_measured_afresh(fresh, tmp_path, change):
    measure()
    request = {"options": dict(options=Options(profile="quintic")),
               "scenarios": dict(scenarios=(("paper path", {"duration": 0.3, "payload": 2.0}),)),
               "law": dict(adaptation="nominal"),
               "arm physics": dict(arm=str(heavier_arm(tmp_path)))}[change]
    other = measure(**request)
    assert len(fresh) == 2, f"a kept measurement was returned for other {change}"
    assert other != measure()             # and it is a different measurement


def heavier_arm(folder):
    """The paper arm with its second link 1 % heavier, under another file name."""
    text = PAPER_ARM.read_text()
    assert text.count("mass = 10.0 ") == 1 and text.count("mass = 10.0\n") == 1
    path = folder / "heavier.toml"
    path.write_text(text.replace("mass = 10.0\n", "mass = 10.1\n"))
    assert load_arm(str(path)).digest() != load_arm("paper-two-link").digest()
    return path


def test_the_same_arm_under_another_name_shares_the_peaks_but_the_plan_names_it(fresh, tmp_path):
    copy = tmp_path / "my-arm.toml"
    copy.write_text(PAPER_ARM.read_text().replace('name = "paper-two-link"', 'name = "my-arm"'))
    shipped = planner.propose_plan("paper-two-link", scenarios=SHORT, adaptation="paper")
    mine = planner.propose_plan(str(copy), scenarios=SHORT, adaptation="paper")
    assert len(fresh) == 1                # the same physics: measured once
    assert mine.arm == load_arm(str(copy)).identity() != shipped.arm
    assert mine.fracs() == shipped.fracs() and mine.table() == shipped.table()


def test_the_cache_folder_serves_another_process_and_a_bad_file_is_measured_afresh(
        fresh, tmp_path, monkeypatch):
    monkeypatch.setenv(plan_cache.PLAN_CACHE_ENV, str(tmp_path / "cache"))
    measured = measure()
    files = list((tmp_path / "cache").glob("peaks-*.json"))
    assert len(files) == 1 and len(fresh) == 1
    planner._PEAKS_KEPT.clear()           # as a new process finds it
    assert measure() == measured and len(fresh) == 1
    planner._PEAKS_KEPT.clear()
    data = json.loads(files[0].read_text())
    files[0].write_text(json.dumps({**data, "key": "0" * 64}))   # not what was asked for
    assert measure() == measured and len(fresh) == 2
    planner._PEAKS_KEPT.clear()
    files[0].write_text("{")                                       # cut short
    assert measure() == measured and len(fresh) == 3


def test_a_change_of_the_reference_source_is_another_file(fresh, tmp_path, monkeypatch):
    """The folder keys a measurement by the program's source too: after a change of
    reference/ another process measures afresh (this process still has its own)."""
    monkeypatch.setenv(plan_cache.PLAN_CACHE_ENV, str(tmp_path / "cache"))
    measured = measure()
    monkeypatch.setattr(plan_cache, "source_fingerprint", lambda: "another program")
    planner._PEAKS_KEPT.clear()           # as a new process with the changed source finds it
    assert measure() == measured and len(fresh) == 2
    assert len(list((tmp_path / "cache").glob("peaks-*.json"))) == 2


def test_the_planner_itself_keeps_no_files(fresh, tmp_path, monkeypatch):
    """Without a store the planner keeps its measurements in the process only: no folder is
    read or written even with the variable set (reference/ does no I/O of its own)."""
    monkeypatch.setenv(plan_cache.PLAN_CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(planner, "peaks_store", None)
    measure()
    planner._PEAKS_KEPT.clear()
    measure()
    assert len(fresh) == 2 and not (tmp_path / "cache").exists()
