"""The registry of case kinds (``KINDS``, ``register_kind``): what a kind brings (its config
table, variants, once-per-campaign ``prepare``, the function that runs one ``Case`` in a worker,
summary ``Column``s, whether it needs a CAN bus)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from reference.arm import ArmSpec

from .fields import CampaignError

if TYPE_CHECKING:
    from .spec import Campaign

#: the campaign file's own top-level keys (no kind may take one of these names)
TOP_KEYS = {"name", "seed", "samples", "kinds", "arm", "metrics", "plugins", "options",
            "sweep"}


@dataclass(frozen=True)
class Column:
    """One summary column of a kind: ``compute(records of one group)`` -> JSON-able value
    (a group is a kind and variant, e.g. ``float/adaptive``).

    With ``must_be`` set the campaign fails (exit 1) when the value differs (e.g. 0 crashes).
    """

    key: str
    header: str
    compute: Callable[[list[dict]], Any]
    must_be: Any = None
    width: int = 9


@dataclass(frozen=True)
class Case:
    """One closed-loop run: what is perturbed (``params``) and what runs (kind, variant)."""

    id: str
    kind: str
    sample: int
    variant: dict
    params: dict
    arm: ArmSpec
    options: dict
    metrics: tuple[str, ...]
    config: dict

    def describe(self) -> dict:
        """What a result line carries about its case."""
        return {"id": self.id, "kind": self.kind, "sample": self.sample,
                "variant": dict(self.variant), "params": dict(self.params)}


def _no_config(table: dict, where: str, base: Path) -> dict:
    if table:
        raise CampaignError(f"{where}.{sorted(table)[0]}: unknown key (this kind takes none)")
    return {}


@dataclass(frozen=True)
class Kind:
    """A case kind. ``run(case, shared)`` runs in a worker and returns the result fields
    (``status``: "ok" or "diverged", plus anything JSON-able); ``parse(table, where, base)``
    validates the kind's config table ``[NAME]``; ``variants(campaign)`` lists the runs per
    sample (e.g. one per controller); ``prepare(campaign, out)`` runs once in the parent when
    the kind has cases to run and its return value is passed to every case as ``shared``."""

    name: str
    run: Callable[[Case, Any], dict]
    parse: Callable[[dict, str, Path], dict] = _no_config
    variants: Callable[[Campaign], list[dict]] = lambda campaign: [{}]
    prepare: Callable[[Campaign, Path], Any] | None = None
    columns: tuple[Column, ...] = ()
    doc: str = ""
    needs_bus: bool = False            # its cases run on a SocketCAN bus (vcan)
    #: ``describe(records of one group)`` -> what the group is, for summary.json's ``about``
    #: (e.g. the injected fault and its expected behaviour); not a table column
    describe: Callable[[list[dict]], dict] | None = None
    #: ``case_config(config, variant)`` -> the part of the kind's config one variant's cases
    #: get (and whose change re-runs them); default: all of it
    case_config: Callable[[dict, dict], dict] | None = None
    #: its loop runs unperturbed by faults, so a saturation is a fault of the loop itself: a
    #: case with saturations fails the campaign (the summary's check ``saturated_cases``)
    must_not_saturate: bool = False


#: case kinds by name; add one with ``register_kind``
KINDS: dict[str, Kind] = {}


def needs_bus(campaign: Campaign) -> bool:
    """Whether some kind of the campaign runs its cases on a CAN bus."""
    return any(KINDS[name].needs_bus for name in campaign.kinds)


def register_kind(kind: Kind) -> Kind:
    """Add (or replace) a case kind. Its ``run`` must be a module-level function (workers
    import it by name)."""
    if not kind.name.isidentifier() or kind.name in TOP_KEYS:
        raise ValueError(f"kind name {kind.name!r}: must be an identifier, not one of "
                         f"{', '.join(sorted(TOP_KEYS))}")
    KINDS[kind.name] = kind
    return kind

