"""The emulated STM32F405 (hil/board) running the unchanged Cortex-M4 firmware.elf, no bus.

The bxCAN model against the generated driver: what reaches the firmware's receive ring is
exactly what the host build's socket filter passes (``hil.session.in_id_block``, the host
rule, is the oracle), a remote frame is dropped by the interrupt even with the filter opened,
a FIFO0 overrun is counted by the driver, and a bus that never frees a mailbox makes the
firmware count its unsent frames (3 mailboxes, 1,000 retries per frame).  The main loop
against ``hil.session.FirmwareModel`` (the Python mirror of the host firmware's rules):
every frame the board sends, through lost steps, SAFE_STATE and the recovery, and the torque
words against the fixed-point reference.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from codegen.build import build
from codegen.generate import generate
from codegen.protocol import ID_HELLO, Assembler, Fault
from hil.board.board import Board, BoardError
from hil.board.bridge import BoardNode, to_message
from hil.board.peripherals import Frame
from hil.firmware import SAFE_RAMP_PERIODS
from hil.session import FirmwareModel, WireFormat, fixed_point_reference, in_id_block
from reference.cases import Scenario
from reference.fixed.plan import ScalingPlan

REPO = Path(__file__).resolve().parents[1]
GOLDEN_PLAN = REPO / "tests" / "golden" / "paper-two-link" / "plan.json"

pytestmark = pytest.mark.needs("arm-none-eabi-gcc")


@pytest.fixture(scope="module")
def firmware(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("m4") / "fw"
    generate("paper-two-link", "cortex-m4", folder, ScalingPlan.load(GOLDEN_PLAN),
             adaptation="paper")
    build(folder)
    return folder


@pytest.fixture(scope="module")
def reference(firmware):
    """The recorded inputs and torque words of the fixed-point closed loop, 60 steps."""
    _, io = fixed_point_reference(Scenario.load("paper-two-link"), ScalingPlan.load(GOLDEN_PLAN),
                                  steps=60)
    return io.arrays()


def booted(firmware: Path, **options) -> Board:
    board = Board(firmware / "build" / "firmware.elf",
                  {"firmware_options": [options.get("lockstep", 1),
                                        options.get("recover_after", 20)]})
    board.run()
    assert board.halted is None and board.sleeping
    return board


def hello(wire: WireFormat) -> Frame:
    """The plant's HELLO with this build's digest: the firmware takes data frames after it."""
    return Frame(ID_HELLO, dlc=8, data=wire.protocol.encode_hello())


def paired(board: Board, wire: WireFormat) -> Board:
    """``board`` greeted: its answer (IDENTITY, CONSTANTS, one DUMP per state word) taken off
    the bus."""
    board.deliver([hello(wire)])
    answer = board.can.transmit_pending()
    assert [(f.can_id, f.data[1] >> 4) for f in answer[:3]] == [(0x130, 7), (0x130, 10),
                                                                (0x131, 0)], answer[:3]
    return board


def ring_frames(board: Board) -> int:
    return board.read_u32("g_rx_frames")


def step_frames(wire: WireFormat, arrays, i: int, step: int | None = None) -> list[Frame]:
    step = i if step is None else step
    return [Frame(cid, dlc=8, data=data) for cid, data in wire.protocol.encode_inputs(
        [int(v) for v in arrays["q_sensor"][i]], [int(v) for v in arrays["delta_sensor"][i]],
        [int(v) for v in arrays["setpoint"][i]], step=step, alive=step & 0x0F)]


def test_boot_reaches_the_main_loop_and_starts_systick(firmware):
    board = booted(firmware)
    assert board.scs.systick_period() == 168_000_000 // 200  # 5 ms at 168 MHz
    assert board.scs.enabled >> 20 & 1  # CAN1_RX0 enabled in the NVIC
    assert not any(p.unmodelled for p in board.peripherals)
    board.advance_period()
    board.run()
    assert board.read_u32("g_ticks") == 1


def test_an_interrupt_without_handler_is_a_runaway_named_by_the_board(firmware):
    board = booted(firmware)
    board.scs.peripheral.write(0x100, 4, 1)  # NVIC_ISER0: IRQ 0 (WWDG), no handler
    board.scs.peripheral.write(0x200, 4, 1)  # NVIC_ISPR0: pend it
    with pytest.raises(BoardError, match="runaway"):
        board.run()  # Default_Handler spins: b .


def test_acceptance_filter_passes_exactly_what_the_host_passes(firmware):
    board = booted(firmware)
    rng = random.Random(15)
    frames = [Frame(0x0FF, dlc=8, data=bytes(8)), Frame(0x140, dlc=8, data=bytes(8)),
              Frame(0x110, remote=True, dlc=8), Frame(0x110, extended=True, dlc=8, data=bytes(8)),
              Frame(0x100 << 18, extended=True, dlc=8, data=bytes(8))]
    for _ in range(300):
        extended = rng.random() < 0.3
        frames.append(Frame(rng.randrange(1 << (29 if extended else 11)), extended,
                            rng.random() < 0.2, 8, bytes(8)))
    frames += [Frame(0x100 + k, dlc=8, data=bytes(8)) for k in range(0, 0x40, 7)]
    passed = 0
    for frame in frames:
        before = ring_frames(board)
        board.deliver([frame])
        host_passes = in_id_block(to_message(frame))
        assert ring_frames(board) - before == int(host_passes), frame
        passed += host_passes
    assert passed >= 10 and board.can.overruns == 0


def test_remote_frame_is_dropped_by_the_interrupt_even_with_the_filter_open(firmware):
    board = booted(firmware)
    board.can.peripheral["CAN_F0R2"] = 0  # bank 0 now accepts every frame
    board.deliver([Frame(0x110, remote=True, dlc=8)])
    assert board.can.accepted == 1  # it reached FIFO0 ...
    assert ring_frames(board) == 0 and board.read_u32("g_rx_remote") == 1  # ... not the ring
    board.deliver([Frame(0x110, dlc=8, data=bytes(8))])
    assert ring_frames(board) == 1


def test_fifo_overrun_is_counted_by_the_driver(firmware):
    board = booted(firmware)
    for k in range(4):  # four frames arrive before the interrupt can run: FIFO0 holds 3
        board.can.receive(Frame(0x110 + k % 2, dlc=8, data=bytes([k] * 8)))
    assert board.can.overruns == 1
    board.run()
    assert board.read_u32("g_rx_overruns") == 1 and ring_frames(board) == 3
    assert not board.can.rx0_line()  # FOVR0 cleared by the ISR, FIFO empty


def test_mailbox_exhaustion_counts_unsent_frames(firmware, reference):
    wire = WireFormat.of_firmware(firmware)
    board = paired(booted(firmware), wire)
    board.can.stalled = True  # no other node acknowledges: a mailbox stays busy
    per_answer = wire.protocol.n + 1  # torques and the status page of every step
    assert wire.protocol.status_period_steps == 1 and per_answer == 3
    board.deliver(step_frames(wire, reference, 0))  # fills the three mailboxes
    assert len(board.can.tx_requests) == 3 and board.read_u32("g_unsent_frames") == 0
    board.advance_period()
    board.run()
    before = board.instructions
    board.deliver(step_frames(wire, reference, 1))  # the bus never took the first answer
    assert board.read_u32("g_unsent_frames") == per_answer
    assert board.read_u32("g_tx_busy") == per_answer * 1000
    print(f"instructions of step 1 with every mailbox busy: {board.instructions - before:,} "
          f"({per_answer * 1000:,} failed can_send calls)")
    sent = board.can.transmit_pending()
    assert [f.can_id for f in sent] == [0x100, 0x101, 0x130]  # step 0's answer, in order
    assert board.can.transmit_pending() == []


def _run_against_model(firmware, reference, schedule, recover_after):
    """Sends the steps of ``schedule`` (index -> sent or not) through the board in lockstep
    and through FirmwareModel (with the controller); every frame must agree."""
    wire = WireFormat.of_firmware(firmware)
    p = wire.protocol
    node = BoardNode(firmware / "build" / "firmware.elf", lockstep=True,
                     recover_after=recover_after)
    model = FirmwareModel.with_controller(p, Scenario.load("paper-two-link"),
                                          ScalingPlan.load(GOLDEN_PLAN), recover_after)
    torque_rx = Assembler(p, p.torque_frames)
    model.receive(to_message(hello(wire)))           # both greeted, as the session does
    greeting = node.handle([hello(wire)])
    # the answer (IDENTITY + a DUMP per state word) is no step: g_steps stays, no time passes
    assert len(greeting) == model.hello_replies[-1].frames and node.board.periods == []
    answers = []
    for i, sent in enumerate(schedule):
        if not sent:
            continue
        frames = step_frames(wire, reference, i % len(reference["torque"]), step=i)
        expected = None
        for frame in frames:
            expected = model.receive(to_message(frame)) or expected
        out = node.handle(frames)
        if expected is None:  # the model says the step cannot complete: no answer at all
            assert out == [] and len(node.board.periods) == len(answers), i
            continue
        status = [p.decode(f.can_id, f.data) for f in out if f.can_id == 0x130]
        done = None
        for f in out:
            if f.can_id != 0x130:
                done = torque_rx.feed(f.can_id, f.data) or done
        assert done is not None, i
        assert (done.step, done.values) == (expected.step, expected.torque), i
        assert len(status) == len(expected.status), i
        for d, (page, fields) in zip(status, expected.status, strict=True):
            got = {k: v for k, v in d.fields.items() if k in fields}
            assert (d.fields["page"], got) == (page, {k: fields[k] for k in got}), i
            assert got, d.fields  # every page carries a field the model predicts
        answers.append(expected)
        # lockstep time is the model's count of answered steps (the board reads g_steps)
        assert len(node.board.periods) == node.steps_answered == len(answers), i
    return node, model, answers


def test_main_loop_safe_state_and_recovery_match_the_host_rules(firmware, reference):
    # steps 10, 11, 12 never sent: step 13's frames are alive-counter gaps (lost too), so 4
    # missing periods before step 14, SAFE_STATE; then 20 healthy steps answered with the
    # ramp and the controller blended in (every torque word against the model's)
    schedule = [i not in (10, 11, 12) for i in range(60)]
    node, model, answers = _run_against_model(firmware, reference, schedule, 20)
    faults = [a.fault for a in answers]
    assert Fault.SAFE_STATE in faults and faults[-1] == Fault.OK
    assert sum(a.recovered for a in answers) == 1
    assert node.counter("g_safe_entries") == 1 and node.counter("g_recoveries") == 1
    safe = [a.step for a in answers if a.in_safe_state]
    # step 14 follows step 9 (not healthy), then 15 .. 34 are the 20 healthy steps, the 20th
    # the controller's own torque, which ends SAFE_STATE
    assert safe == list(range(14, 35))
    assert all(any(a.torque) for a in answers)  # never a step to zero torque


@pytest.mark.parametrize("joint", [0, 1], ids=["base", "elbow"])
def test_a_frozen_joint_encoder_takes_the_board_to_the_safe_state_as_the_host(
        firmware, reference, joint):
    """q_joint held at step 10's word over steps 10-54 (the setpoint moving): the board's shared
    safe-state unit finds it frozen (the motion its last rate predicts, or FROZEN_PERIODS
    moving periods: the path is slow this early) and answers with the held torque (the elbow:
    the base joint stopped by the controller on step 10's setpoint); the word moves again at 55,
    the window's 5 healthy steps end SAFE_STATE at 59; every frame (torques, STATUS pages with
    SAFETY among them) as the model's."""
    from codegen.safe_state import FROZEN_PERIODS, SafeReason

    stuck = {key: value.copy() for key, value in reference.items()}
    stuck["q_sensor"][10:55, joint] = stuck["q_sensor"][10, joint]
    node, model, answers = _run_against_model(firmware, stuck, [True] * 60, 5)
    safe = [a.step for a in answers if a.in_safe_state]
    entry = safe[0]
    assert 11 < entry <= 10 + FROZEN_PERIODS and safe == list(range(entry, 60))
    assert [a.step for a in answers if a.recovered] == [59] and answers[-1].fault == Fault.OK
    assert node.counter("g_safe_entries") == 1 and node.counter("g_recoveries") == 1
    assert (model.rx.safe_reason, model.rx.frozen_signal, model.rx.sensor_faults) == (
        SafeReason.FROZEN_SIGNAL, joint, 1)
    held = {a.torque[joint] for a in answers[entry:55]}
    assert held == {answers[10].torque[joint]}
    pages = [dict(fields) for a in answers[entry:] for page, fields in a.status if page == 11]
    assert pages and all(f["safe_reason"] == SafeReason.FROZEN_SIGNAL for f in pages)


