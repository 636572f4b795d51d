"""The arm description: load and validate an arm spec (TOML) into the bodies of the bulk model.

A planar serial arm of ``n`` actuated joints. Each flexible link is split into rigid sublinks
joined by fictitious joints (the paper's bulk model, Fig. 1), so the arm becomes a chain of
``n + m`` rigid bodies, each hinged at its proximal end by either an actual joint (angle ``q``)
or a fictitious joint (angle ``delta``), every angle measured relative to the previous body.

Errors name the offending field, e.g. ``link[0].flexible.sublink_masses``.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path

from .errors import BadInputError
from .values import table_number

MASS_MODELS = ("rod", "point-tip", "point-centre")
ELBOWS = ("up", "down")


class ArmSpecError(BadInputError):
    """An arm spec that cannot describe a physical arm; the message names the field."""


@dataclass(frozen=True)
class Body:
    """One rigid body of the chain (a whole rigid link or one sublink of a flexible link).

    ``com_distance`` is the distance from the body's proximal joint to its centre of mass along
    the body; ``inertia`` is its moment of inertia about the centre of mass.
    """

    name: str
    length: float
    mass: float
    com_distance: float
    inertia: float
    actuated: bool
    #: actual joint: effective actuator inertia (kg m^2) added to the mass-matrix diagonal
    actuator_inertia: float = 0.0
    #: actual joint: viscous damping of the actuator (B_qq entry, N m s/rad)
    actuator_damping: float = 0.0
    #: actual joint: torque limit of the actuator (N m)
    torque_limit: float = math.inf
    #: fictitious joint: stiffness Ks (N m/rad)
    fictitious_stiffness: float = 0.0
    #: fictitious joint: damping Kd (N m s/rad)
    fictitious_damping: float = 0.0


@dataclass(frozen=True)
class PathSpec:
    """The default end-point path for this arm: a circle, started at centre + (radius, 0)."""

    centre: tuple[float, float]
    radius: float
    orientation: float = 0.0
    elbow: str = "up"


@dataclass(frozen=True)
class ArmSpec:
    """A validated arm: the chain of bodies, gravity, and its default path."""

    name: str
    gravity: float
    bodies: tuple[Body, ...]
    path: PathSpec
    source: str = ""
    links: tuple[str, ...] = field(default=())

    @property
    def n(self) -> int:
        """Number of actual (actuated) joints."""
        return sum(b.actuated for b in self.bodies)

    @property
    def m(self) -> int:
        """Number of fictitious joints."""
        return len(self.bodies) - self.n

    @property
    def actual_index(self) -> list[int]:
        """Chain indices of the actual joints, in order (q = theta[actual_index])."""
        return [i for i, b in enumerate(self.bodies) if b.actuated]

    @property
    def fictitious_index(self) -> list[int]:
        """Chain indices of the fictitious joints, in order (delta = theta[fictitious_index])."""
        return [i for i, b in enumerate(self.bodies) if not b.actuated]

    @property
    def fictitious_stiffness(self) -> list[float]:
        """Ks, diagonal, one per fictitious joint (N m/rad)."""
        return [self.bodies[i].fictitious_stiffness for i in self.fictitious_index]

    @property
    def fictitious_damping(self) -> list[float]:
        """Kd, diagonal, one per fictitious joint (N m s/rad)."""
        return [self.bodies[i].fictitious_damping for i in self.fictitious_index]

    @property
    def actuator_damping(self) -> list[float]:
        """B_qq, diagonal, one per actual joint (N m s/rad)."""
        return [self.bodies[i].actuator_damping for i in self.actual_index]

    @property
    def torque_limits(self) -> list[float]:
        """Actuator torque limits, one per actual joint (N m)."""
        return [self.bodies[i].torque_limit for i in self.actual_index]

    @property
    def endpoint_dim(self) -> int:
        """Dimension of p: (x, y) for two joints, (x, y, phi) for three."""
        return self.n

    def digest(self) -> str:
        """16 hex digits of SHA-256 over everything physical in the spec (gravity, every body,
        the path), in a canonical form: the same arm gives the same digest whatever its file
        is called or how its TOML is written; any changed number changes it."""
        physics = {"gravity": self.gravity, "bodies": [asdict(b) for b in self.bodies],
                   "path": asdict(self.path)}
        text = json.dumps(physics, sort_keys=True, allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def identity(self) -> dict[str, str]:
        """What plans, intermediates and firmware folders record of the arm they were made
        for: ``{"name", "digest"}``."""
        return {"name": self.name, "digest": self.digest()}

    def mismatch(self, recorded: dict | None, what: str) -> str | None:
        """None when ``recorded`` (an ``identity()``; None: not recorded) is this arm; else the
        one-line error naming both arms."""
        if recorded is None or recorded.get("digest") == self.digest():
            return None
        return (f"{what} was made for arm {recorded.get('name')!r} (digest "
                f"{recorded.get('digest')}), not for {self.name!r} (digest {self.digest()})")


_LINK_KEYS = {
    "name", "length", "mass", "actuator_inertia", "actuator_damping", "torque_limit",
    "mass_model", "flexible",
}
_FLEX_KEYS = {"fictitious_joints", "sublink_lengths", "sublink_masses", "stiffness", "damping"}
_TOP_KEYS = {"name", "gravity", "link", "path"}
_PATH_KEYS = {"centre", "radius", "orientation", "elbow"}


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ArmSpecError(
            f"{where}{'.' if where else ''}{unknown[0]}: unknown key "
            f"(allowed: {', '.join(sorted(allowed))})"
        )


def _number(table: dict, key: str, where: str, *, default=None, positive=False,
            nonnegative=False) -> float:
    """``table[key]`` (``where.key`` in the error); only ``torque_limit`` may be +inf."""
    return table_number(table, key, where, ArmSpecError, positive=positive,
                        nonnegative=nonnegative, default=default,
                        infinite_ok=key == "torque_limit")


def _number_list(table: dict, key: str, where: str, count: int, *, default=None,
                 positive=False, nonnegative=False) -> list[float]:
    name = f"{where}.{key}"
    if key not in table:
        if default is None:
            raise ArmSpecError(f"{name}: missing")
        return list(default)
    values = table[key]
    if not isinstance(values, list):
        raise ArmSpecError(f"{name}: expected a list of numbers, got {values!r}")
    if len(values) != count:
        raise ArmSpecError(f"{name}: expected {count} values, got {len(values)}")
    return [
        _number({key: v}, key, f"{where}", positive=positive, nonnegative=nonnegative)
        for v in values
    ]


def _body_geometry(length: float, mass: float, mass_model: str) -> tuple[float, float]:
    """Centre-of-mass distance and inertia about the centre of mass for one rigid body."""
    if mass_model == "rod":
        return length / 2.0, mass * length**2 / 12.0
    if mass_model == "point-centre":
        return length / 2.0, 0.0
    return length, 0.0  # point-tip


def _parse_link(link: dict, index: int) -> list[Body]:
    where = f"link[{index}]"
    if not isinstance(link, dict):
        raise ArmSpecError(f"{where}: expected a table")
    _check_keys(link, _LINK_KEYS, where)
    name = link.get("name", f"link{index + 1}")
    if not isinstance(name, str) or not name:
        raise ArmSpecError(f"{where}.name: expected a non-empty string")
    length = _number(link, "length", where, positive=True)
    mass = _number(link, "mass", where, positive=True)
    actuator = dict(
        actuator_inertia=_number(link, "actuator_inertia", where, default=0.0, nonnegative=True),
        actuator_damping=_number(link, "actuator_damping", where, default=0.0, nonnegative=True),
        torque_limit=_number(link, "torque_limit", where, default=math.inf, positive=True),
    )
    mass_model = link.get("mass_model", "rod")
    if mass_model not in MASS_MODELS:
        raise ArmSpecError(
            f"{where}.mass_model: {mass_model!r} is not one of {', '.join(MASS_MODELS)}"
        )
    flex = link.get("flexible")
    if flex is None:
        com, inertia = _body_geometry(length, mass, mass_model)
        return [Body(name, length, mass, com, inertia, True, **actuator)]

    fwhere = f"{where}.flexible"
    if not isinstance(flex, dict):
        raise ArmSpecError(f"{fwhere}: expected a table")
    _check_keys(flex, _FLEX_KEYS, fwhere)
    if "fictitious_joints" in flex:
        joints = flex["fictitious_joints"]
        if isinstance(joints, bool) or not isinstance(joints, int) or joints < 1:
            raise ArmSpecError(f"{fwhere}.fictitious_joints: expected an integer >= 1")
    elif "sublink_lengths" in flex and isinstance(flex["sublink_lengths"], list):
        joints = len(flex["sublink_lengths"]) - 1
    else:
        joints = 1
    sublinks = joints + 1
    lengths = _number_list(flex, "sublink_lengths", fwhere, sublinks,
                           default=[length / sublinks] * sublinks, positive=True)
    if "sublink_lengths" in flex and len(flex["sublink_lengths"]) < 2:
        raise ArmSpecError(f"{fwhere}.sublink_lengths: a flexible link needs at least two "
                           "sublinks (one fictitious joint)")
    if not math.isclose(sum(lengths), length, rel_tol=1e-9, abs_tol=1e-12):
        raise ArmSpecError(
            f"{fwhere}.sublink_lengths: sum {sum(lengths)} differs from {where}.length {length}"
        )
    masses = _number_list(flex, "sublink_masses", fwhere, sublinks,
                          default=[mass * s / length for s in lengths], positive=True)
    if not math.isclose(sum(masses), mass, rel_tol=1e-9, abs_tol=1e-12):
        raise ArmSpecError(
            f"{fwhere}.sublink_masses: sum {sum(masses)} differs from {where}.mass {mass}"
        )
    stiffness = _number_list(flex, "stiffness", fwhere, joints, positive=True)
    damping = _number_list(flex, "damping", fwhere, joints, default=[0.0] * joints,
                           nonnegative=True)
    bodies = []
    for j, (sub_length, sub_mass) in enumerate(zip(lengths, masses, strict=True)):
        com, inertia = _body_geometry(sub_length, sub_mass, mass_model)
        sub_name = f"{name}.{chr(ord('a') + j)}"
        if j == 0:
            bodies.append(Body(sub_name, sub_length, sub_mass, com, inertia, True, **actuator))
        else:
            bodies.append(Body(sub_name, sub_length, sub_mass, com, inertia, False,
                               fictitious_stiffness=stiffness[j - 1],
                               fictitious_damping=damping[j - 1]))
    return bodies


def _parse_path(table: dict, n: int) -> PathSpec:
    if not isinstance(table, dict):
        raise ArmSpecError("path: expected a table")
    _check_keys(table, _PATH_KEYS, "path")
    centre = table.get("centre")
    if (not isinstance(centre, list) or len(centre) != 2
            or not all(isinstance(c, int | float) and not isinstance(c, bool)
                       and math.isfinite(c) for c in centre)):
        raise ArmSpecError("path.centre: expected two finite numbers [x, y] in m")
    radius = _number(table, "radius", "path", positive=True)
    orientation = _number(table, "orientation", "path", default=0.0)
    if "orientation" in table and n != 3:
        raise ArmSpecError("path.orientation: only a three-joint arm has an orientation")
    elbow = table.get("elbow", "up")
    if elbow not in ELBOWS:
        raise ArmSpecError(f"path.elbow: {elbow!r} is not one of {', '.join(ELBOWS)}")
    return PathSpec((float(centre[0]), float(centre[1])), radius, orientation, elbow)


def parse_arm(data: dict, source: str = "") -> ArmSpec:
    """Validate a parsed TOML document and build the chain of bodies."""
    _check_keys(data, _TOP_KEYS, "")
    name = data.get("name", Path(source).stem if source else "arm")
    if not isinstance(name, str) or not name:
        raise ArmSpecError("name: expected a non-empty string")
    gravity = _number(data, "gravity", "", default=9.81, nonnegative=True)
    links = data.get("link")
    if not isinstance(links, list) or not links:
        raise ArmSpecError("link: expected at least one [[link]] table")
    bodies: list[Body] = []
    for index, link in enumerate(links):
        bodies.extend(_parse_link(link, index))
    n = sum(b.actuated for b in bodies)
    if n not in (2, 3):
        raise ArmSpecError(
            f"link: a planar arm modelled in end-point coordinates needs 2 links (p = x, y) or "
            f"3 links (p = x, y, phi); got {n}"
        )
    m = len(bodies) - n
    if m > n:
        raise ArmSpecError(
            f"link: {m} fictitious joints exceed the {n} actuators that can damp them "
            "((3.8) is not solvable for m > n)"
        )
    if "path" not in data:
        raise ArmSpecError("path: missing (centre and radius of the end-point circle)")
    path = _parse_path(data["path"], n)
    names = tuple(link.get("name", f"link{i + 1}") for i, link in enumerate(links))
    if len(set(names)) != len(names):
        raise ArmSpecError("link.name: link names must be unique")
    return ArmSpec(name, gravity, tuple(bodies), path, source, names)


def builtin_arms() -> list[str]:
    """Names of the arm specs shipped with flexarm."""
    files = resources.files("reference").joinpath("arms").iterdir()
    return sorted(f.name[: -len(".toml")] for f in files if f.name.endswith(".toml"))


def load_arm(name_or_path: str | Path = "paper-two-link") -> ArmSpec:
    """Load a shipped arm by name (``paper-two-link``) or an arm spec file by path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ArmSpecError(f"{path}: no such arm spec file")
        text, source = path.read_text(), str(path)
    else:
        resource = resources.files("reference").joinpath("arms", f"{name_or_path}.toml")
        if not resource.is_file():
            raise ArmSpecError(
                f"{name_or_path}: not a file and not a shipped arm "
                f"(shipped: {', '.join(builtin_arms())})"
            )
        text, source = resource.read_text(), f"{name_or_path}.toml"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ArmSpecError(f"{source}: not valid TOML: {exc}") from exc
    try:
        return parse_arm(data, source)
    except ArmSpecError as exc:
        raise ArmSpecError(f"{source}: {exc}") from None


