"""The push along a wall out of a pocket (tubeherd.control.stages.push)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tubeherd.control.stages.push import BEYOND, GAP, ROOM, RUN_UP, Pusher, plan_push
from tubeherd.core import Command, Rect
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.planning.grid import clearance
from tubeherd.plants import make_plant
from tubeherd.runner import run_mission
from tubeherd.scenario import load_scenario, parse_scenario

R_E = 0.04
ARENA = Rect(0.0, 0.0, 1.0, 0.6)
HALF = 0.025  # the square object's half side: r_t = 0.0354
SQUARE = HALF * np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
P_T = np.array([0.5, 0.085])  # 6 cm from the bottom wall, no robot passes between
BOX = np.array([[0.45, 0.17], [0.55, 0.17], [0.55, 0.25], [0.45, 0.25]])  # 6 cm above it
CHI = np.array([[0.30, 0.35], [0.42, 0.40]])


def test_the_push_runs_along_the_wall_until_the_object_is_clear_of_the_box():
    """The lane 1 cm below the object's centre (7.5 cm from the wall), the pusher's rim
    GAP + RUN_UP behind the object's back. Freed (2 r_e + 1.5 cm between its circle and
    the box's corner (0.55, 0.17)) once its centre is past x = 0.55 + sqrt(0.1304^2 -
    0.085^2) = 0.6489: the first length tried beyond 0.1489 is 0.16, then BEYOND."""
    plan = plan_push(SQUARE + P_T, CHI, ARENA, [BOX], R_E)
    assert plan is not None
    np.testing.assert_allclose(plan.t, [1.0, 0.0], atol=1e-12)
    contact = P_T[0] - HALF - R_E - GAP
    np.testing.assert_allclose(plan.start, [contact - RUN_UP, 0.075], atol=1e-9)
    np.testing.assert_allclose(plan.end, [contact + GAP + 0.16 + BEYOND, 0.075], atol=1e-9)
    np.testing.assert_allclose(plan.object_end, P_T + [0.16 + BEYOND, 0.0], atol=1e-9)
    # robot 1 is the nearer: its route ends at the start, its rim clear of the box and
    # of the object by ROOM (the grid's half cell short at most)
    assert plan.pusher == 0
    np.testing.assert_allclose(plan.route[0], CHI[0])
    np.testing.assert_allclose(plan.route[-1], plan.start)
    way = np.vstack(
        [
            a + np.linspace(0, 1, 50)[:, None] * (b - a)
            for a, b in zip(plan.route[:-1], plan.route[1:], strict=True)
        ]
    )
    assert clearance(way, ARENA, [BOX, SQUARE + P_T]).min() >= R_E + ROOM - 0.01


def test_the_push_goes_the_other_way_when_the_pusher_is_nearer_that_side():
    """Mirrored robots: the push runs to -x, the pusher behind the object's +x side."""
    plan = plan_push(SQUARE + P_T, [1.0, 0.0] + [-1.0, 1.0] * CHI, ARENA, [BOX], R_E)
    assert plan is not None
    np.testing.assert_allclose(plan.t, [-1.0, 0.0], atol=1e-12)
    assert plan.start[0] == pytest.approx(P_T[0] + HALF + R_E + GAP + RUN_UP)


@pytest.mark.parametrize(
    "p_t, obstacles",
    [
        ([0.5, 0.3], [BOX + [0.0, 0.2]]),  # in the open: no wall within 2 (r_e + ROOM)
        ([0.065, 0.065], []),  # in a corner: no room behind it along either wall
        ([0.5, 0.085], [BOX, BOX - [0.16, 0.13], BOX + [0.16, -0.13]]),  # boxed in along it
    ],
)
def test_no_push_where_none_frees_the_object(p_t, obstacles):
    """Out of a corner the pusher cannot get behind the object, and toward the corner
    the object would come closer to the walls; between two boxes on the wall it would
    run into them."""
    assert plan_push(SQUARE + np.array(p_t), CHI, ARENA, obstacles, R_E) is None


def _unicycles(pusher: Pusher, robots: np.ndarray, dt: float, held=None):
    """Run ``pusher`` on two ideal unicycles (1) until it is done: the poses, each
    step's first period, and the robots' largest distance."""
    steps, k, spread = {}, 0, 0.0
    while not pusher.done and k < 6000:
        steps.setdefault(pusher.step, k)
        u = pusher.command(k * dt, robots)
        v, w = u[[0, 2]], u[[1, 3]]
        new = robots + dt * np.column_stack([v * np.cos(robots[:, 2]), v * np.sin(robots[:, 2]), w])
        robots = new if held is None else held
        spread = max(spread, float(np.linalg.norm(robots[0, :2] - robots[1, :2])))
        k += 1
    steps["end"] = k
    return robots, steps, spread


