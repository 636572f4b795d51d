"""``CampaignError`` and the checks of a campaign file's fields: each error names the field
(``sweep.payload.max: must be >= min (1), got 0.5``; the file name is prefixed by
``parse_campaign``). Also used by the kinds' own tables (``hil.bus_campaign``)."""

from __future__ import annotations

from reference.errors import BadInputError

from ..values import field_name, table_integer, table_number


class CampaignError(BadInputError):
    """A campaign file, option or output folder that cannot be used; the message names it."""


def number(table: dict, key: str, where: str, *, positive=False, nonnegative=False) -> float:
    """``table[key]``: a finite number (> 0 / >= 0 when asked)."""
    return table_number(table, key, where, CampaignError, positive=positive,
                        nonnegative=nonnegative)


def integer(table: dict, key: str, *, minimum: int, where: str = "",
            default: int | None = None) -> int:
    """``table[key]``: an integer >= ``minimum`` (``default`` when absent, else missing)."""
    return table_integer(table, key, where, minimum, CampaignError, default)


def string_list(table: dict, key: str, *, default: list[str], where: str = "") -> list[str]:
    """``table[key]``: a list of non-empty strings (``default`` when absent)."""
    value = table.get(key, default)
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise CampaignError(f"{field_name(where, key)}: expected a list of strings, got "
                            f"{value!r}")
    return list(value)
