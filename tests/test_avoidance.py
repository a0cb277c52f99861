"""Tests of the max-margin hyperplane (16)-(21) and the APF baseline feedback."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.avoidance import nearby_obstacles
from tubeherd.avoidance.apf import apf_potential, closest_obstacle_points
from tubeherd.avoidance.maxmargin import (
    Hyperplane,
    bump,
    hyperplanes,
    max_margin_hyperplane,
    obstacle_term,
)
from tubeherd.model.geometry import convex_hull, polygon_distance, rotation

METHODS = ["exact", "qp"]
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def assert_plane(plane: Hyperplane, w, b, margin, tol=1e-9):
    np.testing.assert_allclose(plane.w, w, atol=tol)
    assert plane.b == pytest.approx(b, abs=tol)
    assert plane.margin == pytest.approx(margin, abs=tol)


def assert_separates(plane: Hyperplane, sys_pts, obs_pts):
    """The constraints of QP (16) and the margin as the min distance (21) of conv."""
    assert plane.separated
    assert np.all(sys_pts @ plane.w + plane.b >= 1.0 - 1e-9)
    assert np.all(obs_pts @ plane.w + plane.b <= -1.0 + 1e-9)
    assert np.min(plane.distance(sys_pts)) == pytest.approx(plane.margin, rel=1e-9)
    assert plane.margin == pytest.approx(2.0 / np.linalg.norm(plane.w), rel=1e-12)


# ---------------------------------------------------------------------------- analytic cases


@pytest.mark.parametrize("method", METHODS)
def test_axis_aligned_squares_bisector(method):
    obstacle = SQUARE + [3.0, 0.0]  # gap 2, bisector x = 2
    plane = max_margin_hyperplane(SQUARE, obstacle, method=method)
    assert_plane(plane, w=[-1.0, 0.0], b=2.0, margin=2.0)
    assert_separates(plane, SQUARE, obstacle)
    # H_- is the obstacle's face x = 3: d(h) = 3 - x.
    assert plane.distance([1.0, 0.5]) == pytest.approx(2.0)
    np.testing.assert_allclose(plane.distance(SQUARE), [3.0, 2.0, 2.0, 3.0])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("theta", [0.3, 1.1, -2.4])
def test_rotated_squares_bisector(method, theta):
    gap = 0.37
    u = np.array([np.cos(theta), np.sin(theta)])
    base = (SQUARE - 0.5) @ rotation(theta).T + [0.2, -0.4]
    obstacle = base + (1.0 + gap) * u
    plane = max_margin_hyperplane(base, obstacle, method=method)
    mid = np.array([0.2, -0.4]) + (0.5 + gap / 2) * u
    assert_plane(plane, w=-2.0 / gap * u, b=2.0 / gap * (u @ mid), margin=gap)
    assert_separates(plane, base, obstacle)


@pytest.mark.parametrize("method", METHODS)
def test_diamond_vertex_against_square_edge(method):
    diamond = np.array([[2.0, 0.5], [3.0, -0.5], [4.0, 0.5], [3.0, 1.5]])
    plane = max_margin_hyperplane(SQUARE, diamond, method=method)
    assert_plane(plane, w=[-2.0, 0.0], b=3.0, margin=1.0)  # mid-plane x = 1.5


@pytest.mark.parametrize("method", METHODS)
def test_triangle_edge_against_square_vertex(method):
    # The triangle's edge lies on x + y = 4; the square's corner (1, 1) is sqrt(2) away,
    # with its foot (2, 2) inside the edge. Mid-plane x + y = 3, w = (1, 1), b = -3.
    triangle = np.array([[0.5, 3.5], [3.0, 1.0], [4.0, 4.0]])
    plane = max_margin_hyperplane(triangle, SQUARE, method=method)
    assert_plane(plane, w=[1.0, 1.0], b=-3.0, margin=np.sqrt(2.0))
    assert_separates(plane, triangle, SQUARE)
    np.testing.assert_allclose(plane.distance(triangle), [np.sqrt(2), np.sqrt(2), 3 * np.sqrt(2)])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    ("point", "w", "b", "margin"),
    [
        ([0.0, 2.0], [0.0, 1.0], -1.0, 2.0),  # foot inside the segment
        ([5.0, 1.0], [0.8, 0.4], -3.4, np.sqrt(5.0)),  # beyond its end (3, 0)
        ([5.0, 0.0], [1.0, 0.0], -4.0, 2.0),  # collinear with it
    ],
)
def test_point_against_segment(method, point, w, b, margin):
    segment = np.array([[-1.0, 0.0], [3.0, 0.0]])
    plane = max_margin_hyperplane(np.array([point]), segment, method=method)
    assert_plane(plane, w=w, b=b, margin=margin)


@pytest.mark.parametrize("method", METHODS)
def test_point_against_point_and_interior_points(method):
    plane = max_margin_hyperplane([[0.0, 0.0]], [[3.0, 4.0]], method=method)
    assert_plane(plane, w=[-0.24, -0.32], b=1.0, margin=5.0)
    # Interior points and duplicates do not change the optimum of (16).
    extra = np.vstack([SQUARE, [[0.5, 0.5], [0.2, 0.7], [1.0, 1.0]]])
    ref = max_margin_hyperplane(SQUARE, SQUARE + [3.0, 0.0], method=method)
    plane = max_margin_hyperplane(extra, extra + [3.0, 0.0], method=method)
    assert_plane(plane, ref.w, ref.b, ref.margin)


@pytest.mark.parametrize("method", METHODS)
def test_occluded_markers_are_ignored(method):
    with_nan = np.vstack([SQUARE[:2], [[np.nan, np.nan]], SQUARE[2:]])
    plane = max_margin_hyperplane(with_nan, SQUARE + [3.0, 0.0], method=method)
    assert_plane(plane, w=[-1.0, 0.0], b=2.0, margin=2.0)


# ------------------------------------------------------------------------- overlapping hulls


@pytest.mark.parametrize("method", METHODS)
def test_overlapping_squares_negative_margin(method):
    obstacle = SQUARE + [0.8, 0.1]  # penetration 0.2 in x, 0.9 in y
    plane = max_margin_hyperplane(SQUARE, obstacle, method=method)
    assert not plane.separated
    assert plane.margin == pytest.approx(-0.2)
    np.testing.assert_allclose(plane.normal, [-1.0, 0.0], atol=1e-12)
    # Signed distance beyond H_- (the obstacle's face x = 0.8): 0.8 - x.
    np.testing.assert_allclose(plane.distance(SQUARE), [0.8, -0.2, -0.2, 0.8])
    assert np.min(plane.distance(SQUARE)) == pytest.approx(plane.margin)


@pytest.mark.parametrize("method", METHODS)
def test_crossing_rectangles_without_vertex_inside(method):
    # No vertex of either lies in the other and vertex-to-edge distances are 1, but they
    # overlap; the least penetration is 1.5, pushing the bar down (-y).
    bar = np.array([[0.0, 1.0], [3.0, 1.0], [3.0, 1.5], [0.0, 1.5]])
    post = np.array([[1.0, 0.0], [2.0, 0.0], [2.0, 3.0], [1.0, 3.0]])
    plane = max_margin_hyperplane(bar, post, method=method)
    assert not plane.separated
    assert plane.margin == pytest.approx(-1.5)
    np.testing.assert_allclose(plane.normal, [0.0, -1.0], atol=1e-12)


def test_diamond_penetrating_square_uses_best_of_both_hulls():
    diamond = np.array([[0.9, 0.5], [1.9, -0.5], [2.9, 0.5], [1.9, 1.5]])
    plane = max_margin_hyperplane(SQUARE, diamond)
    assert plane.margin == pytest.approx(-0.1)
    np.testing.assert_allclose(plane.normal, [-1.0, 0.0], atol=1e-12)
    # Square inside the obstacle: one of the square's normals, the smallest push.
    plane = max_margin_hyperplane(0.1 * SQUARE + [0.2, 0.85], SQUARE * 1.0)
    assert plane.margin == pytest.approx(-(1.0 - 0.85))
    np.testing.assert_allclose(plane.normal, [0.0, 1.0], atol=1e-12)


def test_touching_squares_zero_margin():
    plane = max_margin_hyperplane(SQUARE, SQUARE + [1.0, 0.3])
    assert not plane.separated
    assert plane.margin == pytest.approx(0.0, abs=1e-12)
    assert np.min(plane.distance(SQUARE)) == pytest.approx(0.0, abs=1e-12)


def test_point_inside_segment_and_equal_points():
    plane = max_margin_hyperplane([[1.0, 0.0]], [[0.0, 0.0], [2.0, 0.0]])
    assert not plane.separated and plane.margin == pytest.approx(0.0)
    plane = max_margin_hyperplane([[1.0, 1.0]], [[1.0, 1.0]])
    assert not plane.separated and plane.margin == 0.0


# -------------------------------------------------------------- random pairs: exact == QP


def _random_convex(rng: np.random.Generator) -> np.ndarray:
    k = int(rng.choice([1, 2, 3, 4, 5, 8]))
    r = rng.uniform(0.05, 0.5)
    pts = rng.normal(size=(k, 2)) * r
    if k == 3 and rng.random() < 0.3:  # collinear: a segment with an interior point
        pts = np.outer([0.0, 0.4, 1.0], rng.normal(size=2)) * r
    return pts


def _random_pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    a, b = _random_convex(rng), _random_convex(rng)
    a += rng.uniform(-1.0, 1.0, size=2)
    u = rng.normal(size=2)
    u /= np.linalg.norm(u)
    ra = np.max(np.linalg.norm(a - a.mean(0), axis=1))
    rb = np.max(np.linalg.norm(b, axis=1))
    b += a.mean(0) + (ra + rb + 0.5) * u
    # Slide b towards a by less than their distance: still separated, any gap.
    gap = polygon_distance(a, b)
    target = gap * rng.choice([1e-3, 0.05, 0.3, 1.0])
    return a, b - (gap - target) * u


def _max_separation_bruteforce(a: np.ndarray, b: np.ndarray, n_angles: int = 4000) -> float:
    """max over unit n of min_a n^T p - max_b n^T o (the gap of convex sets, or minus
    their penetration depth), by an angular grid refined twice around its best angle."""

    def separation(phi: np.ndarray) -> np.ndarray:
        n = np.column_stack([np.cos(phi), np.sin(phi)])
        return (a @ n.T).min(0) - (b @ n.T).max(0)

    phi = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    step = phi[1]
    for _ in range(3):
        best = phi[np.argmax(separation(phi))]
        phi = np.linspace(best - step, best + step, n_angles)
        step = phi[1] - phi[0]
    return float(np.max(separation(phi)))


def test_exact_equals_qp_on_random_separated_pairs():
    rng = np.random.default_rng(20240516)
    for _ in range(150):
        a, b = _random_pair(rng)
        exact = max_margin_hyperplane(a, b, method="exact")
        qp = max_margin_hyperplane(a, b, method="qp")
        norm = np.linalg.norm(exact.w)
        np.testing.assert_allclose(qp.w, exact.w, rtol=1e-6, atol=1e-7 * norm)
        assert qp.b == pytest.approx(exact.b, rel=1e-6, abs=1e-7 * norm)
        assert qp.margin == pytest.approx(exact.margin, rel=1e-6)
        assert_separates(exact, a, b)
        # Independent checks of the gap: geometry's distance and an angular search.
        assert exact.margin == pytest.approx(polygon_distance(a, b), rel=1e-9, abs=1e-15)
        brute = _max_separation_bruteforce(a, b)
        assert brute <= exact.margin + 1e-12
        assert brute == pytest.approx(exact.margin, abs=1e-6)
        # Swapping the roles of system and obstacle flips the hyperplanes.
        swapped = max_margin_hyperplane(b, a)
        assert_plane(swapped, -exact.w, -exact.b, exact.margin, tol=1e-9 * norm)


def test_random_overlaps_negative_margin_is_penetration_depth():
    """Minus the margin equals the smallest push that separates, found by brute force."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        a = convex_hull(rng.normal(size=(6, 2)))
        b = convex_hull(rng.normal(size=(6, 2)) + rng.normal(scale=0.3, size=2))
        plane = max_margin_hyperplane(a, b)
        brute = _max_separation_bruteforce(a, b)
        if brute > 0:
            assert plane.separated
            continue
        assert not plane.separated
        assert plane.margin == pytest.approx(brute, abs=1e-6)
        assert np.min(plane.distance(a)) == pytest.approx(plane.margin, abs=1e-12)
        # Pushing the system by -margin along the normal makes them touch.
        moved = a + (-plane.margin + 1e-9) * plane.normal
        assert max_margin_hyperplane(moved, b).separated


