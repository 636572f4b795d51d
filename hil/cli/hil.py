"""Host-in-the-loop: the generated firmware against the Python plant over real SocketCAN.

Generates and builds the host firmware of the shipped adaptive law (--adaptation paper: the
paper's RLSE law; an unchanged build is reused), finds a bus (an
existing vcan0, one made with ip link, or, where the kernel has no CAN, a User-Mode Linux guest
in which the run then happens; it says which), starts the firmware on it, runs the plant and
compares the torque sequence, frame for frame and bit for bit, with the in-process fixed-point
closed loop. Before the first step the plant greets the firmware (HELLO with its 32-bit
configuration digest; the firmware answers with its digest and every state word) and refuses
one built from another arm, plan or protocol; every state word (at start-up and at the end)
and every field of every STATUS page is compared with the integer program, naming any word
that differs. A reused build is checked against build/firmware.sha256. Writes OUT/frames.log
(candump) and OUT/frames.blf (every frame sent and received), OUT/frames.dbc (decode the logs
with: python -m cantools decode OUT/frames.dbc < OUT/frames.log), OUT/hil.npz (the keys of
flexarm simulate, plus torque_words, answered and the input words), OUT/summary.json,
OUT/firmware.stdout/.stderr, OUT/hil.png, OUT/hil-vs-fixed.png.

--mode lockstep (default): the plant in simulated time, each step waits for the firmware's
answer; deterministic. --mode realtime: steps paced at T = 5 ms on the wall clock, the firmware
on its own clock; latency, send jitter and deadline misses are reported, never asserted.

--target cortex-m4: the node is the Cortex-M4 firmware.elf itself (startup, bxCAN driver,
SysTick, main loop) on an emulated STM32F405 (hil/board), its own process on the bus; the
summary adds the instructions per control step measured live and the worst case's share of
the 5 ms period at 168 MHz. --node external: the tester starts nothing; it talks to a node
already on the bus (a real board through a python-can adapter, or a board started elsewhere),
waits --node-timeout for its answer to step 0, and checks the configuration on its status
pages. --interface/--channel/--bitrate: any python-can interface (default socketcan vcan0;
where the kernel has no CAN, socketcan vcan0 means the User-Mode Linux guest).

examples:
  flexarm hil --case adaptive --out out/hil
  flexarm hil --case adaptive --adaptation paper --out out/hil-paper  # the paper's law
  flexarm hil --case adaptive --mode realtime --out out/hil-rt
  flexarm hil --case adaptive --plan plan.json --firmware out/fw-host --out out/hil
  flexarm hil --bench --out out/hil-bench       # steps/s over vcan and real-time latency
  flexarm hil --target cortex-m4 --out out/pil  # the M4 image on the emulated board
  flexarm hil --node external --interface pcan --channel PCAN_USBBUS1 --bitrate 1000000 \
      --firmware out/fw-m4 --mode realtime --out out/board   # a real board on an adapter

Exit codes: 0 ok; 1 the run failed (firmware silent, diverged, of another configuration, a
word it exposes differs from the integer program's, or in lockstep a torque word differs from
the fixed-point reference); 2 bad input; 130 interrupted (the logs are complete).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from pathlib import Path

from tqdm import tqdm

from codegen.protocol import write_dbc
from reference.cases import Scenario
from reference.fixed.plan import ScalingPlan
from reference.metrics import paper_metrics

from .. import plots
from ..board.nodes import (
    NODES,
    TARGETS,
    board_figures,
    check_node_configuration,
    executable_of,
    node_factory,
)
from ..bus import BusChoice, ensure_bus
from ..firmware import DEFAULT_RECOVER_AFTER
from ..firmware_build import prepare_firmware
from ..firmware_program import ADAPTATIONS, LAW_NAMES, SHIPPED
from ..results import save_run, write_json
from ..session import (
    MODES,
    STEP_TIMEOUT_S,
    ClosedLoopPlant,
    FirmwareModel,
    HilError,
    WireFormat,
    bench_hil,
    compare_torque_words,
    fault_name,
    fixed_point_reference,
    run_session,
)
from .main import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, UserError, output_folder

HELP = "host-in-the-loop run: generated firmware vs the Python plant over SocketCAN (vcan)"
CASES = ("adaptive",)  # the firmware is the adaptive program
STOP_FILE = ".stop-request"
PROGRESS_ENV = "FLEXARM_PROGRESS"
GUEST_TIMEOUT_S = 1800.0
STOP_GRACE_S = 60.0
NODE_TIMEOUT_S = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--case", default="adaptive", choices=CASES,
                        help="controller case; the firmware implements %(default)s")
    parser.add_argument("--mode", default="lockstep", choices=MODES,
                        help="lockstep (simulated time) or realtime (T = 5 ms wall clock) "
                             "(default: %(default)s)")
    parser.add_argument("--target", default="host", choices=TARGETS,
                        help="the node: the host build as a process, or the Cortex-M4 "
                             "firmware.elf on the emulated STM32F405 (default: %(default)s)")
    parser.add_argument("--node", default="start", choices=NODES,
                        help="start: the tester starts the node; external: a node already "
                             "on the bus, started by someone else (default: %(default)s)")
    parser.add_argument("--node-timeout", type=float, default=NODE_TIMEOUT_S, metavar="S",
                        help="--node external: seconds to wait for the node's answer to "
                             "step 0 (default: %(default)s)")
    parser.add_argument("--interface", default="socketcan",
                        help="python-can interface: socketcan, pcan, kvaser, slcan, gs_usb, "
                             "... (default: %(default)s)")
    parser.add_argument("--channel", default="vcan0",
                        help="python-can channel (default: %(default)s)")
    parser.add_argument("--bitrate", type=int, default=None,
                        help="bit/s, for adapters that set it (default: the interface's)")
    parser.add_argument("--arm", default="paper-two-link", help="arm name or TOML path")
    parser.add_argument("--adaptation", default=None, choices=ADAPTATIONS,
                        help="the firmware's adaptive law: physical (the shipped law) or paper "
                             "(the paper's RLSE law (4.1)-(4.8)); a --plan or --firmware "
                             "folder must be for it (default: the law of --plan, else of the "
                             "--firmware folder's plan, else physical)")
    parser.add_argument("--plan", type=Path, default=None,
                        help="scaling plan JSON (default: the firmware folder's, else propose "
                             "one, about 6 s)")
    parser.add_argument("--firmware", type=Path, default=None, metavar="DIR",
                        help="firmware folder, generated and built here when missing or stale "
                             "(default: OUT/firmware)")
    parser.add_argument("--steps", type=int, default=None,
                        help="control steps to run (default: the whole 6 s, 1201)")
    parser.add_argument("--step-timeout", type=float, default=STEP_TIMEOUT_S, metavar="S",
                        help="seconds to wait for a step's torques before stopping with an "
                             "error (default: %(default)s)")
    parser.add_argument("--recover-after", type=int, default=DEFAULT_RECOVER_AFTER,
                        metavar="STEPS",
                        help="firmware: healthy steps that end the safe state, 0 = latched "
                             "until restart (default: %(default)s)")
    parser.add_argument("--binary-log", default="blf", choices=("blf", "asc"),
                        help="second log format beside the candump .log (default: %(default)s)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    parser.add_argument("--bench", action="store_true",
                        help="instead of one run: lockstep steps/s over the bus and the "
                             "real-time latency figures")
    parser.add_argument("--out", type=Path, default=Path("out/hil"), metavar="DIR",
                        help="output folder (default: %(default)s)")
    # set by the outer invocation when it re-runs the command inside the UML guest
    parser.add_argument("--prepared", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--bus-path", default=None, help=argparse.SUPPRESS)


# ---------------------------------------------------------------------------------------------
# running where the bus is


def run(args) -> int:
    if args.steps is not None and args.steps < 1:
        raise UserError(f"--steps must be >= 1, got {args.steps}")
    if args.step_timeout <= 0:
        raise UserError(f"--step-timeout must be > 0, got {args.step_timeout}")
    if not 0 <= args.recover_after <= 65535:
        raise UserError(f"--recover-after must be in 0..65535, got {args.recover_after}")
    if args.node_timeout <= 0:
        raise UserError(f"--node-timeout must be > 0, got {args.node_timeout}")
    if args.bitrate is not None and args.bitrate <= 0:
        raise UserError(f"--bitrate must be > 0, got {args.bitrate}")
    import can

    if args.interface not in can.interfaces.VALID_INTERFACES:
        raise UserError(f"--interface: {args.interface!r} is not a python-can interface (one "
                        f"of {', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    if args.interface == "udp_multicast":  # sends to the LAN by default
        raise UserError("--interface: udp_multicast sends CAN frames onto the local network; "
                        "use it only inside a private network namespace, not from flexarm hil")
    if args.bench and args.node == "external":
        raise UserError("--bench starts its own nodes: it cannot run with --node external")
    out: Path = output_folder(args.out.absolute())
    folder = (args.firmware or out / "firmware").absolute()
    if args.prepared:
        return run_here(args, out, folder, ScalingPlan.load(folder / "plan.json"),
                        args.bus_path or "native")
    args.adaptation = chosen_adaptation(args, folder)
    folder, plan = prepare_firmware(args.arm, folder, args.plan, target=args.target,
                                    adaptation=args.adaptation)
    if args.interface != "socketcan":  # an adapter here: no guest, no vcan
        return run_here(args, out, folder, plan, args.interface)
    with ensure_bus(args.channel) as choice:
        print(f"bus: {choice.describe()}")
        if choice.path != "uml":
            return run_here(args, out, folder, plan, choice.path)
        return run_in_uml(args, out, folder, choice)


def chosen_adaptation(args, folder: Path) -> str:
    """The law the run uses: ``--adaptation``, else that of ``--plan``, else that of the
    ``--firmware`` folder's plan, else the shipped law (``reference.fixed.plan.law_of``); a
    plan or folder of another law than an explicit ``--adaptation`` is a bad input, never
    silently rebuilt."""
    from reference.fixed.plan import ScalingPlan, law_of

    given = args.plan if args.plan is not None else (
        folder / "plan.json" if args.firmware is not None and (folder / "plan.json").is_file()
        else None)
    return law_of(ScalingPlan.load(given) if given is not None else None, args.adaptation)


def _inner_command(args, out: Path, folder: Path, bus_path: str) -> list[str]:
    argv = [sys.executable, "-m", "hil.cli.hil", "--case", args.case,
            "--mode", args.mode, "--channel", args.channel, "--arm", args.arm,
            "--adaptation", args.adaptation or SHIPPED,
            "--firmware", str(folder), "--step-timeout", repr(args.step_timeout),
            "--recover-after", str(args.recover_after), "--binary-log", args.binary_log,
            "--target", args.target, "--node", args.node, "--interface", args.interface,
            "--node-timeout", repr(args.node_timeout),
            "--out", str(out), "--prepared", "--bus-path", bus_path]
    if args.bitrate is not None:
        argv += ["--bitrate", str(args.bitrate)]
    if args.steps is not None:
        argv += ["--steps", str(args.steps)]
    if args.no_plots:
        argv.append("--no-plots")
    if args.bench:
        argv.append("--bench")
    return argv


def run_in_uml(args, out: Path, folder: Path, choice: BusChoice) -> int:
    """Re-runs this command inside the guest, streaming its output; Ctrl-C asks it to stop."""
    from ..plant_c import library

    library()  # the compiled plant built here; the guest loads the same file (hostfs)
    return stream_in_guest(_inner_command(args, out, folder, "uml"), out / STOP_FILE,
                           (choice.channel,), "flexarm hil")


def stream_in_guest(argv: list[str], stop_file: Path, interfaces: tuple[str, ...], name: str,
                    timeout: float = GUEST_TIMEOUT_S) -> int:
    """Runs a command in the UML guest with these vcan ``interfaces``, its output streamed
    here; the command's exit status.  Ctrl-C touches ``stop_file`` (which the command polls
    to stop cleanly, closing its logs) and waits for it, up to ``STOP_GRACE_S``."""
    from hil.guest import GuestError, run_in_guest

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(Path(__file__).resolve().parents[2]),
                                                      env.get("PYTHONPATH")]))
    if sys.stderr.isatty():
        env[PROGRESS_ENV] = "1"
    stop_file.unlink(missing_ok=True)
    outcome: dict = {}
    finished = threading.Event()  # (not Thread.join: Ctrl-C inside it marks the thread ended)

    def guest() -> None:
        try:
            outcome["done"] = run_in_guest(argv, env=env, timeout=timeout, stream=True,
                                           interfaces=interfaces)
        except BaseException as error:  # handed to the main thread
            outcome["error"] = error
        finally:
            finished.set()

    threading.Thread(target=guest, name="uml-guest", daemon=True).start()
    try:
        while not finished.wait(0.1):
            pass
    except KeyboardInterrupt:
        print(f"{name}: stopping the run in the guest, which closes its logs "
              "(Ctrl-C again to abort at once)", file=sys.stderr)
        stop_file.touch()
        finished.wait(STOP_GRACE_S)  # a second Ctrl-C ends this wait: the guest dies with us
        return EXIT_INTERRUPTED
    finally:
        stop_file.unlink(missing_ok=True)
    if "error" in outcome:
        error = outcome["error"]
        if isinstance(error, GuestError):
            print(f"{name}: {error}", file=sys.stderr)
            return EXIT_FAILED
        raise error
    code = outcome["done"].returncode
    return code if code >= 0 else 128 - code


def run_here(args, out: Path, folder: Path, plan: ScalingPlan, bus_path: str) -> int:
    if args.bench and args.target == "cortex-m4":
        from ..board.bench import bench_board

        try:
            bench_board(folder, out, args.arm, channel=args.channel, steps=args.steps)
        except HilError as error:
            print(f"flexarm hil --bench: {error}", file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK
    if args.bench:
        try:
            bench_hil(folder, out, channel=args.channel)
        except HilError as error:
            print(f"flexarm hil --bench: {error}", file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK
    scenario = Scenario.load(args.arm)
    wire = WireFormat.of_firmware(folder)
    source = ClosedLoopPlant(scenario, wire, args.steps)
    stop_file = out / STOP_FILE
    disable = False if os.environ.get(PROGRESS_ENV) == "1" else None
    executable = executable_of(folder, args.target)
    node = ("an external node" if args.node == "external" else
            f"{args.target} firmware {executable}")
    print(f"running {source.steps} steps of the {LAW_NAMES[plan.adaptation]}, {args.mode}, "
          f"{node} on {args.interface} "
          f"{args.channel} ({bus_path})", flush=True)
    with tqdm(total=source.steps, desc=f"hil {args.mode}", unit="step", leave=False,
              disable=disable, mininterval=0.25) as bar:
        result = run_session(
            source, wire, executable, out, mode=args.mode,
            channel=args.channel, step_timeout_s=args.step_timeout,
            recover_after=args.recover_after, binary_log=args.binary_log,
            progress=lambda _i: bar.update(), stop_requested=stop_file.exists,
            node=node_factory(args.target, args.node, args.interface, args.bitrate),
            interface=args.interface, bitrate=args.bitrate,
            first_step_timeout_s=args.node_timeout if args.node == "external" else None,
            # every word the firmware exposes is checked against the integer program
            model=FirmwareModel.with_controller(wire.protocol, scenario, plan,
                                                args.recover_after))
    return report(args, out, scenario, plan, wire, result, bus_path)


WORDS_SHOWN = 5  # differing words named on stderr (all of them in summary.json)


def report(args, out: Path, scenario: Scenario, plan: ScalingPlan, wire: WireFormat, result,
           bus_path: str) -> int:
    """Writes hil.npz, summary.json, frames.dbc and plots; prints the figures; the exit code."""
    write_dbc(wire.protocol, out / "frames.dbc")
    arrays = dict(result.arrays)
    if arrays:
        arrays["answered"] = result.answered[: len(arrays["t"])]
        for key, words in result.input_words.items():
            arrays[f"{key}_words"] = words[: len(arrays["t"])]
        save_run(out / "hil.npz", arrays)
    reference_record, comparison = None, compare_torque_words(result.torque_words, [])
    if result.steps_done:  # the reference over the steps the HIL run did
        reference_record, io = fixed_point_reference(scenario, plan, steps=result.steps_done)
        comparison = compare_torque_words(result.torque_words, io.arrays()["torque"],
                                          wire.torque)
    if result.steps_done < result.steps_planned:
        comparison["identical_steps"] = (comparison["steps_compared"]
                                         if comparison["first_mismatch"] is None
                                         else comparison["first_mismatch"]["step"])
        comparison["torque_identical_to_fixed_point"] = False
        comparison["first_mismatch"] = comparison["first_mismatch"] or {
            "step": result.steps_done,
            "reason": f"the run stopped after {result.steps_done} of {result.steps_planned} "
                      f"steps: {result.error}"}
    summary = {"case": args.case, "arm": scenario.arm.name, "bus": bus_path,
               "adaptation": plan.adaptation, "law": LAW_NAMES.get(plan.adaptation),
               "target": args.target, "node": args.node, "interface": args.interface,
               **result.summary(), **comparison}
    summary["node_configuration"] = check_node_configuration(result.status, wire.protocol)
    if args.target == "cortex-m4" and args.node == "start":
        summary["board"] = board_figures(out / "board.json", result.steps_done,
                                         mode=args.mode)
    summary["bus_load_measured"] = measured_bus_load(out)
    if arrays and len(arrays["t"]) > 1:
        summary["metrics"] = paper_metrics(arrays["t"], arrays["p"], arrays["pd"], arrays["eps"],
                                           scenario.arm.path.radius)
    write_json(out / "summary.json", summary)
    if arrays and not args.no_plots and result.error_kind != "interrupted":
        plots.plot_run(arrays, scenario.arm.path.radius, f"HIL {args.mode}", out / "hil.png")
        if reference_record is not None:
            plots.plot_compare(reference_record.arrays(), arrays, ("fixed point", "HIL"),
                               out / "hil-vs-fixed.png")
    _print_summary(summary, out)
    if result.error_kind == "interrupted":
        print(f"flexarm hil: {result.error}; the logs hold every frame so far", file=sys.stderr)
        return EXIT_INTERRUPTED
    if result.error is not None:
        print(f"flexarm hil: {result.error}", file=sys.stderr)
        return EXIT_FAILED
    configuration = summary["node_configuration"]
    if configuration["differs"]:
        print(f"flexarm hil: the node was built for another configuration: "
              f"{configuration['differs']}", file=sys.stderr)
        return EXIT_FAILED
    if result.word_mismatches:
        shown = result.word_mismatches[:WORDS_SHOWN]
        more = len(result.word_mismatches) - len(shown)
        print(f"flexarm hil: {len(result.word_mismatches)} words the firmware exposes differ "
              f"from the integer program's: " + "; ".join(shown)
              + (f"; and {more} more (summary.json)" if more else ""), file=sys.stderr)
        return EXIT_FAILED
    if args.mode == "lockstep" and not comparison["torque_identical_to_fixed_point"]:
        print(f"flexarm hil: torque differs from the fixed-point reference: "
              f"{comparison['first_mismatch']}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def measured_bus_load(out: Path) -> dict | None:
    """The run's bus load from its logged frames, each with its real stuffing (None: no log)."""
    from ..bus_load import measure_log

    try:
        return measure_log(out / "frames.log").as_json()
    except (FileNotFoundError, ValueError):
        return None


