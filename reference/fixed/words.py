"""The integer words a fixed-point program hands to the firmware generator, typed and checked.

A program on a ``FixedBackend`` converts every constant once; its ``firmware_words()``
(``AdaptiveProgram``, ``PhysicalProgram``) returns them as a :class:`ProgramWords`: the
constant groups (:class:`WordGroup`: words in one Q format), the words it holds in a signal's
format, its initial state and its state layout. Every word is checked to fit int32 when the
group is made, so a generator never meets a word it cannot put into C, and the error names the
field.

| type | what it holds | JSON |
|---|---|---|
| :class:`WordGroup` | words (nested lists) and their fraction bits | `{"value", "frac"}` |
| :class:`ProgramWords` | everything of a program the firmware holds, by name | its parts' |
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import BadInputError
from .qformat import INT32_MAX, INT32_MIN


class WordError(BadInputError):
    """A value that is not an int32 word (or nested lists of them); the message names the
    field."""


def int32_words(values, field: str, error: type[WordError] = WordError):
    """Nested lists of int32 words (tuples become lists), checked; anything else is an
    ``error`` naming ``field``."""
    if isinstance(values, list | tuple):
        return [int32_words(v, f"{field}[{i}]", error) for i, v in enumerate(values)]
    if isinstance(values, bool) or not isinstance(values, int):
        raise error(f"{field}: expected an integer, got {values!r}")
    if not INT32_MIN <= values <= INT32_MAX:
        raise error(f"{field}: {values} does not fit int32")
    return values


def check_int32_tree(tree, field: str) -> None:
    """Every integer anywhere in ``tree`` (dicts, lists, strings, integers) fits int32; a
    description that also holds names (the estimator's) is checked word by word this way."""
    if isinstance(tree, Mapping):
        for key, value in tree.items():
            check_int32_tree(value, f"{field}.{key}")
    elif isinstance(tree, list | tuple):
        for i, value in enumerate(tree):
            check_int32_tree(value, f"{field}[{i}]")
    elif not isinstance(tree, str):
        int32_words(int(tree) if isinstance(tree, bool) else tree, field)


def _check_frac(frac, field: str) -> None:
    if isinstance(frac, bool) or not isinstance(frac, int) or not 0 <= frac <= 63:
        raise WordError(f"{field}.frac: {frac!r} is not a number of fraction bits (0..63)")


@dataclass(frozen=True)
class WordGroup:
    """Words in one Q format: ``value`` (an int32 word or nested lists of them) with ``frac``
    fraction bits (the real value is ``value / 2**frac``)."""

    value: Any
    frac: int
    name: str = field(default="constant", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "value", int32_words(self.value, self.name))
        _check_frac(self.frac, self.name)

    @classmethod
    def of(cls, pair, name: str) -> WordGroup:
        """From one ``(word, frac)`` pair as the programs hold their constants."""
        value, frac = pair
        return cls(value, frac, name)

    @classmethod
    def of_pairs(cls, pairs, name: str, frac: int | None = None) -> WordGroup:
        """From ``(word, frac)`` pairs (or rows of them) that share one format: the words,
        and ``frac`` (that of the first pair when not given); pairs of another format are an
        error naming ``name``."""
        flat = _flat_pairs(pairs)
        if not flat:
            raise WordError(f"{name}: an empty group has no format")
        frac = flat[0][1] if frac is None else frac
        if any(f != frac for _, f in flat):
            raise WordError(f"{name}: its words have different formats "
                            f"{sorted({f for _, f in flat})}")
        return cls(_words_of(pairs), frac, name)

    def to_json(self) -> dict:
        return {"value": self.value, "frac": self.frac}

    @classmethod
    def from_json(cls, data, name: str) -> WordGroup:
        if not isinstance(data, Mapping) or set(data) != {"value", "frac"}:
            raise WordError(f"{name}: expected {{\"value\": ..., \"frac\": ...}}, got {data!r}")
        return cls(data["value"], data["frac"], name)


def _flat_pairs(pairs) -> list:
    if isinstance(pairs, tuple) and len(pairs) == 2 and isinstance(pairs[0], int):
        return [pairs]
    return [pair for item in pairs for pair in _flat_pairs(item)]


def _words_of(pairs):
    if isinstance(pairs, tuple) and len(pairs) == 2 and isinstance(pairs[0], int):
        return pairs[0]
    return [_words_of(item) for item in pairs]


def held_words(values: Mapping[str, Any], field: str) -> dict[str, Any]:
    """Words a program holds in a signal's format (a word, nested lists of words, or a table
    of words by site), each checked."""
    out = {}
    for name, value in values.items():
        if isinstance(value, Mapping):
            out[name] = {site: int32_words(v, f"{field}.{name}.{site}")
                         for site, v in value.items()}
        else:
            out[name] = int32_words(value, f"{field}.{name}")
    return out


def layout_size(shape: Sequence[int]) -> int:
    """Words of one state field of ``shape`` (a scalar: one)."""
    total = 1
    for dim in shape:
        total *= dim
    return total


@dataclass(frozen=True)
class ProgramWords:
    """Everything of a program the firmware holds, by name and in the firmware's order:

    ``constants`` (name -> :class:`WordGroup`), ``held`` (name -> words in a signal's format,
    or a table of them by site), ``initial_state`` (field -> words), ``state_layout`` ((field,
    shape) of every state word, in ``ctrl_state_words`` order) and, for the shipped law's
    estimator, ``estimator`` (its template description) and ``estimator_constants`` (name ->
    :class:`WordGroup` or words). Made through :meth:`make`, which checks every word."""

    constants: dict[str, WordGroup]
    held: dict[str, Any]
    initial_state: dict[str, Any]
    state_layout: tuple[tuple[str, tuple[int, ...]], ...]
    estimator: dict | None = None
    estimator_constants: dict[str, Any] | None = None

    @classmethod
    def make(cls, constants: Mapping[str, WordGroup], held: Mapping[str, Any],
             initial_state: Mapping[str, Any], state_layout, estimator: dict | None = None,
             estimator_constants: Mapping[str, Any] | None = None) -> ProgramWords:
        for name, group in constants.items():
            if not isinstance(group, WordGroup):
                raise WordError(f"constants.{name}: expected a WordGroup, got {group!r}")
        if estimator is not None:
            check_int32_tree(estimator, "est")
        extra = None
        if estimator_constants is not None:
            extra = {name: value if isinstance(value, WordGroup)
                     else int32_words(value, f"estimator_constants.{name}")
                     for name, value in estimator_constants.items()}
        layout = tuple((str(name), tuple(int(d) for d in shape)) for name, shape in state_layout)
        return cls(dict(constants), held_words(held, "held"),
                   held_words(initial_state, "initial_state"), layout, estimator, extra)

    @property
    def state_word_count(self) -> int:
        return sum(layout_size(shape) for _, shape in self.state_layout)
