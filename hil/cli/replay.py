"""Re-run the plant against a logged HIL run: the logged torques in, the trajectory out.

Reads a frame log (candump .log, .blf or .asc), takes the protocol's sizes and Q formats from
the log's STATUS CONFIG page (or --firmware DIR), collects each step's sensor and setpoint
frames and each step's torque frames with the protocol's own checks (CRC, signal index, alive
counter, step), re-runs the arm's plant with the logged torque words (the previous torque held
where a step has none), and compares the sensor words the replayed plant produces with the
logged ones, bit for bit. Prints what it found; with --out writes OUT/replay.npz (the keys of
flexarm simulate) and OUT/replay.png.

examples:
  flexarm replay out/hil/frames.log
  flexarm replay out/hil/frames.blf --out out/replay
  flexarm replay capture.log --firmware out/hil/firmware

Exit codes: 0 the replay reproduces every logged sensor frame; 1 it differs somewhere (the
first difference is printed); 2 bad input (no such log, no configuration).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

from codegen.protocol import (
    ID_STATUS,
    TURN,
    Assembler,
    ProtocolError,
    describe_protocol,
)
from reference.cases import Scenario

from .. import plots
from ..logs import read_frames
from ..results import save_run
from ..session import ClosedLoopPlant, WireFormat
from .main import EXIT_FAILED, EXIT_OK, UserError

HELP = "re-run the plant against a logged HIL run and compare with the logged sensor frames"
CONFIG_PAGE = 6
#: any configuration decodes STATUS (its data ID is its identifier in every configuration)
_STATUS_DECODER = describe_protocol(1, 1, endpoint_frac=0, torque_frac=0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="frames.log, frames.blf or frames.asc")
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--firmware", type=Path, default=None, metavar="DIR",
                        help="take sizes and formats from this firmware folder instead of the "
                             "log's STATUS CONFIG page")
    parser.add_argument("--out", type=Path, default=Path("out/replay"), metavar="DIR",
                        help="where replay.npz and replay.png go (default: %(default)s)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figure")


@dataclass
class LoggedRun:
    """What a log holds, by (unwrapped) step index."""

    inputs: dict[int, dict[int, int]] = field(default_factory=dict)  # step -> can_id -> value
    torques: dict[int, tuple[int, ...]] = field(default_factory=dict)
    frames: int = 0
    rejected: dict[str, int] = field(default_factory=dict)


class StepUnwrapper:
    """16-bit step fields -> a monotonic step count (serial-number arithmetic)."""

    def __init__(self) -> None:
        self.last: int | None = None

    def __call__(self, step16: int) -> int:
        if self.last is None:
            self.last = step16
            return step16
        value = self.last + ((step16 - self.last + 0x8000) & 0xFFFF) - 0x8000
        self.last = max(self.last, value)
        return value


def log_configuration(frames) -> WireFormat | None:
    """Sizes and Q formats from the first STATUS CONFIG page of the log, if any."""
    for message in frames:
        if message.arbitration_id != ID_STATUS or message.is_extended_id:
            continue
        try:
            decoded = _STATUS_DECODER.decode(ID_STATUS, bytes(message.data))
        except ProtocolError:
            continue
        if decoded.index == CONFIG_PAGE:
            f = decoded.fields
            return WireFormat.of_sizes(f["n"], f["m"], f["endpoint_frac"], f["torque_frac"])
    return None


def collect(frames, wire: WireFormat) -> LoggedRun:
    """Each step's input values (first valid frame per identifier) and torque sets."""
    protocol = wire.protocol
    run = LoggedRun()
    input_ids = {f.can_id for f in protocol.input_frames}
    torque = Assembler(protocol, protocol.torque_frames)
    input_steps, torque_steps = StepUnwrapper(), StepUnwrapper()
    rejected: dict[str, int] = {}
    for message in frames:
        run.frames += 1
        if message.is_extended_id or message.is_remote_frame:
            continue
        can_id, data = message.arbitration_id, bytes(message.data[: message.dlc])
        if can_id in input_ids:
            try:
                decoded = protocol.decode(can_id, data)
            except ProtocolError as error:
                rejected[error.reason.name] = rejected.get(error.reason.name, 0) + 1
                continue
            values = run.inputs.setdefault(input_steps(decoded.step), {})
            values.setdefault(can_id, decoded.value)
        elif protocol.by_id(can_id) is not None and protocol.by_id(can_id).kind == "torque":
            done = torque.feed(can_id, data)
            if torque.last_error is not None:
                name = torque.last_error.reason.name
                rejected[name] = rejected.get(name, 0) + 1
            if done is not None:
                run.torques[torque_steps(done.step)] = done.values
    run.rejected = rejected
    return run


