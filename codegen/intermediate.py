"""Arm spec + controller options + scaling plan -> the JSON intermediate of the firmware.

The intermediate is everything the templates need and nothing they must compute: sizes, the Q
format (fraction bits) of every signal, every constant already converted to its integer by the
same code that the Python fixed-point model uses (``AdaptiveProgram`` on ``FixedBackend``), the
initial state, the state-word layout and the saturation sites. It is written to the output
folder (``intermediate.json``) so a generation can be inspected and diffed.
"""

from __future__ import annotations

import re

from reference.arm import ArmSpec
from reference.errors import BadInputError
from reference.fixed import trig
from reference.fixed.backend import PI_Q29, FixedBackend
from reference.fixed.linalg import pivot_threshold
from reference.fixed.plan import ScalingPlan
from reference.fixed.program import TRIG_FRAC, AdaptiveProgram, ProgramConstants, state_layout
from reference.fixed.qformat import INT32_MAX, INT32_MIN

INTERMEDIATE_VERSION = 1

#: saturation kinds counted per signal in the C (``sat[signal][kind]``), and how a Python
#: SatCounter site name maps onto them: "<signal>" word, "<signal>.acc", ".align", ".div0",
#: "torque.limit"
SATURATION_KINDS = ("word", "acc", "align", "div0", "limit")

_C_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = {
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch", "typedef",
    "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex", "_Imaginary",
}


class IntermediateError(BadInputError):
    """A value that cannot be put into C; the message names the field."""


def c_identifier(name: str, field: str) -> str:
    """``name`` if it is a valid, non-reserved C identifier; else an error naming ``field``."""
    if not isinstance(name, str) or not _C_IDENTIFIER.match(name) or name in _C_KEYWORDS:
        raise IntermediateError(f"{field}: {name!r} is not a valid C identifier")
    if name.startswith("__") or re.match(r"^_[A-Z]", name):
        raise IntermediateError(f"{field}: {name!r} is reserved in C")
    return name


def signal_macro(signal: str) -> str:
    """C name of a signal: ``fast.gram_inverse.left`` -> ``FAST_GRAM_INVERSE_LEFT``."""
    return c_identifier(re.sub(r"[^A-Za-z0-9]", "_", signal).upper(), f"signal {signal!r}")


def int32_words(values, field: str):
    """Nested lists of int32 words, checked; anything else is an error naming ``field``."""
    if isinstance(values, list | tuple):
        return [int32_words(v, f"{field}[{i}]") for i, v in enumerate(values)]
    if isinstance(values, bool) or not isinstance(values, int):
        raise IntermediateError(f"{field}: expected an integer, got {values!r}")
    if not INT32_MIN <= values <= INT32_MAX:
        raise IntermediateError(f"{field}: {values} does not fit int32")
    return values


def _constant(value_frac, field: str) -> dict:
    value, frac = value_frac
    return {"value": int32_words(value, field), "frac": frac}


def build_intermediate(arm_name: str, arm_source: str, constants: ProgramConstants,
                       plan: ScalingPlan, options: dict, arm_digest: str | None = None) -> dict:
    """The JSON intermediate for one arm, its program constants and a scaling plan;
    ``arm_digest`` (``ArmSpec.digest()``) records which arm exactly."""
    program, signals, formats, name = _program_and_formats(AdaptiveProgram, constants, plan,
                                                           arm_name)
    n, m = constants.n, constants.m
    state = program.initial_state()
    left_pivot = {site: pivot_threshold(formats[f"{site}.left"])
                  for site in ("slow", "fast.gram_inverse")}
    p = program
    return {
        "version": INTERMEDIATE_VERSION,
        "arm": {"name": arm_name, "c_name": name, "source": arm_source, "digest": arm_digest},
        "options": options,
        "n": n, "m": m, "size": n + m, "bodies": len(constants.link_lengths),
        "regressor": constants.regressor,
        "chain_order": constants.chain_order,
        "endpoint_angle_bodies": constants.endpoint_angle_bodies,
        "formats": formats,
        "format_macros": {s: signal_macro(s) for s in formats},
        "signals": signals,
        "saturation_kinds": list(SATURATION_KINDS),
        "constants": {
            "link_length": {"value": int32_words([v for v, _ in p.c_lengths], "link_length"),
                            "frac": p.c_lengths[0][1]},
            "torque_period": _constant(p.c_torque_period, "torque_period"),
            "spring_regressor": {"value": [v for v, _ in p.c_spring],
                                 "frac": formats["const.spring_regressor"]},
            "damping_regressor": {"value": [v for v, _ in p.c_damping],
                                  "frac": formats["const.damping_regressor"]},
            "inv_period": _constant(p.c_inv_period, "inv_period"),
            "minus_two_inv_period": _constant(p.c_minus_two_inv_period, "minus_two_inv_period"),
            "minus_inv_period": _constant(p.c_minus_inv_period, "minus_inv_period"),
            "inv_forgetting": _constant(p.c_inv_forgetting, "inv_forgetting"),
            "bracket": {"value": [v for v, _ in p.c_bracket], "frac": p.c_bracket[0][1]},
            "inv_stiffness": {"value": [v for v, _ in p.c_inv_stiffness],
                              "frac": formats["const.inv_stiffness"]},
            "spring_t2": {"value": [v for v, _ in p.c_spring_t2],
                          "frac": formats["const.spring_t2"]},
            "fast_rhs1": {"value": [v for v, _ in p.c_rhs1], "frac": p.c_rhs1[0][1]},
            "fast_rhs2": {"value": [v for v, _ in p.c_rhs2], "frac": p.c_rhs2[0][1]},
            "pi_q29": {"value": PI_Q29, "frac": 29},
        },
        "held": {
            "p0": int32_words(p.v_p0, "p0"),
            "p_reset": int32_words(p.v_p_reset, "p_reset"),
            "one_phi": int32_words(p.v_one_phi, "one_phi"),
            "one_spring": int32_words(p.v_one_spring, "one_spring"),
            "one_denominator": int32_words(p.v_one_denominator, "one_denominator"),
            "torque_limit": int32_words(p.v_limits, "torque_limit"),
            "excitation": int32_words(p.v_excitation, "excitation"),
            "pivot_min": left_pivot,
        },
        "initial_state": {
            "theta_e": int32_words(state.theta_e, "theta_e"),
            "theta_c": int32_words(state.theta_c, "theta_c"),
            "covariance": int32_words(state.covariance, "covariance"),

            "setpoint": int32_words(state.setpoint_1, "setpoint"),
            "torque": int32_words(state.torque_1, "torque"),
        },
        "state_layout": [[field, list(shape)] for field, shape in state_layout(n, m)],
        "state_word_count": sum(_size(shape) for _, shape in state_layout(n, m)),
        "trig": _trig(),
    }