def test_recover_after_zero_latches_the_safe_state(firmware, reference):
    schedule = [i not in (10, 11, 12) for i in range(50)]
    node, _, answers = _run_against_model(firmware, reference, schedule, 0)
    assert answers[-1].fault == Fault.SAFE_STATE and all(a.in_safe_state for a in answers[10:])
    # the ramp alone: one period of it gone at step 14, zero SAFE_RAMP_PERIODS - 1 steps later
    zero = [a.step for a in answers if not any(a.torque)]
    assert zero == list(range(14 + SAFE_RAMP_PERIODS - 1, 50))
    assert node.counter("g_recoveries") == 0


def test_torque_words_equal_the_fixed_point_reference(firmware, reference):
    wire = WireFormat.of_firmware(firmware)
    node = BoardNode(firmware / "build" / "firmware.elf")
    node.handle([hello(wire)])
    torque_rx = Assembler(wire.protocol, wire.protocol.torque_frames)
    words = []
    for i in range(len(reference["torque"])):
        for f in node.handle(step_frames(wire, reference, i)):
            if f.can_id != 0x130:
                done = torque_rx.feed(f.can_id, f.data)
                if done is not None:
                    words.append(list(done.values))
    assert words == reference["torque"].tolist()
    periods = node.board.periods
    assert len(periods) == len(words) and min(periods) > 2000  # ctrl_step alone is ~2,400


