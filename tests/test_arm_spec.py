"""Tests for reference.arm: loading the shipped arms and rejecting bad specs by field name.

Every bad spec is the shipped TOML (parsed with tomllib) with one field changed, so each test
isolates one validation rule.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import replace
from importlib import resources

import pytest

from reference.arm import ArmSpecError, builtin_arms, load_arm, parse_arm

PAPER = "paper-two-link"
THREE = "three-link-two-flexible"


def shipped(name: str) -> dict:
    """The shipped arm file as a fresh dict (safe to mutate)."""
    text = resources.files("reference").joinpath("arms", f"{name}.toml").read_text()
    return tomllib.loads(text)


def rejects(data: dict, *fragments: str) -> str:
    """parse_arm raises ArmSpecError whose message starts with / contains the field name."""
    with pytest.raises(ArmSpecError) as info:
        parse_arm(data)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# -- shipped arms -----------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "n", "m"), [(PAPER, 2, 1), (THREE, 3, 2)])
def test_shipped_arms_load(name, n, m):
    arm = load_arm(name)
    assert (arm.n, arm.m) == (n, m)
    assert arm.name == name
    assert len(arm.bodies) == n + m
    assert arm.endpoint_dim == n
    assert len(arm.fictitious_stiffness) == m and all(k > 0 for k in arm.fictitious_stiffness)
    assert len(arm.actuator_damping) == n and len(arm.torque_limits) == n
    # each actual joint starts a link: the chain begins with an actuated body
    assert arm.bodies[0].actuated
    assert sorted(arm.actual_index + arm.fictitious_index) == list(range(n + m))


@pytest.mark.parametrize("name", [PAPER, THREE])
def test_shipped_arm_bodies_follow_the_file(name):
    data = shipped(name)
    arm = parse_arm(data)
    bodies = iter(arm.bodies)
    for link in data["link"]:
        flex = link.get("flexible")
        count = 1 if flex is None else len(flex["sublink_lengths"])
        parts = [next(bodies) for _ in range(count)]
        assert parts[0].actuated and not any(b.actuated for b in parts[1:])
        assert math.isclose(sum(b.length for b in parts), link["length"])
        assert math.isclose(sum(b.mass for b in parts), link["mass"])
        assert parts[0].actuator_inertia == link.get("actuator_inertia", 0.0)
        if flex is not None:
            assert [b.length for b in parts] == flex["sublink_lengths"]
            assert [b.mass for b in parts] == flex["sublink_masses"]
            assert [b.fictitious_stiffness for b in parts[1:]] == flex["stiffness"]
        model = link.get("mass_model", "rod")
        for b in parts:
            if model == "rod":
                assert math.isclose(b.com_distance, b.length / 2)
                assert math.isclose(b.inertia, b.mass * b.length**2 / 12)
            elif model == "point-tip":
                assert (b.com_distance, b.inertia) == (b.length, 0.0)
    assert next(bodies, None) is None


def test_builtin_arms_lists_both():
    assert {PAPER, THREE} <= set(builtin_arms())


def test_shipped_dict_parses_unchanged():
    """parse_arm leaves the dict it is given as it was, and gives the arm load_arm gives."""
    for name in (PAPER, THREE):
        data = shipped(name)
        given = copy.deepcopy(data)
        arm = parse_arm(data)
        assert data == given, f"parse_arm changed the {name} dict"
        loaded = load_arm(name)
        assert replace(arm, source=loaded.source) == loaded


# -- numbers ----------------------------------------------------------------------------------
def test_negative_mass():
    data = shipped(PAPER)
    data["link"][0]["mass"] = -1.0
    rejects(data, "link[0].mass")


def test_zero_length():
    data = shipped(PAPER)
    data["link"][1]["length"] = 0.0
    rejects(data, "link[1].length")


def test_missing_length():
    data = shipped(PAPER)
    del data["link"][1]["length"]
    rejects(data, "link[1].length", "missing")


@pytest.mark.parametrize(
    ("where", "value", "field"),
    [
        (("link", 0, "mass"), "ten", "link[0].mass"),
        (("link", 1, "length"), True, "link[1].length"),
        (("link", 1, "actuator_inertia"), [1.0], "link[1].actuator_inertia"),
        (("gravity",), "9.81", "gravity"),
        (("link", 0, "flexible", "stiffness"), ["400"], "link[0].flexible.stiffness"),
        (("link", 0, "flexible", "sublink_masses"), [2.0, "8"], "link[0].flexible.sublink_masses"),
        (("path", "radius"), "0.2", "path.radius"),
        (("path", "centre"), [0.5, "0"], "path.centre"),
    ],
)
def test_non_number_values(where, value, field):
    data = shipped(PAPER)
    table = data
    for key in where[:-1]:
        table = table[key]
    table[where[-1]] = value
    rejects(data, field)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_mass(value):
    data = shipped(PAPER)
    data["link"][1]["mass"] = value
    rejects(data, "link[1].mass")


def test_negative_damping_and_gravity():
    data = shipped(PAPER)
    data["link"][0]["actuator_damping"] = -0.1
    rejects(data, "link[0].actuator_damping")
    data = shipped(PAPER)
    data["gravity"] = -9.81
    rejects(data, "gravity")


# -- unknown keys -----------------------------------------------------------------------------
def test_unknown_top_level_key():
    data = shipped(PAPER)
    data["gravitee"] = 9.81
    rejects(data, "gravitee", "unknown key")


def test_unknown_link_key():
    data = shipped(PAPER)
    data["link"][1]["lenght"] = 0.5
    rejects(data, "link[1].lenght", "unknown key")


def test_unknown_flexible_key():
    data = shipped(PAPER)
    data["link"][0]["flexible"]["stifness"] = [400.0]
    rejects(data, "link[0].flexible.stifness", "unknown key")


def test_unknown_path_key():
    data = shipped(PAPER)
    data["path"]["speed"] = 1.0
    rejects(data, "path.speed", "unknown key")


# -- flexible links ---------------------------------------------------------------------------
def test_sublink_lengths_not_summing():
    data = shipped(PAPER)
    data["link"][0]["flexible"]["sublink_lengths"] = [0.25, 0.3]
    rejects(data, "link[0].flexible.sublink_lengths")


def test_sublink_masses_not_summing():
    data = shipped(PAPER)
    data["link"][0]["flexible"]["sublink_masses"] = [2.0, 7.0]
    rejects(data, "link[0].flexible.sublink_masses")


def test_sublink_masses_second_flexible_link():
    data = shipped(THREE)
    data["link"][1]["flexible"]["sublink_masses"] = [1.0, 1.0]
    rejects(data, "link[1].flexible.sublink_masses")


def test_more_fictitious_joints_than_sublinks():
    data = shipped(PAPER)
    data["link"][0]["flexible"]["fictitious_joints"] = 2     # needs three sublinks
    data["link"][0]["flexible"]["stiffness"] = [400.0, 400.0]
    data["link"][0]["flexible"]["damping"] = [0.0, 0.0]
    rejects(data, "link[0].flexible.sublink_lengths")


def test_fictitious_joints_not_an_integer():
    for value in (0, 1.5, True, "1"):
        data = shipped(PAPER)
        data["link"][0]["flexible"]["fictitious_joints"] = value
        rejects(data, "link[0].flexible.fictitious_joints")


def test_single_sublink():
    data = shipped(PAPER)
    flex = data["link"][0]["flexible"]
    flex["sublink_lengths"] = [0.5]
    flex["sublink_masses"] = [10.0]
    rejects(data, "link[0].flexible.sublink_lengths")


@pytest.mark.parametrize("stiffness", [[400.0, 400.0], []])
def test_stiffness_wrong_length(stiffness):
    data = shipped(PAPER)
    data["link"][0]["flexible"]["stiffness"] = stiffness
    rejects(data, "link[0].flexible.stiffness")


def test_stiffness_missing_or_zero():
    data = shipped(PAPER)
    del data["link"][0]["flexible"]["stiffness"]
    rejects(data, "link[0].flexible.stiffness", "missing")
    data = shipped(PAPER)
    data["link"][0]["flexible"]["stiffness"] = [0.0]
    rejects(data, "link[0].flexible.stiffness")


def test_damping_wrong_length():
    data = shipped(THREE)
    data["link"][1]["flexible"]["damping"] = [0.2, 0.2]
    rejects(data, "link[1].flexible.damping")


def test_more_fictitious_joints_than_actuators():
    data = shipped(PAPER)
    data["link"][0]["flexible"] = {"fictitious_joints": 3, "stiffness": [400.0] * 3}
    message = rejects(data, "link")
    assert "3" in message and "2" in message


def test_fictitious_joints_equal_to_actuators_accepted():
    data = shipped(PAPER)
    data["link"][0]["flexible"] = {"fictitious_joints": 2, "stiffness": [400.0] * 2}
    arm = parse_arm(data)
    assert (arm.n, arm.m) == (2, 2)
    assert [b.length for b in arm.bodies[:3]] == pytest.approx([0.5 / 3] * 3)


# -- links, mass model, path ------------------------------------------------------------------
def test_one_link():
    data = shipped(PAPER)
    data["link"] = data["link"][:1]
    rejects(data, "link")


def test_four_links():
    data = shipped(THREE)
    extra = copy.deepcopy(data["link"][2])
    extra["name"] = "hand"
    data["link"].append(extra)
    rejects(data, "link")


def test_no_links():
    data = shipped(PAPER)
    data["link"] = []
    rejects(data, "link")
    del data["link"]
    rejects(data, "link")


def test_duplicate_link_names():
    data = shipped(PAPER)
    data["link"][1]["name"] = data["link"][0]["name"]
    rejects(data, "link.name")


def test_bad_mass_model():
    data = shipped(PAPER)
    data["link"][1]["mass_model"] = "sphere"
    rejects(data, "link[1].mass_model", "sphere")


def test_bad_elbow():
    data = shipped(PAPER)
    data["path"]["elbow"] = "sideways"
    rejects(data, "path.elbow", "sideways")


def test_missing_path():
    data = shipped(PAPER)
    del data["path"]
    rejects(data, "path", "missing")


def test_missing_path_radius():
    data = shipped(PAPER)
    del data["path"]["radius"]
    rejects(data, "path.radius", "missing")


def test_orientation_only_for_three_joints():
    data = shipped(PAPER)
    data["path"]["orientation"] = 0.0
    rejects(data, "path.orientation")


# -- files ------------------------------------------------------------------------------------
def test_invalid_toml_names_the_file(tmp_path):
    path = tmp_path / "broken-arm.toml"
    path.write_text('name = "broken"\n[[link]\nlength = 0.5\n')
    with pytest.raises(ArmSpecError) as info:
        load_arm(path)
    assert str(path) in str(info.value)
    assert "TOML" in str(info.value)


def test_bad_field_in_file_names_file_and_field(tmp_path):
    text = resources.files("reference").joinpath("arms", f"{PAPER}.toml").read_text()
    path = tmp_path / "heavy.toml"
    path.write_text(text.replace("mass = 10.0", "mass = -10.0", 1))
    with pytest.raises(ArmSpecError) as info:
        load_arm(str(path))
    assert str(path) in str(info.value) and "link[0].mass" in str(info.value)


def test_valid_file_loads(tmp_path):
    text = resources.files("reference").joinpath("arms", f"{PAPER}.toml").read_text()
    path = tmp_path / "copy.toml"
    path.write_text(text)
    arm = load_arm(path)
    assert (arm.n, arm.m) == (2, 1)
    assert arm.source == str(path)


def test_missing_file_and_unknown_arm(tmp_path):
    with pytest.raises(ArmSpecError, match="no such arm spec file"):
        load_arm(tmp_path / "absent.toml")
    with pytest.raises(ArmSpecError, match="not a shipped arm"):
        load_arm("no-such-arm")


@pytest.mark.parametrize("centre", [[math.nan, 0.0], [0.5, math.inf]])
def test_non_finite_path_centre(centre):
    """Every other number in a spec must be finite (``_number``); the path centre must be too."""
    data = shipped(PAPER)
    data["path"]["centre"] = centre
    rejects(data, "path.centre")
