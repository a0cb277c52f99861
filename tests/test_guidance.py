"""Route guidance: routes where the footprint passes and none where it cannot, the
carrot and the progress along a route, the dead-lock monitor, the narrow-passage margin
and the geometry of the completion test."""

import numpy as np
import pytest

from tubeherd.core import Rect
from tubeherd.model.geometry import minimum_width, points_in_polygon
from tubeherd.planning.grid import ClearanceMap
from tubeherd.planning.guidance import Guide, Progress, disc_polygon

ARENA = Rect(0.0, 0.0, 1.4, 0.8)


def wall_with_gap(gap: float) -> list[np.ndarray]:
    """A wall across the arena at x = 0.7 (4 cm thick) with a gap of ``gap`` m centred
    at y = 0.4: two boxes from the arena's walls to the gap."""
    x0, x1 = 0.68, 0.72
    lo, hi = 0.4 - gap / 2, 0.4 + gap / 2
    return [
        np.array([[x0, 0.0], [x1, 0.0], [x1, lo], [x0, lo]]),
        np.array([[x0, hi], [x1, hi], [x1, 0.8], [x0, 0.8]]),
    ]


@pytest.mark.parametrize("gap", [0.30, 0.40])
def test_a_route_passes_a_gap_wider_than_the_footprint(gap):
    cmap = ClearanceMap(ARENA, wall_with_gap(gap), 0.01)
    radius = 0.13
    route = cmap.route(np.array([0.2, 0.4]), np.array([1.2, 0.4]), radius)
    assert route is not None
    # every waypoint keeps the footprint's clearance (to the grid's resolution), and the
    # route goes through the gap, not around the wall (there is no way around)
    assert route.min_clearance >= radius - 0.01
    crossing = route.points[np.argmin(np.abs(route.points[:, 0] - 0.7))]
    assert abs(crossing[1] - 0.4) < gap / 2 - radius + 0.02
    # no shorter than the straight line, no longer than a modest detour
    assert 1.0 - 1e-9 <= route.length < 1.1


@pytest.mark.parametrize("gap", [0.10, 0.24])
def test_no_route_where_the_footprint_cannot_pass(gap):
    cmap = ClearanceMap(ARENA, wall_with_gap(gap), 0.01)
    assert cmap.route(np.array([0.2, 0.4]), np.array([1.2, 0.4]), 0.13) is None
    guide = Guide(0.13, 0.01, min_footprint=0.13)
    assert (
        guide.plan(ARENA, wall_with_gap(gap), np.array([0.2, 0.4]), np.array([1.2, 0.4]), 0.0)
        is None
    )
    # without a route the carrot is the goal itself and the distance to go is straight
    assert np.allclose(guide.carrot(np.array([0.2, 0.4])), [1.2, 0.4])
    assert guide.remaining(np.array([0.2, 0.4])) == pytest.approx(1.0)


def test_a_route_around_a_box_and_its_carrot():
    box = np.array([[0.6, 0.25], [0.8, 0.25], [0.8, 0.55], [0.6, 0.55]])
    guide = Guide(0.1, 0.01, lookahead=0.3)
    start, goal = np.array([0.2, 0.4]), np.array([1.2, 0.4])
    route = guide.plan(ARENA, [box], start, goal, 0.0)
    assert route is not None
    # around the box: the route is longer than the straight line by at least the detour
    # over the box's half-height less nothing, and keeps the footprint from the box
    cmap = ClearanceMap(ARENA, [box], 0.01)
    assert route.length > 1.0 + 0.05
    assert min(cmap.clearance_at(p) for p in route.points) >= 0.1 - 0.01
    # the carrot lies on the route, lookahead along it; the distance to go falls by the
    # distance travelled along the route
    c = guide.carrot(start)
    s_c, d_c = guide._project(c)
    assert d_c < 1e-9
    assert s_c == pytest.approx(0.3, abs=1e-6)
    p = guide.point_at(0.5)
    assert guide.remaining(p) == pytest.approx(route.length - 0.5, abs=1e-6)
    assert guide.deviation(p + np.array([0.0, 0.05])) == pytest.approx(0.05, abs=0.02)


