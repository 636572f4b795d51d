"""The integer program's step specialised to its plan: the plain step traced into straight lines.

``StraightLineProgram`` wraps a program on a ``FixedBackend`` (``AdaptiveProgram``,
``PhysicalProgram``); the plain program stays the specification and runs every step the fast
path cannot. The fast path is the plain program's own step run once on symbolic words
(``Word``: every state word and input is a name), on a backend (``TracingBackend``) that writes
each operation as Python with its formats, shifts and constants filled in: no term lists, no
loops, no lookups of formats. Each decision the step takes on a word (a pivot, a reset, a
clamp, a counter, a table index) is recorded as a guard. The paths seen are merged into one
tree of guards and compiled (1, 2, 4, 8... paths at once, later ones in batches; at most
``MAX_PATHS`` paths and ``MAX_LOCALS`` locals), shared by every wrapper of the same program,
plan and constants.

Every sum keeps ``qformat.lincomb``'s checks: each aligned term and each partial sum in int64,
the rounded result in the word, each written only where the operands' intervals (words checked
once, constants, sin/cos in Q1.30, the intervals of earlier results) do not already prove it; a
decision the intervals decide is not a guard, a result they hold to one value is a constant. A
check is ``x.bit_length() >= bits`` (one call; it also bails on -2^(bits-1), which fits: the
plain program then runs that step). The sums are written on small integers where that is exact:
zero terms left out, a power of two common to every term divided out, terms the rounding shift
divides added after it, a negation taken into the coefficient. When a check fails (the
specification would saturate there), a guard goes the way no recorded path went, a helper
meets a case it does not handle (a quotient that saturates, a zero divisor), or the state has
another shape than the path was recorded on, the fast path returns nothing and the plain
program runs the step from the untouched state (its path, when nothing in it saturated outside
a clamp, is recorded). So a step returns the plain program's torques, state words and
saturation counts either way (``tests/test_straight_line.py`` compares the two over closed
loops and saturating operands).

Only ``flexarm bench --suite fixed`` runs it. A closed loop run once does not gain from it
under the shipped law: one 1,201-step ``Scenario.run`` (plant included, CPU s, load 8.7) took
2.6 s on the plain program and 4.6 s with the straight-line step in a fresh process (its 25
paths traced and compiled on the way), 0.7 s on a second run of the same plan; under the
paper's law 0.83 s, 0.72 s and 0.79 s (the plant's share dominates). So ``ProgramController``
(simulate, compare) keeps the plain program.
"""

from __future__ import annotations

import copy
import dataclasses
import re

from ..errors import RunFailedError
from . import qformat, trig
from .backend import PI_Q29, FixedBackend
from .program import TRIG_FRAC
from .qformat import INT64_MAX, INT64_MIN, SatCounter

#: at most this many paths are compiled per state shape (then new paths run the plain program)
MAX_PATHS = 48
#: locals of the compiled step at most: a frame larger than CPython's 16 KB data-stack chunk
#: (2,048 pointers, with the stack) gets a chunk of its own on every call (measured: 170 us a
#: step at 2,616 locals)
MAX_LOCALS = 1900
#: once the paths are not a power of two, new ones are compiled after this many plain steps
COMPILE_WAIT = 24
#: two-way guards along one path at most (Python's parser nests blocks to about 100 levels)
MAX_NESTING = 60
#: program attributes a step may write before reading them in the same step (not state)
STEP_TEMPORARIES = frozenset({"_angles_now"})
#: compiled steps by their source (the same plan and paths compile once per process)
_CODE: dict = {}
#: the recorded paths of each program, plan and constants (``StraightLineProgram``)
_SHARED: dict = {}
MAX_CACHED = 64


class TraceAbort(RunFailedError):
    """The step cannot be recorded as straight-line code (it runs on the plain program; caught
    there, never a user's error: under RunFailedError should it ever escape)."""


class _Trace:
    """One step's record: lines, guards (condition, outcome) and saturation hits, in order."""

    def __init__(self):
        self.events: list[tuple] = []
        self.count = 0
        #: the words computed so far by their expression (every name but ``_s`` is assigned
        #: once: the same expression is the same value, computed once)
        self.memo: dict[str, object] = {}

    def name(self) -> str:
        self.count += 1
        return f"v{self.count}"

    def line(self, text: str) -> None:
        self.events.append(("l", text))

    def new(self, value: int, expr: str, span: Span = None) -> Word:
        """A word computed by ``expr``; ``span``: the interval (lo, hi) it provably stays in
        (None: unknown); the word already computed by the same expression, if any."""
        word = self.memo.get(expr)
        if word is None:
            name = self.name()
            self.line(f"{name} = {expr}")
            word = self.memo[expr] = Word(self, value, name, span)
        return word

    def guard(self, condition: str, outcome: bool) -> bool:
        self.events.append(("g", condition, bool(outcome)))
        return outcome

    def fits(self, name: str, bits: int = 64) -> None:
        """Bail out unless ``name`` is in the signed ``bits``-bit range (where ``qformat``
        would saturate and count). Written as ``bit_length``: one call, cheaper than two
        comparisons with wide constants; it also bails on -2^(bits-1) itself, which fits (the
        plain program then computes that step)."""
        self.line(f"if {name}.bit_length() >= {bits}: return None")


#: an interval (lo, hi) of integers a value provably stays in; None: unknown
Span = "tuple[int, int] | None"
INT64_SPAN = (INT64_MIN + 1, INT64_MAX)


def _code(value) -> str:
    """A word's name or an integer literal (parenthesised when negative)."""
    if isinstance(value, Word):
        return value.name
    return f"({value})" if value < 0 else str(value)


