"""Geometry against analytic results and brute-force references."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import ConvexHull, Delaunay, cKDTree

from tubeherd.core import Rect
from tubeherd.model.geometry import (
    convex_hull,
    from_frame,
    minimum_enclosing_circle,
    point_in_rect,
    point_polygon_distance,
    polygon_area,
    polygon_centroid,
    polygon_distance,
    rotation,
    to_frame,
)


def brute_force_mec(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Smallest circle over all pair-diameter and triple-circumcircles that contains all."""
    pts = np.unique(pts, axis=0)
    if len(pts) == 1:
        return pts[0], 0.0
    candidates = [
        ((a + b) / 2, np.linalg.norm(a - b) / 2) for a, b in itertools.combinations(pts, 2)
    ]
    for a, b, c in itertools.combinations(pts, 3):
        ab, ac = b - a, c - a
        d = 2 * (ab[0] * ac[1] - ab[1] * ac[0])
        if abs(d) < 1e-12:
            continue
        off = np.array(
            [ac[1] * (ab @ ab) - ab[1] * (ac @ ac), ab[0] * (ac @ ac) - ac[0] * (ab @ ab)]
        )
        candidates.append((a + off / d, np.linalg.norm(off / d)))
    best = (None, np.inf)
    for c, r in candidates:
        if r < best[1] and np.all(np.linalg.norm(pts - c, axis=1) <= r * (1 + 1e-9) + 1e-12):
            best = (c, r)
    return best


@pytest.mark.parametrize("seed", range(300))
def test_mec_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 11))
    if seed % 3 == 0:  # integer grid: many duplicates, collinear and cocircular points
        pts = rng.integers(-3, 4, size=(n, 2)).astype(float)
    else:
        pts = rng.normal(size=(n, 2)) * rng.uniform(0.01, 10) + rng.uniform(-5, 5, 2)
    c, r = minimum_enclosing_circle(pts)
    c_ref, r_ref = brute_force_mec(pts)
    scale = 1 + np.abs(pts).max()
    assert r == pytest.approx(r_ref, rel=1e-9, abs=1e-12 * scale)
    np.testing.assert_allclose(c, c_ref, atol=1e-7 * scale)
    assert np.all(np.linalg.norm(pts - c, axis=1) <= r + 1e-12)


def test_mec_triangles_squares_and_degenerate_sets() -> None:
    # Acute triangle: the circumcircle. Equilateral of side 1: R = 1/sqrt(3), at the centroid.
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2]])
    c, r = minimum_enclosing_circle(tri)
    np.testing.assert_allclose(c, tri.mean(axis=0), atol=1e-12)
    assert r == pytest.approx(1 / np.sqrt(3), rel=1e-12)
    # Obtuse triangle: the longest side is a diameter.
    c, r = minimum_enclosing_circle([[0.0, 0.0], [4.0, 0.0], [1.0, 0.5]])
    np.testing.assert_allclose(c, [2.0, 0.0], atol=1e-12)
    assert r == pytest.approx(2.0, rel=1e-12)
    # Right triangle: hypotenuse midpoint, all three on the circle.
    c, r = minimum_enclosing_circle([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    np.testing.assert_allclose(c, [1.5, 2.0], atol=1e-12)
    assert r == pytest.approx(2.5, rel=1e-12)
    # Square with points inside and on the edges: half the diagonal.
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1], [1, 0], [0.3, 1.7]], dtype=float)
    c, r = minimum_enclosing_circle(sq)
    np.testing.assert_allclose(c, [1, 1], atol=1e-12)
    assert r == pytest.approx(np.sqrt(2), rel=1e-12)
    # Duplicates, one point, two points, collinear, NaN rows.
    c, r = minimum_enclosing_circle([[1.0, 2.0]] * 5)
    np.testing.assert_allclose(c, [1, 2])
    assert r == 0.0
    c, r = minimum_enclosing_circle([[0.0, 0.0], [0.0, 0.0], [2.0, 2.0], [2.0, 2.0]])
    np.testing.assert_allclose(c, [1, 1], atol=1e-12)
    assert r == pytest.approx(np.sqrt(2), rel=1e-12)
    line = np.column_stack([np.linspace(-1, 3, 9), 2 * np.linspace(-1, 3, 9)])
    c, r = minimum_enclosing_circle(line[::-1])
    np.testing.assert_allclose(c, [1, 2], atol=1e-12)
    assert r == pytest.approx(np.hypot(2, 4), rel=1e-12)
    c, r = minimum_enclosing_circle([[0.0, 0.0], [np.nan, 5.0], [2.0, 0.0], [np.inf, 0.0]])
    np.testing.assert_allclose(c, [1, 0], atol=1e-12)
    assert r == pytest.approx(1.0)
    with pytest.raises(ValueError):
        minimum_enclosing_circle([[np.nan, np.nan]])
    with pytest.raises(ValueError):
        minimum_enclosing_circle(np.zeros((0, 2)))


