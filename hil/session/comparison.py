"""What the firmware exposed against its oracles: state words and STATUS pages against the
:class:`~hil.session.model.FirmwareModel` (:func:`word_differences`,
:func:`status_differences`), torque words against the in-process fixed-point closed loop
(:func:`fixed_point_reference`, :func:`compare_torque_words`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from reference.cases import Scenario
from reference.fixed.qformat import QFormat

from .result import SessionResult


def word_differences(got: Sequence[int], want: Sequence[int], names: Sequence[str],
                     when: str) -> list[str]:
    """One line per state word of the firmware that differs from the model's, naming it."""
    lines = []
    if len(got) != len(want):
        lines.append(f"{when}: the firmware sent {len(got)} state words, the model has "
                     f"{len(want)}")
    for index, (a, b) in enumerate(zip(got, want, strict=False)):
        if int(a) != int(b):
            name = names[index] if index < len(names) else f"word {index}"
            lines.append(f"{when}: state word {name} (DUMP index {index}): firmware {a}, "
                         f"model {b}")
    return lines


def status_differences(result: SessionResult) -> list[str]:
    """Every STATUS page received for a step against the model's prediction, field for field
    (``result.expected``, lockstep); one line per page that differs, naming the fields.
    Fields the model does not know (None: no controller model) are not compared."""
    received: dict[int, list[dict]] = {}
    for entry in result.status_history:
        received.setdefault(entry["step"], []).append(entry)
    pages = result.protocol.status_frame.pages
    lines = []
    for plant_step, expected in enumerate(result.expected):
        if expected is None:
            continue
        got = received.pop(expected.step & 0xFFFF, [])
        want_pages = [page for page, _ in expected.status]
        if [g["page"] for g in got] != want_pages:
            lines.append(f"step {plant_step}: STATUS pages {[g['page'] for g in got]} "
                         f"received, the model predicts {want_pages}")
            continue
        for (page, fields), entry in zip(expected.status, got, strict=True):
            differ = [f.name for f in pages[page].fields
                      if fields.get(f.name) is not None and entry[f.name] != fields[f.name]]
            if differ:
                lines.append(f"step {plant_step}: STATUS page {pages[page].name}: " + ", ".join(
                    f"{name} firmware {entry[name]}, model {fields[name]}" for name in differ))
    return lines


def fixed_point_reference(scenario: Scenario, plan, steps: int | None = None):
    """The in-process closed loop of the plan's integer program: (record, io)."""
    from dataclasses import replace

    from ..firmware_program import reference_controller

    if steps is not None:
        scenario = Scenario(scenario.arm, replace(scenario.options,
                                                  duration=(steps - 1) * scenario.options.period))
    controller = reference_controller(scenario, plan)
    record = scenario.run(controller)
    return record, controller.io


def compare_torque_words(hil_words: np.ndarray, fixed_words: np.ndarray,
                         torque: QFormat | None = None) -> dict:
    """``torque_identical_to_fixed_point`` and the first mismatch (step, joint, both words)."""
    hil_words = np.asarray(hil_words, dtype=np.int64)
    fixed_words = np.asarray(fixed_words, dtype=np.int64)
    common = min(len(hil_words), len(fixed_words))
    mismatch = None
    if common:
        differ = np.argwhere(hil_words[:common] != fixed_words[:common])
        if differ.size:
            step, joint = (int(v) for v in differ[0])
            mismatch = {"step": step, "joint": joint, "hil_word": int(hil_words[step, joint]),
                        "fixed_point_word": int(fixed_words[step, joint])}
            if torque is not None:
                mismatch["hil_nm"] = torque.to_float(mismatch["hil_word"])
                mismatch["fixed_point_nm"] = torque.to_float(mismatch["fixed_point_word"])
            mismatch["steps_differing"] = int(np.any(
                hil_words[:common] != fixed_words[:common], axis=1).sum())
    if mismatch is None and len(hil_words) != len(fixed_words):
        mismatch = {"step": common, "reason": f"HIL has {len(hil_words)} steps, fixed point "
                                              f"{len(fixed_words)}"}
    return {"torque_identical_to_fixed_point": mismatch is None and common > 0,
            "steps_compared": common, "first_mismatch": mismatch}
