"""Observing and checking a run: ``classify`` (the outcome from the plant's side),
``firmware_runs``, and ``check``, which compares an observed run with the written-down
behaviour and the model's prediction and returns a ``Verdict``."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.protocol import (
    ID_HELLO,
    AliveTracker,
    Assembler,
    Protocol,
    Reject,
)

from ..firmware import DEFAULT_RECOVER_AFTER
from ..logs import read_frames
from .behaviour import Behaviour, behaviour
from .injector import Injector
from .model import FaultModel
from .spec import RECOVER_LINE, SAFE_LINE, FaultSpec


def classify(answered: Sequence[bool], safe_entries: int, recoveries: int, restarts: int,
             answered_after_restart: bool) -> str:
    """The outcome of a run (see the module docstring): each safe-state entry is left by at
    most one recovery, so as many recoveries as entries means the last one was left."""
    if restarts:
        return "recover" if answered_after_restart else "down"
    if answered and not answered[-1]:
        return "silent"
    if safe_entries:
        return "recover" if recoveries >= safe_entries else "safe-state"
    return "ride-through" if all(answered) else "hold"


def firmware_runs(result) -> list[dict]:
    """Every firmware process of a session (``hil.session.SessionResult``), oldest first,
    with the safe-state entries and recoveries its stderr reported."""
    final = {k: v for k, v in result.firmware.items() if k != "previous"}
    runs = [*result.firmware.get("previous", []), final]
    for run in runs:
        path = Path(result.out_dir) / run.get("stderr", "")
        text = path.read_text(errors="replace") if path.is_file() else ""
        run["stderr_safe_entries"] = text.count(SAFE_LINE)
        run["stderr_recoveries"] = text.count(RECOVER_LINE)
    if final.get("returncode") is None and not final.get("ready"):
        runs.pop()  # halted at the end: no process was running
    return runs


@dataclass
class Verdict:
    """What :func:`check` found: the outcome, the two must-be-zero figures, the failures."""

    outcome: str
    predicted: str
    allowed: tuple[str, ...]
    expected: str
    injected: int
    frames_lost: int
    lost_detail: dict
    crashes: int
    failures: list[str]
    checks: int
    complete: bool

    @property
    def matches(self) -> bool:
        return not self.failures

    def as_json(self) -> dict:
        return {"outcome": self.outcome, "predicted_outcome": self.predicted,
                "allowed_outcomes": list(self.allowed), "expected_behaviour": self.expected,
                "injected": self.injected,
                "frames_lost": self.frames_lost, "frames_lost_detail": self.lost_detail,
                "crashes": self.crashes, "matches": self.matches,
                "failures": self.failures[:20], "checks": self.checks,
                "complete": self.complete}


class _Checks:
    def __init__(self):
        self.failures: list[str] = []
        self.count = 0

    def expect(self, ok: bool, failure: str) -> bool:
        self.count += 1
        if not ok:
            self.failures.append(failure)
        return ok


def check(spec: FaultSpec | None, injector: Injector, model: FaultModel, result,
          reference_words: np.ndarray | None = None,
          recover_after: int = DEFAULT_RECOVER_AFTER) -> Verdict:
    """Compares a finished session (``hil.session.SessionResult``, its frame logs and the
    firmware's output files) with the written-down :func:`behaviour` of ``spec`` and with
    ``model``'s prediction; ``reference_words``: the torque words of the in-process
    fixed-point loop on the same plant."""
    rule = behaviour(spec, recover_after)
    c = _Checks()
    protocol = model.protocol
    steps = result.steps_done
    complete = result.error is None and steps == result.steps_planned
    c.expect(result.error is None or result.error_kind == "diverged",
             f"the run stopped at step {steps}: {result.error_kind}: {result.error}")

    # crashes: every firmware process ended as it was told to; the tester raised nothing
    runs = firmware_runs(result)
    crashes = int(result.error_kind == "error")
    for index, run in enumerate(runs):
        told = run.get("halted", "term")
        wanted = -9 if told == "kill" else 0
        clean = run.get("returncode") == wanted and not run.get("killed") and (
            told == "kill" or bool(run.get("stopped")))
        crashes += not clean
        c.expect(clean, f"firmware process {index} ended with status {run.get('returncode')} "
                        f"(killed after the stop timeout: {run.get('killed')}, STOPPED line: "
                        f"{bool(run.get('stopped'))}); expected {wanted} "
                        f"({'the injected SIGKILL' if told == 'kill' else 'SIGTERM'})")

    # frames lost: what each side sent against what the logs hold
    logged = {path.suffix: read_frames(path) for path in result.logs}
    text = logged.get(".log", [])
    hellos = sum(not m.is_rx and m.arbitration_id == ID_HELLO for m in text)
    sent_logged = sum(not m.is_rx for m in text) - hellos  # the start-up exchanges apart
    kinds = Counter(("firmware" if m.arbitration_id in _firmware_ids(protocol) else "other")
                    for m in text if m.is_rx)
    predicted_fw = sum(a.frames for a in model.answers) + sum(  # IDENTITY, CONSTANTS, DUMP
        2 + len(h["words"]) for h in result.hellos)  # (the words: checked by the session)
    send_errors = sum(int(run.get("stopped", {}).get("send_errors", 0)) for run in runs)
    lost = {"plant": abs(injector.returned - sent_logged)
            + abs(injector.returned - sum(v for k, v in result.frames_sent.items()
                                          if k != "hello")),
            "firmware": abs(predicted_fw - kinds["firmware"]) + send_errors,
            "third_node": abs(injector.counts["flood_in_block"] - kinds["other"]),
            "binary_log": sum(abs(len(frames) - len(text)) for frames in logged.values())}
    frames_lost = sum(lost.values())
    c.expect(frames_lost == 0,
             f"frames lost: {lost} (plant sent {injector.returned}, logged "
             f"{sent_logged}; firmware predicted {predicted_fw}, logged {kinds['firmware']}; "
             f"third node {injector.counts['flood_in_block']} in the block, logged "
             f"{kinds['other']})")

    # the torque sets in the log, replayed through the plant's receiver, against the model
    replay = Assembler(protocol, protocol.torque_frames)
    got = []
    for m in text:
        if not m.is_rx and m.arbitration_id == ID_HELLO:
            replay.alive = AliveTracker()  # as the plant's receiver starts afresh
        if m.is_rx and protocol.by_id(m.arbitration_id) in protocol.torque_frames:
            done = replay.feed(m.arbitration_id, bytes(m.data))
            if done is not None:
                got.append((done.step, done.values))
    want = [(a.expected.step, a.expected.torque) for a in model.answers if a.torque_accepted]
    if model.program is None:
        got, want = [s for s, _ in got], [s for s, _ in want]
    c.expect(got == want, "torque sets in the log differ from the model's: "
                          + _first_difference(got, want, "set"))

    # every status frame the plant accepted, field for field
    status = result.status_history
    unknown = () if model.program is not None else ("saturations", "rlse_resets")
    pages = [(a.expected.step, page, fields) for a in model.answers
             for (page, fields), ok in zip(a.expected.status, a.status_accepted, strict=True)
             if ok]
    c.expect(len(status) == len(pages), f"{len(status)} status frames received, the model "
                                        f"predicts {len(pages)}")
    for entry, (step, page, fields) in zip(status, pages, strict=False):
        differ = sorted(k for k in entry if k in fields and k not in unknown
                        and fields[k] is not None and entry[k] != fields[k])
        if not c.expect((entry["step"], entry["page"]) == (step & 0xFFFF, page) and not differ,
                        f"status frame at plant step {entry['plant_step']} (step "
                        f"{entry['step']}, page {entry['page']}) differs from the model's "
                        f"(step {step}, page {page}): "
                        + ", ".join(f"{k} {entry[k]} != {fields[k]}" for k in differ)):
            break

    # which steps the plant waited for and got; what the plant's receivers rejected
    answered = [bool(v) for v in result.answered[:steps]]
    predicted_answered = [i in model.awaited for i in range(steps)]
    c.expect(answered == predicted_answered,
             "steps answered differ from the model's: "
             + _first_difference(answered, predicted_answered, "step"))
    plant_want = Counter(model.plant_rejected)
    plant_want["UNKNOWN_ID"] += injector.counts["flood_in_block"]
    plant_got = Counter({k: v for k, v in result.plant_rejected.items() if v})
    c.expect(plant_got == +plant_want, f"plant rejections {dict(plant_got)}, the model "
                                       f"predicts {dict(+plant_want)}")

    # each firmware process: steps, safe-state entries and recoveries
    model_runs = model.run_records()
    c.expect(len(runs) == len(model_runs),
             f"{len(runs)} firmware processes, the model has {len(model_runs)}")
    for index, (run, want_run) in enumerate(zip(runs, model_runs, strict=False)):
        stopped = run.get("stopped") or {}
        seen = {"steps": int(stopped["steps"]) if "steps" in stopped else None,
                "safe_entries": run["stderr_safe_entries"],
                "recoveries": run["stderr_recoveries"]}
        if stopped:
            c.expect(int(stopped["safe_entries"]) == seen["safe_entries"] and
                     int(stopped["recoveries"]) == seen["recoveries"],
                     f"firmware process {index}: STOPPED {stopped} disagrees with its stderr")
        else:
            seen["steps"] = want_run["steps"]  # killed: no STOPPED line (the log has them)
        c.expect(seen == want_run, f"firmware process {index}: {seen}, the model predicts "
                                   f"{want_run}")

    # the outcome, observed and predicted, against the written-down one
    restarts = len(runs) - 1 if runs else 0
    last_start = model.started_at[-1]
    outcome = classify(answered, sum(r["stderr_safe_entries"] for r in runs),
                       sum(r["stderr_recoveries"] for r in runs), restarts,
                       any(answered[last_start:]))
    predicted = classify(predicted_answered, sum(r["safe_entries"] for r in model_runs),
                         sum(r["recoveries"] for r in model_runs), model.run,
                         any(predicted_answered[last_start:]))
    injected = injector.injected
    allowed = rule.outcomes if injected else ("ride-through",)
    c.expect(outcome == predicted, f"outcome {outcome}, the model predicts {predicted}")
    if complete:
        c.expect(outcome in allowed, f"outcome {outcome}, expected "
                                     f"{' or '.join(allowed)}: {rule.expected}")
    if spec is not None:
        c.expect(injected > 0, f"{spec.name}: no fault was injected in steps "
                               f"{injector.window[0]}-{injector.window[1] - 1}")

    # the firmware's rejection counters (its last status pages): which moved, how many
    counters = {r.name: result.status.get(f"rej_{r.name.lower()}", 0) for r in Reject}
    moved = sorted(k for k, v in counters.items() if v and k not in rule.may_reject)
    if injector.counts["undetected"] == 0:
        c.expect(not moved, f"rejection counters that must not move did: "
                            f"{ {k: counters[k] for k in moved} } (allowed: "
                            f"{', '.join(sorted(rule.may_reject)) or 'none'})")
    for name, (page_step, counted, count) in _exact_counts(rule, injector, status).items():
        c.expect(counted == count, f"{name}: the firmware counted {counted} by step "
                                   f"{page_step}, the injections before it make {count}")

    # torques against the in-process fixed-point loop on the same plant
    if reference_words is not None:
        words = np.asarray(result.torque_words[:steps], dtype=np.int64)
        ref = np.asarray(reference_words, dtype=np.int64)
        upto = steps if rule.bit_identical or injector.first_step is None \
            else min(injector.first_step, steps)
        upto = min(upto, len(ref))  # the fixed-point loop stops where its arm diverges
        same = np.array_equal(words[:upto], ref[:upto])
        c.expect(same, f"torques differ from the fixed-point loop before step {upto}: "
                       + _first_difference(words[:upto].tolist(), ref[:upto].tolist(), "step"))
    return Verdict(outcome, predicted, allowed, rule.expected, injected, frames_lost, lost,
                   crashes, c.failures, c.count, complete)


def _exact_counts(rule: Behaviour, injector: Injector, status: list[dict]) -> dict:
    """name -> (step, counted, injected): each counter the rule fixes, from the last status
    page that carries it at a step without injections (everything sent at earlier steps has
    been received by then), against the injections of the steps before it."""
    fixed = rule.exact(Counter())
    hit = {i.step for i in injector.injections}
    out = {}
    for name in fixed:
        key = f"rej_{name.lower()}"
        entry = next((e for e in reversed(status) if key in e and e["plant_step"] not in hit
                      and e["step"] == e["plant_step"] & 0xFFFF), None)
        if entry is None:
            continue
        earlier = [i for i in injector.injections if i.step < entry["step"]]
        before = Counter(i.what for i in earlier)
        before["flood_in_block"] = sum(i.frames_in_block for i in earlier)
        out[name] = (entry["step"], entry[key], rule.exact(before)[name])
    return out


def _firmware_ids(protocol: Protocol) -> set[int]:
    return {f.can_id for f in protocol.all_frames if f.sender == "FIRMWARE"}


def _first_difference(got: list, want: list, what: str) -> str:
    for i, (a, b) in enumerate(zip(got, want, strict=False)):
        if a != b:
            return f"first at {what} {i}: {a} != {b}"
    return f"{len(got)} against {len(want)}"