def test_mec_many_points_on_circle() -> None:
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, 500)
    pts = np.column_stack([3 + 0.2 * np.cos(ang), -1 + 0.2 * np.sin(ang)])
    pts = np.vstack([pts, rng.uniform(-0.1, 0.1, (200, 2)) + [3, -1]])
    c, r = minimum_enclosing_circle(pts)
    np.testing.assert_allclose(c, [3, -1], atol=1e-4)  # points cover the circle densely
    assert r == pytest.approx(0.2, abs=1e-12 + 1e-4) and r <= 0.2 + 1e-12


def _brute_force_mec(pts: np.ndarray) -> float:
    """The smallest of the circles through two or three of the points that hold them all:
    the definition of the minimum enclosing circle, by exhaustion (an independent oracle)."""
    best = np.inf
    n = len(pts)
    for i in range(n):
        for j in range(i + 1, n):
            cands = [((pts[i] + pts[j]) / 2, np.linalg.norm(pts[i] - pts[j]) / 2)]
            for k in range(j + 1, n):
                a, b, c = pts[i], pts[j], pts[k]
                d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
                if abs(d) < 1e-12:
                    continue
                ux = (
                    (a @ a) * (b[1] - c[1]) + (b @ b) * (c[1] - a[1]) + (c @ c) * (a[1] - b[1])
                ) / d
                uy = (
                    (a @ a) * (c[0] - b[0]) + (b @ b) * (a[0] - c[0]) + (c @ c) * (b[0] - a[0])
                ) / d
                centre = np.array([ux, uy])
                cands.append((centre, np.linalg.norm(a - centre)))
            for centre, rad in cands:
                if rad < best and np.all(
                    np.linalg.norm(pts - centre, axis=1) <= rad * (1 + 1e-9) + 1e-12
                ):
                    best = rad
    return best


def test_mec_matches_the_definition_by_exhaustion() -> None:
    rng = np.random.default_rng(5)
    for n in (3, 4, 7, 12, 18):
        for _ in range(6):
            pts = rng.normal(0.0, 0.1, (n, 2)) + rng.uniform(-1, 1, 2)
            c, r = minimum_enclosing_circle(pts)
            assert r == pytest.approx(_brute_force_mec(pts), rel=1e-9)
            assert np.all(np.linalg.norm(pts - c, axis=1) <= r * (1 + 1e-9))


def test_convex_hull_square_with_collinear_and_interior_points() -> None:
    pts = np.array(
        [
            [0, 0],
            [1, 0],
            [2, 0],
            [2, 1],
            [2, 2],
            [1, 2],
            [0, 2],
            [0, 1],
            [1, 1],
            [0.5, 0.5],
            [2, 2],
        ],
        dtype=float,
    )
    hull = convex_hull(pts[::-1])
    np.testing.assert_array_equal(hull, [[0, 0], [2, 0], [2, 2], [0, 2]])
    assert polygon_area(hull) == pytest.approx(4.0)
    np.testing.assert_array_equal(convex_hull([[1, 1], [1, 1]]), [[1, 1]])
    np.testing.assert_array_equal(convex_hull([[3, 3], [0, 0], [1, 1], [2, 2]]), [[0, 0], [3, 3]])
    np.testing.assert_array_equal(convex_hull([[0, 0], [np.nan, 1], [1, 0]]), [[0, 0], [1, 0]])


@pytest.mark.parametrize("seed", range(40))
def test_convex_hull_matches_scipy(seed: int) -> None:
    pts = np.random.default_rng(seed).normal(size=(30, 2))
    hull = convex_hull(pts)
    ref = ConvexHull(pts)
    assert len(hull) == len(ref.vertices)
    assert polygon_area(hull) == pytest.approx(ref.volume, rel=1e-12)
    edges = np.roll(hull, -1, axis=0) - hull
    turn = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    assert np.all(turn > 0)  # strictly convex, counter-clockwise


