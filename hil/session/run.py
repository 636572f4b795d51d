"""One HIL run (:func:`run_session`): start the firmware, greet it, then for every control step send
the inputs, await the answer the model predicts, apply it to the step source; lockstep or real time.
"""

from __future__ import annotations

import gc
import resource
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can
import numpy as np

from codegen.protocol import (
    ID_HELLO,
    PERIOD_S,
    Assembler,
    Protocol,
)

from ..firmware import DEFAULT_RECOVER_AFTER, FirmwareError, FirmwareProcess, batch_scheduling
from ..logs import FrameLog, Interrupted, SignalGuard
from .comparison import status_differences
from .errors import FirmwareSilent, HilError, MismatchedPeer
from .exchange import Exchange
from .model import ExpectedAnswer, FirmwareModel
from .result import SessionResult
from .sources import RecordedInputs, StepInputs, StepSource
from .wire import CAN_FILTERS, WireFormat

MODES = ("lockstep", "realtime")
STEP_TIMEOUT_S = 1.0
HELLO_TIMEOUT_S = 2.0  # the start-up exchange: IDENTITY and every state word
DRAIN_S = 0.02
STOP_POLL_STEPS = 64  # steps between polls of stop_requested and flushes of the text log
SPIN_S = 0.0003  # real-time mode: sleep until this close to a send instant, then spin

#: ``tamper(step, frames) -> frames``: what is actually sent for a step (drop, add, change)
Tamper = Callable[[int, list[can.Message]], list[can.Message]]