def test_qp_solver_stays_quiet(capfd):
    pts = np.vstack([SQUARE, SQUARE + [0.1, 0.2], SQUARE * 0.5 + 0.2])  # a size not built yet
    plane = max_margin_hyperplane(pts, pts + [5.0, 0.0], method="qp")
    assert plane.margin == pytest.approx(5.0 - 1.1)
    out, err = capfd.readouterr()
    assert "qpOASES" not in out + err


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="method"):
        max_margin_hyperplane(SQUARE, SQUARE + 3, method="svm")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        max_margin_hyperplane(np.full((3, 2), np.nan), SQUARE)


def test_hyperplane_is_frozen():
    plane = Hyperplane(w=[1.0, 0.0], b=0.0, margin=2.0)
    with pytest.raises(ValueError):
        plane.w[0] = 2.0
    with pytest.raises(AttributeError):
        plane.b = 1.0  # type: ignore[misc]


# ----------------------------------------------------------------- nearby obstacles, (19)


def test_nearby_obstacles_and_hyperplanes():
    obstacles = [
        SQUARE + [1.5, 0.0],  # gap 0.5
        SQUARE + [2.5, 0.0],  # gap 1.5
        SQUARE + [0.5, 0.5],  # overlap
        np.full((4, 2), np.nan),  # nothing seen
        SQUARE + [1.6, 1.6],  # corner gap 0.6 * sqrt(2) = 0.85
    ]
    assert nearby_obstacles(SQUARE, obstacles, radius=1.0) == [0, 2, 4]
    assert nearby_obstacles(SQUARE, obstacles, radius=0.8) == [0, 2]
    planes = hyperplanes(SQUARE, obstacles, radius=1.0)
    np.testing.assert_allclose([p.margin for p in planes], [0.5, -0.5, 0.6 * np.sqrt(2)])
    assert [p.separated for p in planes] == [True, False, True]