def test_polygon_area_and_centroid() -> None:
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert polygon_area(sq) == 1.0 and polygon_area(sq[::-1]) == -1.0
    tri = np.array([[0, 0], [3, 0], [0, 6]], dtype=float)
    np.testing.assert_allclose(polygon_centroid(tri), [1, 2])
    # L shape: a 2x1 bar (centroid (1, 0.5)) plus a 1x1 square on top (centroid (0.5, 1.5)).
    ell = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    assert polygon_area(ell) == pytest.approx(3.0)
    np.testing.assert_allclose(
        polygon_centroid(ell[::-1]), [(2 * 1 + 0.5) / 3, (2 * 0.5 + 1.5) / 3]
    )
    np.testing.assert_allclose(polygon_centroid([[0, 0], [2, 0], [4, 0]]), [2, 0])


def test_frames() -> None:
    np.testing.assert_allclose(rotation(np.pi / 2) @ [1, 0], [0, 1], atol=1e-15)
    origin, phi = np.array([1.0, 2.0]), np.pi / 2
    # The frame's x axis points along world +y: world (1, 3) is frame (1, 0).
    np.testing.assert_allclose(to_frame([1.0, 3.0], origin, phi), [1, 0], atol=1e-15)
    np.testing.assert_allclose(to_frame([0.0, 2.0], origin, phi), [0, 1], atol=1e-15)
    pts = np.random.default_rng(0).normal(size=(7, 2))
    np.testing.assert_allclose(from_frame(to_frame(pts, origin, 0.7), origin, 0.7), pts, atol=1e-14)


def test_point_in_rect() -> None:
    rect = Rect(0.0, 0.0, 2.0, 1.0)
    assert point_in_rect([1.0, 0.5], rect) is True
    assert point_in_rect([1.0, 0.5], rect, margin=0.6) is False
    np.testing.assert_array_equal(point_in_rect([[0.1, 0.1], [2.1, 0.5]], rect), [True, False])


def test_point_polygon_distance() -> None:
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert point_polygon_distance([2.0, 0.5], sq) == pytest.approx(1.0)
    assert point_polygon_distance([2.0, 2.0], sq[::-1]) == pytest.approx(np.sqrt(2))
    assert point_polygon_distance([0.3, 0.6], sq) == 0.0
    assert point_polygon_distance([1.0, 0.5], sq) == 0.0
    assert point_polygon_distance([0.0, 3.0], [[0, 0], [2, 0]]) == pytest.approx(3.0)
    assert point_polygon_distance([3.0, 4.0], [[0, 0]]) == pytest.approx(5.0)


def test_polygon_distance_cases() -> None:
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert polygon_distance(sq, sq + [2.0, 0.3]) == pytest.approx(1.0)
    assert polygon_distance(sq, sq + [2.0, 2.0]) == pytest.approx(np.sqrt(2))
    assert polygon_distance(sq, sq * 0.2 + 0.4) == 0.0  # containment
    assert polygon_distance(sq * 0.2 + 0.4, sq) == 0.0
    bar_x = np.array([[-2, -0.1], [2, -0.1], [2, 0.1], [-2, 0.1]])
    assert polygon_distance(bar_x, bar_x[:, ::-1]) == 0.0  # a plus sign: no vertex inside
    assert polygon_distance([[0, 0], [1, 0]], [[2, 0], [3, 0]]) == pytest.approx(1.0)
    assert polygon_distance(sq, [[1.0, 0.5]]) == 0.0


@pytest.mark.parametrize("seed", range(30))
def test_polygon_distance_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(5, 2))
    b = rng.normal(size=(5, 2)) + rng.uniform(-3, 3, 2)
    d = polygon_distance(a, b)
    ha, hb = convex_hull(a), convex_hull(b)
    if np.any(Delaunay(hb).find_simplex(ha) >= 0) or np.any(Delaunay(ha).find_simplex(hb) >= 0):
        assert d == 0.0
        return
    t = np.linspace(0, 1, 2001)[:, None]

    def boundary(h: np.ndarray) -> np.ndarray:
        return np.vstack([p + t * (q - p) for p, q in zip(h, np.roll(h, -1, axis=0), strict=True)])

    sa, sb = boundary(ha), boundary(hb)
    ref = cKDTree(sb).query(sa)[0].min()
    assert d <= ref + 1e-12
    assert d == pytest.approx(ref, abs=5e-3)
