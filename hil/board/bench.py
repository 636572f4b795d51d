"""``flexarm hil --bench --target cortex-m4``: lockstep steps per second with the emulated
board as the node, beside the host node's, on the same bus, plant and inputs."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hil.firmware import FirmwareProcess
from reference.cases import Scenario

from .nodes import board_figures, executable_of, node_factory


def bench_board(folder: Path, out: Path, arm: str, *, channel: str = "vcan0",
                steps: int | None = None, echo: Callable[[str], None] = print) -> dict:
    """Runs the closed loop against the board (``folder``: a built cortex-m4 folder) and
    against the host build of the same plan (generated into ``out/host-firmware``); prints
    and returns steps/s of each and the board's instructions per step.  Never asserted."""
    from hil.firmware_build import prepare_firmware
    from hil.session import ClosedLoopPlant, HilError, WireFormat, run_session

    scenario = Scenario.load(arm)
    wire = WireFormat.of_firmware(folder)
    host, _ = prepare_firmware(arm, Path(out) / "host-firmware", Path(folder) / "plan.json",
                               echo=lambda _line: None, target="host")
    figures: dict = {}
    for name, node, executable in (
            ("cortex-m4 board", node_factory("cortex-m4", "start"),
             executable_of(folder, "cortex-m4")),
            ("host node", FirmwareProcess, executable_of(host, "host"))):
        run_dir = Path(out) / name.replace(" ", "-")
        result = run_session(ClosedLoopPlant(scenario, wire, steps), wire, executable, run_dir,
                             channel=channel, node=node)
        if result.error is not None:
            raise HilError(f"benchmark run in {run_dir} failed: {result.error}")
        figures[name] = {"steps": result.steps_done, "seconds": round(result.elapsed_s, 3),
                         "steps_per_s": round(result.steps_per_s, 1)}
        if node is not FirmwareProcess:
            figures[name]["board"] = board_figures(run_dir / "board.json", result.steps_done)
    board, host_node = figures["cortex-m4 board"], figures["host node"]
    echo(f"lockstep closed loop over {channel} with the plant, {board['steps']} steps: "
         f"cortex-m4 board {board['steps_per_s']:,.0f} steps/s (goal >= 200), host node "
         f"{host_node['steps_per_s']:,.0f} steps/s")
    return figures
