"""Drawing an object off a wall: the way, the robots' targets, the unicycle law, and the
manoeuvre in the MuJoCo world, alone and within a mission."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import brentq

from tubeherd.bench.draw import trial
from tubeherd.control.stages.draw import TILT, Drawer, draw_direction, drive_to, plan_draw
from tubeherd.core import Rect
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.plants import make_plant
from tubeherd.runner import run_mission
from tubeherd.scenario import load_scenario

ARENA = Rect(0.0, 0.0, 1.4, 0.8)
R_E, D_MIN, REACH, LENGTH, TUBE = 0.04, 0.12, 0.09, 0.2, 0.3
#: a pentagon of circumradius 0.04 m, a vertex on +x; its lowest point is 0.038 below p_t
PENTAGON = np.array(
    [[0.04, 0.0], [0.0124, 0.038], [-0.0324, 0.0235], [-0.0324, -0.0235], [0.0124, -0.038]]
)


def _beside(p_t: np.ndarray) -> np.ndarray:
    """Robot 1 left of the object, robot 2 right of it, level with p_t."""
    return p_t + np.array([[-0.09, 0.0], [0.09, 0.0]])


def test_the_way_is_the_wall_normal_at_one_wall_and_the_bisector_in_a_corner():
    up = draw_direction(np.array([0.7, 0.09]), 0.04, ARENA, [], REACH)
    np.testing.assert_allclose(up, [0.0, 1.0], atol=1e-9)
    corner = draw_direction(np.array([0.1, 0.1]), 0.04, ARENA, [], REACH)
    np.testing.assert_allclose(corner, [math.sqrt(0.5), math.sqrt(0.5)], atol=1e-6)
    # an obstacle's face to the object's right: drawn to the left, away from it
    box = np.array([[0.80, 0.3], [0.9, 0.3], [0.9, 0.5], [0.80, 0.5]])
    left = draw_direction(np.array([0.7, 0.4]), 0.04, ARENA, [box], REACH)
    np.testing.assert_allclose(left, [-1.0, 0.0], atol=1e-9)
    # the object's circle REACH + 1 mm from everything: nothing to draw it from
    assert draw_direction(np.array([0.7, 0.04 + REACH + 0.001]), 0.04, ARENA, [], REACH) is None


def test_the_robots_close_below_the_objects_lowest_point_and_drive_the_length():
    p_t = np.array([0.7, 0.038 + 0.07])  # the pentagon's lowest point 7 cm off the wall
    plan = plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE)
    assert plan is not None
    np.testing.assert_allclose(plan.d, [0.0, 1.0], atol=1e-9)
    outline = PENTAGON + p_t
    c, _ = minimum_enclosing_circle(outline)
    # 1.2 cm beyond the lowest point, robot 1 on the left, r_e + 1 cm off the outline
    low_y = outline[:, 1].min() - 0.012
    np.testing.assert_allclose(plan.low[:, 1], low_y, atol=1e-9)
    sides = [outline[:, 0].min() - R_E - 0.01, outline[:, 0].max() + R_E + 0.01]
    np.testing.assert_allclose(plan.low[:, 0], sides, atol=1e-9)
    # closed to d_min, about p_t
    np.testing.assert_allclose(plan.grip, [[c[0] - 0.06, low_y], [c[0] + 0.06, low_y]], atol=1e-9)
    assert plan.spacing == pytest.approx(D_MIN)
    np.testing.assert_allclose(plan.end - plan.grip, [[0.0, LENGTH]] * 2, atol=1e-12)


def test_the_robots_stop_where_the_wall_leaves_them_room():
    # lowest point 5.5 cm off the wall: the robots' centres can go to r_e + 1 cm = 5 cm,
    # 0.7 cm short of the 1.2 cm beyond that point
    p_t = np.array([0.7, 0.038 + 0.055])
    plan = plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE)
    assert plan is not None
    assert plan.low[0, 1] == pytest.approx(0.05, abs=0.002)
    assert plan.low[0, 1] >= 0.05 - 1e-9


def test_no_draw_where_the_robots_cannot_get_below_the_object():
    # lowest point 4 cm off the wall: a robot there would touch the wall
    p_t = np.array([0.7, 0.038 + 0.04])
    assert (
        plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE) is None
    )
    # 7 cm off two walls, in a corner: the robots beside it have no room at either wall
    p_t = np.array([0.04 + 0.07, 0.038 + 0.07])
    chi = p_t + np.array([[0.09, -0.05], [-0.05, 0.09]])
    assert plan_draw(PENTAGON + p_t, chi, ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE) is None


def test_the_draw_is_cut_short_of_an_obstacle_in_its_way():
    p_t = np.array([0.7, 0.038 + 0.07])
    # a box whose lower face is 0.30 m above the wall, out of the draw's reach
    box = np.array([[0.55, 0.30], [0.85, 0.30], [0.85, 0.4], [0.55, 0.4]])
    plan = plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [box], R_E, D_MIN, REACH, LENGTH, TUBE)
    assert plan is not None
    # the object's circle (p_t.y + L + r_t) stays 1 cm below the box, and so does the
    # tube's bight, 1.5 cm: the arc of length TUBE over the chord D_MIN, half-angle a
    # with sin(a) / a = D_MIN / TUBE, rises R (1 - cos a) = 0.108 m above the robots
    # (R = TUBE / 2a); L in 2 cm steps
    _, r_t = minimum_enclosing_circle(PENTAGON)
    a = brentq(lambda a: np.sin(a) / a - D_MIN / TUBE, 1e-6, np.pi - 1e-9)
    rise = TUBE / (2 * a) * (1 - np.cos(a))
    assert rise == pytest.approx(0.108, abs=0.001)
    bight = plan.grip[0, 1] + rise
    fits = [
        L
        for L in np.arange(LENGTH, 0.1 - 1e-9, -0.02)
        if p_t[1] + L + r_t + 0.01 <= 0.30 and bight + L + 0.015 <= 0.30
    ]
    assert plan.length == pytest.approx(fits[0]) == pytest.approx(0.10)


@pytest.mark.parametrize(
    ("heading", "target", "expect"),
    [
        (0.0, (1.0, 0.0), "forward"),  # straight ahead
        (math.pi, (1.0, 0.0), "backward"),  # straight behind: back up, no turn
        (math.pi / 2, (1.0, 0.0), "turn_right"),  # off by 90 degrees: turn on the spot
        (-math.pi / 2, (1.0, 0.0), "turn_left"),
    ],
)
def test_drive_to_turns_on_the_spot_then_drives_either_way(heading, target, expect):
    v, w, there = drive_to(np.array([0.0, 0.0, heading]), np.array(target), 0.05, 0.4)
    assert not there
    if expect == "forward":
        assert (v, w) == (pytest.approx(0.05), pytest.approx(0.0))
    elif expect == "backward":
        assert (v, w) == (pytest.approx(-0.05), pytest.approx(0.0, abs=1e-9))
    else:
        assert v == 0.0
        assert w == pytest.approx(-0.4 if expect == "turn_right" else 0.4)


def test_drive_to_aligns_with_the_axis_the_nearer_way_at_the_target():
    pose = np.array([0.2, 0.3, 0.1])
    # axis +y: 1.47 rad one way, 1.67 the other: turns toward +y (w > 0), 2 * error
    v, w, there = drive_to(pose, pose[:2], 0.05, 5.0, np.array([0.0, 1.0]))
    assert (v, there) == (0.0, False)
    assert w == pytest.approx(2 * (math.pi / 2 - 0.1))
    # axis -y is the same axis: the same turn
    assert drive_to(pose, pose[:2], 0.05, 5.0, np.array([0.0, -1.0]))[1] == pytest.approx(w)
    # aligned within 0.05 rad: there
    aligned = np.array([0.2, 0.3, math.pi / 2 - 0.04])
    assert drive_to(aligned, pose[:2], 0.05, 5.0, np.array([0.0, 1.0]))[2]


def _pinned(gap: float, **extra) -> dict:
    """The pentagon with its lowest point ``gap`` off the bottom wall, nothing else near."""
    return {
        "schema_version": 1,
        "name": "wall_pinned",
        "robots": {"initial": [[0.85, 0.45, math.pi / 2], [0.65, 0.45, math.pi / 2]]},
        "objects": [
            {
                "name": "pentagon",
                "vertices": PENTAGON.tolist(),
                "pose": [0.75, gap + 0.038, 0.0],
                "mass": 0.1,
                "friction": 0.3,
            }
        ],
        "receptacle": {"center": [0.15, 0.65], "size": [0.25, 0.25]},
        "simulation": {"time_limit": 120.0},
        **extra,
    }


def _unicycles(drawer: Drawer, robots: np.ndarray, dt: float, held=lambda k, x: x):
    """Run ``drawer`` on two ideal unicycles (1) at poses ``robots`` until it is done;
    ``held(k, new poses)`` may hold them back. The poses, each step's first period and
    the periods run."""
    steps, k = {}, 0
    while not drawer.done and k < 4000:
        steps.setdefault(drawer.step, k)
        u = drawer.command(k * dt, robots)
        v, w = u[[0, 2]], u[[1, 3]]
        new = robots + dt * np.column_stack([v * np.cos(robots[:, 2]), v * np.sin(robots[:, 2]), w])
        robots, k = held(k, new), k + 1
    steps["end"] = k
    return robots, steps


def test_the_drawer_walks_its_steps_on_ideal_unicycles():
    """Descend to low, close to grip, turn along d tilted 0.15 rad inward, drive the
    length: with nothing in the way every step ends at its targets."""
    p_t = np.array([0.7, 0.038 + 0.07])
    plan = plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE)
    robots = np.column_stack([_beside(p_t), [-math.pi / 2, -math.pi / 2]])
    drawer = Drawer(plan, 0.0, 0.04, 0.4)
    end, steps = _unicycles(drawer, robots, 0.05)
    assert drawer.failed == ""
    assert list(steps) == ["descend", "grip", "turn", "draw", "end"]
    # the draw's length along d, from where the robots closed (within the stop tolerance)
    assert (end[:, :2].mean(axis=0) - plan.grip.mean(axis=0)) @ plan.d == pytest.approx(
        LENGTH, abs=0.004 + 0.04 * 0.05
    )
    # tilted toward each other until 2 mm over d_min, then turned back along d: at most
    # 6 mm closer than d_min (Drawer._axes)
    spacing = np.linalg.norm(end[0, :2] - end[1, :2])
    assert D_MIN - 0.006 <= spacing <= D_MIN + 0.004


def test_the_drawer_fails_its_descent_when_the_robots_are_held():
    p_t = np.array([0.7, 0.038 + 0.07])
    plan = plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE)
    robots = np.column_stack([_beside(p_t), [-math.pi / 2, -math.pi / 2]])
    start = robots.copy()
    drawer = Drawer(plan, 0.0, 0.04, 0.4)
    _, steps = _unicycles(drawer, robots, 0.05, held=lambda k, x: start)
    assert drawer.failed == "descend" and list(steps) == ["descend", "end"]
    # it gave up once the robots had neither moved nor turned for 1.5 s: at t = 1.5 s,
    # the 31st period
    assert drawer.done and steps["end"] == 31


def test_the_grip_ends_where_the_object_holds_the_robots():
    """Held 3 cm short of their grip targets, the robots end the grip after 1.5 s
    without motion and go on to turn and draw."""
    p_t = np.array([0.7, 0.038 + 0.07])
    plan = plan_draw(PENTAGON + p_t, _beside(p_t), ARENA, [], R_E, D_MIN, REACH, LENGTH, TUBE)
    robots = np.column_stack([plan.low, [0.0, math.pi]])
    n = plan.grip - plan.low
    stop = plan.low + n * (1 - 0.03 / np.linalg.norm(n, axis=1))[:, None]
    state = {"grip": False}

    def held(k, x):
        if drawer.step == "grip":
            state["grip"] = True
            for i in range(2):  # the object: no closer than ``stop`` along the way in
                a = (x[i, :2] - plan.low[i]) @ n[i] / (n[i] @ n[i])
                if a > (stop[i] - plan.low[i]) @ n[i] / (n[i] @ n[i]):
                    x[i, :2] = stop[i]
        return x

    drawer = Drawer(plan, 0.0, 0.04, 0.4)
    drawer.step = "grip"
    end, steps = _unicycles(drawer, robots, 0.05, held)
    assert state["grip"] and drawer.failed == ""
    assert list(steps) == ["grip", "turn", "draw", "end"]
    assert (end[:, :2].mean(axis=0) - stop.mean(axis=0)) @ plan.d >= LENGTH - 0.01


@pytest.mark.slow
def test_the_robots_draw_an_object_off_the_wall_in_the_world():
    """Robots beside the pentagon, its point nearest the wall 6 cm off it (one case of
    ``tubeherd bench draw``): the draw carries it most of the 0.2 m the robots drive,
    and further than the robots driven straight out, their rims off the wall."""
    drawn = trial(PENTAGON.tolist(), 0.0, 0.06, TILT)
    assert drawn["failed"] == ""
    assert drawn["drawn_m"] >= 0.15
    assert drawn["rim_wall_m"] >= 0.005
    straight = trial(PENTAGON.tolist(), 0.0, 0.06, 0.0)
    assert drawn["drawn_m"] > straight["drawn_m"]


@pytest.mark.slow
def test_a_mission_draws_the_wall_pinned_object_off_and_delivers_it(tmp_path):
    """The shipped wall_pinned scene (the pentagon 5 cm from the bottom wall, a box on
    the wall beside it): the enveloping closes on it from the arena's side, from where
    the transport could only drag it along the wall into the box; the draw lifts it,
    and the mission delivers it without touching the wall or the box."""
    sc = load_scenario("wall_pinned")
    assert sc.objects[0].pose[1] - 0.038 == pytest.approx(0.05)
    s = run_mission(sc, out_dir=tmp_path).summary
    assert s["outcome"] == "delivered"
    draws = s["envelop"]["draws"]
    assert len(draws) == 1 and draws[0]["failed"] == "" and draws[0]["d"] == [0.0, 1.0]
    assert s["clearance"]["min_wall_m"] > 0.0 and s["clearance"]["min_obstacle_m"] > 0.0
    assert s["times"]["total_s"] < 120.0


def _approaching_wall_pinned():
    """wall_pinned's enveloping controller with an approach planned from the start
    (routes never replanned): the scenario, the controller, the first observation,
    p_v, p_t and r_t."""
    from tubeherd.control import EnvelopingController
    from tubeherd.model.kinematics import virtual_center

    sc = load_scenario("wall_pinned", ["controller.guidance.replan_period=1000"])
    c = EnvelopingController(sc)
    plant = make_plant(sc)
    obs = plant.reset(0)
    plant.close()
    p_t, r_t = minimum_enclosing_circle(obs.object_outline)
    p_v = virtual_center(obs.chi, obs.markers)
    c._target(obs, p_v, p_t, r_t, 0.9)  # plans an approach
    return sc, c, obs, p_v, p_t, r_t


@pytest.mark.parametrize(("off", "phase"), [(0.03, "envelop"), (0.2, "approach")])
def test_an_approach_stalled_at_its_point_envelops_from_there(off, phase):
    """No progress for deadlock_time: within approach_tolerance (6 cm) of A, the open
    side still short of approach_theta, the enveloping starts from there (a pending
    draw kept); further off, the direction is marked bad and another approach is
    planned (a pending draw dropped, else its approach would be planned again)."""
    sc, c, obs, p_v, p_t, r_t = _approaching_wall_pinned()
    assert c.phase == "approach" and c._u is not None
    u = c._u.copy()
    c._approach = p_v + np.array([off, 0.0])
    c._draw_d = np.array([0.0, 1.0])  # as if it were a draw's approach
    dt = sc.simulation.control_period
    notes = []
    pending = []  # the pending draw after each period
    for k in range(1, round(sc.controller.guidance.deadlock_time / dt) + 2):
        notes.append(c._target(replace(obs, t=k * dt), p_v, p_t, r_t, 0.9)[2])
        pending.append(c._draw_d)
    assert c.phase == phase
    assert len(c.deadlocks) == 1 and c.deadlocks[0]["phase"] == "approach"
    if phase == "envelop":
        assert "dead-lock at the approach point: envelop" in notes
        assert c._bad == []
        np.testing.assert_allclose(c._draw_d, [0.0, 1.0])  # the draw still to come
    else:
        k = notes.index("dead-lock: a new approach")
        np.testing.assert_allclose(c._bad[0], u)
        assert pending[k] is None  # dropped: the next search is any direction's


def test_an_approach_dead_locked_standing_still_is_nudged_before_it_is_dropped():
    """The same dead-lock 0.2 m from A, the robots still for the last 5 s: a nudge
    toward the carrot starts (recorded in ``nudges``), the direction is not marked
    bad and the approach is kept; the nudge drives both robots the same way."""
    sc, c, obs, p_v, p_t, r_t = _approaching_wall_pinned()
    c._approach = p_v + np.array([0.2, 0.0])
    dt = sc.simulation.control_period
    notes = []
    for k in range(1, round(sc.controller.guidance.deadlock_time / dt) + 2):
        c._trail = [(k * dt - 5.0, obs.chi.copy()), (k * dt, obs.chi.copy())]
        notes.append(c._target(replace(obs, t=k * dt), p_v, p_t, r_t, 0.9)[2])
    assert "dead-lock standing still: a nudge toward the carrot" in notes
    assert "dead-lock: a new approach" not in notes
    assert c.phase == "approach" and c._bad == [] and c._approach is not None
    assert len(c.deadlocks) == 1 and len(c.nudges) == 1 and c._nudger is not None
    plan = c._nudger.plan
    np.testing.assert_allclose(plan.end - obs.chi, [plan.length * plan.u] * 2, atol=1e-12)
    carrot = c._carrot(p_v)
    way = (carrot - obs.chi.mean(axis=0)) / np.linalg.norm(carrot - obs.chi.mean(axis=0))
    assert plan.u @ way >= 0.3


@pytest.mark.parametrize("swapped", [False, True])
def test_a_scripted_command_is_recorded_as_unplanned_in_the_robots_order(swapped):
    """A draw's command (no solve): recorded with no result, no attempt and no
    fallback, the plan dropped, as floats, in the robots' own order."""
    from tubeherd.control import EnvelopingController

    c = EnvelopingController(load_scenario("wall_pinned"))
    c.labels.swapped = swapped
    c._plan_index = 3
    cmd = c._scripted(np.array([1, 2, 3, 4]), p_t=np.zeros(2), r_t=0.04, distance=0.1,
                      theta=0.2, alpha_theta=0.0, steer_active=False, n_obstacles=0)  # fmt: skip
    expected = [3.0, 4.0, 1.0, 2.0] if swapped else [1.0, 2.0, 3.0, 4.0]
    assert np.asarray(cmd).tolist() == expected
    rec = c.last
    assert rec.command.dtype == np.float64 and rec.command.tolist() == expected
    assert (rec.solved, rec.result, rec.attempts, rec.fallback) == (False, None, (), "")
    assert rec.predicted is None and (c._plan, c._plan_index) == (None, 0)


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def test_a_draws_approach_takes_a_footprint_4_cm_smaller():
    """The object 6 cm from the right wall at the end of a corridor 19 cm wide: every
    approach point with room for the robots beside the object lies in the corridor, whose
    clearance (9.5 cm) is short of the footprint (0.12 m) and of the first relaxation
    (0.10 m). No approach; the draw's approach (the open side to the wall) is found at
    0.08 m, its route through the corridor."""
    from tubeherd.control import EnvelopingController
    from tubeherd.core import Observation
    from tubeherd.model.kinematics import virtual_center

    sc = load_scenario("wall_pinned", ["obstacles=[]"])
    c = EnvelopingController(sc)
    arena = sc.arena.rect
    p_t = np.array([arena.xmax - 0.06 - 0.04, 0.4])  # the pentagon's +x vertex 6 cm off
    corridor = (_box(0.6, 0.495, 1.18, 0.7), _box(0.6, 0.1, 1.18, 0.305))
    robots = np.array([[0.35, 0.48, -math.pi / 2], [0.35, 0.32, -math.pi / 2]])
    markers = np.array([[0.30, 0.44], [0.28, 0.40], [0.30, 0.36]])
    obs = Observation(
        t=0.0,
        robots=robots,
        markers=markers,
        objects=(PENTAGON + p_t,),
        obstacles=corridor,
        receptacle=sc.receptacle.rect,
        arena=arena,
    )
    p_c, r_t = minimum_enclosing_circle(obs.object_outline)
    p_v = virtual_center(obs.chi, markers)
    assert c._choose_approach(obs, p_v, p_c, r_t) is None
    u = np.array([1.0, 0.0])
    choice = c._choose_approach(obs, p_v, p_c, r_t, u)
    assert choice is not None
    np.testing.assert_allclose(choice[0], u)
    A = choice[1]
    assert 0.6 < A[0] < 1.18 and abs(A[1] - 0.4) < 1e-9  # in the corridor, on its axis
    route = c.guide.route
    np.testing.assert_allclose(route.points[-1], A)
    assert 0.08 - 1e-9 <= route.min_clearance < 0.10
