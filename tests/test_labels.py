"""Relabelling the robots when the tube has folded onto the open side: the view of an
observation, the inputs back to the robots, the fold test, and the enveloping
controller swapping once and solving on the relabelled state."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tests.test_fallbacks import N, _result
from tubeherd.control import EnvelopingController
from tubeherd.control.mpc.controller import Labels, folded
from tubeherd.control.stages import default_stages
from tubeherd.control.stages.envelop import FOLD
from tubeherd.core import Observation, Rect
from tubeherd.scenario import parse_scenario

ROBOTS = np.array([[0.80, 0.20, np.pi / 2], [0.60, 0.20, np.pi / 2]])  # open side +y
BACK = np.array([[0.75, 0.17], [0.70, 0.16], [0.65, 0.17]])  # the tube behind (-y)


def _obs(q, age=None) -> Observation:
    sq = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]) + [0.7, 0.45]
    r = Rect(0.0, 0.0, 1.4, 0.8)
    return Observation(
        0.0, ROBOTS.copy(), np.array(q, float), (sq,), (), Rect(0, 0.6, 0.2, 0.8), r, age or {}
    )


def test_the_view_swaps_robots_markers_and_their_ages_and_the_inputs_go_back():
    age = {"robot_1": 0.1, "robot_2": 0.2, "marker_1": 1.0, "marker_2": 2.0, "marker_3": 3.0}
    obs = _obs(BACK, age)
    v = Labels(swapped=True).view(obs)
    np.testing.assert_array_equal(v.robots, ROBOTS[::-1])
    np.testing.assert_array_equal(v.markers, BACK[::-1])
    assert v.age == {
        "robot_1": 0.2,
        "robot_2": 0.1,
        "marker_1": 3.0,
        "marker_2": 2.0,
        "marker_3": 1.0,
    }
    back = Labels(swapped=True).view(v)
    np.testing.assert_array_equal(back.robots, obs.robots)
    assert back.age == obs.age and Labels().view(obs) is obs
    u = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]])
    np.testing.assert_array_equal(Labels(swapped=True).inputs(u), u[:, [2, 3, 0, 1]])
    np.testing.assert_array_equal(Labels().inputs(u[0]), u[0])


def test_the_tube_is_folded_when_its_middle_lies_more_than_FOLD_on_the_open_side():
    ahead = BACK * [1, -1] + [0, 0.4]  # mirrored about y = 0.2: the middle 4 cm ahead
    assert not folded(_obs(BACK), FOLD)
    assert folded(_obs(ahead), FOLD)
    straight = np.column_stack([[0.75, 0.70, 0.65], [0.2, 0.2 + 0.99 * FOLD, 0.2]])
    assert not folded(_obs(straight), FOLD)
    straight[1, 1] = 0.2 + 1.01 * FOLD
    assert folded(_obs(straight), FOLD)
    straight[1] = np.nan
    assert not folded(_obs(straight), FOLD)


class FakeSolve:
    """Stands in for problem.solve: a converged plan driving robot 1 at 0.01 m/s and
    robot 2 at 0.02 m/s, its predicted markers told apart by index; keeps the robots it
    was given."""

    def __init__(self):
        self.robots = []

    def __call__(self, robots, q, *args, **kwargs):
        self.robots.append(np.array(robots))
        inputs = np.tile([0.01, 0.0, 0.02, 0.0], (N, 1))
        markers = np.tile(np.arange(3.0)[:, None] * [1.0, 0.0], (N + 1, 1, 1))
        return replace(_result(0, True), inputs=inputs, markers=markers)


def test_a_folded_tube_in_the_approach_swaps_the_labels_once(base):
    c = EnvelopingController(parse_scenario(base))
    c.problem.solve = solve = FakeSolve()
    u = np.asarray(c.step(_obs(BACK)))
    assert not c.labels.swapped and "relabelled" not in c.last.note
    np.testing.assert_allclose(u, [0.01, 0.0, 0.02, 0.0])
    c.reset()
    ahead = BACK * [1, -1] + [0, 0.4]
    u = np.asarray(c.step(_obs(ahead)))
    assert c.labels.swapped and "robots relabelled" in c.last.note
    np.testing.assert_array_equal(solve.robots[-1], ROBOTS[::-1])  # solved relabelled
    np.testing.assert_allclose(u, [0.02, 0.0, 0.01, 0.0])  # robot 1's own input first
    np.testing.assert_allclose(c.last.command, u)
    np.testing.assert_allclose(
        c.last.predicted[:, 0], [2.0, 1.0, 0.0]
    )  # in the observation's order
    for _ in range(5):  # under the new labels the tube is behind: no second swap
        c.step(_obs(ahead))
        assert c.labels.swapped
    np.testing.assert_allclose(c.planned_inputs()[0], [0.02, 0.0, 0.01, 0.0])


def test_the_stages_of_a_mission_share_their_labels(base):
    envelop, transport = default_stages(parse_scenario(base))
    assert envelop.labels is transport.labels
    envelop.labels.swapped = True
    assert transport.labels.swapped
