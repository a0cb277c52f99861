"""Planar geometry: minimum enclosing circle, convex hulls, polygons and frames.

The object's position p_t and size r_t are the centre and radius of its minimum
enclosing circle (Sec. II-B); the system polygon ``conv`` of eq. (16) and the
obstacle pieces are convex hulls. All functions take and return numpy arrays in
the world frame (metres, radians) and depend on numpy only.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike

from tubeherd.core import Rect


def _finite_points(points: ArrayLike) -> np.ndarray:
    """The finite rows of ``points`` as an (n, 2) float array; ValueError if there are none."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError("no finite points given")
    return pts


def _unique_rows(pts: np.ndarray) -> np.ndarray:
    """The distinct rows of an (n, 2) array sorted lexicographically: ``np.unique(pts,
    axis=0)``, a few times faster on the small sets of the control loop."""
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    s = pts[order]
    keep = np.ones(len(s), dtype=bool)
    keep[1:] = np.any(s[1:] != s[:-1], axis=1)
    return s[keep]


@functools.lru_cache(maxsize=64)
def _order(n: int) -> np.ndarray:
    """The fixed pseudo-random order of n points of :func:`minimum_enclosing_circle`."""
    order = np.random.default_rng(0).permutation(n)
    order.flags.writeable = False
    return order


def _cross(o: ArrayLike, a: ArrayLike, b: ArrayLike) -> float:
    """z-component of (a - o) x (b - o): positive when o -> a -> b turns left."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _diameter_circle(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    center = (a + b) / 2
    return center, float(np.hypot(*(a - center)))


def _circle_through(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, float]:
    """Circumcircle of a, b, c; for (nearly) collinear points, the diameter circle of the
    farthest pair, which then contains all three."""
    ab, ac = b - a, c - a
    d = 2.0 * (ab[0] * ac[1] - ab[1] * ac[0])
    if abs(d) <= 1e-12 * np.hypot(*ab) * np.hypot(*ac):
        pairs = [(a, b), (a, c), (b, c)]
        p, q = max(pairs, key=lambda pq: float(np.hypot(*(pq[0] - pq[1]))))
        return _diameter_circle(p, q)
    ab2, ac2 = ab @ ab, ac @ ac
    offset = np.array([ac[1] * ab2 - ab[1] * ac2, ab[0] * ac2 - ac[0] * ab2]) / d
    return a + offset, float(np.hypot(*offset))


def minimum_enclosing_circle(points: ArrayLike) -> tuple[np.ndarray, float]:
    """The exact minimum enclosing circle of a planar point set (p_t and r_t of Sec. II-B).

    Welzl's algorithm in its iterative form (the move-to-front recursion unrolled into
    three nested incremental loops, de Berg et al., *MiniDisc*), on the distinct points
    in a fixed pseudo-random order, so the result is deterministic and the expected run
    time linear.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Points; rows containing NaN or inf are ignored, duplicates are allowed.

    Returns
    -------
    center : np.ndarray, shape (2,)
        Centre p_t of the circle.
    radius : float
        Radius r_t; the largest distance from ``center`` to a point, so every point
        is inside even after rounding.

    Raises
    ------
    ValueError
        If no row is finite.
    """
    pts = _unique_rows(_finite_points(points))
    origin = pts.mean(axis=0)
    pts = pts - origin
    if len(pts) == 1:
        return origin.copy(), 0.0
    pts = pts[_order(len(pts))]
    tol = 1e-10 * float(np.abs(pts).max() + np.abs(origin).max())

    def next_outside(start: int, stop: int, circle: tuple[np.ndarray, float]) -> int:
        """The first index in [start, stop) of a point outside ``circle``, else ``stop``."""
        dist = np.hypot(*(pts[start:stop] - circle[0]).T)
        hits = np.flatnonzero(dist > circle[1] + tol)
        return start + int(hits[0]) if hits.size else stop

    n = len(pts)
    circle = _diameter_circle(pts[0], pts[1])
    i = next_outside(2, n, circle)
    while i < n:  # pts[i] lies on the boundary of the circle of pts[:i + 1]
        circle = _diameter_circle(pts[0], pts[i])
        j = next_outside(1, i, circle)
        while j < i:  # pts[i] and pts[j] lie on the boundary of that of pts[:j + 1] + pts[i]
            circle = _diameter_circle(pts[i], pts[j])
            k = next_outside(0, j, circle)
            while k < j:
                circle = _circle_through(pts[i], pts[j], pts[k])
                k = next_outside(k + 1, j, circle)
            j = next_outside(j + 1, i, circle)
        i = next_outside(i + 1, n, circle)
    center = circle[0]
    radius = float(np.max(np.hypot(*(pts - center).T)))
    return center + origin, radius


def convex_hull(points: ArrayLike) -> np.ndarray:
    """Vertices of the convex hull, counter-clockwise (Andrew's monotone chain).

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Points; non-finite rows are ignored.

    Returns
    -------
    np.ndarray, shape (k, 2)
        Hull vertices, counter-clockwise from the lexicographically smallest point, with
        no repeated and no collinear vertices. One distinct point gives k = 1; distinct
        points that are all collinear give their two extreme points (k = 2).

    Raises
    ------
    ValueError
        If no row is finite.
    """
    pts = _unique_rows(_finite_points(points))  # sorted lexicographically
    if len(pts) <= 2:
        return pts
    tol = 1e-12 * float(np.ptp(pts, axis=0).max()) ** 2

    def chain(seq: list[list[float]]) -> list[list[float]]:  # Python floats: same IEEE sums
        out: list[list[float]] = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= tol:
                out.pop()
            out.append(p)
        return out

    rows = pts.tolist()
    lower, upper = chain(rows), chain(rows[::-1])
    return np.array(lower[:-1] + upper[:-1])


def minimum_width(points: ArrayLike) -> float:
    """The least width of a point set over all directions (the narrowest slot it passes
    through), m: the least, over the hull's edges, of the farthest vertex from the edge's
    line (rotating calipers). 0 for collinear points.
    """
    hull = convex_hull(points)
    if len(hull) < 3:
        return 0.0
    a, b = _edges(hull)
    e = b - a
    n = np.column_stack([-e[:, 1], e[:, 0]]) / np.linalg.norm(e, axis=1, keepdims=True)
    heights = np.abs((hull[None, :, :] - a[:, None, :]) @ n[:, :, None])[..., 0]
    return float(heights.max(axis=1).min())


def points_in_polygon(points: ArrayLike, poly: ArrayLike) -> np.ndarray:
    """Whether each point lies inside a simple polygon (convex or not; crossing-number
    rule, points on the boundary either way).

    Parameters
    ----------
    points : array_like, shape (n, 2)
    poly : array_like, shape (k, 2)
        Vertices in order, either orientation, k >= 3.

    Returns
    -------
    np.ndarray of bool, shape (n,)
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    v = np.asarray(poly, dtype=float).reshape(-1, 2)
    a, b = v, np.roll(v, -1, axis=0)
    px, py = p[:, None, 0], p[:, None, 1]
    straddles = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1]
        )
    return (np.count_nonzero(straddles & (px < x_cross), axis=1) % 2) == 1