def _negated_back(constant):
    """(-word, frac) -> (word, frac): the C negates the product (T2_NEG)."""
    value, frac = constant
    return -value, frac


def _program_and_formats(program_class, constants, plan: ScalingPlan, arm_name: str):
    """The program on the plan's backend (its constants converted, none saturated), the
    signals, the formats and the arm's C name."""
    if plan.bits != 32:
        raise IntermediateError(f"plan.bits: firmware words are int32, the plan has {plan.bits}")
    backend = FixedBackend(plan.fracs(), bits=32)
    program = program_class(backend, constants)
    if backend.sat.total():
        raise IntermediateError(
            f"plan: constants do not fit their formats: {backend.sat.as_dict()}")
    signals = sorted(name for name in plan.entries if not name.startswith("const."))
    formats = {name: entry.frac_bits for name, entry in sorted(plan.entries.items())}
    for name, frac in formats.items():
        if not 0 <= frac <= 31:
            raise IntermediateError(f"plan.{name}.frac_bits: {frac} outside 0..31")
    name = c_identifier(re.sub(r"[^A-Za-z0-9]", "_", arm_name), "arm.name")
    return program, signals, formats, name


def _trig() -> dict:
    """The sine/cosine kernel's constants (trig.c)."""
    return {
        "frac": TRIG_FRAC, "half_sqrt2": trig.HALF_SQRT2, "z_shift": trig._Z_SHIFT,
        "sin_coeffs": list(trig.SIN_COEFFS), "cos_coeffs": list(trig.COS_COEFFS),
        "sin_shifts": list(trig._SIN_SHIFTS), "cos_shifts": list(trig._COS_SHIFTS),
        "sin_out_shift": trig._SIN_OUT_SHIFT, "cos_out_shift": trig._COS_OUT_SHIFT,
    }


def _size(shape) -> int:
    total = 1
    for dim in shape:
        total *= dim
    return total


def saturation_index(intermediate: dict, site: str) -> tuple[int, int]:
    """(signal index, kind index) of a Python SatCounter site in the C counter table."""
    kinds = intermediate["saturation_kinds"]
    signals = intermediate["signals"]
    if site in signals:
        return signals.index(site), kinds.index("word")
    base, _, kind = site.rpartition(".")
    if kind in kinds and base in signals:
        return signals.index(base), kinds.index(kind)
    raise IntermediateError(f"saturation site {site!r} has no counter in the firmware")


def check_arm(intermediate: dict, arm: ArmSpec, where: str) -> None:
    """An IntermediateError naming both arms when ``intermediate`` (of the firmware folder
    ``where``) was generated for another arm; an intermediate without a digest (older
    generations) is taken as it is."""
    recorded = intermediate.get("arm") or {}
    if recorded.get("digest") is None:
        return
    problem = arm.mismatch(recorded, f"firmware folder {where}")
    if problem is not None:
        raise IntermediateError(f"{problem}; generate one with: flexarm generate --arm ARM")


