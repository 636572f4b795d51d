"""Processor-in-the-loop: the Cortex-M4 firmware.elf on the emulated board, over the bus.

``flexarm hil --target cortex-m4`` is run as a user runs it (it finds the bus and, where the
kernel has no CAN, boots the User-Mode Linux guest itself).  The oracle of the torque words
is the in-process fixed-point loop (``hil.session.fixed_point_reference``, compared inside
``flexarm hil``), and of every frame the host node's run.  ``--node external`` against a
board started as its own process: tests/hil_guest/test_pil_on_bus.py.  The configuration
check needs no bus.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pil_firmware import GOLDEN_PLAN

from codegen.protocol import describe_protocol
from hil import report
from hil.board.nodes import check_node_configuration
from hil.logs import read_frames

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
FLEXARM = str(Path(sys.executable).with_name("flexarm"))  # as a user runs it
RUN_TIMEOUT_S = 900

pytestmark = pytest.mark.needs("arm-none-eabi-gcc")


@pytest.fixture(scope="module")
def m4_firmware(golden_m4_firmware) -> Path:
    """Built once a session (tests/conftest.py; the guest suite uses the same folder)."""
    return golden_m4_firmware


@pytest.mark.runs_readme_command("hil --target --firmware --out")
def test_flexarm_hil_target_cortex_m4_equals_the_fixed_point_loop(m4_firmware,
                                                                   golden_host_firmware,
                                                                   tmp_path):
    out, host_out = tmp_path / "pil", tmp_path / "host"
    done = subprocess.run(
        [FLEXARM, "hil", "--target", "cortex-m4", "--firmware", str(m4_firmware),
         "--no-plots", "--out", str(out)], cwd=REPO, capture_output=True, text=True,
        timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    host = subprocess.run(  # the host node, same arm and plan (its folder's plan.json)
        [FLEXARM, "hil", "--firmware", str(golden_host_firmware), "--no-plots", "--out",
         str(host_out)],
        cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert host.returncode == 0, host.stdout + host.stderr
    # every frame the node sent (torques, every status page, the answers to the start-up and
    # final HELLO: IDENTITY, CONSTANTS and one DUMP per state word), word for word, in order
    board_frames, host_frames = ([(m.arbitration_id, bytes(m.data)) for m in
                                  read_frames(folder / "frames.log") if m.is_rx]
                                 for folder in (out, host_out))
    torques = [f for f in board_frames if 0x100 <= f[0] < 0x110]
    dumps = [f for f in board_frames if f[0] == 0x131]
    assert len(torques) == 1201 * 2 and len(dumps) >= 2 * 62 and board_frames == host_frames
    assert "torque words vs in-process fixed point (1201 steps): identical" in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["target"] == "cortex-m4" and summary["node"] == "start"
    assert summary["torque_identical_to_fixed_point"] is True
    assert summary["steps"] == summary["steps_answered"] == 1201
    received = summary["frames_received"]
    # 1,201 torque pairs and status pages, and two HELLO answers (start and end): IDENTITY,
    # CONSTANTS and one DUMP per state word each
    assert received["torque"] == 2402 and received["dump"] == 2 * 64
    assert received["status"] == 1201 + 2 * 2
    assert received["total"] == received["torque"] + received["status"] + received["dump"]
    for side in ("firmware", "firmware_expected", "plant"):
        assert sum(summary["rejected_frames"][side].values()) == 0, side
    assert summary["node_configuration"]["matches"] is True
    board = summary["board"]
    per_step = board["instructions_per_step"]
    assert per_step["steps"] == 1201
    # ctrl_step alone is about 2,457 instructions (README, flexarm bench); the period has
    # 840,000 cycles at 168 MHz
    assert 2_457 < per_step["min"] <= per_step["median"] <= per_step["max"] < 840_000
    assert board["period_cycles"] == 840_000
    assert board["worst_share_of_period"] == pytest.approx(per_step["max"] / 840_000, abs=1e-5)
    assert board["exceptions_taken"]["15"] == 1201  # one SysTick per answered step
    assert board["unmodelled_accesses"] == {}
    assert (out / "firmware.stdout").read_text().startswith("READY interface=vcan0")
    assert "STOPPED steps=1201 fault=1 " in (out / "firmware.stdout").read_text()
    heading, table = report.target_blocks(summary)  # the report's section for this target
    assert "cortex-m4" in heading.text
    rows = dict((row[0], row[1]) for row in table.rows)
    assert rows["instructions per control step min / median / max"].startswith(
        f"{per_step['min']:,} / ")
    assert rows["worst case at 168 MHz"].tone == "ok"


@pytest.mark.runs_readme_command("hil --bench --target --out")
def test_bench_prints_the_board_beside_the_host_node(m4_firmware, golden_host_firmware,
                                                     tmp_path):
    # the host node's build of the same plan, where the bench puts it: reused (same sources,
    # binary digest as built), not built again inside the guest
    shutil.copytree(golden_host_firmware, tmp_path / "b" / "host-firmware", symlinks=True)
    done = subprocess.run([FLEXARM, "hil", "--bench", "--target", "cortex-m4", "--firmware",
                           str(m4_firmware), "--steps", "100", "--out", str(tmp_path / "b")],
                          cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    line = next(x for x in done.stdout.splitlines() if x.startswith("lockstep closed loop"))
    assert "100 steps: cortex-m4 board " in line and "(goal >= 200), host node " in line
    assert (tmp_path / "b" / "cortex-m4-board" / "board.json").is_file()


@pytest.mark.parametrize("option", [["--interface", "nosuch"], ["--interface", "udp_multicast"],
                                    ["--bitrate", "0"], ["--node-timeout", "-1"],
                                    ["--bench", "--node", "external"]])
def test_bad_node_options_are_one_line_errors(option, tmp_path):
    done = subprocess.run([FLEXARM, "hil", *option, "--out", str(tmp_path / "x")], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip().count("\n") == 0 and option[0] in done.stderr
    assert not (tmp_path / "x" / "firmware").exists()  # refused before building anything


def test_node_configuration_check_names_what_differs():
    ours = describe_protocol(2, 1, endpoint_frac=24, torque_frac=20)
    theirs = describe_protocol(2, 1, endpoint_frac=24, torque_frac=18)
    status = {"config_digest": theirs.config_digest, "n": 2, "m": 1,
              "endpoint_frac": 24, "torque_frac": 18}
    check = check_node_configuration(status, ours)
    assert check["checked"] and not check["matches"]
    assert check["differs"]["torque_frac"] == {"node": 18, "tester": 20}
    assert check["differs"]["config_digest"] == {"node": theirs.config_digest,
                                                 "tester": ours.config_digest}
    assert check_node_configuration({**status, "torque_frac": 20,
                                     "config_digest": ours.config_digest}, ours)["matches"]
    assert not check_node_configuration({"n": 2}, ours)["checked"]


CAMPAIGN = textwrap.dedent("""\
    name = "pil-faults"
    seed = 15
    samples = 1
    kinds = ["faults"]
    plugins = ["hil.bus_campaign"]
    arm = "paper-two-link"

    [options]
    adaptation = "paper"                # the golden plan is the paper law's

    [faults]
    duration = 1.0
    plan = "{plan}"
    recover_after = 20

    [[faults.fault]]
    name = "drop-burst"
    kind = "drop"
    at = [60, 61, 62]
    frames = ["SENSOR_Q0"]

    [[faults.fault]]
    kind = "restart"
    at = [80]
    signal = "kill"

    [[faults.fault]]
    kind = "flood"
    rate = 0.1
    burst = 50
    in_block = 5
    """)


@pytest.mark.runs_readme_command("campaign --config --target --out")
def test_fault_campaign_on_the_emulated_board_is_as_expected(tmp_path):
    config = tmp_path / "pil-faults.toml"
    config.write_text(CAMPAIGN.format(plan=GOLDEN_PLAN))
    out = tmp_path / "campaign"
    done = subprocess.run([FLEXARM, "campaign", "--config", str(config),
                           "--target", "cortex-m4", "--no-plots", "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(records) == 3
    for record in records:
        assert record["target"] == "cortex-m4", record["id"]
        assert record["matches"] is True and record["failures"] == [], record["id"]
        assert record["frames_lost"] == 0 and record["crashes"] == 0, record["id"]
    outcome = {r["fault"]["name"]: r["outcome"] for r in records}
    assert outcome == {"drop-burst": "recover", "restart": "recover", "flood": "ride-through"}
    assert json.loads((out / "summary.json").read_text())["passed"] is True


def test_campaign_target_needs_a_bus_kind(tmp_path):
    done = subprocess.run([FLEXARM, "campaign", "--config",
                           str(REPO / "campaigns" / "robustness-small.toml"), "--target",
                           "cortex-m4", "--dry-run", "--out", str(tmp_path / "c")], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0 and "--target" in done.stderr


def test_campaign_target_key_is_checked_and_set_by_the_option(tmp_path):
    from hil import campaign as campaigns
    from hil.bus_campaign import set_target

    config = tmp_path / "c.toml"
    text = CAMPAIGN.format(plan=GOLDEN_PLAN)
    config.write_text(text.replace("recover_after = 20", 'recover_after = 20\ntarget = "m0"'))
    with pytest.raises(campaigns.CampaignError, match=r"faults\.target: 'm0'"):
        campaigns.load_campaign(config)
    config.write_text(text)
    campaign = campaigns.load_campaign(config)
    assert "target" not in campaign.kind_config["faults"]  # host: the case keys stay
    keys = [case.id for case in campaign.cases()]
    set_target(campaign, "cortex-m4")
    assert campaign.kind_config["faults"]["target"] == "cortex-m4"
    assert [case.id for case in campaign.cases()] != keys  # its results are other cases
    set_target(campaign, "host")
    assert [case.id for case in campaign.cases()] == keys
