"""The enveloping's completion test: the object inside the tube's loop, the open side
closed on it and the robots settled, for objects over the whole size range of (4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tubeherd.control.stages.envelop import ENCLOSED_DEPTH, MOUTH_DEPTH, enclosed, loop_depth
from tubeherd.core import Observation, Rect
from tubeherd.model.geometry import minimum_enclosing_circle, points_in_polygon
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
    for y, held in ((0.35, True), (0.393, True), (0.397, False), (0.42, False), (0.28, False)):
        # 5 cm and 7 mm behind the open side: held; 3 mm behind it (less than
        # ENCLOSED_DEPTH r_t = 6 mm): not yet; ahead of the robots: no; beyond the tube's
        # bottom (y = 0.294): no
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
MOUTH = "dead-locked with the object in the loop's mouth, between the robots"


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


# ------------------------------------------- the tests' rules, on crafted observations


def _loop_obs(chi, q, p_t, t=0.0, r_t=0.02):
    """An observation of robots at ``chi``, markers ``q`` and a square object of
    half-diagonal ``r_t`` centred at ``p_t`` (its enclosing circle is centred there)."""
    a = r_t / np.sqrt(2)
    square = np.asarray(p_t, float) + np.array([[-a, -a], [a, -a], [a, a], [-a, a]])
    chi = np.asarray(chi, float)
    robots = np.column_stack([chi, np.zeros(2)])
    arena = Rect(-2.0, -2.0, 2.0, 2.0)
    return Observation(
        t, robots, np.asarray(q, float), (square,), (), Rect(1.5, 1.5, 1.9, 1.9), arena
    )


def test_enclosed_measures_depth_to_the_open_side_segment_inclusively():
    """The depth behind the open side is the distance to the segment chi_1 chi_2 (not to
    its line), and a depth of exactly ENCLOSED_DEPTH r_t counts."""
    chi = [[0.0, 0.0], [1.0, 0.0]]
    q = [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]  # a box loop below the chord
    # exactly 0.15 r_t = 0.075 behind the middle of the open side: held; 1 mm less: not
    assert ENCLOSED_DEPTH == 0.15
    assert enclosed(_loop_obs(chi, q, [0.5, -0.075], r_t=0.5))
    assert not enclosed(_loop_obs(chi, q, [0.5, -0.074], r_t=0.5))
    # the loop widens past chi_2: the point at x = 1.3 lies 0.2 below the chord's line
    # but 0.36 from the segment's end chi_2 (0.15 r_t = 0.3 and 0.39)
    wide = [[0.0, -1.0], [1.6, -1.0], [1.6, -0.1]]
    assert enclosed(_loop_obs(chi, wide, [1.3, -0.2], r_t=2.0))
    assert not enclosed(_loop_obs(chi, wide, [1.3, -0.2], r_t=2.6))
    # and past chi_1, on the other side
    wide1 = [[-0.6, -0.1], [-0.6, -1.0], [1.0, -1.0]]
    assert enclosed(_loop_obs(chi, wide1, [-0.3, -0.2], r_t=2.0))
    # the loop runs chi_1, q, chi_2: with chi_1 taken for chi_2 the point is outside
    assert enclosed(_loop_obs(chi, q, [0.1, -0.5], r_t=0.1))


def test_loop_depth_is_the_signed_distance_behind_the_open_side_in_r_t():
    """Behind the open side (inside the loop): +distance / r_t; in front of it and
    between the robots (the middle 80 % of chi_1 chi_2): -distance / r_t; elsewhere
    outside: -inf, as with a marker missing."""
    chi = [[0.0, 0.0], [1.0, 0.0]]
    q = [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]
    assert loop_depth(_loop_obs(chi, q, [0.5, -0.2], r_t=0.5)) == pytest.approx(0.4)
    assert loop_depth(_loop_obs(chi, q, [0.5, 0.1], r_t=0.5)) == pytest.approx(-0.2)
    assert loop_depth(_loop_obs(chi, q, [0.11, 0.05], r_t=0.5)) == pytest.approx(-0.1)
    assert loop_depth(_loop_obs(chi, q, [0.09, 0.05], r_t=0.5)) == -np.inf  # beside chi_1
    assert loop_depth(_loop_obs(chi, q, [1.5, 0.1], r_t=0.5)) == -np.inf
    gap = np.array(q)
    gap[1] = np.nan
    assert loop_depth(_loop_obs(chi, gap, [0.5, -0.2], r_t=0.5)) == -np.inf


@pytest.mark.parametrize(
    ("y", "turned", "held"), [(0.029, 0.0, True), (0.031, 0.0, False), (0.029, 1.01, False)]
)
def test_an_enveloping_dead_locked_with_the_object_in_the_mouth_is_complete(base, y, turned, held):
    """With the guidance on, an enveloping that makes no progress for deadlock_time with
    p_t at most MOUTH_DEPTH r_t in front of the open side (r_t = 0.1: 3 cm; 2.9 cm
    held, 3.1 cm not) and theta within done_theta is complete: the robots, blocked at
    the object's sides, hold it in the loop's mouth. Further out, or with theta above
    it (``turned`` x done_theta), it goes back to an approach."""
    from tubeherd.control import EnvelopingController

    c = EnvelopingController(parse_scenario(base))
    g, s = c.guidance, c.settings
    assert g.enabled and MOUTH_DEPTH == 0.3
    chi = np.array([[0.0, 0.0], [1.0, 0.0]])
    q = [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]
    p_t = np.array([0.5, y])
    c.phase = "envelop"
    t, note = 0.0, ""
    while t <= g.deadlock_time + 0.5 and not note:
        obs = _loop_obs(chi, q, p_t, t=t, r_t=0.1)
        _, _, note = c._target(obs, np.array([0.5, -0.05]), p_t, 0.1, turned * s.done_theta)
        assert c.done(obs) is None or t >= g.deadlock_time
        t += 0.05
    assert t == pytest.approx(g.deadlock_time + 0.05, abs=0.06)  # found at deadlock_time
    c.errors = lambda obs: (0.05 + y, max(turned, 1.0) * s.done_theta)
    if held:
        assert note == "dead-lock with the object in the loop's mouth"
        assert c.done(_loop_obs(chi, q, p_t, t=t, r_t=0.1)) == MOUTH
    else:
        assert note == "dead-lock: back to an approach" and c.phase == "approach"
        assert c.done(_loop_obs(chi, q, p_t, t=t, r_t=0.1)) is None


def test_object_in_loop_is_within_r_t_of_the_loops_hull_inclusively():
    from tubeherd.control.stages.transport import object_in_loop

    chi = [[0.0, 0.0], [1.0, 0.0]]
    q = [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]
    obs = _loop_obs(chi, q, [0.5, 0.5])
    assert object_in_loop(obs, np.array([0.5, -0.5]), 0.0)  # inside
    assert object_in_loop(obs, np.array([0.5, 0.5]), 0.5)  # exactly r_t off the hull
    assert not object_in_loop(obs, np.array([0.5, 0.5]), 0.49)
    assert not object_in_loop(obs, np.array([-0.5, -0.5]), 0.49)  # beyond chi_1's side
    assert object_in_loop(obs, np.array([1.25, -0.5]), 0.25)  # r_t off chi_2's side
    # an occluded marker is filled on the chord: the hull shrinks to the other points
    obs.markers[1] = np.nan
    assert object_in_loop(obs, np.array([0.5, -0.9]), 0.0)
    obs.markers[:] = np.nan
    assert not object_in_loop(obs, np.array([0.5, -0.5]), 0.49)


def test_transport_regresses_after_escape_patience_periods_outside_in_a_row(base):
    from tubeherd.control import TransportController

    c = TransportController(parse_scenario(base))
    n = c.settings.escape_patience
    assert n >= 2
    chi = [[0.0, 0.0], [1.0, 0.0]]
    q = [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]
    inside, outside = _loop_obs(chi, q, [0.5, -0.5]), _loop_obs(chi, q, [0.5, 0.5])
    assert [c.regress(outside) for _ in range(n - 1)] == [None] * (n - 1)
    assert c.regress(inside) is None  # back inside: the count starts again
    assert [c.regress(outside) for _ in range(n - 1)] == [None] * (n - 1)
    assert c.regress(outside) == ("envelop", "the object left the tube's loop")
    assert c.regress(outside) is None  # counted afresh after a regression


def test_transport_is_done_with_the_whole_object_or_its_centre_in_the_receptacle(base):
    from tubeherd.control import TransportController

    c = TransportController(parse_scenario(base))
    chi, q = [[0.0, 0.0], [1.0, 0.0]], [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]
    # receptacle [1.5, 1.9]^2; the object's circle r_t = 0.02
    edge = _loop_obs(chi, q, [1.51, 1.7])  # centre in, a corner out
    whole = _loop_obs(chi, q, [1.6, 1.7])
    c.whole_object = True
    assert c.done(edge) is None
    assert c.done(whole) == "the whole object inside the receptacle"
    c.whole_object = False
    assert c.done(edge) == "p_t inside the receptacle"
    assert c.done(_loop_obs(chi, q, [1.49, 1.7])) is None


def test_enveloping_done_thresholds_and_the_settling_window(base):
    """The paper's thresholds count at equality; the loop test needs the robots to have
    moved less than settle_motion over the last settle_time (the window inclusive)."""
    from tubeherd.control import EnvelopingController

    base["controller"] = {"envelop": {"settle_time": 1.0, "settle_motion": 0.01}}
    c = EnvelopingController(parse_scenario(base))
    s = c.settings
    chi = np.array([[0.0, 0.0], [1.0, 0.0]])
    q = [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]]
    held = [0.5, -0.5]
    c.errors = lambda obs: (s.done_distance, s.done_theta)
    assert c.done(_loop_obs(chi, q, held)) == PAPER
    c.reset()
    c.errors = lambda obs: (1.0, s.done_theta)  # far by (3): only the loop test can pass
    far = chi + [[0.0, 0.5], [0.0, 0.5]]
    assert c.done(_loop_obs(far, q, held, t=0.0)) is None
    for t in (0.25, 0.5, 0.75, 1.0):
        assert c.done(_loop_obs(chi, q, held, t=t)) is None, t  # the t = 0 pose is in the window
    assert c.done(_loop_obs(chi, q, held, t=1.25)) == LOOP  # settled since t = 0.25
    # a robot moving settle_motion in the window is not settled; less is
    c.reset()
    for t in (0.0, 0.5):
        c.done(_loop_obs(chi, q, held, t=t))
    moved = chi + [[0.01, 0.0], [0.0, 0.0]]
    assert c.done(_loop_obs(moved, q, held, t=1.0)) is None
    c.reset()
    for t in (0.0, 0.5):
        c.done(_loop_obs(chi, q, held, t=t))
    assert c.done(_loop_obs(chi + [[0.009, 0.0], [0.0, 0.0]], q, held, t=1.0)) == LOOP
    # theta at its threshold counts, above it not
    c.reset()
    c.errors = lambda obs: (1.0, s.done_theta * 1.001)
    for t in (0.0, 0.5, 1.0):
        last = c.done(_loop_obs(chi, q, held, t=t))
    assert last is None


def test_a_large_objects_stall_just_outside_the_papers_2_cm_completes_once_settled(base):
    """A stored state of the standard suite (easy_010): a large object (r_t 0.048 m)
    with p_t 0.19 r_t behind the open side and ||p_v - p_t|| held at 2.3 cm, where the
    run stalled for 110 s under a depth of r_t / 2. Once the robots have been still for
    settle_time the loop's test ends the enveloping (and not before)."""
    from tubeherd.control.stages.envelop import EnvelopingController

    rec = json.loads((Path(__file__).parent / "data" / "stalled_enveloping.json").read_text())
    base["arena"] = {k: rec["arena"][k] for k in ("width", "height")}
    base["receptacle"] = {"center": [1.0064, 0.7568], "size": [0.2455, 0.2455]}
    c = EnvelopingController(parse_scenario(base))
    arena = Rect(0.0, 0.0, rec["arena"]["width"], rec["arena"]["height"])

    def at(t: float) -> Observation:
        return Observation(
            t,
            np.array(rec["robots"]),
            np.array(rec["markers"]),
            (np.array(rec["object"]),),
            (),
            Rect(0.8836, 0.634, 1.1291, 0.8795),
            arena,
        )

    obs = at(0.0)
    distance, theta = c.errors(obs)
    assert 0.02 < distance < 0.025 and theta < 0.2
    # p_t's depth behind the open side: between ENCLOSED_DEPTH r_t and the old r_t / 2
    p_t, r_t = minimum_enclosing_circle(np.array(rec["object"]))
    a, b = obs.chi
    e = (b - a) / np.linalg.norm(b - a)
    depth = abs(e[0] * (p_t - a)[1] - e[1] * (p_t - a)[0])
    assert ENCLOSED_DEPTH * r_t < depth < 0.5 * r_t
    assert enclosed(obs)
    reasons = [c.done(at(0.15 * k)) for k in range(9)]  # 0 .. 1.2 s
    assert reasons[:7] == [None] * 7  # not settled for 1 s yet (t < 1.0)
    assert reasons[7:] == [LOOP, LOOP]
