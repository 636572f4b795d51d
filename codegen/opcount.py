"""Operation counts of one control step, per part of the paper's Table 1.

Counts the multiplications (and divisions) and additions the integer program performs, by
running it on ``CountingBackend``: every product in a ``lincomb`` is one multiplication, every
term after the first one addition, a division one multiplication; sin/cos count their Horner
steps. Parts follow Table 1: kinematics (2.3), RLSE (4.1)-(4.6), inversion of E (here the solve
E x = w that stands for it), control law (4.7)-(4.8) with the fast gains (3.8). Table 1's
formulas are given beside (erratum 8: the total multiplications read 3 n^2 m, not 3 n^3 m).
"""

from __future__ import annotations

from collections import Counter

from reference.fixed.backend import FixedBackend
from reference.fixed.program import AdaptiveProgram, ProgramConstants

PARTS = ("kinematics", "rlse", "inversion", "control law")

#: sin/cos of one angle: Horner steps of the sine (6) and cosine (6), plus the squaring
TRIG_MULTIPLICATIONS, TRIG_ADDITIONS = 13, 12


def part_of(site: str) -> str:
    if site in ("endpoint", "deflection"):
        return "kinematics"
    if site.startswith(("regress_", "rlse.", "theta_", "covariance")):
        return "rlse"
    if site.startswith("slow."):
        return "inversion"
    return "control law"


class CountingBackend(FixedBackend):
    """FixedBackend that tallies multiplications and additions per part."""

    def __init__(self, fracs, bits: int = 32):
        super().__init__(fracs, bits)
        self.multiplications: Counter = Counter()
        self.additions: Counter = Counter()

    def part(self, site: str | None) -> str:
        """The part an operation at ``site`` (None: sin/cos) belongs to."""
        return "kinematics" if site is None else part_of(site)

    def lincomb(self, site, terms):
        part = self.part(site)
        self.multiplications[part] += sum(1 for term in terms if len(term) == 4)
        self.additions[part] += len(terms) - 1
        return super().lincomb(site, terms)

    def divide(self, site, num, fnum, den, fden):
        self.multiplications[self.part(site)] += 1
        return super().divide(site, num, fnum, den, fden)

    def sin_cos(self, angle):
        part = self.part(None)
        self.multiplications[part] += TRIG_MULTIPLICATIONS
        self.additions[part] += TRIG_ADDITIONS
        return super().sin_cos(angle)


def table1(n: int, m: int) -> dict[str, tuple[float, float]]:
    """(additions, multiplications) per part from the paper's Table 1 (total with erratum 8)."""
    rows = {
        "kinematics": (n * n + 30 * n + 31 * m + n * m, n * n + 39 * n + 39 * m + n * m),
        "rlse": (3.5 * n * n + 3.5 * m * m + 7.5 * n + 8.5 * m + 7 * n * m + 2,
                 4 * n * n + 4 * m * m + 11 * n + 12 * m + 8 * n * m + 6),
        "inversion": (n**3 + n * n + m**3 + m * m + 3 * n * n * m + 3 * m * m * n + 2 * n * m,
                      n**3 + n + m**3 + m + 3 * n * n * m + 3 * m * m * n),
        "control law": (n * n + 13 * n + 2 * m + n * m, n * n + 6 * n + 4 * m + n * m),
    }
    rows["total"] = (sum(r[0] for r in rows.values()), sum(r[1] for r in rows.values()))
    return rows


def count_step(constants: ProgramConstants, fracs: dict[str, int], inputs) -> dict:
    """Average operations per step over ``inputs`` (integer q, delta, setpoint per step)."""
    backend = CountingBackend(fracs)
    return _average(AdaptiveProgram(backend, constants), backend, inputs, PARTS)


#: the parts of the shipped law's step (reference/fixed/physical), by the code that asks for
#: the operation, innermost first: the estimator and supervisor, their inputs (the model's
#: residual and regressor at t_{k-1}), kinematics, the bulk model at the present state, the law
PHYSICAL_PARTS = ("kinematics", "model", "estimator inputs", "estimator", "control law")
_PRIORITY = ("estimator", "estimator inputs", "kinematics", "model")


class PhysicalCountingBackend(CountingBackend):
    """``CountingBackend`` for the shipped law: the part is that of the program's call being
    made (``PHYSICAL_PARTS``); ``watch`` marks which of the program's calls make up which."""

    def __init__(self, fracs, bits: int = 32):
        super().__init__(fracs, bits)
        self.active: Counter = Counter()

    def part(self, site: str | None) -> str:
        return next((part for part in _PRIORITY if self.active[part]), "control law")

    def watch(self, owner, names, part: str) -> None:
        """Count what ``owner``'s methods ``names`` compute as ``part`` (and what they call,
        unless it belongs to an earlier part of ``_PRIORITY``)."""
        for name in names:
            method = getattr(owner, name)

            def counted(*args, _method=method, **kwargs):
                self.active[part] += 1
                try:
                    return _method(*args, **kwargs)
                finally:
                    self.active[part] -= 1

            setattr(owner, name, counted)


def count_physical_step(constants, fracs: dict[str, int], inputs) -> dict:
    """Average operations per step of the shipped law's program (``PhysicalProgram`` with the
    estimator its constants carry) over ``inputs``, by ``PHYSICAL_PARTS``."""
    from reference.fixed.physical.law import PhysicalProgram

    backend = PhysicalCountingBackend(fracs)
    program = PhysicalProgram(backend, constants)
    backend.watch(program, ("kinematics",), "kinematics")
    backend.watch(program, ("estimator_step",), "estimator inputs")
    backend.watch(program.model, [name for name in dir(program.model)
                                  if not name.startswith("_")
                                  and callable(getattr(program.model, name))], "model")
    if program.estimator is not None:
        backend.watch(program.estimator, ("start", "update", "gap", "reseed"), "estimator")
    return _average(program, backend, inputs, PHYSICAL_PARTS)


def _average(program, backend, inputs, parts) -> dict:
    state = program.initial_state()
    steps = 0
    for q, delta, setpoint in inputs:
        program.step(state, q, delta, setpoint)
        steps += 1
    rows = {part: (backend.additions[part] / steps, backend.multiplications[part] / steps)
            for part in parts}
    rows["total"] = (sum(r[0] for r in rows.values()), sum(r[1] for r in rows.values()))
    return rows
