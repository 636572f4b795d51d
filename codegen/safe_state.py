"""The safe state's constants, written once: the generated C header of the shared safe-state unit
(``firmware_templates/safe_state/``), the host firmware's command line defaults and the
firmware model (``hil.session.FirmwareModel``, ``hil.firmware``) all read them from here.

=========================  =====  ==============================================================
constant                   value  meaning
=========================  =====  ==============================================================
SAFE_RAMP_PERIODS          20     periods over which SAFE_STATE ramps the held torque to zero
                                  (100 ms at T = 5 ms): e = hold x left / 20
DEFAULT_RECOVER_AFTER      5      healthy steps in a row that end SAFE_STATE (the authority's
                                  full scale N of the blend e + (u - e) a / N); 0 latches
MAX_RECOVER_AFTER          65535  the largest ``--recover-after`` (the blend's int64 products)
FROZEN_PERIODS             16     a measured signal bit-identical for this many consecutive
                                  periods while the commanded path moves is a sensor fault
=========================  =====  ==============================================================

Why FROZEN_PERIODS = 16 (measured 2026-12-17 on the firmware model, shipped law, nominal plant,
the whole 6 s path, a period counted only when the setpoint moved): with 12-bit encoders
(1.53 mrad a count) the longest legitimate run of one joint word is 12 periods on the paper arm
and 11 on the three-link arm (at the ends of the trapezoidal profile and at a joint's turning
point, where the joint moves less than a count over many periods); 14-bit encoders change every
period or two.  The deflections (strain gauges, the same quantum) sit still much longer at a
steady speed: 13 periods on the paper arm, 33 on the three-link arm, so the check watches the
joint encoders only (``FROZEN_SIGNALS`` = the N joint angles); a stuck deflection is the
estimator's robustness, not this check's.  16 periods (80 ms) is above every joint run measured
on the nominal and robustness plants (``tests/test_safe_state.py`` measures them) and short enough
that a stuck joint encoder is caught before the law has pushed the arm far (see the README,
"Faults and the safe state").
"""

from __future__ import annotations

from enum import IntEnum

SAFE_RAMP_PERIODS = 20
DEFAULT_RECOVER_AFTER = 5
MAX_RECOVER_AFTER = 65535
FROZEN_PERIODS = 16


class SafeReason(IntEnum):
    """Why the firmware last entered SAFE_STATE (STATUS page SAFETY, ``safe_reason``)."""

    NONE = 0             # never since start-up
    MISSING = 1          # PROTOCOL_SAFE_AFTER_MISSING missing periods in a row
    LOST_SEQUENCE = 2    # the step rule lost the sequence (resyncs)
    FROZEN_SIGNAL = 3    # a joint encoder word bit-identical for FROZEN_PERIODS moving periods


def constant_macros() -> list[tuple[str, int]]:
    """(name, value) of every macro of ``safe_state_config.h``, in that file's order."""
    return [("SAFE_RAMP_PERIODS", SAFE_RAMP_PERIODS),
            ("SAFE_DEFAULT_RECOVER_AFTER", DEFAULT_RECOVER_AFTER),
            ("SAFE_MAX_RECOVER_AFTER", MAX_RECOVER_AFTER),
            ("SAFE_FROZEN_PERIODS", FROZEN_PERIODS),
            *((f"SAFE_REASON_{r.name}", int(r)) for r in SafeReason)]


def template_context() -> dict:
    """What ``firmware_templates/safe_state/safe_state_config.h.j2`` is rendered with."""
    return {"macros": constant_macros()}