def polygon_area(poly: ArrayLike) -> float:
    """Signed area of a simple polygon (shoelace formula), positive when counter-clockwise.

    Parameters
    ----------
    poly : array_like, shape (k, 2)
        Vertices in order, not repeating the first one at the end.

    Returns
    -------
    float
        Signed area, m^2.
    """
    x, y = np.asarray(poly, dtype=float).reshape(-1, 2).T
    return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_centroid(poly: ArrayLike) -> np.ndarray:
    """Centroid (centre of area) of a simple polygon.

    Parameters
    ----------
    poly : array_like, shape (k, 2)
        Vertices in order, either orientation.

    Returns
    -------
    np.ndarray, shape (2,)
        The area centroid; for a degenerate polygon of (numerically) zero area, the mean
        of its vertices.
    """
    p = np.asarray(poly, dtype=float).reshape(-1, 2)
    x, y = p.T
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    w = x * yn - xn * y
    area = 0.5 * w.sum()
    scale = float(np.ptp(p, axis=0).max()) if len(p) > 1 else 0.0
    if abs(area) <= 1e-14 * scale**2 or scale == 0.0:
        return p.mean(axis=0)
    return np.array([np.sum((x + xn) * w), np.sum((y + yn) * w)]) / (6.0 * area)


def rotation(theta: float) -> np.ndarray:
    """The 2-D rotation matrix [[cos, -sin], [sin, cos]] by ``theta`` (rad, CCW)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def to_frame(points: ArrayLike, origin: ArrayLike, phi: float) -> np.ndarray:
    """World coordinates to a frame at ``origin`` whose x axis is at angle ``phi``.

    Computes R(phi)^T (p - origin) row-wise; with ``origin = p_t[k]`` and ``phi = phi[k]``
    this is the body-frame transform of eq. (25).

    Parameters
    ----------
    points : array_like, shape (2,) or (n, 2)
    origin : array_like, shape (2,)
    phi : float
        Angle of the frame's x axis in the world frame, rad.

    Returns
    -------
    np.ndarray
        Same shape as ``points``.
    """
    p = np.asarray(points, dtype=float)
    return (p - np.asarray(origin, dtype=float)) @ rotation(phi)


def from_frame(points: ArrayLike, origin: ArrayLike, phi: float) -> np.ndarray:
    """Inverse of :func:`to_frame`: origin + R(phi) p, row-wise."""
    p = np.asarray(points, dtype=float)
    return p @ rotation(phi).T + np.asarray(origin, dtype=float)


def point_in_rect(p: ArrayLike, rect: Rect, margin: float = 0.0) -> bool | np.ndarray:
    """Whether point(s) ``p`` (..., 2) lie in ``rect`` at least ``margin`` in from each side.

    Used for the delivery condition p_t in R_z of Problem 2 and the bounds (7c)-(7d).
    Returns a bool for one point, a bool array otherwise.
    """
    inside = rect.contains(np.asarray(p, dtype=float), margin)
    return bool(inside) if np.ndim(inside) == 0 else inside


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points p (n, 2) to segments a-b (e, 2), as an (n, e) array."""
    ab = b - a  # (e, 2)
    ap = p[:, None, :] - a[None, :, :]  # (n, e, 2)
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("nej,ej->ne", ap, ab) / np.where(den > 0, den, 1.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None], axis=-1)


