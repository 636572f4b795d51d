"""The demo report (``hil/report.py``) from a small synthetic demo folder.

The folder holds every file the report reads, with made-up but well-formed contents (short
runs, 241 samples), so the report is built in a few seconds without running the demo. The HTML
must be self-contained (no fetch, every image a PNG data URI), hold every section and the
figures of the input files, and render in a real browser: a headless Chromium screenshot,
taken from file:// with the network features off, must show the plots.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import needed_tools
import numpy as np
import pytest
from matplotlib.image import imread

from hil.report import SECTIONS, ReportError, demo_verdict, load_results, write_report
from reference.metrics import PAPER_TRACKING, paper_metrics

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").is_file()
                                        else None)
SCREEN = (1200, 3000)
RADIUS = 0.2
#: matplotlib's C0 blue and C3 red: only the embedded plots draw them (the page's own text and
#: tables alone already give thousands of anti-aliased colours, so the count is not enough)
PLOT_COLOURS = {"C0": np.array([31, 119, 180]) / 255.0, "C3": np.array([214, 39, 40]) / 255.0}

HIL_SUMMARY = {
    "mode": "realtime", "steps": 240, "frames_sent": 1680, "frames_received": 480,
    "rejected": {"bad_crc": 2, "bad_dlc": 1, "unknown_id": 0},
    "bus_load": {"worst": 0.216, "average": 0.213},
    "latency": {"min": 0.081, "median": 0.143, "p99": 0.412, "max": 0.977, "unit": "ms"},
    "deadline_misses": 1, "torque_identical_to_fixed_point": True, "steps_per_second": 1234.5,
}
PLAN = [
    {"name": "endpoint", "peak": 0.7019, "headroom": 2.0, "int_bits": 1, "frac_bits": 30,
     "bits": 32, "source": "measured", "resolution": 2.0**-30, "format": "Q1.30"},
    {"name": "theta_e", "peak": 1.158, "headroom": 2.0, "int_bits": 2, "frac_bits": 29,
     "bits": 32, "source": "measured", "resolution": 2.0**-29, "format": "Q2.29"},
    {"name": "torque", "peak": 148.5, "headroom": 2.0, "int_bits": 9, "frac_bits": 22,
     "bits": 32, "source": "measured", "resolution": 2.0**-22, "format": "Q9.22"},
    {"name": "const.bracket", "peak": 80000.0, "headroom": 1.0, "int_bits": 17, "frac_bits": 14,
     "bits": 32, "source": "constant", "resolution": 2.0**-14, "format": "Q17.14"},
]
VERIFY = {"targets": [
    {"target": "host", "ok": True, "compared": 1201, "steps": 1201, "saturations": 0,
     "line": "host: bit-exact 1201/1201 steps, 0 saturations"},
    {"target": "i386", "ok": False, "compared": 1201, "steps": 1201, "saturations": 0,
     "line": "i386: MISMATCH at step 17, torque[1]"},
    {"target": "cortex-m4", "ok": None, "skipped": "arm-none-eabi-gcc is not installed"},
]}
BENCH = {"sizes": [
    {"n": 2, "m": 1, "steps": 1201, "operations": {"total": [161, 213]},
     "instructions": {"host": [3415.2, None], "i386": [6915.0, None],
                      "cortex-m4": [5123.4, 5300]}},
    {"n": 3, "m": 3, "steps": 400, "operations": {"total": [726.0, 910.0]},
     "instructions": {"host": {"average": 14852.0, "maximum": None}}},
]}
SATURATION = {"total": 3, "sites": {"torque.word": 3, "theta_e.acc": 0}}


def synthetic_run(t: np.ndarray, error_mm: float, seed: int, theta: bool = False) -> dict:
    """A run-file dict: the circle as p_d, p off it by about ``error_mm``, smooth signals."""
    angle = 2 * np.pi * np.clip(t / 4.0, 0.0, 1.0)
    pd = np.column_stack([0.5 + RADIUS * np.cos(angle), RADIUS * np.sin(angle)])
    phase = np.random.default_rng(seed).uniform(0, np.pi, 6)
    error = 1e-3 * error_mm * np.column_stack([np.sin(3 * t + phase[0]),
                                               np.cos(2 * t + phase[1])])
    run = {"t": t, "p": pd - error, "pd": pd,
           "eps": -0.1 + 0.01 * np.sin(5 * t + phase[2]) * np.exp(-0.3 * t),
           "q": np.column_stack([np.sin(t), np.cos(t)]),
           "tau": np.column_stack([60 + 20 * np.sin(2 * t + phase[3]), 15 * np.cos(t)])}
    if theta:
        i, j = np.meshgrid(np.arange(3), np.arange(4), indexing="ij")
        run["theta"] = 0.1 * (i - j)[None] + 0.01 * np.sin(t[:, None, None] + i + 2 * j)
    return run


def make_demo_folder(folder: Path, *, full: bool = True) -> dict[str, dict]:
    """A demo folder; ``full``: every optional file too (fixed, HIL, verify, bench, ...)."""
    t = np.linspace(0.0, 6.0, 241)
    runs = {"collocated": synthetic_run(t, 30.0, 1), "collocated-static": synthetic_run(t, 4.0, 2),
            "composite": synthetic_run(t, 3.0, 3), "adaptive": synthetic_run(t, 2.5, 4, True)}
    runs["composite"] = {k: v[:131] for k, v in runs["composite"].items()}   # diverged at 3.25 s
    (folder / "float").mkdir(parents=True)
    cases = {}
    for case, run in runs.items():
        np.savez(folder / "float" / f"{case}.npz", **run)
        cases[case] = {"status": "ok", "samples": len(run["t"])}
    cases["composite"].update(status="diverged", diverged_at=3.25)
    (folder / "float" / "summary.json").write_text(json.dumps({"arm": "paper-two-link",
                                                               "cases": cases}))
    if not full:
        return runs
    fixed = {k: np.array(v, copy=True) for k, v in runs["adaptive"].items()}
    fixed["p"] = fixed["p"] + 1e-7 * np.sin(7 * t)[:, None]
    fixed["theta"] = fixed["theta"] + 2e-6
    runs["fixed"] = fixed
    (folder / "fixed").mkdir()
    np.savez(folder / "fixed" / "adaptive.npz", **fixed)
    (folder / "fixed" / "saturation.json").write_text(json.dumps(SATURATION))
    hil = {k: v for k, v in fixed.items() if k != "theta"}
    hil["p"] = hil["p"] + 3e-6
    runs["hil"] = hil
    (folder / "hil").mkdir()
    np.savez(folder / "hil" / "hil.npz", **hil)
    (folder / "hil" / "summary.json").write_text(json.dumps(HIL_SUMMARY))
    (folder / "plan.json").write_text(json.dumps({"version": 1, "bits": 32, "signals": PLAN}))
    (folder / "verify.json").write_text(json.dumps(VERIFY))
    (folder / "bench.json").write_text(json.dumps(BENCH))
    return runs


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    runs = make_demo_folder(folder)
    html_path, md_path = write_report(folder)
    return folder, runs, html_path.read_text(), md_path.read_text()


def metric_texts(run: dict) -> list[str]:
    m = paper_metrics(run["t"], run["p"], run["pd"], run["eps"], RADIUS)
    return [f"{m['max_ex_percent']:.2f}", f"{m['max_ey_percent']:.2f}",
            f"{m['oscillation_4_6_mrad']:.3f}", f"{m['oscillation_5_6_mrad']:.3f}"]


def test_html_is_self_contained_and_every_image_is_a_png(report):
    folder, _, page, md = report
    assert (folder / "report.html").is_file() and (folder / "report.md").is_file()
    assert not re.search(r"<(script|link|iframe|object|embed)\b", page, re.I)
    assert not re.search(r"url\(\s*['\"]?(?!data:)", page)             # no CSS fetches
    for attribute, value in re.findall(r"\b(src|href)\s*=\s*[\"']([^\"']*)", page, re.I):
        assert not value.lower().startswith(("http:", "https:", "//", "file:")), value
        assert value.startswith("data:image/png;base64," if attribute == "src" else "#"), value
    images = re.findall(r"<img\b[^>]*\bsrc=\"data:image/png;base64,([^\"]+)\"", page)
    written = sorted((folder / "report").glob("*.png"))
    assert len(images) == len(written) == 6 == page.count("<img")
    for encoded in images:
        assert base64.b64decode(encoded, validate=True).startswith(b"\x89PNG\r\n\x1a\n")
    referenced = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(referenced) == sorted(f"report/{p.name}" for p in written)


def test_every_section_and_the_input_figures_appear(report):
    _, runs, page, md = report
    for section in SECTIONS:
        anchor = re.sub(r"[^\w\- ]", "", section.lower()).replace(" ", "-")
        assert f'<h2 id="{anchor}">{section}</h2>' in page
        assert f"## {section}\n" in md
        assert f"(#{anchor})" in md
    expected = [*metric_texts(runs["adaptive"]), *metric_texts(runs["fixed"]),
                *metric_texts(runs["hil"]), *metric_texts(runs["collocated"]),
                "diverged at 3.250 s", "15 / 29", "0 (bit-identical)",
                # plan
                "Q1.30", "Q2.29", "Q17.14", "1.158", "148.5", "8e+04", "theta_e",
                # saturations
                "`torque.word`: 3",
                # bit-exactness
                "host: bit-exact 1201/1201 steps, 0 saturations", "MISMATCH",
                "i386: MISMATCH at step 17, torque[1]",
                "skipped: arm-none-eabi-gcc is not installed",
                # bus and HIL
                "21.6 %", "21.3 %", "1,680", "480", "bad_crc: 2", "bad_dlc: 1",
                "0.081 / 0.143 / 0.412 / 0.977 ms", "1234.5", "realtime",
                # instructions beside Tables 1 and 2
                "3,415", "6,915", "5,123 (max 5,300)", "14,852", "161 / 213", "726 / 910",
                "224 / 251", "0.63", "8.09", "18,900"]
    for text in expected:
        assert text in md, text
        assert text.replace("`torque.word`", "<code>torque.word</code>") in page, text
    row_53 = next(line for line in md.splitlines() if line.startswith("| (5, 3)"))
    assert "not measured" in row_53


def test_a_folder_with_only_the_float_runs_says_what_is_missing(tmp_path):
    make_demo_folder(tmp_path, full=False)
    results = load_results(tmp_path)
    assert results.fixed is None and results.hil is None and results.radius == RADIUS
    _, md_path = write_report(tmp_path)
    md = md_path.read_text()
    hil_column = [line.rsplit("|", 2)[1].strip() for line in md.splitlines()
                  if line.startswith("| max |e_x|") or line.startswith("| max \\|e_x\\|")]
    assert hil_column == ["not run"]
    assert "Bit-exactness: not recorded" in md
    assert "Instructions per step: not measured" in md
    assert "Scaling plan: not recorded" in md
    assert "HIL: not run; latency not measured." in md
    assert len(list((tmp_path / "report").glob("*.png"))) == 4     # no fixed-float, no HIL


def test_an_unreadable_file_is_an_error_naming_it(tmp_path):
    make_demo_folder(tmp_path, full=False)
    (tmp_path / "verify.json").write_text("{not json")
    with pytest.raises(ReportError, match="verify.json"):
        load_results(tmp_path)


def test_the_report_renders_in_headless_chromium(report, tmp_path):
    if CHROMIUM is None:
        needed_tools.missing("chromium")
    folder = report[0]
    shot = tmp_path / "screenshot.png"
    command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--disable-extensions", "--disable-dev-shm-usage",
               "--host-resolver-rules=MAP * ~NOTFOUND", "--hide-scrollbars",
               "--force-device-scale-factor=1", f"--user-data-dir={tmp_path / 'profile'}",
               f"--screenshot={shot}", f"--window-size={SCREEN[0]},{SCREEN[1]}",
               (folder / "report.html").resolve().as_uri()]
    env = {**os.environ, "HOME": str(tmp_path)}
    completed = subprocess.run(command, capture_output=True, text=True, timeout=90, env=env,
                               check=False)
    assert completed.returncode == 0 and shot.is_file(), completed.stderr[-2000:]
    pixels = imread(shot)[..., :3]
    assert pixels.shape[:2] == (SCREEN[1], SCREEN[0])
    not_white = np.any(pixels < 0.96, axis=-1).mean()
    rgb = np.round(255 * pixels).astype(np.uint32)
    colours = len(np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]))
    assert not_white > 0.05, not_white
    assert colours > 500, colours
    for name, colour in PLOT_COLOURS.items():  # the embedded matplotlib figures were drawn
        drawn = int(np.sum(np.all(np.abs(pixels - colour) < 0.06, axis=-1)))
        assert drawn > 500, f"{name}: {drawn} pixels"


def test_a_fault_campaign_is_shown_with_the_outcome_per_fault_and_its_checks(tmp_path):
    """A campaign summary made by ``hil.campaign.summarize`` from records shaped as the bus
    kinds write them: a table per kind, the outcome per fault beside the expected one, the
    must-be checks coloured (one fails here: frames lost), each fault's written-down
    behaviour below."""
    import hil.bus_campaign  # noqa: F401 - registers the hil and faults kinds
    from hil import campaign as campaigns
    from hil.faults import behaviour, parse_fault

    faults = [{"name": "drop-burst", "kind": "drop", "at": [100, 101, 102]},
              {"kind": "flood", "rate": 0.1}]
    campaign = campaigns.parse_campaign({
        "name": "faults-x", "seed": 1, "samples": 2, "kinds": ["hil", "faults"],
        "plugins": ["hil.bus_campaign"], "faults": {"fault": faults}}, "faults-x.toml")
    tables = {t.get("name", t["kind"]): t for t in faults}
    records = {}
    for case in campaign.cases():
        record = {**case.describe(), "status": "ok", "frames_lost": 0, "crashes": 0,
                  "matches": True}
        if case.kind == "hil":
            record["torque_identical_to_fixed_point"] = True
        else:
            spec = parse_fault(tables[case.variant["fault"]])
            rule = behaviour(spec)
            flood = spec.kind == "flood"
            record.update(
                injected=40 if flood else 3,
                outcome_counts={"ride-through" if flood else "recover": 1},
                allowed_outcomes=list(rule.outcomes), expected_behaviour=rule.expected,
                fault={**spec.as_json(), "description": spec.describe()},
                firmware_rejected={"UNKNOWN_ID": 400} if flood else {"ALIVE_SKIPPED": 1},
                unanswered=0 if flood else 4, safe_entries=0 if flood else 1,
                recoveries=0 if flood else 1, frames_lost=2 * (flood and case.sample == 1),
                recovery_error_mm=None if flood else 3.5 + 9 * case.sample)
        records[case.id] = record
    summary = {**campaigns.summarize(campaign, records), "bus": "uml"}
    make_demo_folder(tmp_path, full=False)
    where = tmp_path / "campaigns" / "faults-x"
    where.mkdir(parents=True)
    (where / "summary.json").write_text(json.dumps(summary))
    html_path, md_path = write_report(tmp_path)
    md, page = md_path.read_text(), html_path.read_text()
    assert "### Campaign faults-x" in md and "bus: uml" in md
    assert "FAILED: 1 check(s) do not hold" in md
    rows: dict[str, str] = {}  # the summary row of each group (the behaviour table follows)
    for line in md.splitlines():
        if line.startswith("| `"):
            rows.setdefault(line.split(" | ")[0].strip("| `"), line)
    # the worst end-point error after a resume (the group's worst: 12.5 mm > 10 mm, amber)
    assert ("| recover: 2 | hold/recover | yes | 0 | 0 | 8 | 2 | 2 | 12.5 | ALIVE_SKIPPED: 2 "
            "| end-point error after a resume 12.5 mm > 10 mm |") in rows["faults/drop-burst"]
    assert "| 80 | ride-through: 2 | ride-through | yes | 2 | 0 |" in rows["faults/flood"]
    assert '<td class="bad">2</td>' in page and '<td class="ok">0</td>' in page
    assert rows["hil"].count("|") == 12  # run, 4 base columns, differ, 3 checks, steps/s,
    assert rows["hil"].endswith("| ok |")  # and the health of its runs
    assert "drop, at steps 100, 101, 102, from step 10" in md
    assert behaviour(parse_fault(faults[1])).expected in md


def test_statuses_are_health_not_completion():
    """A finished run is not a healthy one: a case beyond the paper's figure by more than its
    tolerance is amber, a diverged case red; a fault group whose arm diverged is red, one whose
    end-point error left the bound or whose loop saturated amber (the figures are the issue's
    measured ones: collocated e_y 40 % against the paper's 29 %, drop-burst 474 mm)."""
    from hil.report import case_health, group_health

    assert case_health("collocated", {}, {"max_ex_percent": 15.7, "max_ey_percent": 40.0}).tone \
        == "warn"
    assert case_health("collocated", {}, {"max_ex_percent": 15.6, "max_ey_percent": 28.3}).tone \
        == "ok"
    diverged = case_health("adaptive", {"status": "diverged", "diverged_at": 0.585}, {})
    assert diverged.tone == "bad" and "0.585" in diverged.text
    ok = {"columns": {"cases": 1, "diverged": 0, "saturations": 0},
          "metrics": {"max_endpoint_error_mm": {"max": 3.0}}}
    assert group_health(ok, 0.2).tone == "ok"
    fell = {"columns": {"cases": 1, "diverged": 1}}
    assert group_health(fell, 0.2).tone == "bad" and "left its bounds" in \
        group_health(fell, 0.2).text
    lost = {"columns": {"cases": 1, "diverged": 0, "saturations": 1010},
            "metrics": {"max_endpoint_error_mm": {"max": 474.4}}}
    assert group_health(lost, 0.2).tone == "warn"
    assert group_health(lost, 0.2).text == "end-point error 474 mm > 20 mm; 1,010 saturations"


def test_the_bus_load_is_measured_from_the_frames_with_their_real_stuffing(tmp_path):
    """Hand-worked frame: identifier 0, no data. SOF, 11 identifier bits, RTR, IDE, r0 and the
    4 DLC bits are 19 zeros, and the CRC-15 of zeros is 0: 34 zeros, stuffed after every fifth
    (6 stuff bits), then 13 unstuffed bits (CRC delimiter, ACK, EOF, interframe): 53 bits.
    The CRC is CRC-15/CAN (check value 0x059E on "123456789", the CRC catalogue's)."""
    from codegen.protocol import _can_crc15, frame_bits_exact
    from hil.bus_load import measure_log

    message = [int(b) for byte in b"123456789" for b in f"{byte:08b}"]
    assert _can_crc15(message) == 0x059E
    assert frame_bits_exact(0, b"") == 53
    log = tmp_path / "frames.log"
    # two periods: step 0 with two zero-ID frames' worth, step 1 with one
    lines = ["(0.000000) vcan0 000#", "(0.000100) vcan0 001#0000000000000000",
             "(0.000200) vcan0 001#0000010000000000"]
    log.write_text("\n".join(lines) + "\n")
    measured = measure_log(log)
    step0 = frame_bits_exact(1, bytes(8))          # the empty frame has no step: not grouped
    step1 = frame_bits_exact(1, bytes([0, 0, 1, 0, 0, 0, 0, 0]))
    assert measured.frames == 3 and measured.periods == 2
    assert measured.max == pytest.approx(max(step0, step1) / 5000)
    assert measured.mean == pytest.approx((step0 + step1) / 2 / 5000)
    assert measured.exchanges == 0


def test_the_start_up_exchange_is_measured_apart_from_the_control_periods(tmp_path):
    """HELLO (0x128), its answer (STATUS pages IDENTITY 7 and CONSTANTS 10, two DUMP frames
    whose bytes 2-3 are word indices 0 and 1), then step 0 and step 1 with a periodic STATUS
    page 7: the exchange is one burst of its own five frames; the control periods hold only
    the step frames (the periodic page 7 included), so a DUMP of word 1 is not step 1's."""
    from codegen.protocol import frame_bits_exact
    from hil.bus_load import measure_log

    frames = [(0x128, bytes(8)), (0x130, bytes([0, 0x70, 0, 0, 1, 2, 3, 4])),
              (0x130, bytes([0, 0xA1, 0, 0, 5, 6, 7, 8])),
              (0x131, bytes([0, 0x02, 0, 0, 9, 9, 9, 9])),
              (0x131, bytes([0, 0x03, 1, 0, 7, 7, 7, 7])),
              (0x110, bytes([0, 0x00, 0, 0, 1, 0, 0, 0])),
              (0x100, bytes([0, 0x00, 0, 0, 2, 0, 0, 0])),
              (0x110, bytes([0, 0x01, 1, 0, 1, 0, 0, 0])),
              (0x130, bytes([0, 0x71, 1, 0, 0, 0, 0, 0]))]
    log = tmp_path / "frames.log"
    log.write_text("".join(f"({k / 1e4:.6f}) vcan0 {cid:03X}#{data.hex().upper()}\n"
                           for k, (cid, data) in enumerate(frames)))
    measured = measure_log(log)
    bits = [frame_bits_exact(cid, data) for cid, data in frames]
    assert measured.exchanges == 1 and measured.exchange_max_frames == 5
    assert measured.exchange_max_bits == sum(bits[:5])
    assert measured.periods == 2
    assert measured.max == pytest.approx(max(bits[5] + bits[6], bits[7] + bits[8]) / 5000)


def test_the_report_names_the_law_and_shows_the_paper_s_law_beside_the_shipped_one(tmp_path):
    """A demo folder of the shipped law (plan ``adaptation: physical``; its estimate a vector
    per step, ``theta_applied`` in float) with the paper's law's float run beside it
    (``adaptive-paper``, as ``flexarm simulate --case all`` writes it): the report says which
    law ran, shows the paper's law in its own column and row against the paper's adaptive
    figure, and plots the shipped law's estimate."""
    make_demo_folder(tmp_path)
    t = np.linspace(0.0, 6.0, 241)
    shipped = synthetic_run(t, 1.0, 7)
    shipped["theta"] = shipped["theta_applied"] = 0.1 * np.sin(t[:, None] + np.arange(6))
    np.savez(tmp_path / "float" / "adaptive.npz", **shipped)
    paper_law = synthetic_run(t, 44.0, 8, True)                   # 22 % of the radius
    np.savez(tmp_path / "float" / "adaptive-paper.npz", **paper_law)
    summary = json.loads((tmp_path / "float" / "summary.json").read_text())
    summary["cases"]["adaptive"]["adaptation"] = "physical"
    summary["cases"]["adaptive-paper"] = {"status": "ok", "samples": 241,
                                          "adaptation": "paper"}
    (tmp_path / "float" / "summary.json").write_text(json.dumps(summary))
    fixed = {k: np.array(v, copy=True) for k, v in shipped.items() if k != "theta_applied"}
    np.savez(tmp_path / "fixed" / "adaptive.npz", **fixed)
    (tmp_path / "plan.json").write_text(json.dumps({"version": 1, "bits": 32,
                                                    "adaptation": "physical",
                                                    "signals": PLAN}))
    html_path, md_path = write_report(tmp_path)
    md = md_path.read_text()
    assert "adaptive law: the shipped law (physical)" in md
    assert ("| figure | paper | float (shipped law (physical)) | fixed point | HIL | float, "
            "paper's law (4.1)-(4.8) |") in md
    paper_row = next(line for line in md.splitlines()
                     if line.startswith("| adaptive (paper's law (RLSE, (4.1)-(4.8))) |"))
    shipped_row = next(line for line in md.splitlines()
                       if line.startswith("| adaptive (shipped law (physical)) |"))
    paper = PAPER_TRACKING["adaptive"]
    assert paper_row.endswith(f"| {paper[0]:g} / {paper[1]:g} |")
    assert "beyond the paper" in paper_row and "| ok |" in shipped_row
    verdict = demo_verdict(load_results(tmp_path))
    assert any("paper's law" in what for what, _, _ in verdict.amber)
    assert "## Plots" in md and "report/rlse.png" in md and "theta_applied" in md
