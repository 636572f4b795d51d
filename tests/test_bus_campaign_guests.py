"""Guests side by side (``flexarm campaign --workers N`` where the bus is the UML guest): the
shares of whole samples, each guest's own results file read with ``results.jsonl`` and merged
into it, and ``execute`` running one share into its own file."""

from __future__ import annotations

import json
from pathlib import Path

from hil import campaign as campaigns
from hil.campaign.store import guest_results_file
from hil.cli.campaign import guest_shares


def _campaign(samples: int = 3) -> campaigns.Campaign:
    return campaigns.parse_campaign({
        "name": "t", "seed": 7, "samples": samples, "kinds": ["float"],
        "float": {"controllers": ["composite", "adaptive"]}, "options": {"duration": 0.1},
        "sweep": {"payload": {"distribution": "uniform", "min": 0.0, "max": 2.0}}}, "t.toml")


def test_shares_are_whole_samples_balanced_and_cover_every_case_once():
    cases = _campaign(5).cases()
    todo = cases[1:]  # sample 0 half done: 1 case left of it
    shares = guest_shares(todo, 2)
    assert sorted(c.id for share in shares for c in share) == sorted(c.id for c in todo)
    samples = [{c.sample for c in share} for share in shares]
    assert not samples[0] & samples[1]                       # a sample in one share only
    assert sorted(len(share) for share in shares) == [4, 5]  # 9 cases: 2+2 | 2+2+1
    for share in shares:
        assert share == [c for c in todo if c in share]      # in campaign order
    assert len(guest_shares(todo[1:3], 4)) == 1              # one sample: one guest


def _record(case_id: str, status: str = "ok") -> str:
    return json.dumps({"id": case_id, "status": status}) + "\n"


def test_guest_files_are_read_with_the_results_and_merged_into_them(tmp_path: Path):
    (tmp_path / "results.jsonl").write_text(_record("a") + _record("b", "error"))
    (tmp_path / guest_results_file(0)).write_text(_record("b") + _record("c"))
    (tmp_path / guest_results_file(1)).write_text(_record("d") + '{"id": "e", "sta')  # cut
    store = campaigns.ResultStore(tmp_path / "results.jsonl")
    loaded = store.load()
    assert {k: v["status"] for k, v in loaded.items()} == {"a": "ok", "b": "ok", "c": "ok",
                                                           "d": "ok"}
    assert store.unreadable == 1
    assert campaigns.ResultStore(tmp_path / guest_results_file(0)).load().keys() == {"b", "c"}
    assert store.merge_guest_files() == 3                     # the cut line is dropped
    assert not list(tmp_path.glob("results.guest-*"))
    assert store.load() == loaded and store.unreadable == 0
    assert [json.loads(line)["id"] for line in
            (tmp_path / "results.jsonl").read_text().splitlines()] == ["a", "b", "b", "c", "d"]


def test_execute_runs_only_its_share_into_its_own_file(tmp_path: Path):
    campaign = _campaign(3)
    cases = campaign.cases()
    share = [c.id for c in cases if c.sample == 1]
    report = campaigns.execute(campaign, tmp_path, workers=1, progress=False, only=share,
                               results_file=guest_results_file(1))
    assert report.finished == len(share) == 2
    assert not (tmp_path / "results.jsonl").exists()
    written = campaigns.ResultStore(tmp_path / guest_results_file(1)).load()
    assert sorted(written) == sorted(share)
    assert all(r["status"] == "ok" for r in written.values())
    assert set(campaigns.ResultStore(tmp_path / "results.jsonl").load()) == set(share)
    again = campaigns.execute(campaign, tmp_path, workers=1, progress=False, only=share,
                              results_file=guest_results_file(1))
    assert again.submitted == 0                               # finished: nothing to run
