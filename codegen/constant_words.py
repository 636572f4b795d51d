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
| ``int8s`` | an int8 array | each element widened to int32 |
| ``ints`` | an int array | each element as int32 |
| ``value`` | a macro or scalar | the value as int32 |

Each entry's ``unit`` is the C file whose (static) constant it is, and so which function sends
it: ``ctrl`` (ctrl.c, ``ctrl_constant_words`` itself), ``trig`` (trig.c,
``trig_constant_words``: the sine and cosine tables), ``est`` (estimator.c of the shipped
mode, ``est_constant_words``: the estimator's and the supervisor's constants);
``ctrl_constant_words`` sends the ``ctrl`` entries, then calls the others in that order. The
protocol's own macros and tables follow in the digest (``Protocol.constant_words``, digested by
``protocol_rx_init`` after these words).
"""

from __future__ import annotations

from dataclasses import dataclass

from .intermediate import as_json


@dataclass(frozen=True)
class ConstantEntry:
    """One constant: its C name, how ``ctrl_constant_words`` reads it, and its words."""

    name: str
    kind: str            # "words", "bytes", "int8s", "ints" or "value"
    words: tuple[int, ...]
    unit: str = "ctrl"   # the C file that holds it: "ctrl", "trig" or "est"

    @property
    def pointer(self) -> str:
        """The C expression of the first element (``words`` and ``bytes`` entries)."""
        return f"&{self.name}[0][0]" if self.name in _MATRICES else self.name


_MATRICES = ("EXCITATION", "THETA_E0", "ROTATIONAL", "ROW_ENTRY")


def _flat(values) -> list[int]:
    if isinstance(values, list | tuple):
        return [word for value in values for word in _flat(value)]
    return [int(values)]


def _value(name: str, word: int) -> ConstantEntry:
    return ConstantEntry(name, "value", (int(word),))


def _words(name: str, values) -> ConstantEntry:
    return ConstantEntry(name, "words", tuple(_flat(values)))


def constant_table(intermediate: dict) -> list[ConstantEntry]:
    """The constants of ``ctrl_config.h`` and ``ctrl_constants.h``, then those of trig.c and
    (shipped mode) estimator.c, rendered from ``intermediate``, in the order
    ``ctrl_constant_words`` sends them."""
    intermediate = as_json(intermediate)
    table = (_paper_table(intermediate) if intermediate.get("adaptation", "paper") == "paper"
             else _physical_table(intermediate))
    table += _trig_table(intermediate["trig"])
    if "est" in intermediate:
        table += estimator_table(intermediate["est"])
    return table


def _trig_table(trig: dict) -> list[ConstantEntry]:
    """trig.c's constants (``core/trig.c.j2``, ``trig.h``), in that file's order."""
    return [ConstantEntry("TRIG_FRAC", "value", (trig["frac"],), "trig"),
            ConstantEntry("TRIG_HALF_SQRT2", "value", (trig["half_sqrt2"],), "trig"),
            ConstantEntry("TRIG_TABLE", "words", tuple(trig["table"]), "trig")]


def estimator_table(est: dict) -> list[ConstantEntry]:
    """estimator.h's and estimator.c's constants (``core/physical/estimator.[ch].j2``), in
    those files' order; the values are the template's (``est`` of the intermediate)."""
    entries = est["entries"]
    rows = est["row_entries"]
    signals = est["signals"]

    def value(name: str, word: int) -> ConstantEntry:
        return ConstantEntry(name, "value", (int(word),), "est")

    def array(name: str, kind: str, values) -> ConstantEntry:
        return ConstantEntry(name, kind, tuple(_flat(values)), "est")

    state_words = (est["params"] + est["params"] ** 2 + 2 * est["rows"] + 2 * len(entries)
                   + est["params"] + 9)
    return [
        value("EST_N", est["n"]), value("EST_M", est["m"]), value("EST_ROWS", est["rows"]),
        value("EST_PARAMS", est["params"]), value("EST_ENTRIES", len(entries)),
        value("EST_STATE_WORDS", state_words),
        *[value(f"F_{name}", frac) for name, frac in est["formats"].items()],
        value("EST_SIGNALS", len(signals)),
        value("MEASURED_RUN", est["measured_run"]), value("WARMUP", est["warmup"]),
        value("COST_TOP_BIT", est["cost_top_bit"]), value("COST_FRAC_MAX", est["cost_frac_max"]),
        value("ROW_ENTRIES_MAX", 3),
        value("TWO_POLE", est["two_pole"]["value"]),
        value("MINUS_POLE_SQUARED", est["minus_pole_squared"]["value"]),
        value("F_FILTER_COEFF", est["two_pole"]["frac"]),
        array("RESIDUAL_GAIN", "words", est["residual_gain"]["value"]),
        value("F_RESIDUAL_GAIN", est["residual_gain"]["frac"][0]),
        array("ENTRY_GAIN", "words", est["entry_gain"]["value"]),
        array("ENTRY_GAIN_FRAC", "int8s", est["entry_gain"]["frac"]),
        array("RESIDUAL_NORM", "words", est["residual_norm"]["value"]),
        array("ENTRY_NORM", "words", est["entry_norm"]["value"]),
        value("F_NORM", est["residual_norm"]["frac"][0]),
        array("ENTRY_RAW_FRAC", "int8s", est["entry_raw_frac"]),
        array("ENTRY_COLUMN", "bytes", [e["column"] for e in entries]),
        array("ENTRY_SIGNAL", "bytes", [signals.index(name) for name in est["entry_signal"]]),
        array("ROW_COUNT", "bytes", [len(r) for r in rows]),
        array("ROW_ENTRY", "bytes", [(list(r) + [0, 0, 0])[:3] for r in rows]),
        array("LOWER", "words", est["lower"]), array("UPPER", "words", est["upper"]),
        value("ONE_COVARIANCE", est["one_covariance"]), value("FORGETTING", est["forgetting"]),
        value("INVERSE_FORGETTING", est["inverse_forgetting"]),
        value("ONE_FACTOR", est["one_factor"]), value("ONE_DENOMINATOR", est["one_denominator"]),
        value("AVERAGING", est["averaging"]["value"]),
        value("ONE_MINUS_AVERAGING", est["one_minus_averaging"]["value"]),
        value("ENGAGE", est["engage"]["value"]), value("RELEASE", est["release"]["value"]),
        value("BLEND", est["blend"]["value"]), value("F_SUPERVISOR", est["averaging"]["frac"]),
        value("ONE_ABOVE_RELEASE", est["one_above_release"]),
        value("ONE_BELOW_ENGAGE", est["one_below_engage"]),
        array("SCALE", "words", est["scale"]["value"]),
        array("BLEND_SCALE", "words", est["blend_scale"]["value"]),
        value("F_SCALE", est["scale"]["frac"][0]),
    ]


def _paper_table(intermediate: dict) -> list[ConstantEntry]:
    """The paper law's constants (``core/ctrl_config.h.j2``, ``core/ctrl_constants.h.j2``)."""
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
    """The shipped law's constants (``core/physical/constants.h.j2``), in that file's order
    (the estimator's own, static in ``estimator.c``: :func:`estimator_table`)."""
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
        value("PATH_SLEW", held["path_slew"]),
        value("OFFSET_FORCE_LIMIT", held["offset_force_limit"]),
        words("SETPOINT0", state["setpoint"]),
        words("HOLDING_TORQUE0", state["torque"]),
    ]
    if "estimator_constants" in intermediate:
        e = intermediate["estimator_constants"]
        table += [words("FICT_DAMPING", e["fict_damping"]["value"]),
                  value("RAW_RATE", e["raw_rate"]["value"]),
                  value("RAW_ACC", e["raw_acc"]["value"]),
                  value("HALF", e["half"]["value"]),
                  value("ONE_EST_RAW_PHI_BIAS", e["one_phi_bias"]),
                  value("SPIKE_LIMIT", e["spike_limit"])]
    return table


def constant_words(intermediate: dict) -> list[int]:
    """Every word ``ctrl_constant_words`` sends, in order."""
    return [word for entry in constant_table(intermediate) for word in entry.words]


def constants_digest(intermediate: dict) -> int:
    """STATUS page CONSTANTS of a firmware built from ``intermediate``: CRC-32 (zlib) of
    :func:`constant_words` then its protocol's ``Protocol.constant_words``, each int32
    little-endian, with the safe state's macros folded in (``codegen.safe_state.fold_digest``:
    the CRC-32 of that digest and every macro of ``safe_state_config.h``);
    ``Protocol.constants_digest`` of the protocol it is rendered with."""
    from .protocol import describe_protocol  # imports this module: here, not at the top

    return describe_protocol(intermediate["n"], intermediate["m"],
                             endpoint_frac=intermediate["formats"]["endpoint"],
                             torque_frac=intermediate["formats"]["torque"],
                             identity=intermediate).constants_digest