def _print_summary(summary: dict, out: Path) -> None:
    sent, received = summary["frames_sent"]["total"], summary["frames_received"]["total"]
    rejected = summary["rejected_frames"]
    firmware_rej = sum(rejected["firmware"].values())
    plant_rej = sum(rejected["plant"].values())
    print(f"{summary['steps']} steps in {summary['elapsed_s']:.2f} s "
          f"({summary['steps_per_s']:,.0f} steps/s); frames sent {sent}, received {received}; "
          f"rejected: firmware {firmware_rej}, plant {plant_rej}")
    measured = summary.get("bus_load_measured")
    if measured:
        print(f"bus load measured from frames.log (each frame's real stuffing): mean "
              f"{100 * measured['mean_fraction']:.1f} %, busiest control period "
              f"{100 * measured['max_fraction']:.1f} % of the period; "
              f"{measured.get('exchanges', 0)} start-up/end exchanges apart, the largest "
              f"{measured.get('exchange_max_bits', 0):,} bits")
    bound = summary["bus_load"]
    print(f"bus load bound (protocol formula, worst-case stuffing): {bound['description']}; "
          f"an exchange: {bound.get('exchange_frames', 0)} frames, "
          f"{bound.get('exchange_bits', 0):,} bits")
    latency = summary.get("latency_s")
    if summary["mode"] == "realtime" and latency:
        jitter = summary.get("send_jitter_s") or {}
        print("latency min/median/p99/max: " + "/".join(
            f"{1e6 * latency[k]:.0f}" for k in ("min", "median", "p99", "max"))
            + " us; send jitter p99 " + (f"{1e6 * jitter['p99']:.0f} us" if jitter else "-")
            + f"; deadline misses {summary['deadline_misses']}")
    status = summary["firmware_status"]
    print(f"firmware: fault {fault_name(status.get('fault'))}, saturations "
          f"{status.get('saturations')}, "
          f"{'RLSE resets' if summary.get('adaptation') == 'paper' else 'model faults'} "
          f"{status.get('rlse_resets')}")
    board = summary.get("board")
    if board:
        per = board["instructions_per_step"]
        print(f"cortex-m4 board: instructions per {per['per']} min/median/max "
              f"{per['min']:,}/{per['median']:,.0f}/{per['max']:,} (measured on the bus, "
              f"interrupts and driver included); worst case "
              f"{100 * board['worst_share_of_period']:.2f} % of the 5 ms period at "
              f"{board['clock_hz'] / 1e6:g} MHz "
              f"(model: 1 cycle per instruction)")
    configuration = summary["node_configuration"]
    print("node configuration: " + (
        "matches (version, config_tag, n, m, formats on its status pages)"
        if configuration["matches"] else f"DIFFERS {configuration['differs']}"
        if configuration["differs"] else "not checked (its pages 5 and 6 never arrived)"))
    identical = summary["torque_identical_to_fixed_point"]
    if identical:
        text = "identical"
    elif summary.get("identical_steps") == summary["steps_compared"] > 0:
        text = f"identical as far as the run went ({summary['first_mismatch']['reason']})"
    else:
        text = f"DIFFERENT (first: {summary['first_mismatch']})"
    print(f"torque words vs in-process fixed point ({summary['steps_compared']} steps): {text}")
    print(f"wrote {out}/")


def bench(out: Path, channel: str = "vcan0", firmware: Path | None = None) -> int:
    """``flexarm bench --suite hil``: :func:`hil.session.bench_hil` wherever the bus is."""
    args = build_parser_namespace(out=out, channel=channel, firmware=firmware, bench=True)
    return run(args)


def build_parser_namespace(**overrides) -> argparse.Namespace:
    """The arguments of ``flexarm hil`` with their defaults, for other commands to reuse."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--out", str(overrides.pop("out"))])
    for key, value in overrides.items():
        if value is not None:
            setattr(args, key, value)
    return args


def standalone_main(name: str, argv: list[str] | None = None) -> int:
    """``python -m hil.cli.NAME``: the ``flexarm NAME`` subcommand, with its exit codes."""
    from .main import main

    return main([name, *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(standalone_main("hil"))