def test_the_carrot_in_sight_stays_on_this_side_of_the_corner():
    """Round a box, the carrot lookahead along the route cuts the box's corner; the one in
    sight of the system is the farthest route point whose straight way keeps the
    footprint's clearance, and it keeps it."""
    box = np.array([[0.6, 0.25], [0.8, 0.25], [0.8, 0.55], [0.6, 0.55]])
    guide = Guide(0.1, 0.01, lookahead=0.5)
    start, goal = np.array([0.45, 0.4]), np.array([1.2, 0.4])
    guide.plan(ARENA, [box], start, goal, 0.0)
    cmap = ClearanceMap(ARENA, [box], 0.01)
    far = guide.carrot(start)
    assert not cmap.segment_clear(start, far, 0.1)  # the plain carrot's way crosses
    near = guide.carrot(start, cmap, 0.1)
    s_far, s_near = guide._project(far)[0], guide._project(near)[0]
    assert guide._project(near)[1] < 1e-9  # on the route
    assert 0.01 <= s_near < s_far
    r = min(0.1, cmap.clearance_at(start) - 0.01)
    assert cmap.segment_clear(start, near, r)
    # the next route point one cell further is out of sight: it is the farthest
    assert not cmap.segment_clear(start, guide.point_at(s_near + 0.01), r)
    # the exact distances of its way to the box keep the footprint less one cell
    way = start + np.linspace(0, 1, 50)[:, None] * (near - start)
    from tubeherd.planning.grid import distance_to_convex

    assert distance_to_convex(way, box).min() >= r - 0.01
    # in the open, the carrot in sight is the plain one
    open_guide = Guide(0.1, 0.01, lookahead=0.3)
    open_guide.plan(ARENA, [], start, goal, 0.0)
    empty = ClearanceMap(ARENA, [], 0.01)
    np.testing.assert_allclose(open_guide.carrot(start, empty, 0.1), open_guide.carrot(start))


def test_the_passage_ahead_is_the_narrowest_clearance_of_the_route():
    gap = 0.3
    guide = Guide(0.13, 0.01)
    obstacles = wall_with_gap(gap)
    guide.plan(ARENA, obstacles, np.array([0.2, 0.4]), np.array([1.2, 0.4]), 0.0)
    cmap = guide.clearance_map(ARENA, obstacles)
    # short of the gap the passage ahead is the clearance from the arena's left wall
    # (x = 0.25 to 0.35: min(x, 0.68 - x) is 0.25); within reach of the gap it is the
    # gap's half-width (the route runs through its middle)
    assert guide.passage(cmap, np.array([0.25, 0.4]), 0.1) == pytest.approx(0.25, abs=0.011)
    assert guide.passage(cmap, np.array([0.5, 0.4]), 0.6) == pytest.approx(gap / 2, abs=0.015)


def test_the_dead_lock_monitor():
    stalled = Progress(window=10.0, progress=0.03)
    moving = Progress(window=10.0, progress=0.03)
    slow = Progress(window=10.0, progress=0.03)
    t = np.arange(0.0, 30.0, 0.15)
    s_flags = [stalled.update(ti, 1.0 + 0.005 * np.sin(ti)) for ti in t]
    m_flags = [moving.update(ti, 1.0 - 0.01 * ti) for ti in t]  # 10 cm in 10 s
    slow_flags = [slow.update(ti, 1.0 - 0.002 * ti) for ti in t]  # 2 cm in 10 s
    # no verdict before a whole window has passed; then a stall is one
    first = t[s_flags.index(True)]
    assert first == pytest.approx(10.0, abs=0.16)
    assert not any(m_flags)
    assert slow_flags.index(True) == s_flags.index(True)
    stalled.reset()
    assert not stalled.update(31.0, 1.0)


def test_disc_polygon_circumscribes_its_disc():
    poly = disc_polygon(np.array([0.3, 0.2]), 0.05, n=12)
    e = np.roll(poly, -1, 0) - poly
    r = np.array([0.3, 0.2]) - poly
    centre_to_edges = np.abs(e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]) / np.linalg.norm(e, axis=1)
    assert np.allclose(centre_to_edges, 0.05)


@pytest.mark.parametrize(
    ("points", "width"),
    [
        ([[0, 0], [1, 0], [1, 1], [0, 1]], 1.0),
        ([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2]], np.sqrt(3) / 2),  # equilateral: its height
        ([[0, 0], [3, 0], [3, 0.5], [0, 0.5], [1, 0.2]], 0.5),  # an interior point changes nothing
        ([[0, 0], [1, 1], [2, 2]], 0.0),
    ],
)
def test_minimum_width(points, width):
    assert minimum_width(points) == pytest.approx(width)
    # invariant under rotation
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    assert minimum_width(np.asarray(points, float) @ R.T) == pytest.approx(width)


def test_points_in_a_non_convex_polygon():
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5], [3, 3], [-0.1, 1.0]])
    assert points_in_polygon(pts, L).tolist() == [True, True, True, False, False, False]
    # the orientation does not matter, and random points agree with the convex case
    assert points_in_polygon(pts, L[::-1]).tolist() == [True, True, True, False, False, False]
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 3, size=(500, 2))
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    inside = (p >= 0).all(axis=1) & (p <= 2).all(axis=1)
    assert (points_in_polygon(p, square) == inside).all()


