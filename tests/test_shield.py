"""The shield on the robots' commands (tubeherd.control.shield): analytic cases of (1)
and, in MuJoCo, robots driven at a wall and an obstacle that stop short of them."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tubeherd.control import EnvelopingController
from tubeherd.control.shield import BACK_OFF, UNPIN_MARGIN, shield, unpin, way
from tubeherd.core import Observation, Rect
from tubeherd.model.kinematics import unicycle_step
from tubeherd.plants.sim import World
from tubeherd.scenario import parse_scenario

from .test_fallbacks import Script, _bad, _result

R_E, DT, MARGIN, DECEL = 0.04, 0.15, 0.002, 2.0
#: a square obstacle whose west side is the line x = 1
BOX = (np.array([[1.0, 0.8], [1.2, 0.8], [1.2, 1.2], [1.0, 1.2]]),)
STILL = np.zeros(4)


def _at(gap: float, heading: float) -> np.ndarray:
    """Robot 1 with its rim ``gap`` west of the box, robot 2 far from everything."""
    return np.array([[1.0 - R_E - gap, 1.0, heading], [0.5, 0.5, 0.0]])


def test_the_way_is_the_period_at_the_command_then_the_stop():
    # From standstill at v for dt, then to a stop at DECEL: v dt + v^2 / (2 DECEL).
    for v in (0.15, -0.1, 0.04):
        end = way(np.array([0.0, 0.0, 0.0]), 0.0, v, 0.0, DT, DECEL)[-1]
        np.testing.assert_allclose(end, [v * DT + math.copysign(v * v / (2 * DECEL), v), 0.0])
    # From 0.15 m/s commanded to stop: the stopping way alone, 5.6 mm.
    end = way(np.array([0.0, 0.0, 0.0]), 0.15, 0.0, 0.0, DT, DECEL)[-1]
    np.testing.assert_allclose(end, [0.15**2 / (2 * DECEL), 0.0])


@pytest.mark.parametrize(
    ("gap", "share"),
    [
        # from standstill at v = 0.15: the way v dt + v^2 / (2 DECEL) is 2.81 cm in
        # full, 1.27 cm at half, 0.60 cm at a quarter; the largest share whose way
        # keeps the rim 2 mm from the box
        (0.035, 1.0),  # 3.5 - 2.81 = 0.69 cm
        (0.02, 0.5),  # 2 - 1.27 = 0.73 cm (in full: -0.81 cm)
        (0.01, 0.25),  # 1 - 0.60 = 0.40 cm (at half: -0.27 cm)
        (0.007, 0.0),  # 0.7 - 0.60 = 0.10 cm < 2 mm: no share keeps it
    ],
)
def test_the_speed_toward_an_obstacle_is_cut_to_the_largest_share_that_keeps_the_margin(gap, share):
    u = np.array([0.15, 0.3, 0.1, 0.0])
    out, cut = shield(_at(gap, 0.0), u, STILL, BOX, R_E, MARGIN, DT, DECEL)
    assert out[0] == pytest.approx(share * 0.15, abs=1e-12)
    np.testing.assert_array_equal(out[1:], u[1:])  # w and the other robot untouched
    assert cut == ([] if share == 1.0 else [(0, share)])


def test_a_robot_running_on_is_stopped_earlier():
    # Its rim 1.5 cm off the box. From standstill, the half share's way is 1.27 cm and
    # keeps 2.3 mm. At 0.15 m/s already, the robot first slows from 0.15 to 0.075 over
    # 37.5 ms: 1.41 cm, 0.9 mm left; a quarter's way is 0.91 cm.
    u = np.array([0.15, 0.0, 0.0, 0.0])
    assert shield(_at(0.015, 0.0), u, STILL, BOX, R_E, MARGIN, DT, DECEL)[1] == [(0, 0.5)]
    assert shield(_at(0.015, 0.0), u, u, BOX, R_E, MARGIN, DT, DECEL)[1] == [(0, 0.25)]


def test_a_stop_while_running_on_is_no_cut():
    # Commanded to stop at 0.15 m/s with its rim 4 mm off: it runs on 5.6 mm whatever
    # the share, and the stop is sent as it is, not counted as a cut.
    u, running = np.zeros(4), np.array([0.15, 0.0, 0.0, 0.0])
    out, cut = shield(_at(0.004, 0.0), u, running, BOX, R_E, MARGIN, DT, DECEL)
    np.testing.assert_array_equal(out, u)
    assert cut == []


def test_backing_into_an_obstacle_is_cut_like_driving_into_it():
    u = np.array([-0.15, 0.0, 0.0, 0.0])
    out, cut = shield(_at(0.02, math.pi), u, STILL, BOX, R_E, MARGIN, DT, DECEL)
    assert out[0] == pytest.approx(-0.075) and cut == [(0, 0.5)]


@pytest.mark.parametrize(
    "heading",
    [math.pi, math.pi / 2],  # straight away from the box; along its side
)
def test_a_robot_within_the_margin_may_move_where_it_gets_no_closer(heading):
    # Its rim 1 mm from the box, inside the margin: away or along the side is allowed.
    u = np.array([0.15, 0.0, 0.0, 0.0])
    out, cut = shield(_at(0.001, heading), u, STILL, BOX, R_E, MARGIN, DT, DECEL)
    np.testing.assert_array_equal(out, u)
    assert cut == []


@pytest.mark.parametrize(
    ("heading", "v", "backs"),
    [
        (0.0, 0.0, -BACK_OFF),  # standing, facing the box: back
        (math.pi, 0.0, BACK_OFF),  # standing, its back to the box: forward
        (0.0, 0.1, -BACK_OFF),  # driving into it
    ],
)
def test_a_robot_within_the_margin_that_stands_or_closes_in_backs_off(heading, v, backs):
    # Its rim 1 mm from the box (the tube's pull drags a stopped robot).
    u = np.array([v, 0.2, 0.0, 0.0])
    out, cut = shield(_at(0.001, heading), u, STILL, BOX, R_E, MARGIN, DT, DECEL)
    np.testing.assert_array_equal(out, [backs, 0.2, 0.0, 0.0])
    assert cut == [(0, None)]


#: an arena whose east wall is the line x = 1 (the box's west side)
WALLED = Rect(0.0, 0.0, 1.0, 2.0)


@pytest.mark.parametrize(
    ("heading", "v", "backs"),
    [
        (0.0, 0.0, -BACK_OFF),  # standing, facing the wall: back
        (math.pi, 0.0, BACK_OFF),  # standing, its back to the wall: forward
        (0.0, 0.1, -BACK_OFF),  # driving into it
        (math.pi / 2, 0.1, None),  # along it: left alone
        (math.pi, 0.1, None),  # away from it: left alone
    ],
)
def test_a_robot_at_a_wall_backs_off_it_as_off_an_obstacle(heading, v, backs):
    # Its rim 1 mm from the east wall, no obstacles: standing or closing in, it backs
    # off; moving along or away it is left alone, as no cut is made for a wall.
    u = np.array([v, 0.0, 0.0, 0.0])
    out, cut = shield(_at(0.001, heading), u, STILL, (), R_E, MARGIN, DT, DECEL, WALLED)
    if backs is None:
        np.testing.assert_array_equal(out, u)
        assert cut == []
    else:
        np.testing.assert_array_equal(out, [backs, 0.0, 0.0, 0.0])
        assert cut == [(0, None)]
    # without the arena the wall is not seen
    out, cut = shield(_at(0.001, heading), u, STILL, (), R_E, MARGIN, DT, DECEL)
    np.testing.assert_array_equal(out, u)
    assert cut == []


def test_driving_at_a_wall_is_left_to_the_bounds():
    # 2 cm from the wall at full speed: the way to a stop is 2.8 cm ((1) at 2 m/s^2), but
    # only the back-off sees the walls; the MPC's bounds (22c) keep the plan inside them
    u = np.array([0.15, 0.0, 0.0, 0.0])
    out, cut = shield(_at(0.02, 0.0), u, STILL, (), R_E, MARGIN, DT, DECEL, WALLED)
    np.testing.assert_array_equal(out, u)
    assert cut == []


def test_robots_driven_at_an_obstacle_through_the_shield_stop_short_of_it(base):
    # Both robots face a box 0.2 m west of them (the tube bulges behind them) and are
    # commanded full speed at it for 3 s; without the shield they stall on it.
    base["robots"]["initial"] = [[0.60, 0.40, math.pi], [0.60, 0.20, math.pi]]
    base["objects"][0]["pose"] = [1.2, 0.4, 0.0]
    base["obstacles"] = [{"type": "box", "center": [0.26, 0.3], "size": [0.2, 0.5]}]
    contact = False
    with World(parse_scenario(base)) as world:
        obs, u = world.reset(0), np.zeros(4)
        for _ in range(20):
            u, _ = shield(
                obs.robots, [0.15, 0.0, 0.15, 0.0], u, obs.obstacles, R_E, MARGIN, DT, DECEL
            )
            obs = world.step(u)
            contact |= world.truth().contacts["robot_obstacle"]
    gaps = obs.robots[:, 0] - R_E - 0.36
    assert not contact
    # short of it by more than the margin (the simulation's robots stop at 2.16 m/s^2,
    # the shield takes 2.0), and by less than a quarter share's way (0.60 cm) more
    assert np.all(gaps > MARGIN) and np.all(gaps < MARGIN + 0.006)


@pytest.mark.parametrize(
    ("margin", "share", "swapped"), [(MARGIN, 0.25, False), (0.0, 1.0, False), (MARGIN, 0.25, True)]
)
def test_the_controllers_commands_go_through_the_shield(base, margin, share, swapped):
    # A plan at 0.15 m/s for both robots; a box 1 cm ahead of robot 1's rim. From
    # standstill, a quarter's way (0.60 cm) is the largest that keeps 2 mm. Margin 0:
    # no shield, the plan as it is.
    base["controller"] = {"shield": {"margin": margin}}
    c = EnvelopingController(parse_scenario(base))
    c.labels.swapped = swapped  # the command and the note name the robots as they are
    robots = np.array(c.scenario.robots.initial, dtype=float)  # (0.8, 0.2) and (0.6, 0.2), +y
    box = np.array([[0.77, 0.25], [0.83, 0.25], [0.83, 0.3], [0.77, 0.3]])
    q = np.array([[0.75, 0.17], [0.70, 0.16], [0.65, 0.17]])
    sq = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]) + [0.7, 0.45]
    obs = Observation(
        0.0, robots, q, (sq,), (box,), c.scenario.receptacle.rect, c.scenario.arena.rect
    )
    plan = replace(_result(0, True), inputs=np.tile([0.15, 0.0, 0.15, 0.0], (30, 1)))
    script = Script(plan, plan)
    c.problem.solve = script
    u = np.asarray(c.step(obs))
    np.testing.assert_allclose(u, [share * 0.15, 0.0, 0.15, 0.0])
    assert c.stats.shielded == (share < 1.0)
    assert ("shield: robot 1's speed to 25 %" in c.last.note) == (share < 1.0)
    c.step(obs)  # the plan dropped after a cut: the next period solves again
    assert len(script.calls) == (2 if share < 1.0 else 1)


def test_the_controller_backs_a_robot_off_the_wall_of_its_observation(base):
    # Robot 1 faces the observed arena's east wall, its rim 1 mm from it, and the plan
    # stops both robots: the shield backs it off the wall (west, so back), with the note
    # and the counter; robot 2, far from everything, keeps the plan's stop.
    c = EnvelopingController(parse_scenario(base))
    robots = np.array(c.scenario.robots.initial, dtype=float)  # (0.8, 0.2) and (0.6, 0.2)
    robots[0, 2] = 0.0
    arena = Rect(0.0, 0.0, robots[0, 0] + R_E + 0.001, 1.0)
    q = np.array([[0.75, 0.17], [0.70, 0.16], [0.65, 0.17]])
    sq = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]) + [0.7, 0.45]
    obs = Observation(0.0, robots, q, (sq,), (), c.scenario.receptacle.rect, arena)
    plan = replace(_result(0, True), inputs=np.zeros((30, 4)))
    c.problem.solve = Script(plan, plan)
    u = np.asarray(c.step(obs))
    np.testing.assert_allclose(u, [-BACK_OFF, 0.0, 0.0, 0.0])
    assert c.stats.shielded == 1
    assert "shield: robot 1 backs off" in c.last.note


#: the bound (22c) of the unpin tests: rims 15 mm inside the walls of a 1 m square
WALL_MARGIN, V_MAX, W_MAX = 0.015, 0.15, 0.4
SQUARE = Rect(0.0, 0.0, 1.0, 1.0)


def _rims(pose: np.ndarray) -> np.ndarray:
    x, y = pose[:2]
    return np.array([x, 1.0 - x, y, 1.0 - y]) - R_E


@pytest.mark.parametrize(
    ("xy", "heading"),
    [
        ((0.5, R_E + 0.005), 0.0),  # along the bottom wall: it must turn first
        ((0.5, R_E + 0.005), -math.pi / 2 + 0.2),  # nose to the wall: it backs off
        ((0.5, R_E + 0.005), math.pi / 2 + 2 * math.pi),  # facing in (a heading past 2 pi)
        ((1.0 - R_E - 0.002, 0.5), 2.5),  # the east wall, facing north-west
        ((1.0 - R_E - 0.002, 0.5), -2.5),  # the east wall, facing south-west
        ((R_E + 0.004, R_E + 0.008), 0.0),  # the south-west corner
        ((R_E + 0.004, R_E + 0.008), -math.pi / 6),  # the corner, facing the south wall
        ((0.0542, 0.0554), -0.70),  # rims 14.2 and 15.4 mm: off one wall toward the other
    ],
)
def test_unpin_takes_a_robot_back_inside_its_bound_without_closing_on_a_wall(xy, heading):
    # Robot 1 beyond its bound, followed under (1) period by period: no wall it is
    # within the margin of comes closer, and no other comes within it; it is back
    # inside within the quarter turn at w_max (26.2 periods) and two more, no farther
    # than UNPIN_MARGIN beyond; there its command is zeros. Robot 2, far from the
    # walls, is never moved.
    pose = np.array([*xy, heading])
    periods = 0
    while periods < 40:
        robots = np.array([pose, [0.5, 0.5, 0.0]])
        u = unpin(robots, SQUARE, R_E, WALL_MARGIN, V_MAX, W_MAX, DT)
        np.testing.assert_array_equal(u[2:], 0.0)
        assert abs(u[0]) <= V_MAX / 2 and abs(u[1]) <= W_MAX
        if _rims(pose).min() >= WALL_MARGIN:
            np.testing.assert_array_equal(u, 0.0)
            break
        after = unicycle_step(pose, u[:2], DT)
        before, now = _rims(pose), _rims(after)
        within = before < WALL_MARGIN
        assert np.all(now[within] >= before[within] - 1e-12)
        assert np.all(now[~within] >= WALL_MARGIN)
        pose, periods = after, periods + 1
    assert WALL_MARGIN <= _rims(pose).min() <= WALL_MARGIN + UNPIN_MARGIN + 1e-9
    assert periods <= math.ceil(math.pi / 2 / (W_MAX * DT)) + 2


def test_unpin_leaves_robots_inside_their_bounds_standing():
    robots = np.array([[0.5, R_E + WALL_MARGIN + 1e-6, 0.3], [0.5, 0.5, 0.0]])
    np.testing.assert_array_equal(
        unpin(robots, SQUARE, R_E, WALL_MARGIN, V_MAX, W_MAX, DT), np.zeros(4)
    )


def _beyond(c, rim: float, heading: float) -> Observation:
    """Robot 1 (the robots' own name) with its rim ``rim`` from the observed arena's
    south wall; robot 2 5 cm farther in; both heading ``heading``."""
    robots = np.array(c.scenario.robots.initial, dtype=float)  # (0.8, 0.2) and (0.6, 0.2)
    robots[:, 2], robots[1, 1] = heading, 0.25
    arena = Rect(0.0, robots[0, 1] - R_E - rim, 2.0, 2.0)
    q = np.array([[0.75, 0.27], [0.70, 0.26], [0.65, 0.27]])
    sq = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]) + [0.7, 0.45]
    return Observation(0.0, robots, q, (sq,), (), c.scenario.receptacle.rect, arena)


@pytest.mark.parametrize("swapped", [False, True])
def test_a_failed_solve_with_a_robot_beyond_its_bound_unpins_it(base, swapped):
    # Both solves of the period fail; robot 1's rim is 5 mm from the south wall (its
    # bound 15 mm), heading along it: instead of the stop it turns in, at w_max
    # (e = pi/2, e / dt beyond it), not yet driving; robot 2 stands. The robots may be
    # swapped in the labels' view: the command and the note name them as they are.
    c = EnvelopingController(parse_scenario(base))
    c.labels.swapped = swapped
    c.problem.solve = Script(_bad(), _bad())
    u = np.asarray(c.step(_beyond(c, 0.005, 0.0)))
    np.testing.assert_allclose(u, [0.0, c.scenario.robots.w_max, 0.0, 0.0])
    assert c.last.fallback == "stop" and c.stats.safe_stops == 1 and c.stats.unpins == 1
    assert "unpin: robot 1 back inside the bound (22c)" in c.last.note


def test_a_held_stop_ends_once_the_unpinned_robot_is_back_inside(base):
    # Every solve fails. Periods 0-9 solve (a call and its retry each) with the
    # robots far from the walls; the 10th stop is held N_s periods. In period 10 the
    # tube has dragged robot 1 to 5 mm from the wall, facing in: it drives off at
    # v_max / 2 (11.25 mm in the period); in period 11 it is inside (16.25 mm) and
    # stands, and the hold ends: period 12 solves, where the hold would have lasted
    # until period 13.
    c = EnvelopingController(parse_scenario(base))
    script = Script(*[_bad() for _ in range(30)])
    c.problem.solve = script
    v_max, solving, commands = c.scenario.robots.v_max, [], []
    for k in range(13):
        rim = {10: 0.005, 11: 0.005 + 0.5 * v_max * DT}.get(k, 0.1)
        calls = len(script.calls)
        commands.append(np.asarray(c.step(_beyond(c, rim, math.pi / 2))))
        if len(script.calls) > calls:
            solving.append(k)
    assert solving == [*range(10), 12]
    np.testing.assert_allclose(commands[10], [0.5 * v_max, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(commands[11], np.zeros(4))
    assert c.stats.unpins == 1
