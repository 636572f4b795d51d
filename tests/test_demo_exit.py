"""The demo's exit status follows its verdict (a verdict means health, not completion): 1 when
a stage failed or was skipped or a verdict line is red, 0 otherwise, each reason printed last.
The full demo run (tests/test_demo.py) checks the same rule on the real report."""

from __future__ import annotations

from hil.cli.demo import StageRecord, exit_status
from hil.report import Cell, Verdict

RED = ("campaign `faults-small`: `faults/drop`", Cell("1 of 1 run(s): diverged", "bad"), "f")
AMBER = ("campaign `faults-small`: `faults/stuck`", Cell("47 saturations", "warn"), "f")


def verdict(findings=(), failed=0, skipped=0, headline="?") -> Verdict:
    return Verdict(headline, {"passed": 3, "failed": failed, "skipped": skipped},
                   tuple(findings), True)


def test_a_red_line_exits_1_and_is_printed_last(capsys):
    assert exit_status(verdict([AMBER, RED], headline="UNHEALTHY")) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines == [
        "[demo] unhealthy: campaign `faults-small`: `faults/drop`: 1 of 1 run(s): diverged",
        "[demo] warning: campaign `faults-small`: `faults/stuck`: 47 saturations",
        "[demo] exit 1: the verdict is UNHEALTHY (0 stage(s) failed, 0 skipped, 1 red "
        "line(s) above)"]


def test_amber_lines_alone_exit_0_but_are_printed(capsys):
    assert exit_status(verdict([AMBER], headline="NOT ALL HEALTHY")) == 0
    assert capsys.readouterr().out == (
        "[demo] warning: campaign `faults-small`: `faults/stuck`: 47 saturations\n")


def test_a_failed_or_skipped_stage_exits_1_naming_it(capsys):
    records = [StageRecord("HIL over vcan", "skipped", "gcc is not installed (package gcc)",
                           "", "s")]
    assert exit_status(verdict(skipped=1, headline="NOT ALL HEALTHY"), records) == 1
    printed = capsys.readouterr().out
    assert printed.startswith("[demo] skipped: stage 'HIL over vcan': gcc is not installed")
    assert exit_status(verdict(failed=1, headline="FAILED")) == 1


def test_a_healthy_verdict_exits_0_silently(capsys):
    assert exit_status(verdict(headline="HEALTHY")) == 0
    assert capsys.readouterr().out == ""
