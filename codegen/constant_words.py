"""Every constant the controller firmware holds, as int32 words: what ``ctrl_constant_words``
sends (in this order) and what :func:`constants_digest` digests.

One table (:func:`constant_table`) serves both sides: the template ``core/ctrl_constant_words
.c.j2`` emits one ``put_*`` line per entry, naming the C constant itself (the array or macro
that ``ctrl.c`` computes with), and the plant computes the expected digest from the entry's
words, taken from the intermediate the firmware was generated from. A constant that never
enters the state (``TORQUE_LIMIT``, ``BRACKET``, a Q format, ...) changed by one LSB in the
binary therefore changes the digest the firmware sends on STATUS page CONSTANTS, and the plant
refuses the peer (:func:`codegen.protocol.check_peer_digest`).

| entry kind | C | words |
|---|---|---|
| ``words`` | an int32 array (``&A[0][0]`` for a matrix) | its elements, row by row |
| ``bytes`` | a uint8 array | each element widened to int32 |
| ``value`` | a macro or scalar | the value as int32 |
"""

from __future__ import annotations

from dataclasses import dataclass

from .intermediate import as_json


@dataclass(frozen=True)
class ConstantEntry:
    """One constant: its C name, how ``ctrl_constant_words`` reads it, and its words."""

    name: str
    kind: str            # "words", "bytes" or "value"
    words: tuple[int, ...]

    @property
    def pointer(self) -> str:
        """The C expression of the first element (``words`` and ``bytes`` entries)."""
        return f"&{self.name}[0][0]" if self.name in _MATRICES else self.name


_MATRICES = ("EXCITATION", "THETA_E0", "ROTATIONAL")


def _flat(values) -> list[int]:
    if isinstance(values, list | tuple):
        return [word for value in values for word in _flat(value)]
    return [int(values)]


def _value(name: str, word: int) -> ConstantEntry:
    return ConstantEntry(name, "value", (int(word),))


def _words(name: str, values) -> ConstantEntry:
    return ConstantEntry(name, "words", tuple(_flat(values)))


def constant_table(intermediate: dict) -> list[ConstantEntry]:
    """The constants of ``ctrl_config.h`` and ``ctrl_constants.h`` rendered from
    ``intermediate``, in the order ``ctrl_constant_words`` sends them."""
    intermediate = as_json(intermediate)
    if intermediate.get("adaptation", "paper") != "paper":
        return _physical_table(intermediate)
    c, held, state = intermediate["constants"], intermediate["held"], intermediate["initial_state"]
    n = intermediate["n"]
    excitation = held["excitation"]
    width = max(len(row) for row in excitation)
    value, words = _value, _words

    table = [
        value("CTRL_N", n), value("CTRL_M", intermediate["m"]),
        value("CTRL_SIZE", intermediate["size"]), value("CTRL_BODIES", intermediate["bodies"]),
        value("CTRL_REGRESSOR_ZOH", 1 if intermediate["regressor"] == "zoh" else 0),
        value("CTRL_ENDPOINT_ANGLES", len(intermediate["endpoint_angle_bodies"])),
        value("CTRL_STATE_WORDS", intermediate["state_word_count"]),
        value("CTRL_EXCITATION_MAX_PERIOD", width),
        *[value(f"F_{intermediate['format_macros'][name]}", frac)
          for name, frac in intermediate["formats"].items()],
        ConstantEntry("CHAIN_ORDER", "bytes", tuple(intermediate["chain_order"])),
    ]
    if intermediate["endpoint_angle_bodies"]:
        table.append(ConstantEntry("ENDPOINT_ANGLE_BODIES", "bytes",
                                   tuple(intermediate["endpoint_angle_bodies"])))
    table += [
        words("LINK_LENGTH", c["link_length"]["value"]),
        value("F_LINK_LENGTH", c["link_length"]["frac"]),
        value("TORQUE_PERIOD", c["torque_period"]["value"]),
        value("F_TORQUE_PERIOD", c["torque_period"]["frac"]),
        words("SPRING_REGRESSOR", c["spring_regressor"]["value"]),
        value("F_SPRING_REGRESSOR", c["spring_regressor"]["frac"]),
        words("DAMPING_REGRESSOR", c["damping_regressor"]["value"]),
        value("F_DAMPING_REGRESSOR", c["damping_regressor"]["frac"]),
        value("INV_PERIOD", c["inv_period"]["value"]),
        value("MINUS_TWO_INV_PERIOD", c["minus_two_inv_period"]["value"]),
        value("MINUS_INV_PERIOD", c["minus_inv_period"]["value"]),
        value("F_INV_PERIOD", c["inv_period"]["frac"]),
        value("INV_FORGETTING", c["inv_forgetting"]["value"]),
        value("F_INV_FORGETTING", c["inv_forgetting"]["frac"]),
        words("BRACKET", c["bracket"]["value"]),
        value("F_BRACKET_COEFF", c["bracket"]["frac"]),
        words("INV_STIFFNESS", c["inv_stiffness"]["value"]),
        value("F_INV_STIFFNESS", c["inv_stiffness"]["frac"]),
        words("SPRING_T2", c["spring_t2"]["value"]),
        value("F_SPRING_T2", c["spring_t2"]["frac"]),
        value("FAST_RHS1_GAIN", c["fast_rhs1"]["value"][0]),
        value("FAST_RHS1_OFFSET", c["fast_rhs1"]["value"][1]),
        value("FAST_RHS2_GAIN", c["fast_rhs2"]["value"][0]),
        value("FAST_RHS2_OFFSET", c["fast_rhs2"]["value"][1]),
        value("F_FAST_RHS", c["fast_rhs1"]["frac"]),
        value("PI_Q29", c["pi_q29"]["value"]),
        value("P0_COVARIANCE", held["p0"]),
        value("P_RESET_COVARIANCE", held["p_reset"]),
        value("ONE_REGRESS_PHI", held["one_phi"]),
        value("ONE_FAST_SPRING", held["one_spring"]),
        value("ONE_RLSE_DENOMINATOR", held["one_denominator"]),
        value("PIVOT_MIN_SLOW", held["pivot_min"]["slow"]),
        value("PIVOT_MIN_GRAM", held["pivot_min"]["fast.gram_inverse"]),
        words("TORQUE_LIMIT", held["torque_limit"]),
        ConstantEntry("EXCITATION_PERIOD", "bytes", tuple(len(row) for row in excitation)),
        # the C array is CTRL_N x CTRL_EXCITATION_MAX_PERIOD, shorter rows zero-filled
        words("EXCITATION", [list(row) + [0] * (width - len(row)) for row in excitation]),
        words("THETA_E0", state["theta_e"]),
        words("THETA_C0", state["theta_c"]),
        words("SETPOINT0", state["setpoint"]),
        words("HOLDING_TORQUE0", state["torque"]),
    ]
    return table