def with_payload(arm: ArmSpec, mass: float) -> ArmSpec:
    """The arm carrying a point mass at its tip (the plant changes; a controller's model not)."""
    if not mass >= 0:
        raise ArmSpecError(f"payload: mass must be >= 0, got {mass}")
    last = arm.bodies[-1]
    total = last.mass + mass
    com = (last.mass * last.com_distance + mass * last.length) / total
    inertia = (last.inertia + last.mass * (last.com_distance - com) ** 2
               + mass * (last.length - com) ** 2)
    tip = replace(last, mass=total, com_distance=com, inertia=inertia)
    return replace(arm, name=f"{arm.name}+{mass:g}kg", bodies=arm.bodies[:-1] + (tip,))


def perturbed_plant(arm: ArmSpec, payload: float = 0.0, stiffness_scale: float = 1.0,
                    damping: float | None = None) -> ArmSpec:
    """The arm as a plant its controller's model does not know: every fictitious joint's Ks
    times ``stiffness_scale``, its Kd replaced by ``damping`` (None: the arm's), ``payload`` kg
    at the tip (the robustness campaigns' perturbations)."""
    bodies = tuple(
        body if body.actuated else replace(
            body, fictitious_stiffness=body.fictitious_stiffness * stiffness_scale,
            fictitious_damping=body.fictitious_damping if damping is None else damping)
        for body in arm.bodies)
    plant = replace(arm, bodies=bodies)
    return with_payload(plant, payload) if payload else plant
