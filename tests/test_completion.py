"""The enveloping's completion test: the object inside the tube's loop, the open side
closed on it and the robots settled, for objects over the whole size range of (4)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tubeherd.control.stages.envelop import enclosed
from tubeherd.core import Observation, Rect
from tubeherd.model.geometry import points_in_polygon
from tubeherd.model.kinematics import arc_tube_markers, max_object_radius
from tubeherd.runner import LOG_NAME, run_mission
from tubeherd.scenario import parse_scenario

R_E, L, M = 0.04, 0.30, 5


def observation(d: float, obj_center: np.ndarray, r: float) -> Observation:
    """Robots d apart on y = 0.4 facing +y, the tube an arc bulging to -y (the open
    side +y), a square object of half-diagonal r."""
    chi1, chi2 = np.array([0.7 + d / 2, 0.4]), np.array([0.7 - d / 2, 0.4])
    q = arc_tube_markers(chi1, chi2, L, M, side=1)
    a = r / np.sqrt(2)
    square = obj_center + np.array([[-a, -a], [a, -a], [a, a], [-a, a]])
    robots = np.array([[*chi1, np.pi / 2], [*chi2, np.pi / 2]])
    arena = Rect(0.0, 0.0, 1.4, 0.8)
    return Observation(0.0, robots, q, (square,), (), Rect(0.0, 0.6, 0.2, 0.8), arena)


def test_an_object_in_the_loop_with_the_open_side_closed_is_enclosed():
    r = 0.04
    # d = 0.14: the arc's deepest point lies 0.11 m below the robots' line (y = 0.4)
    for y, held in ((0.35, True), (0.385, False), (0.42, False), (0.28, False)):
        # 5 cm behind the open side: held; 1.5 cm behind it (less than r_t / 2 = 2 cm):
        # not yet; ahead of the robots: no; beyond the tube's bottom (y = 0.294): no
        assert enclosed(observation(0.14, np.array([0.7, y]), r)) is held, y
    # robots wide apart change nothing while the centre is held
    assert enclosed(observation(0.25, np.array([0.7, 0.35]), r))
    # an occluded marker: no verdict of enclosure
    obs = observation(0.14, np.array([0.7, 0.35]), r)
    obs.markers[2] = np.nan
    assert not enclosed(obs)


def triangle_scene(base: dict, r: float) -> dict:
    """An equilateral triangle of circumradius r ahead of the robots, no obstacles."""
    a = np.radians([90.0, 210.0, 330.0])
    base["objects"][0]["vertices"] = np.column_stack([r * np.cos(a), r * np.sin(a)]).tolist()
    base["objects"][0]["pose"] = [0.70, 0.50, 0.3]
    base["simulation"]["time_limit"] = 60.0
    return base


R_MAX = max_object_radius(L, M, R_E, 0.12, 0.27)[0]


SIZES = [0.02, 0.035, round(0.95 * R_MAX, 4)]
PAPER = "||p_v - p_t|| and theta within their thresholds"
LOOP = "the object inside the loop, theta within its threshold, the robots settled"


@pytest.mark.parametrize(
    ("r", "done_distance", "reason"),
    [(r, 0.02, PAPER) for r in SIZES] + [(SIZES[-1], 0.003, LOOP)],
)
def test_enveloping_completes_with_the_object_held_for_every_size(
    base, tmp_path, r, done_distance, reason
):
    """With the paper's 2 cm the paper's test ends the enveloping for every size. For
    the largest object p_v settles 6.7 mm from p_t (an equilibrium of (9) and (15)), so
    with a threshold of 3 mm the loop's test ends it (the smaller ones converge below
    3 mm). Either way the object is held when the stage ends."""
    scene = triangle_scene(base, r)
    scene["controller"] = {"envelop": {"done_distance": done_distance}}
    sc = parse_scenario(scene)
    s = run_mission(sc, until="envelop", out_dir=tmp_path).summary
    assert s["outcome"] == "enveloped", s["reason"]
    assert s["reason"] == reason
    assert s["envelop"]["object_contact"] is False
    # the last step judged from the simulator's truth (the loop of the simulated tube's
    # nodes, not the markers): the object's centre inside it
    steps = [json.loads(x) for x in (tmp_path / LOG_NAME).read_text().splitlines()]
    last = [x for x in steps if x.get("type") == "step"][-1]
    chi = np.array(last["robots"])[:, :2]
    loop = np.vstack([chi[0], last["truth"]["tube_nodes"], chi[1]])
    assert points_in_polygon(np.vstack(last["objects"]).mean(axis=0), loop).all()


def test_the_paper_test_alone_misses_the_largest_objects_equilibrium(base):
    scene = triangle_scene(base, SIZES[-1])
    scene["controller"] = {"envelop": {"done_distance": 0.003, "done_in_loop": False}}
    scene["simulation"]["time_limit"] = 15.0
    s = run_mission(parse_scenario(scene), until="envelop").summary
    assert s["outcome"] == "timeout"
    assert s["envelop"]["final_distance_m"] > 0.003