def _physical_table(intermediate: dict) -> list[ConstantEntry]:
    """The shipped law's constants (``core/physical/constants.h.j2``), in that file's order.
    The estimator's own constants live in ``estimator.c`` and are not in this table (yet)."""
    c, held, state = intermediate["constants"], intermediate["held"], intermediate["initial_state"]
    value, words = _value, _words
    table = [
        value("CTRL_N", intermediate["n"]), value("CTRL_M", intermediate["m"]),
        value("CTRL_SIZE", intermediate["size"]), value("CTRL_BODIES", intermediate["bodies"]),
        value("CTRL_ENDPOINT_ANGLES", len(intermediate["endpoint_angle_bodies"])),
        value("CTRL_THETA", intermediate["theta_size"]),
        value("CTRL_STATE_WORDS", intermediate["state_word_count"]),
        *[value(f"F_{intermediate['format_macros'][name]}", frac)
          for name, frac in intermediate["formats"].items()],
        ConstantEntry("CHAIN_ORDER", "bytes", tuple(intermediate["chain_order"])),
        ConstantEntry("BODY_OF_X", "bytes", tuple(intermediate["body_of_x"])),
    ]
    if intermediate["endpoint_angle_bodies"]:
        table.append(ConstantEntry("ENDPOINT_ANGLE_BODIES", "bytes",
                                   tuple(intermediate["endpoint_angle_bodies"])))
    arrays = (("LINK_LENGTH", "link_length"), ("COM_DISTANCE", "com_distance"),
              ("BODY_MASS", "body_mass"), ("ROTATIONAL", "rotational"),
              ("ACTUATOR_DAMPING", "actuator_damping"), ("STIFFNESS0", "stiffness"),
              ("SPRING_T2", "spring_t2"), ("BRACKET", "bracket"), ("PATH_ACC", "path_acc"),
              ("SLOW_RATE", "slow_rate"), ("FEEDBACK_RATE", "feedback_rate"),
              ("FEEDBACK", "feedback"), ("FILTER", "filter"))
    table += [words(name, c[key]["value"]) for name, key in arrays]
    table += [
        value("GRAVITY", c["gravity"]["value"]),
        value("INV_PERIOD", c["inv_period"]["value"]),
        value("MINUS_INV_PERIOD", c["minus_inv_period"]["value"]),
        value("FAST_RHS1_GAIN", c["fast_rhs1"]["value"][0]),
        value("FAST_RHS1_OFFSET", c["fast_rhs1"]["value"][1]),
        value("FAST_RHS2_GAIN", c["fast_rhs2"]["value"][0]),
        value("FAST_RHS2_OFFSET", c["fast_rhs2"]["value"][1]),
        value("PI_Q29", c["pi_q29"]["value"]), value("INV_PI_Q31", c["inv_pi_q31"]["value"]),
        value("ONE_FAST_SPRING", held["one_spring"]),
        value("ONE_PHYS_JACOBIAN", held["one_jacobian"]),
        value("ONE_MASS_SOLVE", held["one_mass_solve"]),
        value("PIVOT_MIN_JQ", held["pivot_min"]["phys.jq_inverse"]),
        value("PIVOT_MIN_MASS", held["pivot_min"]["phys.mass_solve"]),
        value("PIVOT_MIN_SLOW_SOLVE", held["pivot_min"]["phys.slow_solve"]),
        value("PIVOT_MIN_GRAM", held["pivot_min"]["fast.gram_inverse"]),
        words("TORQUE_LIMIT", held["torque_limit"]),
        words("SETPOINT0", state["setpoint"]),
        words("HOLDING_TORQUE0", state["torque"]),
    ]
    if "estimator_constants" in intermediate:
        e = intermediate["estimator_constants"]
        table += [words("FICT_DAMPING", e["fict_damping"]["value"]),
                  value("RAW_RATE", e["raw_rate"]["value"]),
                  value("RAW_ACC", e["raw_acc"]["value"]),
                  value("HALF", e["half"]["value"]),
                  value("ONE_EST_RAW_PHI_BIAS", e["one_phi_bias"])]
    return table


def constant_words(intermediate: dict) -> list[int]:
    """Every word ``ctrl_constant_words`` sends, in order."""
    return [word for entry in constant_table(intermediate) for word in entry.words]


def constants_digest(intermediate: dict) -> int:
    """CRC-32 (zlib) of :func:`constant_words`, each int32 little-endian: STATUS page
    CONSTANTS of a firmware built from ``intermediate``."""
    from .protocol import state_digest

    return state_digest(constant_words(intermediate))
