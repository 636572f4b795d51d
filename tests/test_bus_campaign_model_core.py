"""The tester's firmware model on the firmware core (hil.firmware_core.CoreProgram, what the
bus kinds run by default) against the model on the Python integer program (reference.fixed,
the spec): the same answers (every torque word, every STATUS page and its fields, the state
digest included), the same counters by site and the same retained-state verdicts, on the
firmware model offline (hil.faults.run_offline, no bus) on a perturbed plant, under faults
that make it bridge a gap, reach SAFE_STATE and recover, restart with its retained state, and
saturate (a stuck sensor)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.faults import FaultModel, Injector, parse_fault, run_offline
from hil.firmware_core import CoreProgram, load_core
from hil.session import ClosedLoopPlant, WireFormat
from reference.arm import perturbed_plant
from reference.cases import Scenario
from reference.dynamics import ArmDynamics
from reference.fixed.plan import ScalingPlan
from reference.plant import SensorModel

#: a generated folder of the shipped law (its core is built into the cache, not into it)
GOLDEN = Path(__file__).parent / "golden" / "paper-two-link-physical"
STEPS = 700


class Watched(FaultModel):
    """The model with every program state word after each frame it receives (``trail``): the
    torque history a blend writes (ctrl_applied_torque) included."""

    trail: list

    def receive(self, message):
        answer = super().receive(message)
        if self.state is not None and not self.down:
            self.__dict__.setdefault("trail", []).append(tuple(self.state.flat()))
        return answer


def offline(fault: dict, core: bool):
    plan = ScalingPlan.load(GOLDEN / "plan.json")
    wire = WireFormat.of_firmware(GOLDEN)
    scenario = Scenario.load("paper-two-link", duration=3.5,
                             sensors=SensorModel(3.834951969714103e-04, 1e-5, 5))
    scenario.plant_dyn = ArmDynamics(perturbed_plant(scenario.arm, 1.5, 1.2, 0.5))
    if core:
        model = Watched(wire.protocol, 5, CoreProgram(load_core(GOLDEN)))
    else:
        model = Watched.with_controller(wire.protocol, scenario, plan, 5)
    spec = parse_fault(fault).with_seed(7)
    injector = Injector(spec, wire.protocol, STEPS, model)
    words = run_offline(ClosedLoopPlant(scenario, wire, STEPS), wire.protocol, injector, model)
    return words, model, injector


@pytest.mark.parametrize("fault", [
    {"kind": "drop", "at": list(range(300, 340))},   # 40 periods: seeded, then blended
    {"kind": "restart", "at": [400], "signal": "kill"},
    {"kind": "stuck", "at": [250], "duration": 300},
    {"kind": "spike", "rate": 0.01, "amplitude": 0.01},
], ids=lambda f: f["kind"])
def test_the_model_on_the_core_answers_as_on_the_python_program(fault):
    words, model, injector = offline(fault, core=True)
    want_words, want, want_injector = offline(fault, core=False)
    assert words.shape == want_words.shape and (words == want_words).all()
    assert model.answers == want.answers              # torque, pages, fields, digests
    assert model.trail == want.trail                  # every state word, frame by frame
    assert model.hello_replies == want.hello_replies  # the state words of each DUMP
    assert model.program.b.sat.as_dict() == want.program.b.sat.as_dict()
    assert model.program.b.sat.total() == want.program.b.sat.total()
    assert model.retain_verdicts == want.retain_verdicts
    assert model.run_records() == want.run_records()
    assert injector.counts == want_injector.counts and sum(injector.counts.values()) > 0
    if fault["kind"] == "restart":
        assert model.run == 1 and model.retain_verdicts[-1] == "restored"
    if fault["kind"] == "drop":
        assert any(a.expected.recovered for a in model.answers)
    if fault["kind"] == "stuck":
        assert model.program.b.sat.total() > 0