def run_session(
    source: StepSource,
    wire: WireFormat,
    firmware_executable: Path,
    out_dir: Path,
    *,
    mode: str = "lockstep",
    channel: str = "vcan0",
    step_timeout_s: float = STEP_TIMEOUT_S,
    recover_after: int = DEFAULT_RECOVER_AFTER,
    binary_log: str = "blf",
    log_stem: str = "frames",
    tamper: Tamper | None = None,
    progress: Callable[[int], None] | None = None,
    stop_requested: Callable[[], bool] | None = None,
    on_firmware: Callable[[FirmwareProcess], None] | None = None,
    model: FirmwareModel | None = None,
    batch: bool = True,
    node: Callable[..., FirmwareProcess] = FirmwareProcess,
    interface: str = "socketcan",
    bitrate: int | None = None,
    first_step_timeout_s: float | None = None,
    link: Callable | None = None,
) -> SessionResult:
    """One HIL run on ``channel`` (which must exist here); never raises for a failed run.

    The returned result has ``error`` and ``error_kind`` set when the run stopped early:
    ``"diverged"``, ``"firmware-silent"`` (:class:`FirmwareSilent`), ``"interrupted"``
    (Ctrl-C, SIGTERM or ``stop_requested()``), ``"error"`` (anything else, e.g. the firmware
    did not start).  ``on_firmware`` is called with the started firmware (tests use it to stop
    or kill it).  ``model`` replaces the default :class:`FirmwareModel` (e.g. one
    ``with_controller``, whose predicted torques then land in ``result.expected``).  ``batch``:
    in lockstep, both processes under SCHED_BATCH (:func:`hil.firmware.batch_scheduling`).
    ``node``: what runs the firmware (default the host process; ``hil.board.nodes``: the
    emulated board, or an external node); ``interface`` and ``bitrate``: the python-can bus;
    ``first_step_timeout_s``: the wait for step 0's answer (a node started elsewhere);
    ``link(bus, channel)``: what moves the frames (default ``hil.board.nodes.open_link``;
    ``hil.session.standin``'s in-process stand-in for the tester's CPU figure).
    The logs are complete and closed in every case.
    """
    if mode not in MODES:
        raise ValueError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    protocol = wire.protocol
    n, m = protocol.n, protocol.m
    steps = source.steps
    result = SessionResult(mode, channel, steps, protocol, out_dir)
    words: list[Sequence[int]] = []  # per step the torque words applied (rows appended: a
    # numpy row assignment a step costs microseconds; the arrays are built once at the end)
    answered = np.zeros(steps, dtype=bool)
    sent: dict[str, list[Sequence[int]]] = {"q": [], "delta": [], "p": []}  # words sent
    latency = np.full(steps, np.nan)
    lateness = np.full(steps, np.nan) if mode == "realtime" else None
    lockstep = mode == "lockstep"
    firmware = node(Path(firmware_executable), channel, out_dir, lockstep=lockstep,
                    period_us=int(round(PERIOD_S * 1e6)), recover_after=recover_after,
                    batch=lockstep and batch)
    bus_options = {"bitrate": bitrate} if bitrate else {}
    held = [0] * n
    source.warm_up()
    _warm_up_frames(protocol, source.inputs(0) if isinstance(source, RecordedInputs) else None)
    started = time.perf_counter()
    cpu_started = time.process_time()
    done_steps = 0
    gc_was_enabled = gc.isenabled()
    try:
        with SignalGuard() as guard, batch_scheduling(lockstep and batch), \
                FrameLog(out_dir, log_stem, binary_log, channel, guard) as log:
            result.logs = log.paths
            try:
                with firmware, can.Bus(interface=interface, channel=channel,
                                       can_filters=CAN_FILTERS, receive_own_messages=False,
                                       ignore_rx_error_frames=True, **bus_options) as bus:
                    if on_firmware is not None:
                        on_firmware(firmware)
                    model = model or FirmwareModel(protocol, recover_after)
                    exchange = Exchange(bus, log, protocol, channel, result, model,
                                        **({"link": link} if link is not None else {}))
                    exchange.names = wire.word_names()
                    state_words = len(exchange.names)
                    exchange.hello(max(step_timeout_s, HELLO_TIMEOUT_S), state_words,
                                   "start-up")
                    restarts = len(firmware.previous)
                    records = tamper is None and exchange.records
                    gc.disable()
                    started, cpu_started = time.perf_counter(), time.process_time()
                    usage_started = resource.getrusage(resource.RUSAGE_SELF)
                    schedule = started + 0.01
                    for i in range(steps):
                        exchange.plant_step = i
                        if i % STOP_POLL_STEPS == 0:
                            log.flush()  # a hard kill loses at most the last few steps
                            if stop_requested is not None and stop_requested():
                                raise Interrupted(signal.SIGINT)
                        inputs = source.inputs(i)
                        sent["q"].append(inputs.q)
                        sent["delta"].append(inputs.delta)
                        sent["p"].append(inputs.p)
                        if records:  # no hook changes them: records (Exchange.records)
                            outgoing = protocol.input_records(inputs.q, inputs.delta, inputs.p,
                                                              step=i, alive=i & 0x0F)
                        else:
                            messages = [exchange.message(cid, data) for cid, data in
                                        protocol.encode_inputs(inputs.q, inputs.delta,
                                                               inputs.p, step=i,
                                                               alive=i & 0x0F)]
                            if tamper is not None:
                                messages = tamper(i, messages)
                        if len(firmware.previous) != restarts and firmware.process is not None:
                            restarts = len(firmware.previous)  # a new firmware process
                            exchange.hello(max(step_timeout_s, HELLO_TIMEOUT_S), state_words,
                                           f"restart before step {i}")
                        if mode == "realtime":
                            target = schedule + i * PERIOD_S
                            if time.perf_counter() > target + PERIOD_S:  # a period behind
                                schedule = time.perf_counter() - i * PERIOD_S
                                target = schedule + i * PERIOD_S
                                result.schedule_slips += 1
                            _wait_until(exchange, target)
                            lateness[i] = time.perf_counter() - target
                        exchange.answer = None
                        first_sent, expected = exchange.send_records(*outgoing, i) \
                            if records else exchange.send(messages, i)
                        result.expected.append(expected)
                        if expected is not None:
                            status_due = len(expected.status) if mode == "lockstep" else 0
                            exchange.awaited_step = expected.step  # the answer's step field
                            answer = _await_answer(
                                exchange, expected.step, status_due,
                                first_step_timeout_s if i == 0 and first_step_timeout_s
                                else step_timeout_s, firmware, first_sent)
                            held = list(answer[1])
                            answered[i] = True
                            latency[i] = answer[2] - first_sent
                            if mode == "realtime" and \
                                    time.perf_counter() > schedule + (i + 1) * PERIOD_S:
                                result.deadline_misses += 1
                        words.append(held)
                        done_steps = i + 1
                        problem = source.apply(i, held)
                        if mode == "realtime" and i == 0:  # step 0 synchronises both sides:
                            schedule = time.perf_counter() - PERIOD_S  # the clock starts now
                        if progress is not None:
                            progress(i)
                        if problem is not None:
                            result.error, result.error_kind = problem, "diverged"
                            break
                    # trailing frames; on the wall clock less than a period, or the firmware
                    # would already count the end of the run as missing periods
                    exchange.drain(DRAIN_S if mode == "lockstep" else 0.4 * PERIOD_S)
                    if result.error is None and firmware.alive():
                        # the end exchange in both modes; on the wall clock the firmware's
                        # own clock may have put it into SAFE_STATE where the model (which
                        # counts skipped step indices only) did not: its words are then
                        # recorded but compared only if every answer was the model's
                        exchange.hello(max(step_timeout_s, HELLO_TIMEOUT_S), state_words,
                                       f"end (after step {done_steps - 1})",
                                       None if lockstep else _left_the_model(
                                           result.expected, _rows(words, n, done_steps),
                                           answered[:done_steps]))
                    result.word_mismatches += status_differences(result) \
                        if mode == "lockstep" else []
                    result.elapsed_s = time.perf_counter() - started
                    result.cpu_s = time.process_time() - cpu_started
                    result.usage = _usage_since(usage_started)
                    result.model = exchange.model
                    result.io_calls = exchange.link.system_calls
            except FirmwareSilent as error:
                result.error, result.error_kind = str(error), "firmware-silent"
            except MismatchedPeer as error:
                result.error, result.error_kind = str(error), "mismatched-peer"
            except Interrupted as error:
                result.error, result.error_kind = str(error), "interrupted"
            except (OSError, can.CanError, HilError, FirmwareError) as error:
                result.error, result.error_kind = f"{type(error).__name__}: {error}", "error"
            finally:
                if gc_was_enabled:
                    gc.enable()
                if not result.elapsed_s:
                    result.elapsed_s = time.perf_counter() - started
    except Interrupted as error:  # arrived while closing: the logs are closed regardless
        result.error, result.error_kind = str(error), "interrupted"
    result.steps_done = done_steps
    result.firmware = firmware.describe()
    result.torque_words = _rows(words, n, done_steps)
    result.answered = answered[:done_steps]
    result.input_words = {k: _rows(v, {"q": n, "delta": m, "p": n}[k], done_steps)
                          for k, v in sent.items()}
    result.latency_s = latency[:done_steps]
    result.lateness_s = lateness[:done_steps] if lateness is not None else None
    result.arrays = source.arrays()
    if result.arrays:
        result.arrays["torque_words"] = result.torque_words[: len(result.arrays["t"])]
    return result


