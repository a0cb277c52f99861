"""Scenario files: every shipped one validates; broken ones exit 2 naming the key."""

from __future__ import annotations

import copy
import math

import pytest
import yaml

from tubeherd.cli import main
from tubeherd.model.kinematics import max_object_radius
from tubeherd.scenario import ScenarioError, apply_overrides, load_scenario, parse_scenario

from .conftest import BASE, SCENARIOS

SHIPPED = sorted(SCENARIOS.rglob("*.yaml"))


def test_the_paper_scenarios_are_all_shipped():
    names = {p.stem for p in (SCENARIOS / "paper").glob("*.yaml")}
    assert names == {
        "fig8a",
        "fig8b",
        "fig8c",
        "fig9a",
        "fig9b",
        "fig9c",
        "fig9d",
        "table1_2x4",
        "table1_1x4",
        "table1_1x2",
    }


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_validates(path, capsys):
    assert main(["validate", str(path)]) == 0
    assert "ok" in capsys.readouterr().out


def test_paper_defaults():
    sc = parse_scenario(copy.deepcopy(BASE))
    c = sc.controller
    assert (c.horizon, c.control_steps) == (30, 4)
    assert c.robot_distance == (0.12, 0.27)
    assert c.envelop.d_a == 0.35
    assert sc.simulation.control_period == 0.15
    assert (sc.robots.v_max, sc.robots.w_max, sc.robots.radius) == (0.15, 0.4, 0.04)
    assert (sc.tube.length, sc.tube.outer_diameter, sc.tube.markers) == (0.30, 0.006, 3)
    # Hollow PU tube 6/4 mm at E = 2e7 Pa: EI = E pi (D^4 - d^4) / 64.
    assert sc.tube.bending_stiffness == pytest.approx(2e7 * math.pi * (0.006**4 - 0.004**4) / 64)


def _set(d, path, value):
    node = d
    for k in path[:-1]:
        node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
    node[path[-1]] = value


BROKEN = [
    # (path, value, words the message must contain)
    (("robots", "v_max"), -0.1, ["robots.v_max", "-0.1", "greater than 0"]),
    (("robots", "wheels"), 2, ["robots.wheels", "unknown key"]),
    (("tube", "markers"), 4, ["tube.markers", "4", "odd"]),
    (("tube", "length"), 0.15, ["tube.length", "0.15", "longer than the initial robot distance"]),
    (("schema_version",), 7, ["schema_version", "7"]),
    (
        ("robots", "initial"),
        [[1.39, 0.2, 0.0], [1.19, 0.2, 0.0]],
        ["robots.initial[0]", "inside the arena"],
    ),
    (
        ("robots", "initial"),
        [[0.70, 0.20, 0.0], [0.65, 0.20, 0.0]],
        ["robot distance", "0.050", "7e"],
    ),
    (("receptacle", "center"), [1.35, 0.75], ["receptacle", "inside the arena"]),
    (("objects", 0, "pose"), [0.78, 0.24, 0.0], ["objects[0] and robots.initial[0] overlap"]),
    (
        ("objects", 0, "vertices"),
        [[0, 0], [0.1, 0.1], [0.1, 0], [0, 0.1]],
        ["objects[0].vertices", "simple"],
    ),
    (
        ("objects", 0, "vertices"),
        [[-0.06, -0.06], [0.06, -0.06], [0.06, 0.06], [-0.06, 0.06]],
        ["size limit (4)", "0.085", "by 0.031"],
    ),
    (
        ("obstacles",),
        [{"type": "box", "center": [0.70, 0.45], "size": [0.1, 0.1]}],
        ["obstacles[0]", "overlap"],
    ),
    (
        ("obstacles",),
        [{"type": "cubes", "center": [0.3, 0.3], "nx": 0, "ny": 2}],
        ["obstacles.0", "nx"],
    ),
    (("obstacles",), [{"type": "wall", "center": [0.3, 0.3]}], ["obstacles.0", "wall"]),
    (("simulation", "control_period"), 0.151, ["control_period", "whole number of timesteps"]),
    (
        ("controller", "robot_distance"),
        [0.2, 0.1],
        ["robot_distance", "minimum must be below maximum"],
    ),
    (("controller", "solver"), "cplex", ["controller.solver", "cplex"]),
    (("controller", "distance_margin"), 0.08, ["distance_margin 0.08", "leaves no robot distance"]),
    (("controller", "envelop", "K_d"), [-1.0, 1.0], ["controller.envelop.K_d.0", "greater than 0"]),
    (("simulation", "time_limit"), float("inf"), ["simulation.time_limit", "finite"]),
    (
        ("robots", "initial"),
        [[0.80, 0.05, 1.5708], [0.60, 0.05, 1.5708]],
        ["tube's starting arc", "leaves the arena"],
    ),
]


@pytest.mark.parametrize("path,value,words", BROKEN, ids=lambda x: str(x)[:30])
def test_broken_scenario_exits_2_naming_the_problem(tmp_path, capsys, path, value, words):
    data = copy.deepcopy(BASE)
    _set(data, path, value)
    f = tmp_path / "broken.yaml"
    f.write_text(yaml.safe_dump(data))
    assert main(["validate", str(f)]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, f"{w!r} missing from: {err}"
    assert "Traceback" not in err


def test_every_problem_is_reported_at_once():
    data = copy.deepcopy(BASE)
    data["robots"]["v_max"] = -1
    data["tube"] = {"markers": 2}
    data["robots"]["colour"] = "red"
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data)
    assert len(e.value.problems) == 3


def test_size_limit_message_states_the_excess():
    # A square of half side a has r_t = a sqrt(2); the limit for the paper's tube is
    # max_object_radius (eq. 4), and the message gives the difference.
    r_max, _ = max_object_radius(0.30, 3, 0.04, 0.12, 0.27)
    a = 0.05
    data = copy.deepcopy(BASE)
    data["objects"][0]["vertices"] = [[-a, -a], [a, -a], [a, a], [-a, a]]
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data)
    (msg,) = [p for p in e.value.problems if "size limit" in p]
    assert f"by {a * math.sqrt(2) - r_max:.3f} m" in msg


def test_not_yaml_and_missing_file(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    f.write_text("robots: [unclosed")
    assert main(["validate", str(f), str(tmp_path / "missing.yaml")]) == 2
    err = capsys.readouterr().err
    assert "not valid YAML" in err and "cannot read the file" in err


def test_overrides_reach_nested_and_listed_keys():
    data = apply_overrides(BASE, ["controller.horizon=20", "objects.0.mass=0.25", "tube.markers=5"])
    sc = parse_scenario(data)
    assert (sc.controller.horizon, sc.objects[0].mass, sc.tube.markers) == (20, 0.25, 5)
    assert BASE["objects"][0]["mass"] == 0.1  # the original is untouched
    with pytest.raises(ScenarioError, match="expected key=value"):
        apply_overrides(BASE, ["controller.horizon"])
    with pytest.raises(ScenarioError, match="not valid YAML"):
        apply_overrides(BASE, ["controller.horizon=[1"])
    with pytest.raises(ScenarioError, match="key before '=' is empty"):
        apply_overrides(BASE, ["=3"])


def test_load_scenario_applies_overrides(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(BASE))
    assert load_scenario(f, ["controller.solver=ipopt"]).controller.solver == "ipopt"