def test_the_pusher_drives_its_route_turns_along_the_wall_and_pushes_to_the_end():
    plan = plan_push(SQUARE + P_T, CHI, ARENA, [BOX], R_E)
    robots = np.column_stack([CHI, [0.0, math.pi]])
    pusher = Pusher(plan, 0.0, 0.04, 0.075, 0.4, 0.3)
    end, steps, spread = _unicycles(pusher, robots, 0.05)
    assert pusher.failed == "" and list(steps) == ["route", "align", "push", "end"]
    # at the end within the route's stop tolerance plus a period at 0.04 m/s, in the lane
    assert end[0, 0] == pytest.approx(plan.end[0], abs=0.004 + 0.002)
    assert end[0, 1] == pytest.approx(plan.end[1], abs=0.005)
    # the follower waited on the pusher's trail: never further than the tube allows
    assert spread <= 0.3 - 0.02 + 0.075 * 0.05 + 1e-9


def test_a_held_pusher_gives_its_route_up_after_2_5_s():
    plan = plan_push(SQUARE + P_T, CHI, ARENA, [BOX], R_E)
    robots = np.column_stack([CHI, [0.0, math.pi]])
    pusher = Pusher(plan, 0.0, 0.04, 0.075, 0.4, 0.3)
    _, steps, _ = _unicycles(pusher, robots, 0.05, held=robots)
    assert pusher.failed == "route" and list(steps) == ["route", "end"]
    assert steps["end"] == 51  # the 51st period, at t = 2.5 s


@pytest.mark.slow
def test_a_robot_pushes_the_object_out_of_the_pocket_in_the_world():
    """In MuJoCo, from the robots of the analytic case: the object rides along the wall
    at least 0.15 m of the 0.20 planned, off the wall, and neither robot nor the tube
    touches the box or a wall."""
    sc = parse_scenario(
        {
            "schema_version": 1,
            "name": "pocket",
            "arena": {"width": ARENA.xmax, "height": ARENA.ymax},
            "robots": {"initial": [[*CHI[0], 0.0], [*CHI[1], math.pi]]},
            "objects": [{"name": "square", "vertices": SQUARE.tolist(), "pose": [*P_T, 0.0], "mass": 0.2, "friction": 0.5}],
            "obstacles": [{"type": "box", "center": [0.5, 0.21], "size": [0.1, 0.08]}],
            "receptacle": {"center": [0.85, 0.45], "size": [0.25, 0.25]},
        }
    )  # fmt: skip
    plant = make_plant(sc)
    try:
        obs = plant.reset(0)
        plan = plan_push(obs.object_outline, obs.chi, obs.arena, obs.obstacles, R_E)
        pusher = Pusher(plan, obs.t, 0.04, 0.075, 0.4, sc.tube.length)
        start, touched = obs.object_outline.mean(axis=0), set()
        while not pusher.done and obs.t < 90.0:
            p_t = minimum_enclosing_circle(obs.object_outline)[0]
            obs = plant.step(Command(pusher.command(obs.t, obs.robots, p_t)))
            touched |= {k for k, v in plant.truth().contacts.items() if v}
        moved = obs.object_outline.mean(axis=0) - start
    finally:
        plant.close()
    assert pusher.failed == ""
    assert moved[0] >= 0.15
    assert moved[1] >= -0.005  # along the wall or off it, never into it
    assert not touched & {"robot_obstacle", "tube_obstacle", "robot_wall", "tube_wall"}


@pytest.mark.slow
def test_a_mission_pushes_the_object_out_of_the_pocket_and_delivers_it(tmp_path):
    """The shipped wall_pocket scene: the enveloping dead-locks three times in the
    pocket, one push along the wall frees the square, and the mission delivers it
    without touching a wall or the box."""
    sc = load_scenario("wall_pocket")
    s = run_mission(sc, out_dir=tmp_path).summary
    assert s["outcome"] == "delivered"
    pushes = s["envelop"]["pushes"]
    assert len(pushes) == 1 and pushes[0]["failed"] == ""
    assert sum(d["t"] <= pushes[0]["t"] for d in s["envelop"]["deadlocks"]) == 3
    assert s["clearance"]["min_wall_m"] > 0.0 and s["clearance"]["min_obstacle_m"] > 0.0
