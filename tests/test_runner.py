"""The runner's outcomes and tallies on crafted missions: a collision, a diverging
simulation, a return to an earlier stage, and clearances against the geometry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tubeherd.core import Command
from tubeherd.model.kinematics import arc_tube_markers
from tubeherd.plants import PlantWrapper
from tubeherd.plants.sim import SimulationDiverged, World
from tubeherd.runner import LOG_NAME, SUMMARY_NAME, read_log, run_mission
from tubeherd.scenario import parse_scenario


class Drive:
    """A stage that commands a fixed velocity pair for ``periods`` periods, then is done;
    with ``back_to``, it sends the mission back once after ``periods``."""

    outcome = "driven"

    def __init__(self, name, u, periods, back_to=None):
        self.name, self.u, self.periods, self.back_to = name, np.asarray(u, float), periods, back_to
        self.n, self.resets, self.went_back = 0, 0, False
        self.last = self.stats = None

    def reset(self):
        self.n = 0
        self.resets += 1

    def step(self, obs):
        self.n += 1
        return Command(self.u)

    def done(self, obs):
        if self.n < self.periods:
            return None
        return None if (self.back_to and not self.went_back) else f"{self.periods} periods"

    def regress(self, obs):
        if self.back_to and not self.went_back and self.n >= self.periods:
            self.went_back = True
            return self.back_to, "sent back"
        return None

    def summary(self):
        return {"periods": self.n}


def test_driving_into_a_wall_is_a_collision_with_its_last_step_recorded(base, tmp_path):
    sc = parse_scenario(base)  # robots at y = 0.2 facing +y; the north wall at y = 0.8
    stage = Drive("drive", [0.15, 0.0, 0.15, 0.0], 100)
    s = run_mission(sc, stages=[stage], out_dir=tmp_path).summary
    assert s["outcome"] == "collision" and not s["success"]
    assert "robot_wall" in s["reason"] or "tube_wall" in s["reason"]
    # 0.56 m to the wall at 0.15 m/s: the contact comes after about 3.7 s
    assert 3.0 < s["times"]["total_s"] < 4.5
    assert s["clearance"]["min_wall_m"] == 0.0  # the contact, not the step before it
    _, steps, end = read_log(tmp_path / LOG_NAME)
    last = steps[-1]
    assert last["truth"]["contacts"]["robot_wall"] and last["command"] is None
    assert (
        min(last["truth"]["clearance"]["robot_wall"], last["truth"]["clearance"]["tube_wall"]) == 0
    )
    assert end["summary"]["outcome"] == "collision"


class Diverging(PlantWrapper):
    """The world, made to diverge at the given step (an absurd velocity injected)."""

    def __init__(self, plant, at):
        super().__init__(plant)
        self.at, self.k = at, 0

    def step(self, command):
        self.k += 1
        if self.k == self.at:
            self.plant.data.qvel[:] = 1e12
        return self.plant.step(command)


def test_a_diverging_simulation_ends_the_run_with_its_reason(base, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working folder
    sc = parse_scenario(base)
    with World(sc) as world:
        s = run_mission(
            sc, plant=Diverging(world, 3), stages=[Drive("d", np.zeros(4), 50)], out_dir=tmp_path
        ).summary
    assert s["outcome"] == "simulation_diverged" and "diverged" in s["reason"]
    assert s["times"]["total_s"] == pytest.approx(2 * sc.simulation.control_period)
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["outcome"] == "simulation_diverged"
    with World(sc) as world, pytest.raises(SimulationDiverged):
        Diverging(world, 1).step(np.zeros(4))


def test_going_back_to_a_stage_resets_it(base):
    sc = parse_scenario(base)
    a = Drive("a", np.zeros(4), 2)
    b = Drive("b", np.zeros(4), 3, back_to="a")
    s = run_mission(sc, stages=[a, b]).summary
    assert [(t["source"], t["target"]) for t in s["transitions"]] == [
        ("a", "b"),
        ("b", "a"),
        ("a", "b"),
        ("b", "done"),
    ]
    # entering b twice and a once more: each entry resets the stage (the first stage is
    # new at the start)
    assert (a.resets, b.resets) == (1, 2)
    assert s["times"]["a_s"] == pytest.approx(4 * sc.simulation.control_period)
    assert s["outcome"] == "driven" and s["b"] == {"periods": 3}


def _elastica_deflection(length: float, chord: float) -> float:
    """Mid-span deflection of an inextensible elastic rod with pinned ends (Euler's
    elastica, first mode): chord / L = 2 E(k) / K(k) - 1 and h = k L / K(k)."""
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    m = brentq(lambda m: 2 * ellipe(m) / ellipk(m) - 1 - chord / length, 1e-12, 1 - 1e-12)
    return float(np.sqrt(m) * length / ellipk(m))


def test_clearances_match_the_geometry_of_a_still_scene(base):
    """Robots at rest 0.2 m apart, a box to the right of robot 1: the obstacle clearance
    is the gap from robot 1's rim to the box; the wall clearance is the tube's sag below
    the robots to the south wall, the sag of Euler's elastica (0.098 m for 0.30 m over a
    0.20 m chord; the circular arc the tube starts in would give 0.093 m)."""
    base["obstacles"] = [{"type": "box", "center": [1.0, 0.2], "size": [0.1, 0.1]}]
    sc = parse_scenario(base)
    s = run_mission(sc, stages=[Drive("still", np.zeros(4), 6)]).summary
    r_e, tube_r = sc.robots.radius, sc.tube.outer_diameter / 2
    assert s["clearance"]["min_obstacle_m"] == pytest.approx(0.95 - (0.80 + r_e), abs=1e-3)
    h = _elastica_deflection(sc.tube.length, 0.2)
    arc = arc_tube_markers([0.80, 0.20], [0.60, 0.20], sc.tube.length, 201)
    assert 0.2 - arc[:, 1].min() < h - 0.004  # the arc is not the rest shape
    # measured 0.09869 m against the elastica's 0.09889 m
    assert s["clearance"]["min_wall_m"] == pytest.approx(0.2 - h - tube_r, abs=1e-3)
    assert s["robot_distance_m"]["min"] == pytest.approx(0.2, abs=1e-3)


# ------------------------------------------------------------- the supervisor, pure


class Judge:
    """A stage controller whose completion and regression are scripted by the time of
    the observation asked about; it keeps the observations it was asked about."""

    outcome = "judged"

    def __init__(self, done_at=(), back_at=(), back_to="a"):
        self.done_at, self.back_at, self.back_to = set(done_at), set(back_at), back_to
        self.asked: list = []

    def done(self, obs):
        self.asked.append(obs)
        return f"done at {obs.t}" if obs.t in self.done_at else None

    def regress(self, obs):
        return (self.back_to, f"back at {obs.t}") if obs.t in self.back_at else None


def _at(t):
    from tubeherd.core import Observation, Rect

    r = Rect(0.0, 0.0, 1.0, 1.0)
    return Observation(t, np.zeros((2, 3)), np.zeros((3, 2)), (), (), r, r)


def test_the_supervisor_walks_a_table_of_three_and_records_every_transition():
    """Each stage done moves to the next (the last to DONE), a regression to the stage
    it names; every transition is kept with its time, source, target and reason, and
    each controller is asked about the observation itself."""
    from tubeherd.runner import DONE, Supervisor, Transition

    ctrls = {
        "a": Judge(done_at={1, 4}),
        "b": Judge(done_at={2, 5}),
        "c": Judge(done_at={6}, back_at={3}),
    }
    sup = Supervisor(stages=("a", "b", "c"))
    stages = []
    for t in range(1, 8):
        obs = _at(float(t))
        stages.append(sup.update(obs, ctrls))
        if t <= 6:
            asked = ctrls[[tr.source for tr in sup.transitions if tr.t == t][0]].asked
            assert asked[-1] is obs
    assert stages == ["b", "c", "a", "b", "c", DONE, DONE]
    assert sup.transitions == [
        Transition(1.0, "a", "b", "done at 1.0"),
        Transition(2.0, "b", "c", "done at 2.0"),
        Transition(3.0, "c", "a", "back at 3.0"),
        Transition(4.0, "a", "b", "done at 4.0"),
        Transition(5.0, "b", "c", "done at 5.0"),
        Transition(6.0, "c", DONE, "done at 6.0"),
    ]
    assert len(ctrls["c"].asked) == 2  # t = 3 and 6; at t = 7 the mission is DONE: no one asked


def test_the_supervisor_refuses_a_bad_table_and_a_regression_forward():
    from tubeherd.runner import Supervisor

    for table in ((), ("a", "b", "a")):
        with pytest.raises(ValueError, match=r"distinct stage names, got \["):
            Supervisor(stages=table)
    sup = Supervisor(stages=("a", "b", "c"))
    ctrls = {"a": Judge(back_at={1}, back_to="c"), "b": Judge(), "c": Judge()}
    with pytest.raises(ValueError, match="stage a went back to c, not an earlier stage"):
        sup.update(_at(1.0), ctrls)
    assert sup.stage == "a" and sup.transitions == []


def test_mission_end_the_time_limit_is_reached_at_it_and_contacts_are_named():
    from tubeherd.core import GroundTruth
    from tubeherd.runner import COLLISIONS, Supervisor, mission_end

    sup = Supervisor(stages=("a",))
    ctrls = [Judge()]
    assert mission_end(sup, ctrls, _at(59.85), None, 60.0) is None
    assert mission_end(sup, ctrls, _at(60.0), None, 60.0) == (
        "timeout",
        "time limit 60.0 s reached",
    )
    contacts = dict.fromkeys(COLLISIONS, False) | {"tube_obstacle": True, "robot_wall": True}
    truth = GroundTruth(
        1.5, np.zeros((1, 3)), np.zeros((5, 2)), 1.0, {}, contacts, 0.0, np.zeros(2)
    )
    assert mission_end(sup, ctrls, _at(1.5), truth, 60.0) == (
        "collision",
        "contact tube_obstacle, robot_wall at t = 1.50 s",
    )
    sup.update(_at(2.0), {"a": Judge(done_at={2.0})})
    assert mission_end(sup, ctrls, _at(2.0), truth, 60.0) == ("judged", "done at 2.0")