def test_wall_clock_rule_missing_periods_page_state_and_recovery(firmware, reference):
    """SysTick as the wall clock (a real bus): three periods without a step put the firmware
    in SAFE_STATE, each such period sends page STATE at once; steps are then answered with
    the recovery window until ``recover_after`` healthy steps, one per period (host
    wall-clock rule): the first step after the missing periods is not healthy (a missing
    period since the last one); three missing periods are at most SAFE_BRIDGE_PERIODS and no
    step index was lost, so the controller goes on with full authority (the bridge, not a
    seed and a blend): every answer is the reference loop's own torque; the 5th healthy step
    after it ends SAFE_STATE."""
    wire = WireFormat.of_firmware(firmware)
    p = wire.protocol
    node = BoardNode(firmware / "build" / "firmware.elf", lockstep=False, recover_after=5)
    node.handle([hello(wire)])
    torque_rx = Assembler(p, p.torque_frames)

    def step(i: int):
        out = node.handle(step_frames(wire, reference, i))
        out += node.tick()
        done = None
        for f in out:
            if f.can_id != 0x130:
                done = torque_rx.feed(f.can_id, f.data) or done
        return done.values

    for i in range(5):
        assert list(step(i)) == reference["torque"][i].tolist()
    states = []
    for _ in range(3):  # three periods without a step
        out = node.tick()
        assert len(out) == 1 and out[0].can_id == 0x130
        page = p.decode(0x130, out[0].data)
        assert page.fields["page"] == 0  # STATE
        states.append((page.fields["fault"], page.fields["missing_periods"]))
    assert states == [(Fault.DEGRADED, 1), (Fault.DEGRADED, 2), (Fault.SAFE_STATE, 3)]
    answers, recovered = [], []
    for i in range(5, 12):
        answers.append(list(step(i)))
        recovered.append(node.counter("g_recoveries"))
    assert answers == reference["torque"][5:12].tolist()   # bridged: the controller's own
    assert recovered == [0, 0, 0, 0, 0, 1, 1]  # 6 .. 10 the healthy steps, 10 ends it
    assert all(any(words) for words in answers)  # never a step to zero torque
    assert node.counter("g_safe_entries") == 1 and node.counter("g_recoveries") == 1