def replay(run: LoggedRun, scenario: Scenario, wire: WireFormat) -> dict:
    """Re-runs the plant with the logged torques; the comparison with the logged sensors."""
    if not run.inputs:
        raise UserError("the log holds no sensor or setpoint frames to replay against")
    first = min(run.inputs)
    steps = max(run.inputs) + 1 - first
    plant = ClosedLoopPlant(scenario, wire, steps)
    ids = [f.can_id for f in wire.protocol.input_frames]
    names = [f.name for f in wire.protocol.input_frames]
    held = [0] * wire.protocol.n
    compared = identical = held_steps = 0
    first_difference = None
    max_angle_error = 0.0
    n_angles = wire.protocol.n + wire.protocol.m
    for i in range(steps):
        replayed = plant.inputs(i)
        mine = [*replayed.q, *replayed.delta, *replayed.p]
        logged = run.inputs.get(first + i, {})
        if all(cid in logged for cid in ids):
            compared += 1
            theirs = [logged[cid] for cid in ids]
            if mine == theirs:
                identical += 1
            elif first_difference is None:
                k = next(k for k in range(len(ids)) if mine[k] != theirs[k])
                first_difference = {"step": first + i, "frame": names[k], "logged": theirs[k],
                                    "replayed": mine[k]}
            for k in range(n_angles):
                diff = ((mine[k] - theirs[k] + TURN // 2) % TURN) - TURN // 2
                max_angle_error = max(max_angle_error, abs(diff) * 2 * math.pi / TURN)
        if first + i in run.torques:
            held = list(run.torques[first + i])
        else:
            held_steps += 1
        problem = plant.apply(i, held)
        if problem is not None:
            break
    return {"steps": steps, "first_step": first, "torque_sets": len(run.torques),
            "held_steps": held_steps, "steps_compared": compared, "steps_identical": identical,
            "first_difference": first_difference, "max_angle_error_rad": max_angle_error,
            "arrays": plant.arrays(), "diverged": plant.record.error}


def _print_trajectory(arrays: dict, every_s: float = 1.0) -> None:
    """The replayed end-point, its error and the fictitious joints, once a second."""
    t = arrays["t"]
    eps = arrays["eps"].reshape(len(t), -1)
    print(f"{'t (s)':>6s} {'x (m)':>9s} {'y (m)':>9s} {'e_x (mm)':>9s} {'e_y (mm)':>9s} "
          f"{'eps (mrad)':>12s}")
    stride = max(1, int(round(every_s / (t[1] - t[0])))) if len(t) > 1 else 1
    for i in [*range(0, len(t), stride), *([len(t) - 1] if (len(t) - 1) % stride else [])]:
        error = 1e3 * (arrays["pd"][i] - arrays["p"][i])
        angles = " ".join(f"{1e3 * v:.3f}" for v in eps[i])
        print(f"{t[i]:6.2f} {arrays['p'][i][0]:9.5f} {arrays['p'][i][1]:9.5f} {error[0]:9.3f} "
              f"{error[1]:9.3f} {angles:>12s}")


def run(args) -> int:
    try:
        frames = read_frames(args.log)
    except ValueError as exc:
        raise UserError(str(exc).splitlines()[0]) from None
    if args.firmware is not None:
        wire = WireFormat.of_firmware(args.firmware)
        source = f"firmware folder {args.firmware}"
    else:
        wire = log_configuration(frames)
        source = "the log's STATUS CONFIG page"
        if wire is None:
            raise UserError(f"{args.log}: no STATUS CONFIG page; give --firmware DIR")
    scenario = Scenario.load(args.arm)
    p = wire.protocol
    if (p.n, p.m) != (scenario.arm.n, scenario.arm.m):
        raise UserError(f"{args.log}: its frames are of an arm with n = {p.n}, m = {p.m} (from "
                        f"{source}), not of {scenario.arm.name} (n = {scenario.arm.n}, "
                        f"m = {scenario.arm.m}); give the log's arm with --arm")
    logged = collect(frames, wire)
    result = replay(logged, scenario, wire)
    print(f"{args.log}: {logged.frames} frames; n = {p.n}, m = {p.m}, endpoint "
          f"{wire.endpoint}, torque {wire.torque} (from {source})")
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(logged.rejected.items())) or "none"
    print(f"replayed {result['steps']} steps (from step {result['first_step']}) with "
          f"{result['torque_sets']} logged torque sets ({result['held_steps']} steps held the "
          f"previous torque); frames that fail the protocol's checks: {rejected}")
    print(f"sensor and setpoint frames reproduced bit for bit: {result['steps_identical']} of "
          f"{result['steps_compared']} complete steps; max angle difference "
          f"{result['max_angle_error_rad']:.3g} rad")
    if result["diverged"] is not None:
        print(f"the replayed plant {result['diverged']}")
    if result["first_difference"]:
        print(f"first difference: {result['first_difference']}")
    arrays = result["arrays"]
    if arrays:
        _print_trajectory(arrays)
    if args.out is not None and arrays:
        args.out.mkdir(parents=True, exist_ok=True)
        save_run(args.out / "replay.npz", arrays)
        if not args.no_plots:
            plots.plot_run(arrays, scenario.arm.path.radius, f"replay of {args.log.name}",
                           args.out / "replay.png")
        print(f"wrote {args.out}/")
    same = result["steps_identical"] == result["steps_compared"] > 0
    return EXIT_OK if same else EXIT_FAILED


if __name__ == "__main__":
    import sys

    from .hil import standalone_main

    sys.exit(standalone_main("replay"))