def test_the_approach_slides_along_its_direction_when_the_default_point_has_no_room(base):
    """A ring of eight boxes 0.24 m around the object leaves no approach point at r_t +
    approach_distance with room for the footprint; the relaxed search slides the point
    along its direction until one has room and a route."""
    from tubeherd.control import EnvelopingController
    from tubeherd.control.mpc.controller import object_circle
    from tubeherd.core import Observation
    from tubeherd.model.kinematics import arc_tube_markers, virtual_center
    from tubeherd.scenario import parse_scenario

    base["arena"] = {"width": 2.0, "height": 1.4}
    base["objects"][0]["pose"] = [1.0, 0.7, 0.0]
    base["robots"]["initial"] = [[1.7, 0.3, 1.5708], [1.5, 0.3, 1.5708]]
    sc = parse_scenario(base)
    c = EnvelopingController(sc)
    g = c.guidance
    p0 = np.array([1.0, 0.7])
    a = np.radians(22.5 + 45.0 * np.arange(8))
    ring = [
        p0
        + 0.24 * np.array([np.cos(t), np.sin(t)])
        + 0.05 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
        for t in a
    ]
    robots = np.array(sc.robots.initial, dtype=float)
    q = arc_tube_markers(robots[0, :2], robots[1, :2], sc.tube.length, sc.tube.markers, side=1)
    obj = np.array(sc.objects[0].vertices) + p0
    obs = Observation(0.0, robots, q, (obj,), tuple(ring), sc.receptacle.rect, sc.arena.rect)
    p_t, r_t = object_circle(obs)
    p_v = virtual_center(obs.chi, q)
    c.SLIDE = (1.0,)
    assert c._choose_approach(obs, p_v, p_t, r_t) is None  # the paper's distance only
    c.SLIDE = type(c).SLIDE
    u, A = c._choose_approach(obs, p_v, p_t, r_t)
    k = (np.linalg.norm(A - p_t) - r_t) / g.approach_distance
    assert any(np.isclose(k, s, atol=1e-9) for s in c.SLIDE[1:]), k
    np.testing.assert_allclose(A, p_t - u * (r_t + k * g.approach_distance), atol=1e-12)
    # the point has room, clear of the boxes, and the route ends at it
    gap = min(np.linalg.norm(box - A, axis=1).min() for box in ring)
    assert gap >= g.footprint_envelop - 0.02 - 0.05 * np.sqrt(2)
    assert np.linalg.norm(c.guide.route.points[-1] - A) <= g.resolution * 1.5


def test_an_object_in_a_corner_is_approached_where_the_system_fits(base):
    """An object whose circle's centre is 8.5 cm from two walls of the inner arena leaves
    no direction with room for the robots on either side of it: the approach without that test faces the corner, on a route for
    the system's whole extent (half d_max of (7e) plus r_e) where there is one."""
    from tubeherd.control import EnvelopingController
    from tubeherd.control.mpc.controller import inner_arena, object_circle, tightened
    from tubeherd.core import Observation
    from tubeherd.model.kinematics import arc_tube_markers, virtual_center
    from tubeherd.scenario import parse_scenario

    base["arena"] = {"width": 2.0, "height": 1.4}
    base["robots"]["initial"] = [[1.7, 0.7, 1.5708], [1.5, 0.7, 1.5708]]
    sc = parse_scenario(base)
    inner = inner_arena(sc)
    obj0 = np.array(sc.objects[0].vertices)
    centre, _ = object_circle(
        Observation(
            0.0, np.zeros((2, 3)), np.zeros((3, 2)), (obj0,), (), sc.receptacle.rect, sc.arena.rect
        )
    )
    p0 = np.array([inner.xmin, inner.ymin]) + 0.085 - centre
    robots = np.array(sc.robots.initial, dtype=float)
    q = arc_tube_markers(robots[0, :2], robots[1, :2], sc.tube.length, sc.tube.markers, side=1)
    obs = Observation(0.0, robots, q, (obj0 + p0,), (), sc.receptacle.rect, sc.arena.rect)
    c = EnvelopingController(sc)
    p_t, r_t = object_circle(obs)
    p_v = virtual_center(obs.chi, q)
    assert c._choose_approach(obs, p_v, p_t, r_t) is None
    u, A = c._choose_approach(obs, p_v, p_t, r_t, beside=False)
    corner = -np.ones(2) / np.sqrt(2)
    assert u @ corner > np.cos(np.radians(50))  # the open side to the corner
    spread = 0.5 * tightened(sc.controller).robot_distance[1] + sc.robots.radius
    assert c.guide.radius_used == pytest.approx(spread)
    # the route keeps that extent on the map it was planned on (the object's disc in it),
    # along its segments from the robots' start to A (which keeps 2 cm less)
    cmap = c._route_map
    pts = c.guide.route.points
    way = np.vstack(
        [
            a + np.linspace(0, 1, 20)[:, None] * (b - a)
            for a, b in zip(pts[:-1], pts[1:], strict=True)
        ]
    )
    assert min(cmap.clearance_at(p) for p in way) >= spread - 0.02 - 1e-9
    assert np.linalg.norm(c.guide.route.points[-1] - A) <= c.guidance.resolution * 1.5
