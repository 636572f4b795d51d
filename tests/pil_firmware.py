"""The paper arm's Cortex-M4 firmware (golden plan), generated and built, for the PIL tests."""

from __future__ import annotations

from pathlib import Path

GOLDEN_PLAN = Path(__file__).resolve().parent / "golden" / "paper-two-link" / "plan.json"


def build_cortex_m4(folder: Path) -> Path:
    """Generates and builds it into ``folder`` (an unchanged build is reused)."""
    from hil.firmware_build import prepare_firmware

    built, _ = prepare_firmware("paper-two-link", folder, GOLDEN_PLAN, echo=lambda _line: None,
                                target="cortex-m4")
    return built