def test_obstacle_term_hand_computed():
    plane = max_margin_hyperplane(SQUARE, SQUARE + [3.0, 0.0])  # d(h) = 3 - x
    # d = 3, 2, 2, 3 with d_min = 4: F_h = 1 + cos(3 pi / 4) twice and 1 + cos(pi / 2) twice.
    expected = 2.0 * (1.0 - np.sqrt(0.5)) + 2.0
    assert obstacle_term(SQUARE, [plane], d_min=4.0) == pytest.approx(expected)
    assert obstacle_term(SQUARE, [plane, plane], d_min=4.0) == pytest.approx(2 * expected)
    assert obstacle_term(SQUARE, [plane], d_min=1.0) == 0.0
    assert obstacle_term(SQUARE, [], d_min=4.0) == 0.0
    points = np.vstack([SQUARE, [[np.nan, np.nan]]])
    assert obstacle_term(points, [plane], d_min=4.0) == pytest.approx(expected)


# --------------------------------------------------------------------------------- bump (20)


def test_bump_values():
    d_min = 0.05
    assert bump(-0.3, d_min) == 2.0
    assert bump(0.0, d_min) == 2.0
    assert bump(d_min / 2, d_min) == pytest.approx(1.0)
    assert bump(d_min / 4, d_min) == pytest.approx(1.0 + np.sqrt(0.5))
    assert bump(d_min, d_min) == 0.0
    assert bump(3 * d_min, d_min) == 0.0
    d = np.linspace(-d_min, 2 * d_min, 301)
    values = bump(d, d_min)
    assert values.shape == d.shape
    assert np.all(np.diff(values) <= 1e-15)  # non-increasing: never pulls inwards
    assert bump(np.nan, d_min) == 0.0