def _edges(hull: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points of a hull's edges (one edge for k = 2, a zero edge for k = 1)."""
    if len(hull) <= 2:
        return hull[:1], hull[-1:]
    return hull, np.roll(hull, -1, axis=0)


def _inside_hull(p: np.ndarray, hull: np.ndarray) -> bool:
    """Whether p lies inside or on a counter-clockwise hull with at least 3 vertices."""
    if len(hull) < 3:
        return False
    a, b = _edges(hull)
    cross = (b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[0] - a[:, 0])
    tol = 1e-12 * float(np.ptp(hull, axis=0).max()) ** 2
    return bool(np.all(cross >= -tol))


def point_polygon_distance(p: ArrayLike, poly: ArrayLike) -> float:
    """Euclidean distance from a point to a convex polygon (the region), 0 inside.

    Parameters
    ----------
    p : array_like, shape (2,)
    poly : array_like, shape (k, 2)
        Vertices of a convex polygon in any order (their hull is taken); k = 1 or 2
        gives the distance to a point or a segment.

    Returns
    -------
    float
        Distance, m.
    """
    q = np.asarray(p, dtype=float).reshape(2)
    hull = convex_hull(poly)
    if _inside_hull(q, hull):
        return 0.0
    return float(_point_segment_distance(q[None], *_edges(hull)).min())


def polygon_distance(a: ArrayLike, b: ArrayLike) -> float:
    """Minimum Euclidean distance between two convex polygons, 0 when they overlap.

    Parameters
    ----------
    a, b : array_like, shape (k, 2)
        Vertices of each convex polygon in any order (their hulls are taken); points and
        segments are allowed.

    Returns
    -------
    float
        Distance, m: 0 if one contains the other or their boundaries meet, otherwise the
        smallest vertex-to-edge distance between them.
    """
    ha, hb = convex_hull(a), convex_hull(b)
    if _inside_hull(ha[0], hb) or _inside_hull(hb[0], ha):
        return 0.0
    (a0, a1), (b0, b1) = _edges(ha), _edges(hb)
    # Proper crossings of an edge of a with an edge of b.
    da, db = a1 - a0, b1 - b0
    o1 = da[:, None, 0] * (b0[None, :, 1] - a0[:, None, 1]) - da[:, None, 1] * (
        b0[None, :, 0] - a0[:, None, 0]
    )
    o2 = da[:, None, 0] * (b1[None, :, 1] - a0[:, None, 1]) - da[:, None, 1] * (
        b1[None, :, 0] - a0[:, None, 0]
    )
    o3 = db[None, :, 0] * (a0[:, None, 1] - b0[None, :, 1]) - db[None, :, 1] * (
        a0[:, None, 0] - b0[None, :, 0]
    )
    o4 = db[None, :, 0] * (a1[:, None, 1] - b0[None, :, 1]) - db[None, :, 1] * (
        a1[:, None, 0] - b0[None, :, 0]
    )
    if np.any((o1 * o2 < 0) & (o3 * o4 < 0)):
        return 0.0
    return float(
        min(_point_segment_distance(ha, b0, b1).min(), _point_segment_distance(hb, a0, a1).min())
    )


# ----------------------------------------------------- simple (non-convex) polygons
def simple_polygon(poly: ArrayLike) -> bool:
    """True when the closed polygon has no two non-adjacent edges that touch."""
    p = np.asarray(poly, dtype=float)
    n = len(p)
    if n < 3:
        return False
    edges = [(p[i], p[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue
            if _segments_intersect(*edges[i], *edges[j]):
                return False
    return True


def _segments_intersect(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    d1, d2 = _cross(c, d, a), _cross(c, d, b)
    d3, d4 = _cross(a, b, c), _cross(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 < 0 and d3 * d4 < 0:
        return True

    def on(p, q, r):  # r on segment pq, given collinear
        return (
            min(p[0], q[0]) - 1e-12 <= r[0] <= max(p[0], q[0]) + 1e-12
            and min(p[1], q[1]) - 1e-12 <= r[1] <= max(p[1], q[1]) + 1e-12
        )

    return (
        (abs(d1) < 1e-15 and on(c, d, a))
        or (abs(d2) < 1e-15 and on(c, d, b))
        or (abs(d3) < 1e-15 and on(a, b, c))
        or (abs(d4) < 1e-15 and on(a, b, d))
    )


def triangulate(poly: ArrayLike) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple polygon (counter-clockwise), as index triples."""
    p = np.asarray(poly, dtype=float)
    idx = list(range(len(p)))
    if polygon_area(p) < 0:
        idx.reverse()
    tris: list[tuple[int, int, int]] = []
    guard = 0
    while len(idx) > 3 and guard < 10 * len(p) ** 2:
        guard += 1
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = p[i0], p[i1], p[i2]
            if _cross(a, b, c) <= 1e-14:
                continue  # reflex or degenerate corner: not an ear
            tri = np.array([a, b, c])
            if any(_point_in_triangle(p[j], tri) for j in idx if j not in (i0, i1, i2)):
                continue
            tris.append((i0, i1, i2))
            del idx[k]
            break
        else:
            raise ValueError("triangulation failed: the polygon is not simple")
    tris.append(tuple(idx))  # type: ignore[arg-type]
    return tris


def _point_in_triangle(pt: np.ndarray, tri: np.ndarray) -> bool:
    a, b, c = tri
    return _cross(a, b, pt) >= -1e-14 and _cross(b, c, pt) >= -1e-14 and _cross(c, a, pt) >= -1e-14


def convex_decomposition(poly: ArrayLike) -> list[np.ndarray]:
    """Split a simple polygon into convex pieces (ear clipping, then Hertel-Mehlhorn merging
    of triangles across diagonals while the union stays convex). A convex input is returned
    whole. Each piece is (k, 2), counter-clockwise."""
    p = np.asarray(poly, dtype=float)
    if polygon_area(p) < 0:
        p = p[::-1]
    if is_convex(p):
        return [p]
    pieces = [list(t) for t in triangulate(p)]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                u = _merge(pieces[i], pieces[j])
                if u is not None and is_convex(p[u]):
                    pieces[i] = u
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    return [p[piece] for piece in pieces]


def _merge(a: list[int], b: list[int]) -> list[int] | None:
    """Join two CCW index cycles that share exactly one edge (u, v) in a and (v, u) in b."""
    na, nb = len(a), len(b)
    for i in range(na):
        u, v = a[i], a[(i + 1) % na]
        for j in range(nb):
            if b[j] == v and b[(j + 1) % nb] == u:
                rest_b = [b[(j + 1 + k) % nb] for k in range(1, nb - 1)]
                return a[: i + 1] + rest_b + a[i + 1 :]
    return None


def is_convex(poly: ArrayLike) -> bool:
    """True when the counter-clockwise polygon turns left (or straight) at every vertex."""
    p = np.asarray(poly, dtype=float)
    n = len(p)
    return all(_cross(p[i - 1], p[i], p[(i + 1) % n]) >= -1e-12 for i in range(n))


def polyline_polygon_distance(line: ArrayLike, poly: ArrayLike) -> float:
    """Distance between an open polyline (n, 2) (one point allowed) and a convex polygon
    (k, 2) (counter-clockwise), 0 when they touch or overlap. Vectorised: used for the
    world's ground-truth clearances at every control step."""
    P = np.asarray(line, dtype=float).reshape(-1, 2)
    Q = np.asarray(poly, dtype=float)
    qa, qb = Q, np.roll(Q, -1, axis=0)
    # Any polyline vertex inside the polygon?
    e = qb - qa
    cross = e[None, :, 0] * (P[:, None, 1] - qa[None, :, 1]) - e[None, :, 1] * (
        P[:, None, 0] - qa[None, :, 0]
    )
    if np.any(np.all(cross >= 0, axis=1)):
        return 0.0
    d = _point_segment_distance(P, qa, qb).min()
    if len(P) > 1:
        pa, pb = P[:-1], P[1:]
        d = min(d, _point_segment_distance(Q, pa, pb).min())
        # Proper crossings of polyline segments with polygon edges.
        f = pb - pa
        o1 = f[:, None, 0] * (qa[None, :, 1] - pa[:, None, 1]) - f[:, None, 1] * (
            qa[None, :, 0] - pa[:, None, 0]
        )
        o2 = f[:, None, 0] * (qb[None, :, 1] - pa[:, None, 1]) - f[:, None, 1] * (
            qb[None, :, 0] - pa[:, None, 0]
        )
        o3 = cross[:-1]
        o4 = cross[1:]
        if np.any((o1 * o2 < 0) & (o3 * o4 < 0)):
            return 0.0
    return float(d)
