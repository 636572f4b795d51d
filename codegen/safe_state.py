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
FROZEN_PERIODS             32     a measured signal bit-identical for this many consecutive
                                  periods while the commanded path moves is a sensor fault
FROZEN_MOTION_WORDS        2^21   ... and sooner when the motion its last rate predicts over
                                  those periods, |last change| x periods / gap (binary-angle
                                  words; 3.1 mrad, 2 counts of a 12-bit encoder), exceeds this
BRIDGE_PERIODS             20     an outage of at most this many lost periods is bridged when
                                  complete steps return: the controller goes on through its gap
                                  guard with full authority (no seed, no blend); a longer one
                                  (or a frozen word) seeds it and blends it in over N steps
=========================  =====  ==============================================================

Why FROZEN_PERIODS = 32 (160 ms; measured 2026-12-17 on the firmware model of the shipped law,
the whole 6 s path, 12-bit encoders of 1.53 mrad a count, a period counted when the setpoint
moved): a 14-16-bit encoder on the moving arm changes every period or two, but on the slow
stretches (the ends of the trapezoidal profile, a joint's turning point, a joint that the path
hardly uses) a 12-bit joint word legitimately stays the same: at most 12 periods on the paper
arm (nominal and five robustness plants: payload 0.5-2.2 kg, Ks x0.5-1.5, Kd 0.3-1.7, noise
3e-6-8e-5 rad), 11 on the nominal three-link arm and 16 and 18 on two of its five perturbed
plants (payload 1.1 and 2.4 kg, Ks x1.2).  A speed floor on the setpoint (counting only periods
in which it moved by 0.05-0.5 mm) did not shorten those runs, so K is set well above them.  The
deflections (the same quantum) sit still longer at a steady speed (33 periods on the three-link
arm), so the check watches the N joint encoders only; a stuck deflection is the estimator's
robustness (40 stuck steps measured at 3.6-4.8 mm, 400 at 26.8 mm).  The law reacts to a
frozen joint word at its first repeat (the torque saturates within a period), so K periods cost
the arm too much: FROZEN_MOTION_WORDS finds a word frozen on the moving arm within a few
periods (a 12-bit count held for more than twice its last interval; the 12-bit runs above do
not trip it); see the README, "Faults and the safe state".
"""

from __future__ import annotations

from enum import IntEnum

SAFE_RAMP_PERIODS = 20
DEFAULT_RECOVER_AFTER = 5
MAX_RECOVER_AFTER = 65535
FROZEN_PERIODS = 32
FROZEN_MOTION_WORDS = 2**21
BRIDGE_PERIODS = 20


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
            ("SAFE_FROZEN_MOTION_WORDS", FROZEN_MOTION_WORDS),
            ("SAFE_BRIDGE_PERIODS", BRIDGE_PERIODS),
            *((f"SAFE_REASON_{r.name}", int(r)) for r in SafeReason)]


def fold_digest(digest: int, macros: list[tuple[str, int]] | None = None) -> int:
    """safe_state.c's safe_state_digest(): the CONSTANTS digest with the safe state's macros
    folded in, CRC-32 (zlib) of the int32 words [``digest``, every macro of
    ``safe_state_config.h`` in its order], little-endian (``macros``: those of another build,
    default :func:`constant_macros`).  A safe-state constant changed by one moves the digest
    the firmware sends on STATUS page CONSTANTS, so the plant refuses a peer built with
    another safe state."""
    import zlib

    words = [digest, *(value for _, value in (macros or constant_macros()))]
    return zlib.crc32(b"".join((int(w) & 0xFFFFFFFF).to_bytes(4, "little") for w in words))


def template_context() -> dict:
    """What ``firmware_templates/safe_state/safe_state_config.h.j2`` is rendered with."""
    return {"macros": constant_macros()}