def test_bump_is_c1():
    d_min, eps = 0.05, 1e-8
    # Slope 0 on both sides of d_min and of 0, although it is -pi / d_min in the middle.
    for x in (d_min, 0.0):
        left = (bump(x, d_min) - bump(x - eps, d_min)) / eps
        right = (bump(x + eps, d_min) - bump(x, d_min)) / eps
        assert abs(left) < 1e-3 and abs(right) < 1e-3
    mid = (bump(d_min / 2 + eps, d_min) - bump(d_min / 2 - eps, d_min)) / (2 * eps)
    assert mid == pytest.approx(-np.pi / d_min, rel=1e-5)
    # Continuity of the value at both ends.
    assert bump(d_min - 1e-9, d_min) == pytest.approx(0.0, abs=1e-12)
    assert bump(1e-9, d_min) == pytest.approx(2.0, abs=1e-12)


# ------------------------------------------------------------------------------- APF feedback


def _dense_boundary(poly: np.ndarray, per_edge: int = 4000) -> np.ndarray:
    hull = convex_hull(poly)
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    nxt = np.roll(hull, -1, axis=0)
    return np.vstack([a + t * (b - a) for a, b in zip(hull, nxt, strict=True)])


def test_closest_obstacle_points_against_bruteforce():
    rng = np.random.default_rng(3)
    obstacles = [
        rng.normal(size=(7, 2)) * 0.2 + [1.0, 0.0],
        rng.normal(size=(5, 2)) * 0.3 + [-0.5, 1.0],
        np.array([[0.0, -1.0], [0.5, -1.2]]),  # a segment
    ]
    points = rng.uniform(-1.5, 2.0, size=(40, 2))
    outside = np.array(
        [all(polygon_distance(p[None], ob) > 0 for ob in obstacles[:2]) for p in points]
    )
    points = points[outside]
    closest = closest_obstacle_points(points, obstacles)
    assert closest.shape == (3, len(points), 2)
    for i, ob in enumerate(obstacles[:2]):
        samples = _dense_boundary(ob)
        dist = np.linalg.norm(points[:, None] - samples[None], axis=-1)
        brute = samples[np.argmin(dist, axis=1)]
        exact = np.linalg.norm(points - closest[i], axis=1)
        assert np.all(exact <= dist.min(axis=1) + 1e-12)  # never farther than a sample
        np.testing.assert_allclose(exact, dist.min(axis=1), atol=2e-4)  # sample spacing
        np.testing.assert_allclose(closest[i], brute, atol=2e-3)
    seg = np.linspace(0.0, 1.0, 20001)[:, None] * [0.5, -0.2] + [0.0, -1.0]
    dist = np.linalg.norm(points[:, None] - seg[None], axis=-1)
    np.testing.assert_allclose(closest[2], seg[np.argmin(dist, axis=1)], atol=1e-4)


