"""The generation report (``DIR/report.md``): what a reviewer of generated firmware wants to see.

Every signal's Q format and the evidence for it, every saturation site the firmware counts,
and the operations per control step by part beside the paper's Table 1.
"""

from __future__ import annotations

from pathlib import Path

from reference.fixed.plan import ScalingPlan

from .opcount import PARTS, table1


def _law(intermediate: dict) -> str:
    """The control law the folder runs: the paper's (with its regressor) or the shipped one."""
    adaptation = intermediate.get("adaptation", "paper")
    if adaptation == "paper":
        return f"regressor `{intermediate['regressor']}`"
    return f"adaptation `{adaptation}` (the bulk model computed on line)"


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
        paper = table1(n, m)
        lines += ["", "## Operations per control step", "",
                  "Counted on the Python model of this firmware (`codegen/opcount.py`), beside "
                  "the paper's Table 1 (the total with erratum 8).", "",
                  "| part | additions | multiplications | Table 1 additions | "
                  "Table 1 multiplications |", "|---|---|---|---|---|"]
        for part in (*PARTS, "total"):
            ours, theirs = operations[part], paper[part]
            lines.append(f"| {part} | {ours[0]:.0f} | {ours[1]:.0f} | {theirs[0]:.0f} | "
                         f"{theirs[1]:.0f} |")
    return "\n".join(lines) + "\n"


def write_report(folder: Path, intermediate: dict, plan: ScalingPlan,
                 operations: dict | None) -> Path:
    path = Path(folder) / "report.md"
    path.write_text(generation_report(intermediate, plan, operations))
    return path
