"""``flexarm hil --node external`` against an emulated board started as a process of its own.

Run by tests/test_hil.py where the bus is (see conftest.py).  The board (``python -m
hil.board``, the Cortex-M4 firmware.elf on the emulated STM32F405) and the tester share only
the bus: the tester starts nothing, waits for the board's answer to step 0 and checks its
configuration on the status pages.  Oracles: the in-process fixed-point loop (inside ``flexarm
hil``) and the board's own STOPPED line.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.needs("arm-none-eabi-gcc")
@pytest.mark.runs_readme_command("hil --node --interface --channel --bitrate --firmware --out")
def test_node_external_talks_to_a_board_it_did_not_start(m4_folder, tmp_path, capsys):
    from hil.cli import hil as hil_cli

    board = subprocess.Popen([sys.executable, "-m", "hil.board", "--elf",
                              str(m4_folder / "build" / "firmware.elf"), "--lockstep"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert board.stdout.readline().startswith("READY interface=vcan0 ")
        code = hil_cli.standalone_main("hil", [
            "--node", "external", "--interface", "socketcan", "--channel", "vcan0",
            "--bitrate", "1000000", "--target", "cortex-m4", "--firmware", str(m4_folder),
            "--steps", "300", "--no-plots", "--out", str(tmp_path)])
    finally:
        board.terminate()
        stopped = board.communicate(timeout=30)[0]
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "STOPPED steps=300 " in stopped  # the board answered every step
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["node"] == "external" and summary["firmware"]["node"] == "external"
    assert summary["torque_identical_to_fixed_point"] is True
    assert summary["steps_compared"] == summary["steps_answered"] == 300
    assert summary["node_configuration"]["matches"] is True
    assert not (tmp_path / "firmware.stdout").exists()  # the tester started no process
