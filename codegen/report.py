"""The generation report (``DIR/report.md``): what a reviewer of generated firmware wants to see.

Every signal's Q format and the evidence for it, every saturation site the firmware counts,
and the operations per control step by part beside the paper's Table 1.
"""

from __future__ import annotations

from pathlib import Path

from reference.fixed.plan import ScalingPlan

from .opcount import PARTS, table1

#: how the report names each law
LAW_LABELS = {
    "physical": "the shipped mode (`physical`): the composite law on the bulk model computed on "
                "line, with the estimator and supervisor",
    "nominal": "the shipped mode's law without its estimator (`nominal`)",
    "paper": "the paper's law (`paper`): the RLSE law (4.1)-(4.8)",
}


def _law(intermediate: dict) -> str:
    """The control law the folder runs: the shipped one (labelled) or the paper's (its
    regressor)."""
    adaptation = intermediate.get("adaptation", "paper")
    if adaptation == "paper":           # as before the shipped mode: paper reports unchanged
        return f"regressor `{intermediate['regressor']}`"
    return LAW_LABELS[adaptation]


def generation_report(intermediate: dict, plan: ScalingPlan, operations: dict | None) -> str:
    n, m = intermediate["n"], intermediate["m"]
    lines = [f"# Generated firmware: {intermediate['arm']['name']}", "",
             f"n = {n} actual joints, m = {m} fictitious joints; {_law(intermediate)}; "
             f"{intermediate['state_word_count']} state words; "
             f"{len(intermediate['signals'])} signals with saturation counters "
             f"({', '.join(intermediate['saturation_kinds'])}).", "",
             "## Signals and their Q formats", "",
             "| signal | C macro | format | resolution | peak seen | headroom | source |",
             "|---|---|---|---|---|---|---|"]
    for name, entry in sorted(plan.entries.items()):
        lines.append(f"| `{name}` | `F_{intermediate['format_macros'][name]}` | {entry.q} | "
                     f"{entry.resolution:.3g} | {entry.peak:.4g} | {entry.headroom:g} | "
                     f"{entry.source} |")
    lines += ["", "## Saturation sites", "",
              "The firmware counts, per signal, saturations of the word (`word`), of the 64-bit "
              "accumulator (`acc`), of an alignment shift (`align`), divisions by zero (`div0`) "
              "and actuator limits (`limit`, torque only): `ctrl_saturation_counts()` returns "
              "them in this order.", "",
              "| index | signal |", "|---|---|"]
    for index, name in enumerate(intermediate["signals"]):
        lines.append(f"| {index} | `{name}` |")
    if operations is not None:
        lines += _operations_section(intermediate, operations)
    return "\n".join(lines) + "\n"


def _operations_section(intermediate: dict, operations: dict) -> list[str]:
    """Operations per step by part: the paper's law beside Table 1 part by part; the shipped
    law by its own parts, beside Table 1's totals for the paper's law."""
    n, m = intermediate["n"], intermediate["m"]
    paper = table1(n, m)
    adaptation = intermediate.get("adaptation", "paper")
    lines = ["", "## Operations per control step", ""]
    if adaptation == "paper":
        lines += ["Counted on the Python model of this firmware (`codegen/opcount.py`), "
                  "beside the paper's Table 1 (the total with erratum 8).", "",
                  "| part | additions | multiplications | Table 1 additions | "
                  "Table 1 multiplications |", "|---|---|---|---|---|"]
        for part in (*PARTS, "total"):
            ours, theirs = operations[part], paper[part]
            lines.append(f"| {part} | {ours[0]:.0f} | {ours[1]:.0f} | {theirs[0]:.0f} | "
                         f"{theirs[1]:.0f} |")
        return lines
    parts = [part for part, counts in operations.items()     # the parts this law has
             if part != "total" and any(counts)]
    lines += [f"Counted on the Python model of this firmware (`codegen/opcount.py`, "
              f"{LAW_LABELS[adaptation]}; divisions count as multiplications), part by part, "
              "averaged over the first steps of the closed loop; the last row is the paper's "
              "law as the paper's Table 1 counts it (the total with erratum 8).", "",
              "| law | part | additions | multiplications |", "|---|---|---|---|"]
    for part in (*parts, "total"):
        ours = operations[part]
        lines.append(f"| {adaptation} | {part} | {ours[0]:.0f} | {ours[1]:.0f} |")
    total = paper["total"]
    lines.append(f"| paper (Table 1) | total | {total[0]:.0f} | {total[1]:.0f} |")
    return lines


def write_report(folder: Path, intermediate: dict, plan: ScalingPlan,
                 operations: dict | None) -> Path:
    path = Path(folder) / "report.md"
    path.write_text(generation_report(intermediate, plan, operations))
    return path
