"""Robustness campaigns (hil.campaign): the file, the expansion, the pool and Dask runs, resume,
failed cases, Ctrl-C, the summary. Runs are short (0.5 s closed loops) or a test kind ("probe")
that sleeps, fails, or loses frames as its config table says."""

from __future__ import annotations

import _thread
import argparse
import contextlib
import io
import json
import os
import time
from pathlib import Path

import pytest

from hil import campaign as campaigns
from hil.campaign import CampaignError, Column, Kind, count_by, register_kind, sum_field
from hil.cli import campaign as campaign_cli
from hil.cli.main import UserError
from reference.errors import BadInputError
from reference.loop import MAX_DEFLECTION_RAD, MAX_ENDPOINT_ERROR_M

ROOT = Path(__file__).resolve().parents[1]


#: how long a probe case waits for the others' results before it gives up (a hang guard)
WAIT_TIMEOUT_S = 120.0


def probe_case(case, shared):
    """A test kind: sleeps, raises for every ``fail_every``-th sample, loses frames at one;
    with ``last_after`` (a results file) sample 0 finishes only once ``others`` results are
    in it."""
    config = case.config
    time.sleep(config["sleep_first"] if case.sample == 0 else config["sleep"])
    if config["last_after"] and case.sample == 0:
        results, give_up = Path(config["last_after"]), time.monotonic() + WAIT_TIMEOUT_S
        while not (results.is_file() and
                   len(results.read_text().splitlines()) >= config["others"]):
            if time.monotonic() > give_up:
                raise TimeoutError(f"{results}: the other samples' results never came")
            time.sleep(0.01)
    if case.sample == config["crash_at"]:
        os._exit(3)                                   # the worker process dies
    if config["fail_every"] and case.sample % config["fail_every"] == config["fail_every"] - 1:
        raise ValueError(f"probe failed on sample {case.sample}")
    return {"status": "ok", "payload_seen": case.params["payload"],
            "frames_lost": int(case.sample == config["lose_frames_at"]),
            "outcomes": {"ride through": 1}}


def parse_probe(table, where, base):
    defaults = {"sleep_first": 0.0, "sleep": 0.0, "fail_every": 0, "lose_frames_at": -1,
                "crash_at": -1, "last_after": "", "others": 0}
    unknown = sorted(set(table) - set(defaults))
    if unknown:
        raise CampaignError(f"{where}.{unknown[0]}: unknown key")
    return {**defaults, **table}


register_kind(Kind("probe", probe_case, parse=parse_probe, columns=(
    Column("frames_lost", "frames lost", sum_field("frames_lost"), must_be=0, width=11),
    Column("outcomes", "outcome per fault", count_by("outcomes"), width=18))))


def config(**overrides) -> dict:
    base = {"name": "t", "seed": 7, "samples": 3, "kinds": ["float"],
            "options": {"duration": 0.5},
            "sweep": {"payload": {"distribution": "uniform", "min": 0.0, "max": 2.0},
                      "stiffness_scale": {"distribution": "uniform", "min": 0.8, "max": 1.2},
                      "damping": 0.5, "noise_std": {"distribution": "choice",
                                                    "values": [0.0, 1e-5]}}}
    base.update(overrides)
    return base


def probe(samples=4, **table) -> campaigns.Campaign:
    return campaigns.parse_campaign(config(kinds=["probe"], samples=samples, probe=table),
                                    "probe.toml")


