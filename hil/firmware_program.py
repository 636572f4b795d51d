"""The integer program a firmware runs, as the tester needs it: chosen by its plan's adaptation.

A firmware folder is generated from a scaling plan, and the plan records which adaptive law
it sizes (``ScalingPlan.adaptation``): ``physical`` (the shipped law,
``reference.fixed.physical``) or ``paper`` (the paper's RLSE law (4.1)-(4.8),
``reference.fixed.program.AdaptiveProgram``). Everything the tester predicts about that
firmware (the torque words, every state word, the STATUS page fields) comes from the same
program, so it is chosen here once, from the plan:

- :func:`firmware_program`: the program ``FirmwareModel`` runs step by step (ctrl_step);
- :func:`reference_controller`: the in-process fixed-point closed loop of that program (what
  ``flexarm hil`` and the bus campaigns compare the torque words with);
- :func:`fault_count`: the STATUS field ``rlse_resets`` as the firmware fills it (the paper's
  law: its RLSE resets; the shipped law has no RLSE and reports its model faults there).

``SHIPPED`` is the law the tester runs when nothing says otherwise; ``paper`` reproduces the
paper. Callers pass the adaptation explicitly to the planner and generator (their defaults are
not relied on).
"""

from __future__ import annotations

from reference.fixed.plan import DEFAULT_ADAPTATION

#: the shipped adaptive law: what ``flexarm hil``, the campaigns and the demo run by default
#: (the planner's own default, one name for both)
SHIPPED = DEFAULT_ADAPTATION
#: the laws a firmware (and so the tester) can run; ``--adaptation`` / ``adaptation = ...``
ADAPTATIONS = ("physical", "paper")
#: how a report names each law
LAW_NAMES = {"physical": "shipped law (physical)", "paper": "paper's law (RLSE, (4.1)-(4.8))",
             "nominal": "nominal computed composite law (no estimator)"}


def check_adaptation(adaptation: str, where: str = "adaptation") -> str:
    """``adaptation`` if it is one of ``ADAPTATIONS``; else ``ValueError`` naming ``where``."""
    if adaptation not in ADAPTATIONS:
        raise ValueError(f"{where}: {adaptation!r} is not one of {', '.join(ADAPTATIONS)}")
    return adaptation


def controller_class(plan):
    """The ``ProgramController`` class of the plan's program (its ``adaptation``)."""
    from reference.fixed.plan import program_controller

    return program_controller(plan.adaptation)


def firmware_program(scenario, plan):
    """The plan's integer program on the fixed backend, with the scenario's constants: the
    Python mirror of the firmware's ctrl_step (``initial_state``, ``step``, ``resume``)."""
    from reference.fixed.backend import FixedBackend

    cls = controller_class(plan)
    return cls.program_for(FixedBackend(plan.fracs(), bits=plan.bits),
                           cls.constants_for(scenario))


def reference_controller(scenario, plan):
    """The in-process fixed-point closed-loop controller of the plan's program (its ``io``
    holds every step's integer inputs and torque words)."""
    from reference.fixed.backend import FixedBackend

    return controller_class(plan)(scenario, FixedBackend(plan.fracs(), bits=plan.bits))


def fault_count(state) -> int:
    """The firmware's ``ctrl_rlse_resets()`` for a program state: the RLSE resets of the
    paper's law, the model faults of the shipped law (which has no RLSE)."""
    if hasattr(state, "rlse_resets"):
        return int(state.rlse_resets)
    return int(state.model_faults)