def _value(value):
    return value.value if isinstance(value, Word) else value


def _operand(other):
    """The integer value of a word or an int operand; None for anything else."""
    if isinstance(other, Word):
        return other.value
    if type(other) is int or type(other) is bool:
        return other
    return None


def _span(value):
    """The interval a word or an int provably stays in (None: unknown)."""
    if isinstance(value, Word):
        return value.span
    return (int(value), int(value))


def _within(span, low: int, high: int) -> bool:
    return span is not None and low <= span[0] and span[1] <= high


def _product_span(a, b):
    if a is None or b is None:
        return None
    corners = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    return (min(corners), max(corners))


def _result_span(symbol: str, left, right):
    a, b = _span(left), _span(right)
    if symbol == "&":           # x & c for c >= 0 is in [0, c]
        for other in (right, left):
            if not isinstance(other, Word) and other >= 0:
                return (0, int(other))
        return None
    if a is None or b is None:
        return None
    if symbol == "+":
        return (a[0] + b[0], a[1] + b[1])
    if symbol == "-":
        return (a[0] - b[1], a[1] - b[0])
    if symbol == "*":
        return _product_span(a, b)
    if symbol in (">>", "<<") and b[0] == b[1] and 0 <= b[0] <= 64:
        if symbol == ">>":
            return (a[0] >> b[0], a[1] >> b[0])
        return (a[0] << b[0], a[1] << b[0])
    if symbol == "%" and b[0] == b[1] and b[0] > 0:
        return (0, b[0] - 1)
    if symbol == "//" and b[0] == b[1] and b[0] > 0:
        return (a[0] // b[0], a[1] // b[0])
    return None


#: operations with an int operand that leave the word as it is (no line written)
_IDENTITIES = {("*", 1), ("+", 0), ("-", 0), ("<<", 0), (">>", 0), ("|", 0), ("^", 0)}


def _binary(symbol: str, function, reflected: bool = False):
    def operation(self, other):
        other_value = _operand(other)
        if other_value is None:
            return NotImplemented
        if not isinstance(other, Word):
            if other_value == 0 and symbol == "*":
                return 0
            if (symbol, other_value) in _IDENTITIES and (not reflected or symbol in "*+|^"):
                return self
        left, right = (other, self) if reflected else (self, other)
        left_value, right_value = (other_value, self.value) if reflected else \
            (self.value, other_value)
        return self.trace.new(function(left_value, right_value),
                              f"{_code(left)} {symbol} {_code(right)}",
                              _result_span(symbol, left, right))
    return operation


#: comparisons decided on two intervals: (always true, always false)
_DECIDED = {
    "<": (lambda a, b: a[1] < b[0], lambda a, b: a[0] >= b[1]),
    "<=": (lambda a, b: a[1] <= b[0], lambda a, b: a[0] > b[1]),
    ">": (lambda a, b: a[0] > b[1], lambda a, b: a[1] <= b[0]),
    ">=": (lambda a, b: a[0] >= b[1], lambda a, b: a[1] < b[0]),
    "==": (lambda a, b: a[0] == a[1] == b[0] == b[1], lambda a, b: a[1] < b[0] or b[1] < a[0]),
    "!=": (lambda a, b: a[1] < b[0] or b[1] < a[0], lambda a, b: a[0] == a[1] == b[0] == b[1]),
}


def _compare(symbol: str, function):
    true, false = _DECIDED[symbol]

    def operation(self, other):
        other_value = _operand(other)
        if other_value is None:
            return NotImplemented
        outcome = function(self.value, other_value)
        a, b = self.span, _span(other)
        if a is not None and b is not None and (true if outcome else false)(a, b):
            return outcome          # the same on every value the words can hold: no guard
        return self.trace.guard(f"{self.name} {symbol} {_code(other)}", outcome)
    return operation


class Word:
    """An integer of the traced step: its value in this step, its name in the code and the
    interval ``span`` it provably stays in on every step of the path (None: unknown)."""

    __slots__ = ("trace", "value", "_name", "span", "negated")

    def __init__(self, trace: _Trace, value: int, name: str | None, span=None,
                 negated: Word | None = None):
        self.trace, self.value, self._name, self.span = trace, value, name, span
        #: the word this one is the negation of (written as a line only when its name is
        #: needed: a sum takes the negated word with the opposite coefficient)
        self.negated = negated

    @property
    def name(self) -> str:
        if self._name is None:          # a negation asked for by name: its line now
            self._name = self.trace.name()
            self.trace.line(f"{self._name} = -{self.negated.name}")
        return self._name

    __add__, __radd__ = _binary("+", int.__add__), _binary("+", int.__add__, True)
    __sub__, __rsub__ = _binary("-", int.__sub__), _binary("-", int.__sub__, True)
    __mul__, __rmul__ = _binary("*", int.__mul__), _binary("*", int.__mul__, True)
    __floordiv__ = _binary("//", int.__floordiv__)
    __rfloordiv__ = _binary("//", int.__floordiv__, True)
    __mod__, __rmod__ = _binary("%", int.__mod__), _binary("%", int.__mod__, True)
    __lshift__, __rlshift__ = _binary("<<", int.__lshift__), _binary("<<", int.__lshift__, True)
    __rshift__, __rrshift__ = _binary(">>", int.__rshift__), _binary(">>", int.__rshift__, True)
    __and__, __rand__ = _binary("&", int.__and__), _binary("&", int.__and__, True)
    __or__, __ror__ = _binary("|", int.__or__), _binary("|", int.__or__, True)
    __xor__, __rxor__ = _binary("^", int.__xor__), _binary("^", int.__xor__, True)
    __lt__, __le__ = _compare("<", int.__lt__), _compare("<=", int.__le__)
    __gt__, __ge__ = _compare(">", int.__gt__), _compare(">=", int.__ge__)
    __eq__, __ne__ = _compare("==", int.__eq__), _compare("!=", int.__ne__)
    __hash__ = None

    def __neg__(self):
        if self.negated is not None:
            return self.negated
        span = None if self.span is None else (-self.span[1], -self.span[0])
        return Word(self.trace, -self.value, None, span, self)

    def __pos__(self):
        return self

    def __abs__(self):
        span = None if self.span is None else \
            (0 if self.span[0] <= 0 <= self.span[1] else min(map(abs, self.span)),
             max(map(abs, self.span)))
        return self.trace.new(abs(self.value), f"abs({self.name})", span)

    def __invert__(self):
        span = None if self.span is None else (~self.span[1], ~self.span[0])
        return self.trace.new(~self.value, f"~{self.name}", span)

    def __bool__(self):
        if self.span is not None and (self.span[0] > 0 or self.span[1] < 0):
            return True
        if self.span == (0, 0):
            return False
        return self.trace.guard(self.name, bool(self.value))

    def __index__(self):        # a table index, a shift count...: this path holds this value
        if self.span is None or self.span[0] != self.span[1]:
            self.trace.events.append(("s", self.name, self.value))
        return self.value

    __int__ = __index__

    def bit_length(self):
        span = None if self.span is None else (0, max(map(abs, self.span)).bit_length())
        return self.trace.new(self.value.bit_length(), f"{self.name}.bit_length()", span)

    def __float__(self):
        raise TraceAbort("a word read as a float")

    def __repr__(self):
        return f"Word({self.name}={self.value})"


class _RecordingSat(SatCounter):
    """The traced step's saturation counter: a hit is an effect of the path (a line)."""

    def __init__(self, trace_of):
        super().__init__()
        self._trace_of = trace_of

    def hit(self, site: str, n: int = 1) -> None:
        self._trace_of().line(f"_hits.append(({site!r}, {n}))")


class TracingBackend(FixedBackend):
    """``FixedBackend`` on ``Word`` operands: every operation computes its value and writes its
    line. Sums, products and quotients that would saturate end the trace (``TraceAbort``); a
    clamp is written as its guard and its counted hit."""

    def __init__(self, fracs: dict[str, int], bits: int = 32):
        super().__init__(fracs, bits, _RecordingSat(lambda: self.trace))
        self.trace = _Trace()
        self._scratch = SatCounter()
        self._plain = FixedBackend(fracs, bits, self._scratch)

    def _concrete(self, method: str, *args):
        """The operation on the plain backend; a saturation ends the trace."""
        value = getattr(self._plain, method)(*args)
        if len(self._scratch):
            self._scratch.reset()
            raise TraceAbort(f"{args[0]} saturates")
        return value

    def lincomb(self, site: str, terms) -> int:
        """``qformat.lincomb`` written out: the exact terms and partial sums, each checked to
        stay in int64 where ``qformat`` checks it and the intervals of the operands do not
        prove it, one rounding, the word checked where its interval does not prove it. Terms
        that are zero are left out; a power of two common to every term, the rounding's half
        and the shift is divided out (the same integer from smaller ones)."""
        fout = self.frac(site)
        concrete = [tuple(_value(v) for v in term) for term in terms]
        result = self._concrete("lincomb", site, concrete)
        if not any(isinstance(v, Word) for term in terms for v in term):
            return result
        trace = self.trace
        fracs = [term[1] + term[3] if len(term) == 4 else term[1] for term in terms]
        top = max(fracs)
        # items of the pending sum: (coefficient, word's or product's code or None, shift):
        # the value coefficient * word << shift; the sum is written as one expression while
        # the intervals keep every partial sum in int64; where they do not, the partial sum
        # is stored ("_s") and checked
        items: list[tuple] = []
        partial = (0, 0)
        for term, frac in zip(terms, fracs, strict=True):
            if len(term) == 4:
                a, b = self._bounded(term[0]), self._bounded(term[2])
                span = _product_span(_span(a), _span(b))
                if not isinstance(a, Word) and not isinstance(b, Word):
                    item = (a * b, None, 0)
                elif not isinstance(a, Word) or not isinstance(b, Word):
                    constant, word = (a, b) if not isinstance(a, Word) else (b, a)
                    sign, word = _unnegated(word)
                    item = (sign * constant, word.name, 0)
                else:
                    sign_a, a = _unnegated(a)
                    sign_b, b = _unnegated(b)
                    item = (sign_a * sign_b, f"{a.name} * {b.name}", 0)
            else:
                value = self._bounded(term[0])
                span = _span(value)
                if isinstance(value, Word):
                    sign, value = _unnegated(value)
                    item = (sign, value.name, 0)
                else:
                    item = (value, None, 0)
            if frac != top:                  # aligned: checked as qformat does
                k = top - frac
                span = None if span is None else (span[0] << k, span[1] << k)
                if not _within(span, INT64_MIN, INT64_MAX):
                    aligned = trace.name()
                    trace.line(f"{aligned} = ({_item_code(item)}) << {k}")
                    trace.fits(aligned)
                    item, span = (1, aligned, 0), INT64_SPAN
                else:
                    item = (item[0], item[1], k)
            partial = None if span is None or partial is None else \
                (partial[0] + span[0], partial[1] + span[1])
            if item[0] != 0:
                items.append(item)
            if not _within(partial, INT64_MIN, INT64_MAX):   # checked where it may leave int64
                trace.line(f"_s = {_sum_code(items)}")
                trace.fits("_s")
                items, partial = [(1, "_s", 0)], INT64_SPAN
        shift = top - fout
        if shift > 0:
            half = 1 << (shift - 1)
            span = ((partial[0] + half) >> shift, (partial[1] + half) >> shift)
            common = min([shift] + [_twos(item) for item in items])
            if common:
                items = [_divided(item, common) for item in items]
                shift -= common
                half = 1 << (shift - 1) if shift else 0
            # items the shift divides exactly are added after it (smaller integers)
            pulled = [_divided(item, shift) for item in items if shift and
                      item[1] is not None and _twos(item) >= shift]
            if pulled:
                items = [item for item in items if not (item[1] is not None and
                                                        _twos(item) >= shift)]
            if half:
                items.append((half, None, 0))
            expr = _sum_code(items)
            if shift:
                expr = f"({expr}) >> {shift}"
            if pulled:
                expr = f"{_sum_code(pulled)} + ({expr})"
        else:
            span = (partial[0] << -shift, partial[1] << -shift)
            expr = _sum_code(items)
            if shift:
                expr = f"({expr}) << {-shift}"
        word = (self._word_min + 1, self._word_max)
        if span[0] == span[1]:          # one value on every step of the path
            return span[0]
        if len(items) == 1 and items[0][0] == 1 and items[0][2] == 0 and not shift \
                and items[0][1].isidentifier() and items[0][1] != "_s":
            name = items[0][1]          # the sum is a word itself: no line
        else:
            known = trace.memo.get("sum " + expr) if "_s" not in expr else None
            if known is not None:       # the same sum earlier on the path (checked there)
                return known
            name = trace.name()
            trace.line(f"{name} = {expr}")
        if not _within(span, self._word_min, self._word_max):
            trace.fits(name, self.bits)
            span = word
        result = Word(trace, result, name, span)
        if "_s" not in expr:            # (its own key: a sum's word is also checked)
            trace.memo["sum " + expr] = result
        return result

    def _bounded(self, value):
        """``value``, with an interval: a word of unknown interval that holds a word now is
        checked to stay one (a guard: a step where it does not takes another path)."""
        if isinstance(value, Word) and value.span is None:
            inside = value.value.bit_length() < self.bits
            self.trace.guard(f"{value.name}.bit_length() < {self.bits}", inside)
            if inside:
                value.span = (self._word_min + 1, self._word_max)
        return value

    def product(self, site, a, fa, b, fb):
        return self.lincomb(site, [(a, fa, b, fb)])

    def add_product(self, site, value, fv, a, fa, b, fb):
        return self.lincomb(site, [(value, fv), (a, fa, b, fb)])

    def divide(self, site: str, num, fnum: int, den, fden: int):
        """The plain words' quotient (``_quotient``: a zero divisor, an operand outside the
        word or a saturating quotient bail out)."""
        fout = self.frac(site)
        if not (0 <= fnum <= 31 and 0 <= fden <= 31 and 0 <= fout <= 31 and self._bits_valid):
            raise TraceAbort(f"{site}: formats outside the plain quotient's")
        result = self._concrete("divide", site, _value(num), fnum, _value(den), fden)
        if not isinstance(num, Word) and not isinstance(den, Word):
            return result
        return self._call(result, "_quotient", num, den, fout + fden - fnum,
                          span=(self._word_min, self._word_max))

    def _call(self, result, helper: str, *args, span=None):
        return self.trace.new(result, f"{helper}({', '.join(_code(a) for a in args)})", span)

    def interpolate(self, a, b, num, den):
        result = FixedBackend.interpolate(*(_value(v) for v in (a, b, num, den)))
        if not any(isinstance(v, Word) for v in (a, b, num, den)):
            return result
        return self._call(result, "_interpolate", a, b, num, den)

    def sin_cos(self, angle):
        s, c = trig.sin_cos(_value(angle))
        if not isinstance(angle, Word):
            return s, c
        trace = self.trace
        expr = f"_sin_cos({angle.name})"
        pair = trace.memo.get(expr)
        if pair is None:
            names = trace.name(), trace.name()
            trace.line(f"{names[0]}, {names[1]} = {expr}")
            span = (-(1 << TRIG_FRAC), 1 << TRIG_FRAC)
            pair = trace.memo[expr] = (Word(trace, s, names[0], span),
                                       Word(trace, c, names[1], span))
        return pair

    def add_angles(self, a, b):
        result = trig.add_angles(_value(a), _value(b))
        if not isinstance(a, Word) and not isinstance(b, Word):
            return result
        self._angle_check(a, b)
        return self.trace.new(result, f"({_code(a)} + {_code(b)}) & 4294967295",
                              (0, 4294967295))

    def signed_angle(self, angle):
        result = trig.signed_angle(_value(angle))
        if not isinstance(angle, Word):
            return result
        self._angle_check(angle)
        if _within(angle.span, -2147483648, 2147483647):
            return angle                # already the signed angle
        return self.trace.new(result, f"(({angle.name} + 2147483648) & 4294967295) - 2147483648",
                              (-2147483648, 2147483647))

    def _angle_check(self, *angles) -> None:
        """``trig``'s check of a binary angle (int32 or uint32 bit pattern; else it raises:
        the plain program's step then raises it); once per word."""
        for angle in angles:
            if isinstance(angle, Word) and not _within(angle.span, -2147483648, 4294967295):
                self.trace.line(f"if not -2147483648 <= {angle.name} < 4294967296: return None")
                angle.span = (-2147483648, 4294967295)

    def scale_pow2(self, value, shift):
        result = FixedBackend.scale_pow2(_value(value), _value(shift))
        if not isinstance(value, Word) and not isinstance(shift, Word):
            return result
        return self._call(result, "_scale_pow2", value, shift)

    def mac(self, acc, a, b, site: str):
        result = qformat.mac(_value(acc), _value(a), _value(b), site=site, sat=self._scratch)
        if len(self._scratch):
            self._scratch.reset()
            raise TraceAbort(f"{site} saturates")
        if not any(isinstance(v, Word) for v in (acc, a, b)):
            return result
        return self._call(result, "_mac", acc, a, b, span=INT64_SPAN)

    def maximum(self, *values):
        return self._extreme(max, values)

    def minimum(self, *values):
        return self._extreme(min, values)

    def _extreme(self, function, values):
        """``max`` or ``min`` as one line (no decision recorded)."""
        values = list(values[0]) if len(values) == 1 else list(values)
        result = function(_value(v) for v in values)
        if not any(isinstance(v, Word) for v in values):
            return result
        spans = [_span(v) for v in values]
        span = None if None in spans else \
            (function(s[0] for s in spans), function(s[1] for s in spans))
        return self._call(result, function.__name__, *values, span=span)

    def lookup(self, table, index):
        result = table[_value(index)]
        if not isinstance(index, Word):
            return result
        if not all(type(v) is int or isinstance(v, Word) for v in table):
            raise TraceAbort("a table of other values than words")
        entries = "".join(_code(v) + ", " for v in table)
        spans = [_span(v) for v in table]
        span = None if None in spans else (min(s[0] for s in spans), max(s[1] for s in spans))
        return self.trace.new(_value(result), f"({entries})[{index.name}]", span)

    def binary_to_rad(self, site: str, angle):
        return self.lincomb(site, [(self.signed_angle(angle), 31, PI_Q29, 29)])


def _unnegated(word: Word) -> tuple[int, Word]:
    """(-1, w) for a word that is -w, else (1, the word)."""
    return (-1, word.negated) if word.negated is not None else (1, word)


def _twos(item) -> int:
    """The power of two an item of a sum is known to be a multiple of (its shift, and the
    trailing zeros of its coefficient)."""
    coefficient, _, shift = item
    return shift + ((coefficient & -coefficient).bit_length() - 1)


def _divided(item, common: int):
    """An item of a sum divided by 2^common (a power of two it is a multiple of)."""
    coefficient, code, shift = item
    if shift >= common:
        return (coefficient, code, shift - common)
    return (coefficient >> (common - shift), code, 0)


def _item_code(item) -> str:
    coefficient, code, shift = item
    if code is None:
        return _code(coefficient << shift)
    text = code if coefficient == 1 else f"{code} * {_code(coefficient)}" \
        if " " not in code else f"({code}) * {_code(coefficient)}"
    return f"({text} << {shift})" if shift else text


def _sum_code(items) -> str:
    """The items' sum as one expression (the constants first, folded into one)."""
    constant = sum(c << s for c, code, s in items if code is None)
    text = _code(constant) if constant else ""
    for item in items:
        if item[1] is None:
            continue
        if item[0] < 0:
            code = _item_code((-item[0], item[1], item[2]))
            text = f"{text} - {code}" if text else f"-{code}"
        else:
            code = _item_code(item)
            text = f"{text} + {code}" if text else code
    return text or "0"


def _helpers(bits: int) -> dict:
    """The functions the generated code calls (the plain backend's, or as it computes them)."""

    def quotient(num, den, shift):
        """``FixedBackend.divide`` of plain words: the truncated exact quotient, or a bail
        (the word checks as ``bit_length``: they bail on -2^(bits-1) too, which the plain
        program then computes)."""
        if not den or num.bit_length() >= bits or den.bit_length() >= bits:
            raise _Bail
        if shift >= 0:
            num <<= shift
        else:
            den <<= -shift
        if (num < 0) != (den < 0):
            q = -(abs(num) // abs(den))
        else:
            q = abs(num) // abs(den)
        if q.bit_length() >= bits:
            raise _Bail
        return q

    def mac(acc, a, b):
        """``qformat.mac`` when nothing saturates (its words checked as it checks them)."""
        if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647
                and INT64_MIN <= acc <= INT64_MAX):
            raise _Bail
        acc += a * b
        if not INT64_MIN <= acc <= INT64_MAX:
            raise _Bail
        return acc

    recent: dict = {}
    older: dict = {}

    def sin_cos(angle):
        """``trig.sin_cos`` remembered for the angles of the last steps (a step evaluates the
        chain at the raw angles of the step before, whose kinematics met them already): two
        generations of at most 32 angles, the older dropped when the newer is full."""
        nonlocal recent, older
        pair = recent.get(angle)
        if pair is None:
            pair = older.get(angle)
            if pair is None:
                pair = trig.sin_cos(angle)
            if len(recent) >= 32:
                older, recent = recent, {}
            recent[angle] = pair
        return pair

    return {"_quotient": quotient, "_mac": mac, "_sin_cos": sin_cos,
            "_scale_pow2": FixedBackend.scale_pow2, "_interpolate": FixedBackend.interpolate}


class _Bail(RunFailedError):
    """The fast path cannot compute this step (the plain program does; always caught)."""


# -- the state's shape -------------------------------------------------------------------------


def _shape(value, leaves: list):
    """A hashable description of ``value``'s structure; its int leaves (ints or ``Word``s)
    appended to ``leaves``."""
    kind = type(value)
    if kind is int or kind is Word:
        leaves.append(value)
        return "i"
    if kind is list or kind is tuple:
        return (kind.__name__, tuple(_shape(v, leaves) for v in value))
    if kind is dict:
        if not all(type(k) is str for k in value):
            raise TraceAbort("a dict with keys that are not strings")
        return ("dict", tuple((k, _shape(v, leaves)) for k, v in value.items()))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (kind, tuple((k, _shape(v, leaves)) for k, v in vars(value).items()))
    if value is None or kind is bool or kind is str:
        return ("const", value)
    raise TraceAbort(f"a state value of type {kind.__name__}")


def _symbolic(value, trace: _Trace, names: list):
    """A copy of ``value`` with every int leaf a ``Word`` (its name appended to ``names``)."""
    kind = type(value)
    if kind is int:
        word = Word(trace, value, trace.name())
        names.append(word.name)
        return word
    if kind is list or kind is tuple:
        return kind(_symbolic(v, trace, names) for v in value)
    if kind is dict:
        return {k: _symbolic(v, trace, names) for k, v in value.items()}
    if dataclasses.is_dataclass(value):
        copied = copy.copy(value)
        for k, v in vars(value).items():
            setattr(copied, k, _symbolic(v, trace, names))
        return copied
    return value


def _reader(shape, source: str, out: list, temp) -> str | None:
    """Code reading a value of ``shape`` from ``source``: lines into ``out``; returns the
    unpacking target for lists, None when read field by field (objects, dicts)."""
    if shape == "i":
        return temp()
    if shape[0] in ("list", "tuple"):
        items = shape[1]
        if all(s == "i" or s[0] in ("list", "tuple") for s in items):
            targets = [_reader(s, None, out, temp) for s in items]
            return "(" + "".join(t + ", " for t in targets) + ")"
        if source is None:
            raise TraceAbort("a list of records inside a list")
        name = temp(hidden=True)
        out.append(f"{name} = {source}")
        out.append(f"if len({name}) != {len(items)}: return None")
        for i, s in enumerate(items):
            _read_into(s, f"{name}[{i}]", out, temp)
        return None
    if shape[0] == "const":
        return None
    return None


def _read_into(shape, source: str, out: list, temp) -> None:
    if shape == "i" or shape[0] in ("list", "tuple"):
        target = _reader(shape, source, out, temp)
        if target is not None:
            out.append(f"{target} = {source}" if shape != "i" else f"{target} = {source}")
        return
    if shape[0] == "const":
        out.append(f"if {source} is not {shape[1]!r}: return None" if shape[1] is None
                   or type(shape[1]) is bool else f"if {source} != {shape[1]!r}: return None")
        return
    name = temp(hidden=True)
    out.append(f"{name} = {source}")
    if shape[0] == "dict":
        out.append(f"if type({name}) is not dict or len({name}) != {len(shape[1])}: "
                   "return None")
        for key, sub in shape[1]:
            _read_into(sub, f"{name}[{key!r}]", out, temp)
        return
    cls = shape[0]
    out.append(f"if type({name}) is not _types[{_type_key(cls)!r}]: return None")
    for key, sub in shape[1]:
        _read_into(sub, f"{name}.{key}", out, temp)


def _writer(value) -> str:
    """An expression building ``value`` (words by name, ints as literals)."""
    if isinstance(value, Word):
        return value.name
    kind = type(value)
    if kind is int:
        return _code(value)
    if kind is list:
        return "[" + ", ".join(_writer(v) for v in value) + "]"
    if kind is tuple:
        return "(" + "".join(_writer(v) + ", " for v in value) + ")"
    if value is None or kind is bool or kind is str:
        return repr(value)
    raise TraceAbort(f"a result of type {kind.__name__}")


def _write(value, target: str, out: list, temp) -> None:
    """Lines storing ``value`` into ``target`` (objects and dicts kept, lists rebuilt)."""
    if isinstance(value, dict):
        name = temp(hidden=True)
        out.append(f"{name} = {target}")
        for key, sub in value.items():
            _write(sub, f"{name}[{key!r}]", out, temp)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        name = temp(hidden=True)
        out.append(f"{name} = {target}")
        for key, sub in vars(value).items():
            _write(sub, f"{name}.{key}", out, temp)
    else:
        out.append(f"{target} = {_writer(value)}")


def _contains_word(value, depth: int = 0) -> bool:
    if isinstance(value, Word):
        return True
    if depth > 6:
        return False
    if isinstance(value, (list, tuple)):
        return any(_contains_word(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return any(_contains_word(v, depth + 1) for v in value.values())
    return False


# -- the tree of paths ---------------------------------------------------------------------------


class _Node:
    """Lines, then a leaf (the state written back), or a decision: a guard ("g", its
    condition, branches by outcome) or a switch ("s", a word's name, branches by its value)."""

    __slots__ = ("lines", "kind", "condition", "branches", "leaf")

    def __init__(self):
        self.lines: list[str] = []
        self.kind = self.condition = None
        self.branches: dict = {}
        self.leaf: list[str] | None = None


def _grow(events, start: int, leaf: list[str]) -> _Node:
    node = _Node()
    for i in range(start, len(events)):
        event = events[i]
        if event[0] == "l":
            node.lines.append(event[1])
        else:
            node.kind, node.condition = event[0], event[1]
            node.branches[event[2]] = _grow(events, i + 1, leaf)
            return node
    node.leaf = leaf
    return node


def _insert(root: _Node, events, leaf: list[str]) -> bool:
    """Add one path; False when it is already there or does not follow the tree's lines."""
    node, i = root, 0
    while True:
        for line in node.lines:
            if i >= len(events) or events[i] != ("l", line):
                return False
            i += 1
        if node.leaf is not None:
            return False
        if (i >= len(events) or events[i][0] != node.kind
                or events[i][1] != node.condition):
            return False
        outcome = events[i][2]
        if outcome not in node.branches:
            node.branches[outcome] = _grow(events, i + 1, leaf)
            return True
        node, i = node.branches[outcome], i + 1


def _nesting(node: _Node) -> int:
    depth = 0
    while node is not None:
        if node.leaf is not None:
            return depth
        if len(node.branches) > 1:
            return depth + 1 + max(_nesting(child) for child in node.branches.values())
        node = next(iter(node.branches.values()))
    return depth


def _emit(node: _Node, indent: str, out: list[str]) -> None:
    while True:
        out.extend(indent + line for line in node.lines)
        if node.leaf is not None:
            out.extend(indent + line for line in node.leaf)
            return
        if node.kind == "s":
            if len(node.branches) == 1:
                (value, child), = node.branches.items()
                out.append(f"{indent}if {node.condition} != {_code(value)}: return None")
                node = child
                continue
            for k, (value, child) in enumerate(node.branches.items()):
                out.append(f"{indent}{'elif' if k else 'if'} {node.condition} == {_code(value)}:")
                _emit(child, indent + "    ", out)
            out.append(f"{indent}else:")
            out.append(f"{indent}    return None")
            return
        true, false = node.branches.get(True), node.branches.get(False)
        if true is not None and false is not None:
            out.append(f"{indent}if {node.condition}:")
            _emit(true, indent + "    ", out)
            out.append(f"{indent}else:")
            _emit(false, indent + "    ", out)
            return
        if true is not None:
            out.append(f"{indent}if not ({node.condition}): return None")
            node = true
        else:
            out.append(f"{indent}if {node.condition}: return None")
            node = false


class _Paths:
    """The paths recorded for one state shape, and their compiled step."""

    def __init__(self, head: list[str]):
        self.head = head          # the lines reading the state and the inputs
        self.root: _Node | None = None
        self.count = 0              # paths recorded
        self.pending = 0            # ... not yet in the compiled step
        self.waiting = 0            # plain steps recorded since the last compile
        self.step = None


class StraightLineProgram:
    """A program whose step runs as straight-line code when it can (see the module docstring);
    everything else is the wrapped program's (``initial_state``, ``resume``, ``firmware_words``).

    ``make``: the same program on another backend (default ``type(program)(backend,
    program.k)``); the tracing runs on such a copy, never on ``program`` itself."""

    def __init__(self, program, make=None):
        self.program = program
        self.b = program.b
        self._make = make or (lambda backend: type(program)(backend, program.k))
        self._tracer = None
        #: the paths by state shape, shared by every wrapper of the same program, plan and
        #: constants (the code depends on nothing else)
        key = (type(program), repr(program.k), tuple(sorted(program.b.fracs.items())),
               program.b.bits)
        self._paths: dict = _SHARED.setdefault(key, {})
        self._state = None          # the state whose shape the fast path was chosen for
        self._current: _Paths | None = None
        self.fast_steps = self.plain_steps = self.traced = self.compiled = 0
        self._enabled = type(program.b) is FixedBackend

    def __getattr__(self, name):
        return getattr(self.program, name)

    def step(self, state, q_sensor, delta_sensor, setpoint, step_index=None):
        paths = self._current
        if (paths is not None and paths.step is not None and state is self._state
                and step_index is not None):
            try:
                out = paths.step(state, q_sensor, delta_sensor, setpoint, step_index)
            except Exception:       # a helper's bail, a shape that no longer fits: plain
                out = None
            if out is not None:
                torque, hits = out
                sat = self.b.sat
                for site, n in hits:
                    sat.hit(site, n)
                self.fast_steps += 1
                return torque
        return self._plain(state, q_sensor, delta_sensor, setpoint, step_index)

    def _plain(self, state, q_sensor, delta_sensor, setpoint, step_index):
        """The plain program's step, with the path recorded first (on a copy of the state)."""
        self.plain_steps += 1
        if self._enabled and step_index is not None:
            try:
                self._record(state, q_sensor, delta_sensor, setpoint, step_index)
            except TraceAbort:
                pass
        torque = self.program.step(state, q_sensor, delta_sensor, setpoint, step_index)
        self._choose(state)
        return torque

    def _choose(self, state) -> None:
        """The fast path for this state's shape (after a plain step: it may have changed)."""
        self._state, self._current = None, None
        if not self._enabled:
            return
        try:
            key = _shape(state, [])
        except TraceAbort:
            return
        self._state, self._current = state, self._paths.get(key)

    def _tracing_program(self):
        if self._tracer is None:
            backend = TracingBackend(self.b.fracs, self.b.bits)
            self._tracer = (backend, self._make(backend))
        return self._tracer

    def _record(self, state, q_sensor, delta_sensor, setpoint, step_index) -> None:
        inputs = (list(q_sensor), list(delta_sensor), list(setpoint), step_index)
        key = _shape(state, [])
        input_shape = _shape(list(inputs), [])
        paths = self._paths.get(key)
        if paths is not None and paths.count >= MAX_PATHS:
            return
        backend, program = self._tracing_program()
        trace = backend.trace = _Trace()
        names: list[str] = []
        symbolic = _symbolic(state, trace, names)
        symbolic_inputs = _symbolic(list(inputs), trace, [])
        before = {id(obj): dict(vars(obj)) for obj in _objects(program)}
        try:
            torque = program.step(symbolic, *symbolic_inputs)
        except TraceAbort:
            raise
        except Exception as error:      # whatever the plain step raises, it raises again
            raise TraceAbort(str(error)) from error
        finally:
            leaked = self._restore(program, before)
        if leaked:
            raise TraceAbort(f"the step leaves words in {sorted(leaked)}")
        if _shape(symbolic, []) != key:
            raise TraceAbort("the step changes the state's shape")
        self.traced += 1
        counter = iter(range(1, 1 << 30))

        def temp(hidden: bool = False) -> str:
            return f"h{next(counter)}" if hidden else f"v{next(counter)}"

        head = ["_hits = []"]
        _read_into(key, "state", head, temp)
        for i, (shape, source) in enumerate(zip(input_shape[1], ("q", "delta", "pd", "index"),
                                                strict=True)):
            _read_into(shape, source, head, temp) if i < 3 else head.append(f"v_ix = {source}")
        leaf: list[str] = []
        _write(symbolic, "state", leaf, lambda hidden=False: f"w{next(counter)}")
        leaf.append(f"return {_writer(list(torque))}, _hits")
        # the reads name the leaves in the order _symbolic named them: v1.. (state), then inputs
        head = _rename(head, names, symbolic_inputs)
        if paths is None:
            paths = self._paths[key] = _Paths(head)
            paths.types = _classes(key, {})
        paths.waiting += 1
        if paths.root is None:
            paths.root = _grow(trace.events, 0, leaf)
        elif not _insert(paths.root, trace.events, leaf):
            self._compile_pending(paths)
            return
        paths.count += 1
        paths.pending += 1
        if _nesting(paths.root) > MAX_NESTING:
            paths.count = MAX_PATHS                 # no more paths; the last one not compiled
            return
        self._compile_pending(paths)

    def _compile_pending(self, paths: _Paths) -> None:
        """Compile the recorded paths: at once while they are few (1, 2, 4, 8... paths), else
        after COMPILE_WAIT plain steps (the compile costs about the size of the whole tree)."""
        if not paths.pending:
            return
        count = paths.count
        if count & (count - 1) == 0 or paths.waiting >= COMPILE_WAIT:
            try:
                step = self._compile(paths)
            except (SyntaxError, RecursionError, MemoryError):
                paths.count = MAX_PATHS             # too large to compile: keep the last step
                return
            if step.__code__.co_nlocals > MAX_LOCALS:
                paths.count = MAX_PATHS             # a frame that slow: keep the last step
                return
            paths.step = step
            paths.pending = paths.waiting = 0
            self.compiled += 1

    @staticmethod
    def _restore(program, before) -> set:
        """Put back what the traced step wrote on the program objects; the names of those
        that held words (not step temporaries)."""
        leaked = set()
        for obj in _objects(program):
            old = before.get(id(obj))
            if old is None:
                continue
            for key, value in list(vars(obj).items()):
                if key not in old or old[key] is not value:
                    if _contains_word(value) and key not in STEP_TEMPORARIES:
                        leaked.add(key)
                    if key in old:
                        setattr(obj, key, old[key])
        return leaked

    def _compile(self, paths: _Paths):
        lines = ["def step(state, q, delta, pd, index):"]
        lines += ["    " + line for line in paths.head]
        _emit(paths.root, "    ", lines)
        namespace = {**_helpers(self.b.bits), "_types": paths.types}
        source = "\n".join(lines) + "\n"
        code = _CODE.get(source)
        if code is None:            # compiled once per plan and paths (per process)
            code = compile(source, f"<straight-line step {type(self.program).__name__}>",
                           "exec")
            if len(_CODE) >= MAX_CACHED:
                _CODE.pop(next(iter(_CODE)))
            _CODE[source] = code
        exec(code, namespace)
        paths.source = source
        return namespace["step"]

    def stats(self) -> str:
        paths = sum(p.count for p in self._paths.values())
        return (f"{self.fast_steps} straight-line steps, {self.plain_steps} plain "
                f"({self.traced} traced, {paths} paths recorded, {self.compiled} compiles)")


def _objects(program) -> list:
    """The program and the objects it holds (its model, estimator, supervisor...)."""
    seen, out, todo = set(), [], [program]
    while todo:
        obj = todo.pop()
        if id(obj) in seen or not hasattr(obj, "__dict__") or isinstance(obj, type):
            continue
        if isinstance(obj, FixedBackend):
            continue
        seen.add(id(obj))
        out.append(obj)
        todo.extend(v for v in vars(obj).values()
                    if hasattr(v, "__dict__") and not callable(v))
    return out


def _rename(head: list[str], names: list[str], symbolic_inputs) -> list[str]:
    """The read lines with their targets renamed to the traced names (state leaves in order,
    then the inputs' words)."""
    leaves = list(names)
    leaves += [w.name for w in _flat_words(symbolic_inputs)]
    mapping = {}
    counter = 0
    out = []

    def rename(match):
        nonlocal counter
        name = match.group(0)
        if name not in mapping:
            mapping[name] = leaves[counter]
            counter += 1
        return mapping[name]

    for line in head:
        if line.startswith("v_ix = "):
            out.append(f"{leaves[counter]} = index")
            counter += 1
            continue
        if " = " in line and not line.startswith("if "):
            target, source = line.split(" = ", 1)
            target = re.sub(r"\bv\d+\b", rename, target)
            out.append(f"{target} = {source}")
        else:
            out.append(line)
    if counter != len(leaves):
        raise TraceAbort("the state's reads do not name every word")
    # every word read must be a Python int (a numpy integer would wrap where ints do not)
    out += [f"if type({name}) is not int: return None" for name in leaves]
    return out


def _flat_words(value) -> list:
    if isinstance(value, Word):
        return [value]
    if isinstance(value, (list, tuple)):
        return [w for v in value for w in _flat_words(v)]
    return []


def _type_key(cls) -> str:
    return cls.__module__ + "." + cls.__qualname__


def _classes(shape, out: dict) -> dict:
    """The record classes in a state's shape, by ``_type_key``."""
    if isinstance(shape, type):
        out[_type_key(shape)] = shape
    elif isinstance(shape, tuple):
        for part in shape:
            _classes(part, out)
    return out