def lines(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


def comparable(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("seconds", "cpu_seconds", "worker")}


# --------------------------------------------------------------------------- the file

@pytest.mark.parametrize("change, message", [
    ({"sweep": {"payload": {"distribution": "uniform", "min": 1.0, "max": 0.5}}},
     "t.toml: sweep.payload.max: must be >= min (1), got 0.5"),
    ({"sweep": {"payload": {"distribution": "uniform", "min": -1.0, "max": 0.5}}},
     "t.toml: sweep.payload.min: must be >= 0"),
    ({"sweep": {"stiffness_scale": {"distribution": "normal", "mean": 1.0, "std": 0.1}}},
     "t.toml: sweep.stiffness_scale.min: required for a normal distribution"),
    ({"sweep": {"stiffness_scale": 0.0}}, "t.toml: sweep.stiffness_scale.value: must be > 0"),
    ({"sweep": {"noise_std": {"distribution": "gamma"}}},
     "t.toml: sweep.noise_std.distribution: 'gamma'"),
    ({"sweep": {"noise_std": {"distribution": "uniform", "min": 0, "max": 1, "mean": 0}}},
     "t.toml: sweep.noise_std.mean: unknown key for a uniform distribution"),
    ({"sweep": {"mass": 1.0}}, "t.toml: sweep.mass: unknown parameter"),
    ({"samples": 0}, "t.toml: samples: expected an integer >= 1"),
    ({"seed": "x"}, "t.toml: seed: expected an integer >= 0"),
    ({"kinds": ["cosim"]}, "t.toml: kinds[0]: 'cosim' is not a registered kind"),
    ({"metrics": ["rms_error"]}, "t.toml: metrics[0]: 'rms_error' is not a paper metric"),
    ({"options": {"profile": "square"}}, "t.toml: options.profile: 'square' is not one of"),
    ({"options": {"payload": 1.0}}, "t.toml: options.payload: set by the campaign's [sweep]"),
    ({"options": {"duration": -1}}, "t.toml: options.duration: must be > 0"),
    ({"float": {"controllers": ["pid"]}}, "t.toml: float.controllers[0]: 'pid' is not one of"),
    ({"fixed": {"bits": 40}}, "t.toml: fixed.bits: word length must be in 8..32"),
    ({"fixed": {"plan": "missing-plan.json"}}, "t.toml: fixed.plan: "),
    ({"arm": "no-such-arm"}, "t.toml: arm: no-such-arm: not a file and not a shipped arm"),
    ({"colour": "red"}, "t.toml: colour: unknown key"),
    ({"plugins": ["no_such_module_xyz"]}, "t.toml: plugins: cannot import 'no_such_module_xyz'"),
    ({"probe": {"speed": 1}}, "t.toml: probe.speed: unknown key"),
])
def test_validation_errors_name_the_field(change, message):
    with pytest.raises(CampaignError) as caught:
        campaigns.parse_campaign(config(**change), "t.toml")
    assert str(caught.value).startswith(message), str(caught.value)


def test_a_file_is_named_in_its_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(CampaignError, match=r"bad\.toml: not valid TOML"):
        campaigns.load_campaign(bad)
    bad.write_text('name = "x"\nseed = 1\nsamples = 2\n[sweep.payload]\ndistribution = '
                   '"uniform"\nmin = 2.0\nmax = 1.0\n')
    with pytest.raises(CampaignError, match=r"bad\.toml: sweep\.payload\.max: must be >= min"):
        campaigns.load_campaign(bad)
    with pytest.raises(CampaignError, match="nothere.toml: no such campaign file"):
        campaigns.load_campaign(tmp_path / "nothere.toml")


def test_shipped_campaign_files_are_valid():
    small = campaigns.load_campaign(ROOT / "campaigns" / "robustness-small.toml")
    full = campaigns.load_campaign(ROOT / "campaigns" / "robustness-full.toml")
    assert len(small.cases()) == 2 * small.samples and small.kinds == ("float", "fixed")
    assert len(full.cases()) == 3 * full.samples


# --------------------------------------------------------------------------- the expansion

def test_expansion_is_deterministic_and_stable():
    first = campaigns.parse_campaign(config(), "t.toml").cases()
    again = campaigns.parse_campaign(config(), "t.toml").cases()
    assert [c.id for c in first] == [c.id for c in again]
    assert [c.params for c in first] == [c.params for c in again]
    assert len({c.id for c in first}) == len(first) == 3
    for case in first:
        p = case.params
        assert 0.0 <= p["payload"] <= 2.0 and 0.8 <= p["stiffness_scale"] <= 1.2
        assert p["damping"] == 0.5 and p["noise_std"] in (0.0, 1e-5)
        assert p["angle_quantum"] == 0.0                  # not swept: nominal
    # more samples keep the first ones; another swept parameter keeps the other draws
    more = campaigns.parse_campaign(config(samples=5), "t.toml").cases()
    assert [c.id for c in more[:3]] == [c.id for c in first]
    sweep = {**config()["sweep"], "angle_quantum": 1e-4}
    wider = campaigns.parse_campaign(config(sweep=sweep), "t.toml").cases()
    assert [c.params["payload"] for c in wider] == [c.params["payload"] for c in first]
    assert [c.id for c in wider] != [c.id for c in first]
    # what runs is in the id: another seed, option or kind config gives other ids
    for other in (config(seed=8), config(options={"duration": 0.6}),
                  config(float={"controllers": ["composite"]})):
        ids = {c.id for c in campaigns.parse_campaign(other, "t.toml").cases()}
        assert not ids & {c.id for c in first}


def test_the_plant_gets_the_perturbation_and_the_controller_does_not():
    case = campaigns.parse_campaign(config(samples=1), "t.toml").cases()[0]
    plant = campaigns.plant_arm(case.arm, case.params)
    nominal = case.arm.bodies
    flexible = [i for i, b in enumerate(nominal) if not b.actuated]
    for i in flexible:
        assert plant.bodies[i].fictitious_stiffness == pytest.approx(
            nominal[i].fictitious_stiffness * case.params["stiffness_scale"])
        assert plant.bodies[i].fictitious_damping == 0.5
    assert plant.bodies[-1].mass == pytest.approx(nominal[-1].mass + case.params["payload"])
    scenario = campaigns.case_scenario(case)
    assert scenario.arm is case.arm and scenario.options.sensors.noise_std == \
        case.params["noise_std"]


# --------------------------------------------------------------------------- running

@pytest.fixture(scope="module")
def pool_run(tmp_path_factory):
    """float + fixed, 3 samples of 0.5 s, on a 2-process pool."""
    campaign = campaigns.parse_campaign(config(kinds=["float", "fixed"]), "t.toml")
    out = tmp_path_factory.mktemp("pool")
    report = campaigns.execute(campaign, out, workers=2, progress=False)
    return campaign, out, report


def test_pool_run_records_every_case(pool_run):
    campaign, out, report = pool_run
    records = lines(out)
    assert report.finished == report.submitted == 6 and not report.interrupted
    assert sorted(r["id"] for r in records) == sorted(c.id for c in campaign.cases())
    for r in records:
        assert r["status"] == "ok", r
        assert set(r["metrics"]) == set(campaigns.PAPER_METRICS)
        assert r["metrics"]["max_ex_percent"] > 0
        assert r["metrics"]["oscillation_4_6_mrad"] is None     # 0.5 s runs: window empty
        assert r["max_endpoint_error_mm"] > 0 and r["samples"] == 101 and r["seconds"] > 0
        if r["kind"] == "fixed":                 # noise may saturate tau_fast a few times
            assert isinstance(r["saturations"], int) and r["rlse_resets"] >= 0
            assert sum(r["saturation_sites"].values()) == r["saturations"]
        else:
            assert r["saturations"] is None
    assert any(path.name.startswith("plan-") for path in out.iterdir())   # proposed once


def test_results_are_written_as_they_finish(tmp_path, monkeypatch):
    # sample 0 finishes only after the four others are on disk: it comes last whatever the load
    campaign = probe(samples=5, last_after=str(tmp_path / "results.jsonl"), others=4)
    seen = []
    append = campaigns.ResultStore.append

    def spy(self, record):
        append(self, record)
        seen.append((record["sample"], len(self.path.read_text().splitlines())))

    monkeypatch.setattr(campaigns.ResultStore, "append", spy)
    campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    assert [count for _, count in seen] == [1, 2, 3, 4, 5]        # on disk at once
    assert [sample for sample, _ in seen][-1] == 0                # the slow one came last
    assert [r["sample"] for r in lines(tmp_path)] == [s for s, _ in seen]


def test_resume_skips_finished_cases(pool_run, tmp_path):
    campaign, out, _ = pool_run
    before = (out / "results.jsonl").read_bytes()
    report = campaigns.execute(campaign, out, workers=2, progress=False)
    assert report.submitted == 0 and report.already == 6
    assert (out / "results.jsonl").read_bytes() == before
    # part now, the rest later: every case once
    partial = campaigns.execute(campaign, tmp_path, workers=2, limit=2, progress=False)
    assert partial.finished == 2 and len(lines(tmp_path)) == 2
    rest = campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    assert rest.already == 2 and rest.finished == 4
    ids = [r["id"] for r in lines(tmp_path)]
    assert len(ids) == len(set(ids)) == 6
    # a line cut off by a kill is skipped (that case runs again), the file stays readable
    with (tmp_path / "results.jsonl").open("a") as handle:
        handle.write('{"id": "float-')
    store = campaigns.ResultStore(tmp_path / "results.jsonl")
    assert len(store.load()) == 6 and store.unreadable == 1


def test_results_from_other_code_are_flagged(tmp_path):
    campaign = probe(samples=2)
    campaigns.execute(campaign, tmp_path, workers=1, progress=False)
    records = lines(tmp_path)
    assert {r["code"] for r in records} == {campaigns.code_fingerprint(probe_case)}
    records[0]["code"] = "0123456789ab"             # as if reference/ changed since
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    summary = campaigns.write_summary(campaign, tmp_path, plots=False)
    assert summary["results_from_other_code"] == 1
    assert "warning: 1 results were computed by other code" in campaigns.format_summary(summary)


def test_a_failing_case_is_recorded_with_its_error(tmp_path):
    campaign = probe(samples=4, fail_every=2)
    report = campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    assert report.counts == {"ok": 2, "diverged": 0, "error": 2}
    failed = sorted((r for r in lines(tmp_path) if r["status"] == "error"),
                    key=lambda r: r["sample"])
    assert [r["sample"] for r in failed] == [1, 3]
    for r in failed:
        assert r["error"]["type"] == "ValueError"
        assert r["error"]["message"] == f"probe failed on sample {r['sample']}"
        assert "probe_case" in r["error"]["traceback"]
        assert r["params"]["payload"] >= 0                  # the case is identifiable
    # errors are finished too, unless retried
    assert campaigns.execute(campaign, tmp_path, workers=2, progress=False).submitted == 0
    retried = campaigns.execute(campaign, tmp_path, workers=2, retry_errors=True,
                                progress=False)
    assert retried.submitted == 2 and len(lines(tmp_path)) == 6


def test_a_crashed_worker_is_recorded_and_the_campaign_goes_on(tmp_path):
    campaign = probe(samples=6, crash_at=1, sleep=0.2)
    report = campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    records = {r["sample"]: r for r in lines(tmp_path)}
    assert report.finished == 6 and sorted(records) == list(range(6))
    # the cases in the pool with it are run again one by one: only the culprit is an error
    assert [records[i]["status"] for i in range(6)] == ["ok", "error", "ok", "ok", "ok", "ok"]
    error = records[1]["error"]
    assert error["type"] == "BrokenProcessPool" and error["where"] == "executor"
    assert error["message"].startswith("the worker process died running this case alone")
    assert report.pool_restarts >= 2 and report.counts["error"] == 1


def test_ctrl_c_keeps_what_finished_and_resumes(tmp_path, monkeypatch):
    campaign = probe(samples=8, sleep_first=0.2, sleep=0.2)
    append = campaigns.ResultStore.append
    calls = []

    def interrupting(self, record):
        append(self, record)
        calls.append(record["id"])
        if len(calls) == 2:
            _thread.interrupt_main()                  # as Ctrl-C in the parent

    monkeypatch.setattr(campaigns.ResultStore, "append", interrupting)
    report = campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    assert report.interrupted
    kept = lines(tmp_path)
    assert 2 <= len(kept) < 8 and all(r["status"] == "ok" for r in kept)
    monkeypatch.setattr(campaigns.ResultStore, "append", append)
    rest = campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    assert rest.already == len(kept) and rest.finished == 8 - len(kept)
    assert len({r["id"] for r in lines(tmp_path)}) == len(lines(tmp_path)) == 8


def test_local_cluster_gives_the_pool_results(pool_run, tmp_path):
    import distributed

    campaign, out, _ = pool_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        report = campaigns.execute(campaign, tmp_path, scheduler=cluster.scheduler_address,
                                   progress=False)
    assert report.finished == 6 and report.executor.startswith("dask cluster")
    pool = {r["id"]: comparable(r) for r in lines(out)}
    dask = {r["id"]: comparable(r) for r in lines(tmp_path)}
    assert dask == pool


def _imported(name: str) -> bool:
    import sys

    return name in sys.modules


def test_workers_import_the_kinds_code_at_start():
    """Both pools import the kinds' modules on every worker at start, not in the first case
    (a cold Dask worker spent its first case importing; ``colorsys`` stands for a module no
    worker imports by itself)."""
    import distributed

    from hil.campaign import executor

    assert executor.kind_modules(probe(samples=3).cases()) == (__name__,)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        pool = executor._DaskPool(cluster.scheduler_address)
        try:
            pool.client.wait_for_workers(1, timeout=60)
            assert list(pool.client.run(_imported, "colorsys").values()) == [False]
            pool.start(("colorsys",))
            assert list(pool.client.run(_imported, "colorsys").values()) == [True]
        finally:
            pool.close()
    local = executor._LocalPool(1)
    try:
        local.start(("colorsys",))
        assert local.executor.submit(_imported, "colorsys").result(timeout=60)
    finally:
        local.close()


def test_an_unreachable_scheduler_is_a_bad_input(tmp_path):
    campaign = probe(samples=1)
    with pytest.raises(CampaignError, match="--scheduler: cannot reach tcp://127.0.0.1:9"):
        campaigns.execute(campaign, tmp_path, scheduler="tcp://127.0.0.1:9", progress=False,
                          connect_timeout=1.0)


# --------------------------------------------------------------------------- the summary

def test_summary_counts_and_distributions(pool_run):
    campaign, out, report = pool_run
    summary = campaigns.write_summary(campaign, out, report)
    assert summary["cases"] == summary["finished"] == 6 and summary["pending"] == 0
    assert summary["passed"] and summary["stale_results"] == 0
    assert summary["results_from_other_code"] == 0
    assert list(summary["groups"]) == ["float/adaptive", "fixed"]
    for group in ("float/adaptive", "fixed"):
        entry = summary["groups"][group]
        counts = {k: entry["columns"][k] for k in ("cases", "ok", "diverged", "error")}
        assert counts == {"cases": 3, "ok": 3, "diverged": 0, "error": 0}
        ex = entry["metrics"]["max_ex_percent"]
        assert ex["count"] == 3 and ex["min"] <= ex["median"] <= ex["p95"] <= ex["max"]
        assert entry["metrics"]["oscillation_4_6_mrad"] is None
    assert summary["groups"]["fixed"]["columns"]["saturations"] == sum(
        r["saturations"] for r in lines(out) if r["kind"] == "fixed")
    assert summary["groups"]["float/adaptive"]["columns"]["saturations"] is None
    written = json.loads((out / "summary.json").read_text())
    assert written["groups"].keys() == {"float/adaptive", "fixed"}
    assert (out / "summary.png").stat().st_size > 10_000
    table = campaigns.format_summary(summary)
    assert "float" in table and "max|e_x| %" in table and "6 of 6 cases finished" in table


def test_kind_columns_and_must_be_checks(tmp_path):
    campaign = probe(samples=3, lose_frames_at=1, fail_every=3)
    campaigns.execute(campaign, tmp_path, workers=2, progress=False)
    summary = campaigns.write_summary(campaign, tmp_path, plots=False)
    columns = summary["groups"]["probe"]["columns"]
    assert columns["cases"] == 3 and columns["ok"] == 2 and columns["error"] == 1
    assert columns["frames_lost"] == 1 and columns["outcomes"] == {"ride through": 2}
    assert summary["checks"] == [{"group": "probe", "column": "frames_lost", "value": 1,
                                  "must_be": 0, "ok": False}]
    assert not summary["passed"]
    table = campaigns.format_summary(summary)
    assert "frames lost" in table and "check failed: probe frames_lost = 1 (must be 0)" in table


def test_a_saturated_case_fails_the_campaign():
    """A fixed case with saturations is not healthy: the summary's check on the saturated
    cases fails (exit 1 from the command) and the table says where they saturated."""
    campaign = campaigns.parse_campaign(config(kinds=["fixed"], samples=2), "t.toml")
    records = {}
    for case, saturations in zip(campaign.cases(), (0, 7), strict=True):
        records[case.id] = {**case.describe(), "status": "ok", "metrics": {},
                            "saturations": saturations,
                            "saturation_sites": {"phys.feedback_rate": saturations}}
    summary = campaigns.summarize(campaign, records)
    assert summary["groups"]["fixed"]["columns"]["saturated_cases"] == 1
    assert {"group": "fixed", "column": "saturated_cases", "value": 1, "must_be": 0,
            "ok": False} in summary["checks"]
    assert not summary["passed"]
    table = campaigns.format_summary(summary)
    assert ("unhealthy: fixed: 1 of 2 cases saturated (7 saturations; most at "
            "phys.feedback_rate 7)") in table
    for record in records.values():                 # no saturation: the check holds
        record["saturations"], record["saturation_sites"] = 0, {}
    assert campaigns.summarize(campaign, records)["passed"]


def test_a_saturated_hil_case_fails_the_campaign_and_a_faults_case_does_not():
    """The hil kind runs the fixed law's firmware on an unperturbed loop: a saturation there
    is the loop's own fault (as for the fixed kind); the faults kind injects faults that make
    the law clamp, so it only counts them, and warns where they saturated."""
    campaign = campaigns.parse_campaign(
        config(kinds=["hil", "faults"], samples=1, plugins=["hil.bus_campaign"],
               faults={"fault": [{"kind": "drop", "at": [100]}]}), "t.toml")
    assert campaigns.KINDS["hil"].must_not_saturate
    assert not campaigns.KINDS["faults"].must_not_saturate
    records = {case.id: {**case.describe(), "status": "ok", "metrics": {}, "saturations": 3}
               for case in campaign.cases()}
    summary = campaigns.summarize(campaign, records)
    saturation_checks = [c for c in summary["checks"] if c["column"] == "saturated_cases"]
    assert saturation_checks == [{"group": "hil", "column": "saturated_cases", "value": 1,
                                  "must_be": 0, "ok": False}]
    table = campaigns.format_summary(summary)
    assert "unhealthy: hil: 1 of 1 cases saturated (3 saturations)" in table
    # counted, not failed, but never shown as healthy: a warning line names the group
    assert "warning: faults/drop: 1 of 1 cases saturated (3 saturations)" in table
    for record in records.values():
        record["saturations"] = 0
    assert "saturated" not in campaigns.format_summary(campaigns.summarize(campaign, records))


def test_the_float_and_fixed_kinds_count_the_actuator_clamps():
    """Both laws' actuator clamp at the arm's torque_limit is a record field
    (``torque_clamps``: the float laws' ActuatorClamp, the integers' ``torque.limit``) that
    the summary sums and prints, with the cases it bit in."""
    campaign = campaigns.parse_campaign(config(kinds=["float", "fixed"], samples=2), "t.toml")
    records = {}
    for case in campaign.cases():
        records[case.id] = {**case.describe(), "status": "ok", "metrics": {},
                            "torque_clamps": 5 * case.sample, "saturations": 0}
    summary = campaigns.summarize(campaign, records)
    for group in ("float/adaptive", "fixed"):
        columns = summary["groups"][group]["columns"]
        assert (columns["torque_clamps"], columns["clamped_cases"]) == (5, 1)
    table = campaigns.format_summary(summary)
    assert "clamps" in table.splitlines()[1] and "clamped" in table.splitlines()[1]


# --------------------------------------------------------------------------- the command

def parse(argv):
    parser = argparse.ArgumentParser()
    campaign_cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_command_records_divergence_as_a_result(tmp_path):
    # the printed regressor diverges at t = 0.585 s (README, erratum 6)
    path = tmp_path / "diverge.toml"
    path.write_text('name = "diverge"\nseed = 1\nsamples = 1\nkinds = ["float"]\n'
                    '[options]\nduration = 0.7\nregressor = "printed"\n'
                    'adaptation = "paper"\n')
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = campaign_cli.run(parse(["--config", str(path), "--out", str(tmp_path / "o"),
                                         "--workers", "1", "--no-plots"]))
    assert status == 0
    (record,) = lines(tmp_path / "o")
    assert record["status"] == "diverged"
    # diverged means past a bound of reference/loop.py, within the 0.7 s run, at a sample
    divergence = record["divergence"]
    bound = {"fictitious-joint angle |eps| (rad)": MAX_DEFLECTION_RAD,
             "end-point error |p_d - p| (m)": MAX_ENDPOINT_ERROR_M}[divergence["quantity"]]
    assert divergence["value"] is None or divergence["value"] > bound    # None: not finite
    assert 0 < divergence["time"] <= 0.7
    assert divergence["time"] / 0.005 == pytest.approx(round(divergence["time"] / 0.005))
    assert f"diverged at t = {divergence['time']:.3f}" in printed.getvalue()
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["groups"][
        "float/adaptive"]["columns"]["diverged"] == 1


def test_command_bad_input(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('seed = 1\nsamples = 2\n[sweep.payload]\ndistribution = "uniform"\n'
                    'min = 1.0\nmax = 0.0\n')
    # the file's error is the bad-input root itself (exit 2 under main), not re-wrapped
    with pytest.raises(BadInputError, match=r"c\.toml: sweep\.payload\.max: must be >= min"):
        campaign_cli.run(parse(["--config", str(path), "--out", str(tmp_path / "o")]))
    with pytest.raises(UserError, match="--workers: must be >= 1"):
        campaign_cli.run(parse(["--config", str(path), "--out", str(tmp_path), "--workers",
                                "0"]))


def test_dry_run_lists_cases_and_runs_nothing(tmp_path):
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = campaign_cli.run(parse([
            "--config", str(ROOT / "campaigns" / "robustness-small.toml"), "--out",
            str(tmp_path), "--dry-run"]))
    assert status == 0 and "8 cases (float, fixed), 0 finished, 8 to run" in printed.getvalue()
    written = json.loads((tmp_path / "campaign.json").read_text())
    assert written["case_count"] == 8 and not (tmp_path / "results.jsonl").exists()