def _usage_since(before: resource.struct_rusage) -> dict:
    """This process's getrusage since ``before``: user and system CPU, page faults, context
    switches."""
    now = resource.getrusage(resource.RUSAGE_SELF)
    return {"user_s": now.ru_utime - before.ru_utime, "system_s": now.ru_stime - before.ru_stime,
            "minor_faults": now.ru_minflt - before.ru_minflt,
            "major_faults": now.ru_majflt - before.ru_majflt,
            "voluntary_switches": now.ru_nvcsw - before.ru_nvcsw,
            "involuntary_switches": now.ru_nivcsw - before.ru_nivcsw}


def _rows(rows: list[Sequence[int]], width: int, count: int) -> np.ndarray:
    """The first ``count`` rows as a ``count x width`` int64 array."""
    return np.array(rows[:count], dtype=np.int64).reshape(count, width)


def _left_the_model(expected: Sequence[ExpectedAnswer | None], torque_words: np.ndarray,
                    answered: np.ndarray) -> str | None:
    """None when every answered step's torque is the one the model predicted (so the
    firmware's state must be the model's); else why its words cannot be compared."""
    for i, answer in enumerate(expected[: len(torque_words)]):
        if answer is None or not answered[i]:
            continue
        if answer.torque is None:
            return "no controller model to compare with"
        if tuple(int(w) for w in torque_words[i]) != tuple(answer.torque):
            return (f"the firmware's answer to step {i} was not the model's (its wall clock "
                    f"counted periods the plant did not: a stall or a late tick)")
    return None


