"""Values as flexarm writes and checks them: JSON-safe numbers, canonical JSON and its digest,
and the checks of a number or integer read from a file (the error names the field).

One copy for every module that writes records or validates tables (arm specs, campaigns, fault
specs, comparisons, run files); each passes its own error class, so messages keep their file's
prefix and exit code.  It lives in ``reference`` (the bottom of the import order) so that the
arm spec reader and ``hil`` share it:

- ``finite_or_none``, ``json_safe``, ``jsonable``: NaN and infinities become ``null``, numpy
  scalars and arrays Python values (JSON has neither);
- ``canonical`` and ``digest``: sorted, compact JSON and its SHA-256 (case ids, plan keys);
- ``check_number``, ``check_integer``: a value that must be a finite number (or +inf where
  ``infinite_ok``) / an integer of at least ``minimum`` (booleans are neither), else
  ``error(f"{name}: ...")``;
- ``table_number``, ``table_integer``: the same for ``table[key]``, with "missing" (or a
  default) when the key is absent.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np


def finite_or_none(value) -> float | None:
    """``value`` as a float, or None when it is None, NaN or infinite."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def json_safe(value):
    """NaN and infinities -> None, numpy scalars -> Python, recursively (JSON-safe)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def jsonable(value):
    """``json.dumps(default=...)``: numpy scalars and arrays, paths."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def canonical(value) -> str:
    """Sorted, compact JSON: equal values give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=jsonable)


def digest(text: str) -> str:
    """The SHA-256 of ``text`` in hex."""
    return hashlib.sha256(text.encode()).hexdigest()


def check_number(value, name: str, error: type[Exception] = ValueError, *,
                 positive: bool = False, nonnegative: bool = False,
                 infinite_ok: bool = False) -> float:
    """``value`` as a float: a finite number (> 0 with ``positive``, >= 0 with
    ``nonnegative``; +inf also with ``infinite_ok``: "no limit"), else ``error`` naming
    ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{name}: expected a {'' if infinite_ok else 'finite '}number, "
                    f"got {value!r}")
    value = float(value)
    if not math.isfinite(value) and not (infinite_ok and value == math.inf):
        raise error(f"{name}: must be finite, got {value}")
    if positive and not value > 0:
        raise error(f"{name}: must be > 0, got {value:g}")
    if nonnegative and not value >= 0:
        raise error(f"{name}: must be >= 0, got {value:g}")
    return value


def check_integer(value, name: str, minimum: int, error: type[Exception] = ValueError) -> int:
    """``value``: an integer >= ``minimum`` (not a boolean), else ``error`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise error(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return value


def field_name(where: str, key: str) -> str:
    """``where.key`` (``key`` alone at the top level)."""
    return f"{where}.{key}" if where else key


def table_number(table: dict, key: str, where: str, error: type[Exception] = ValueError, *,
                 positive: bool = False, nonnegative: bool = False,
                 default: float | None = None, infinite_ok: bool = False) -> float:
    """``table[key]`` checked by ``check_number``; ``default`` (or "missing") when absent."""
    name = field_name(where, key)
    if key not in table:
        if default is None:
            raise error(f"{name}: missing")
        return float(default)
    return check_number(table[key], name, error, positive=positive, nonnegative=nonnegative,
                        infinite_ok=infinite_ok)


def table_integer(table: dict, key: str, where: str, minimum: int,
                  error: type[Exception] = ValueError, default: int | None = None) -> int:
    """``table[key]`` checked by ``check_integer``; ``default`` (or "missing") when absent."""
    if key not in table:
        if default is None:
            raise error(f"{field_name(where, key)}: missing")
        return default
    return check_integer(table[key], field_name(where, key), minimum, error)
