"""What a firmware restart keeps of the controller: the retained words (the estimator's
learning state), taken from and put back into a program's state in the order of the C's
``ctrl_retained_words`` (firmware_templates/retain/ctrl_retain.c.j2), and the record's age rule.

- the shipped law (``PhysicalState`` with an estimator): u (the normalised estimate), P_n
  (its covariance), the theta applied, the supervisor's costs J_nom, J_est, their shared
  fraction and its choice; the filters, sample counts and counters start afresh (the first
  step after a restart seeds them, as after a safe state);
- the nominal law: nothing (it learns nothing);
- the paper's law (``ProgramState``): Theta_E, Theta_c, P and the last E the solve accepted.
"""

from __future__ import annotations

#: a record more than this many steps older than the first step after a restart is not
#: loaded (retain.h RETAIN_MAX_AGE_STEPS: 1 s at T = 5 ms); step indices modulo 2^16
MAX_AGE_STEPS = 200
STEP_MASK = 0xFFFF
#: retain.h's verdicts (RETAIN_NO_STORAGE = 0 ...), as retain_verdict_name spells them
VERDICTS = ("no-storage", "nothing-kept", "empty", "bad-crc", "other-version", "other-plan",
            "pending", "too-old", "restored")

_ESTIMATOR_VECTORS = ("theta_normalized", "covariance", "theta_applied")
_ESTIMATOR_SCALARS = ("cost_nominal", "cost_estimate", "cost_frac", "using_estimate")
_PAPER_FIELDS = ("theta_e", "theta_c", "covariance", "last_good_e")


def _flat(value) -> list:
    if isinstance(value, list):
        return [w for item in value for w in _flat(item)]
    return [value]


def _fill(shape_like, words: list, at: int):
    """``shape_like``'s nesting filled from ``words[at:]``; (the copy, the index after it)."""
    if isinstance(shape_like, list):
        out = []
        for item in shape_like:
            value, at = _fill(item, words, at)
            out.append(value)
        return out, at
    return words[at], at + 1


def _parts(state) -> tuple[object, tuple[str, ...], tuple[str, ...]]:
    """(the object holding the retained fields, its list fields, its scalar fields)."""
    extra = getattr(state, "extra", None)
    if extra is not None:
        estimator = extra.get("estimator")
        if estimator is None:
            return None, (), ()
        return estimator, _ESTIMATOR_VECTORS, _ESTIMATOR_SCALARS
    return state, _PAPER_FIELDS, ()


def retained_words(state) -> list[int]:
    """The words ``ctrl_retained_words`` gives for ``state`` (a program state)."""
    owner, vectors, scalars = _parts(state)
    if owner is None:
        return []
    words = [w for name in vectors for w in _flat(getattr(owner, name))]
    return words + [getattr(owner, name) for name in scalars]


def restore(state, words: list[int]) -> None:
    """``ctrl_restore``: ``words`` (as :func:`retained_words` gave them) back into ``state``,
    which has just been initialised; the shipped law applies the restored theta at once."""
    owner, vectors, scalars = _parts(state)
    expected = len(retained_words(state))
    if len(words) != expected:
        raise ValueError(f"restore: {len(words)} words, this law keeps {expected}")
    at = 0
    for name in vectors:
        value, at = _fill(getattr(owner, name), list(words), at)
        setattr(owner, name, value)
    for name in scalars:
        setattr(owner, name, words[at])
        at += 1
    if owner is not state and owner is not None:
        state.theta_applied = list(owner.theta_applied)


def young_enough(record_step: int, first_step: int) -> bool:
    """retain_first_step's rule: the record taken after step ``record_step`` is loaded at a
    first step ``first_step`` at most :data:`MAX_AGE_STEPS` later (modulo 2^16)."""
    return (first_step - record_step) & STEP_MASK <= MAX_AGE_STEPS