def _warm_up_frames(protocol: Protocol, inputs: StepInputs | None) -> None:
    """Encodes, wraps and decodes one step's frames once, before the clock starts."""
    n, m = protocol.n, protocol.m
    inputs = inputs or StepInputs([0] * n, [0] * m, [0] * n)
    model = FirmwareModel(protocol)
    model.receive(can.Message(arbitration_id=ID_HELLO, data=protocol.encode_hello(),
                              is_extended_id=False))
    for cid, data in protocol.encode_inputs(inputs.q, inputs.delta, inputs.p, step=0, alive=0):
        model.receive(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
    model.receive_inputs(1, 1, *reversed(protocol.input_records(
        inputs.q, inputs.delta, inputs.p, step=1, alive=1)))
    torque_rx = Assembler(protocol, protocol.torque_frames)
    for cid, data in protocol.encode_torque([0] * n, step=0, alive=0):
        torque_rx.feed(cid, data)


def _wait_until(exchange: Exchange, target: float) -> None:
    """Real time: reads frames until shortly before ``target``, then spins to it."""
    while True:
        remaining = target - time.perf_counter()
        if remaining <= SPIN_S:
            break
        exchange.receive(remaining - SPIN_S, precise=True)
    while time.perf_counter() < target:
        pass


def _await_answer(exchange: Exchange, step: int, status_due: int, timeout_s: float,
                  firmware: FirmwareProcess, sent_at: float) -> tuple[int, tuple[int, ...], float]:
    """Receives until the torque set of ``step`` and ``status_due`` STATUS frames are in,
    giving up ``timeout_s`` after ``sent_at`` (``time.time()`` when the inputs went out: the
    clock is read again only when a wake-up did not complete the answer)."""
    wanted = step & 0xFFFF
    give_up = sent_at + timeout_s
    remaining = None
    answer = None
    while True:
        if exchange.answer is not None:
            if exchange.answer[0] == wanted:
                answer = exchange.answer
            else:
                exchange.result.unexpected_answers += 1
            exchange.answer = None
        if answer is not None and exchange.status_for_step >= status_due:
            break
        remaining = timeout_s if remaining is None else give_up - time.time()
        if remaining <= 0:
            raise _silence(exchange, step, answer is None, timeout_s, firmware)
        exchange.receive(remaining)
    return answer


def _silence(exchange: Exchange, step: int, torque_missing: bool, timeout_s: float,
             firmware: FirmwareProcess) -> FirmwareSilent:
    if torque_missing:
        have = exchange.torque_rx.arrived if exchange.torque_rx.step == step & 0xFFFF else 0
        missing = [f.name for i, f in enumerate(exchange.torque_rx.frames) if not have >> i & 1]
        what = f"no {', '.join(missing)}"
    else:
        what = "the torques but not every STATUS page due"
    if getattr(firmware, "ready", {}).get("node") == "external":
        state = "the node is external (nothing the tester started)"
    elif firmware.process is not None and firmware.process.poll() is not None:
        state = (f"the firmware ended with status {firmware.process.returncode}"
                 f" ({firmware.stderr_tail() or 'no output'})")
    else:
        state = "the firmware process is still running"
    last = exchange.torque_rx.last_done
    return FirmwareSilent(
        f"step {step}: {what} from the firmware within {timeout_s:g} s of sending its "
        f"inputs (last answered step {last if last is not None else 'none'}); {state}; "
        f"every frame is in {exchange.log.text_path}", step)