def test_a_reset_keeps_the_retained_state_in_noinit_ram(firmware, reference, tmp_path):
    """The board's SRAM on a file, as a part keeps its SRAM across a reset: the first run
    answers steps 0-29, writing its record into .noinit after each; a second board on the same
    SRAM (the reset) boots with the record pending and restores it at its first step (30).
    Every torque word of both runs is the firmware model's (``FaultModel``, restarted between
    them, restores the same words). A new SRAM file (a power-on) boots empty."""
    from hil.faults import FaultModel

    wire = WireFormat.of_firmware(firmware)
    p = wire.protocol
    elf = firmware / "build" / "firmware.elf"
    sram = tmp_path / "board.sram"
    model = FaultModel.with_controller(p, Scenario.load("paper-two-link"),
                                       ScalingPlan.load(GOLDEN_PLAN), 20)

    def run(node: BoardNode, steps) -> None:
        torque_rx = Assembler(p, p.torque_frames)
        model.receive(to_message(hello(wire)))
        node.handle([hello(wire)])
        for i in steps:
            frames = step_frames(wire, reference, i)
            model.plant_step = i                     # as the session tells it
            expected = None
            for frame in frames:
                expected = model.receive(to_message(frame)) or expected
            done = None
            for f in node.handle(frames):
                if f.can_id != 0x130:
                    done = torque_rx.feed(f.can_id, f.data) or done
            assert expected is not None and done is not None, (i, expected, done)
            assert (done.step, done.values) == (expected.step, expected.torque), i

    first = BoardNode(elf, lockstep=True, recover_after=20, sram_file=sram)
    assert first.retained() == "empty"
    run(first, range(30))
    del first                                        # the reset
    model.halt()
    model.start()
    second = BoardNode(elf, lockstep=True, recover_after=20, sram_file=sram)
    assert second.retained() == "pending"
    run(second, range(30, 60))
    assert second.retained() == "restored"
    assert model.retain_verdicts == ["empty", "restored"]
    assert BoardNode(elf, sram_file=tmp_path / "new.sram").retained() == "empty"