def build_physical_intermediate(arm_name: str, arm_source: str, constants, plan: ScalingPlan,
                                options: dict, arm_digest: str | None = None) -> dict:
    """The JSON intermediate of the physical program (``reference.fixed.physical``, the
    shipped law; ``constants``: its ``PhysicalConstants``): the same frame as
    ``build_intermediate``, with ``adaptation`` ("nominal": no estimator) choosing the
    templates."""
    from reference.fixed.physical.law import INV_PI_Q31, PhysicalProgram, physical_state_layout

    program, signals, formats, name = _program_and_formats(PhysicalProgram, constants, plan,
                                                           arm_name)
    n, m = constants.n, constants.m
    state = program.initial_state()
    model = program.model

    def group(pairs, field: str) -> dict:
        return {"value": int32_words([v for v, _ in pairs], field), "frac": pairs[0][1]}

    layout = physical_state_layout(n, m)
    estimator = {}
    if constants.estimator is not None:          # the shipped mode: the estimator's C too
        from reference.fixed.physical.estimator import firmware_constants, state_layout

        layout = layout + [("raw_1", (n + m,)), ("raw_2", (n + m,))] + [
            (f"est.{field}", shape) for field, shape in state_layout(n, m)]
        estimator = {
            "est": firmware_constants(program.estimator.program),
            "estimator_constants": {
                "fict_damping": group([_negated_back(v) for v in model.c_minus_fict_damping],
                                      "fict_damping"),
                "raw_rate": _constant(program.c_raw_rate, "raw_rate"),
                "raw_acc": _constant(program.c_raw_acc, "raw_acc"),
                "half": _constant(program.c_half, "half"),
                "one_phi_bias": int32_words(model.v_one_phi_bias, "one_phi_bias"),
            }}
    return {**estimator,
        "version": INTERMEDIATE_VERSION,
        "adaptation": constants.adaptation,
        "arm": {"name": arm_name, "c_name": name, "source": arm_source, "digest": arm_digest},
        "options": options,
        "n": n, "m": m, "size": n + m, "bodies": n + m, "theta_size": constants.theta_size,
        "chain_order": constants.model.chain_order,
        "body_of_x": model.order,
        "endpoint_angle_bodies": [n + m - 1] if n == 3 else [],
        "formats": formats,
        "format_macros": {s: signal_macro(s) for s in formats},
        "signals": signals,
        "saturation_kinds": list(SATURATION_KINDS),
        "constants": {
            "link_length": group(model.c_length, "link_length"),
            "com_distance": group(model.c_com, "com_distance"),
            "body_mass": group(model.c_mass, "body_mass"),
            "rotational": {"value": int32_words([[v for v, _ in row]
                                                 for row in model.c_rotational], "rotational"),
                           "frac": model.c_rotational[0][0][1]},
            "actuator_damping": group(model.c_damping, "actuator_damping"),
            "gravity": _constant(model.c_gravity, "gravity"),
            "stiffness": group(model.c_stiffness, "stiffness"),
            "bracket": group(program.c_bracket, "bracket"),
            "path_acc": group(program.c_path, "path_acc"),
            "slow_rate": group(program.c_slow_rate, "slow_rate"),
            "feedback_rate": group(program.c_feedback_rate, "feedback_rate"),
            "inv_period": _constant(program.c_inv_period, "inv_period"),
            "minus_inv_period": _constant(program.c_minus_inv_period, "minus_inv_period"),
            "feedback": group(program.c_feedback, "feedback"),
            "filter": group(program.c_filter, "filter"),
            "spring_t2": group(program.c_spring_t2, "spring_t2"),
            "fast_rhs1": group(program.c_rhs1, "fast_rhs1"),
            "fast_rhs2": group(program.c_rhs2, "fast_rhs2"),
            "pi_q29": {"value": PI_Q29, "frac": 29},
            "inv_pi_q31": {"value": INV_PI_Q31, "frac": 31},
        },
        "held": {
            "one_spring": int32_words(program.v_one_spring, "one_spring"),
            "one_jacobian": int32_words(model.v_one_jacobian, "one_jacobian"),
            "one_mass_solve": int32_words(1 << formats["phys.mass_solve.right"],
                                          "one_mass_solve"),
            "torque_limit": int32_words(program.v_limits, "torque_limit"),
            "pivot_min": {site: pivot_threshold(formats[f"{site}.left"])
                          for site in ("phys.jq_inverse", "phys.mass_solve", "phys.slow_solve",
                                       "fast.gram_inverse")},
        },
        "initial_state": {
            "setpoint": int32_words(state.setpoint_1, "setpoint"),
            "torque": int32_words(state.torque_1, "torque"),
        },
        "state_layout": [[field, list(shape)] for field, shape in layout],
        "state_word_count": sum(_size(shape) for _, shape in layout),
        "trig": _trig(),
    }