def test_closest_obstacle_points_inside_and_occluded():
    pts = np.array([[0.5, 0.5], [np.nan, np.nan], [2.0, 0.5], [2.0, 3.0]])
    closest = closest_obstacle_points(pts, [SQUARE])
    np.testing.assert_allclose(closest[0, 0], [0.5, 0.5])  # inside: itself, rho = 0
    assert np.all(np.isnan(closest[0, 1]))
    np.testing.assert_allclose(closest[0, 2], [1.0, 0.5])
    np.testing.assert_allclose(closest[0, 3], [1.0, 1.0])


def test_apf_potential_hand_computed():
    pts = np.array([[1.5, 0.5], [3.0, 0.5], [np.nan, np.nan]])
    obstacles = [SQUARE, SQUARE + [0.0, -1.25]]
    closest = closest_obstacle_points(pts, obstacles)
    # rho: square 0 -> 0.5 and 2.0; square 1 -> hypot(0.5, 0.75) and > rho0.
    rho0, eta = 1.0, 2.0
    rho_b = np.hypot(0.5, 0.75)
    expected = 0.5 * eta * (1 / 0.5 - 1) ** 2 + 0.5 * eta * (1 / rho_b - 1) ** 2
    assert apf_potential(pts, closest, rho0, eta) == pytest.approx(expected)
    assert apf_potential(pts, closest, rho0=0.4, eta=eta) == 0.0
    inside = np.array([[0.5, 0.5]])
    assert apf_potential(inside, closest_obstacle_points(inside, [SQUARE]), 1.0, 1.0) == np.inf


@pytest.mark.parametrize("qp_solver", ["osqp", "highs"])
def test_other_qp_solvers_agree(qp_solver):
    triangle = np.array([[0.5, 3.5], [3.0, 1.0], [4.0, 4.0]])
    plane = max_margin_hyperplane(triangle, SQUARE, method="qp", qp_solver=qp_solver)
    assert_plane(plane, w=[1.0, 1.0], b=-3.0, margin=np.sqrt(2.0), tol=1e-6)


# ------------------------------------------------- separating hyperplanes: the feedback


def _rectangle_area(r: np.ndarray) -> float:
    e1, e2 = r[1] - r[0], r[3] - r[0]
    assert abs(e1 @ e2) < 1e-9 * (1 + e1 @ e1)  # a right angle
    np.testing.assert_allclose(r[2], r[1] + e2, atol=1e-9)
    return float(np.linalg.norm(e1) * np.linalg.norm(e2))


