"""``reference.values`` under its old name (the module moved there so that the arm spec reader
shares its number checks): ``from hil.values import ...`` keeps working."""

from reference.values import (
    canonical,
    check_integer,
    check_number,
    digest,
    field_name,
    finite_or_none,
    json_safe,
    jsonable,
    table_integer,
    table_number,
)

__all__ = ["canonical", "check_integer", "check_number", "digest", "field_name",
           "finite_or_none", "json_safe", "jsonable", "table_integer", "table_number"]