@pytest.mark.parametrize("shape", ["hexagon", "octagon"])
def test_separating_pads_a_hull_of_many_vertices_by_its_least_area_rectangle(shape):
    """More than VERTICES vertices: the rectangle holding the hull with the least area
    (the regular hexagon's is 2 x sqrt(3) r^2), checked against a search over angles."""
    from tubeherd.avoidance.separating import VERTICES, _pad

    n = 6 if shape == "hexagon" else 8
    a = 0.3 + 2 * np.pi * np.arange(n) / n
    hull = np.column_stack([np.cos(a), np.sin(a)]) * ([1.0, 1.0] if n == 6 else [2.0, 0.7])
    hull = hull + [0.4, -0.2]
    r = _pad(hull)
    assert r.shape == (VERTICES, 2)
    area = _rectangle_area(r)
    e = (r[1] - r[0]) / np.linalg.norm(r[1] - r[0])
    n_ = np.array([-e[1], e[0]])
    for p in hull:  # every vertex inside (or on) the rectangle
        s, t = (p - r[0]) @ e, (p - r[0]) @ n_
        assert -1e-9 <= s <= np.linalg.norm(r[1] - r[0]) + 1e-9
        assert -1e-9 <= abs(t) <= np.linalg.norm(r[3] - r[0]) + 1e-9
    phis = np.linspace(0, np.pi, 3601)
    dirs = np.column_stack([np.cos(phis), np.sin(phis)])
    s, t = hull @ dirs.T, hull @ np.column_stack([-dirs[:, 1], dirs[:, 0]]).T
    brute = ((s.max(0) - s.min(0)) * (t.max(0) - t.min(0))).min()
    assert area <= brute + 1e-9 and area == pytest.approx(brute, rel=1e-3)
    if n == 6:
        assert area == pytest.approx(2 * np.sqrt(3), rel=1e-12)


def test_separating_pads_a_small_hull_by_repeating_its_vertices():
    from tubeherd.avoidance.separating import _pad

    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    np.testing.assert_array_equal(_pad(tri), tri[[0, 1, 2, 0]])
    np.testing.assert_array_equal(_pad(SQUARE), SQUARE)


def test_separating_feedback_and_values_of_used_and_unused_slots():
    """Each near obstacle gives its padded hull and the max-margin plane normalised, a^T p
    + b being the distance beyond H_- (0 at the obstacle, the margin at the points),
    nearest first; unused slots hold a far square beyond an inactive plane."""
    from tubeherd.avoidance import make_avoidance

    m = make_avoidance("separating", slots=3, n_points=3, d_min=0.05, obstacle_range=1.0)
    pts = np.array([[0.0, 0.0], [0.2, 0.0], [0.1, 0.1]])
    near = SQUARE * 0.1 + [0.5, 0.0]  # 0.3 m from the points
    nearer = SQUARE * 0.1 + [0.0, -0.3]  # 0.2 m
    fb = m.feedback(pts, [near, nearer])
    assert len(fb) == 2
    for (vertices, plane), obstacle, gap in zip(fb, (nearer, near), (0.2, 0.3), strict=True):
        a, b = plane[:2], plane[2]
        assert np.linalg.norm(a) == pytest.approx(1.0, rel=1e-9)
        assert (vertices @ a + b).max() == pytest.approx(0.0, abs=1e-9)
        assert (pts @ a + b).min() == pytest.approx(gap, rel=1e-6)
        np.testing.assert_array_equal(vertices, obstacle)
    v = m.values(fb)
    np.testing.assert_array_equal(v["vertices0"], fb[0][0].reshape(-1))
    np.testing.assert_array_equal(v["plane1"], fb[1][1])
    assert [v[f"active{k}"][0] for k in range(3)] == [1.0, 1.0, 0.0]
    far, plane = v["vertices2"].reshape(-1, 2), v["plane2"]
    assert (far @ plane[:2] + plane[2]).max() <= 0.0  # the far square beyond its plane
    arena = np.array([[x, y] for x in (-5.0, 5.0) for y in (-5.0, 5.0)])
    assert (arena @ plane[:2] + plane[2]).min() >= 1.0  # every arena point far from it
    assert plane[:2] @ plane[:2] <= 1.0
    np.testing.assert_array_equal(m.initial(fb), np.concatenate([v[f"plane{k}"] for k in range(3)]))
