"""Geometric checks of a scenario that the schema cannot express, and the shapes of its
obstacles and objects in the world frame."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from tubeherd.core import Observation
from tubeherd.model.geometry import (
    convex_decomposition,
    minimum_enclosing_circle,
    polygon_area,
    polygon_distance,
    simple_polygon,
)
from tubeherd.model.kinematics import arc_tube_markers, max_object_radius
from tubeherd.scenario.schema import (
    BoxObstacle,
    CubesObstacle,
    ObjectSpec,
    PolylineObstacle,
    Scenario,
)

__all__ = ["check_geometry", "object_polygon", "obstacle_pieces", "start_observation"]


def obstacle_pieces(ob: BoxObstacle | CubesObstacle | PolylineObstacle) -> list[np.ndarray]:
    """The convex pieces of an obstacle, each a (4, 2) rectangle, counter-clockwise."""
    if isinstance(ob, BoxObstacle):
        return [_rect_poly(ob.center, ob.size, ob.angle)]
    if isinstance(ob, CubesObstacle):
        return [_rect_poly(ob.center, (ob.nx * ob.side, ob.ny * ob.side), ob.angle)]
    pieces = []
    pts = np.asarray(ob.points, dtype=float)
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        seg = b - a
        length = float(np.hypot(*seg))
        if length == 0:
            continue
        # Extended by half the thickness at both ends so that corners close.
        pieces.append(
            _rect_poly(
                (a + b) / 2, (length + ob.thickness, ob.thickness), math.atan2(seg[1], seg[0])
            )
        )
    return pieces


def _rect_poly(center: Iterable[float], size: Iterable[float], angle: float) -> np.ndarray:
    (cx, cy), (sx, sy) = center, size
    c, s = math.cos(angle), math.sin(angle)
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def object_polygon(obj: ObjectSpec) -> np.ndarray:
    """The object's outline in the world frame, counter-clockwise, (K, 2)."""
    x, y, th = obj.pose
    verts = np.asarray(obj.vertices, dtype=float)
    if polygon_area(verts) < 0:
        verts = verts[::-1]
    c, s = math.cos(th), math.sin(th)
    return verts @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def start_observation(sc: Scenario) -> Observation:
    """The scene at its start as an ideal camera would see it, from the scenario alone
    (no simulation): the robots' initial poses, the tube as its starting arc, the
    objects' outlines and the obstacle pieces."""
    chi = np.array([p[:2] for p in sc.robots.initial])
    return Observation(
        t=0.0,
        robots=np.array(sc.robots.initial, dtype=float),
        markers=arc_tube_markers(chi[0], chi[1], sc.tube.length, sc.tube.markers),
        objects=tuple(object_polygon(o) for o in sc.objects),
        obstacles=tuple(p for ob in sc.obstacles for p in obstacle_pieces(ob)),
        receptacle=sc.receptacle.rect,
        arena=sc.arena.rect,
    )


def check_geometry(sc: Scenario) -> list[str]:
    """Geometric checks that the schema cannot express; one message per problem."""
    problems: list[str] = []
    arena = sc.arena.rect
    r_e = sc.robots.radius
    d_lo, d_hi = sc.controller.robot_distance

    # Robots.
    chi = np.array([p[:2] for p in sc.robots.initial])
    for i, c in enumerate(chi):
        if not arena.contains(c, margin=r_e):
            problems.append(
                f"robots.initial[{i}] = {list(sc.robots.initial[i])}: the robot (radius {r_e} m) "
                f"must lie inside the arena [0, {arena.xmax}] x [0, {arena.ymax}] m"
            )
    d = float(np.linalg.norm(chi[0] - chi[1]))
    if d < 2 * r_e:
        problems.append(
            f"robots.initial: the robots overlap (centre distance {d:.3f} m < {2 * r_e} m)"
        )
    if not d_lo <= d <= d_hi:
        problems.append(
            f"robots.initial: initial robot distance {d:.3f} m is outside "
            f"controller.robot_distance [{d_lo}, {d_hi}] m (eq. 7e)"
        )
    if d >= sc.tube.length:
        problems.append(
            f"tube.length = {sc.tube.length}: the tube must be longer than the initial robot "
            f"distance {d:.3f} m"
        )
    if d_hi >= sc.tube.length:
        problems.append(
            f"controller.robot_distance = {list(sc.controller.robot_distance)}: the maximum must be "
            f"below tube.length {sc.tube.length} m, or the robots would stretch the tube"
        )

    g = sc.controller.wall_margin
    if 2 * g >= min(arena.xmax, arena.ymax):
        problems.append(f"controller.wall_margin = {g}: leaves no room inside the arena")

    # Receptacle.
    rz = sc.receptacle.rect
    if not (arena.contains(rz.corners()).all()):
        problems.append(
            f"receptacle = center {list(sc.receptacle.center)}, size {list(sc.receptacle.size)}: "
            f"must lie inside the arena [0, {arena.xmax}] x [0, {arena.ymax}] m"
        )

    # Objects: simple outline, inside the arena, within the size limit (4).
    r_max, d_best = max_object_radius(
        sc.tube.length, sc.tube.markers, r_e, d_lo, min(d_hi, sc.tube.length)
    )
    polys: dict[str, list[np.ndarray]] = {}
    outlines = []
    for k, obj in enumerate(sc.objects):
        key = f"objects[{k}]"
        verts = np.asarray(obj.vertices, dtype=float)
        if not simple_polygon(verts) or abs(polygon_area(verts)) < 1e-8:
            problems.append(
                f"{key}.vertices: the outline must be a simple polygon of non-zero area"
            )
            continue
        poly = object_polygon(obj)
        outlines.append(poly)
        if not arena.contains(poly).all():
            problems.append(f"{key}.pose = {list(obj.pose)}: the object must lie inside the arena")
        polys[key] = convex_decomposition(poly)
    if outlines:
        _, r_t = minimum_enclosing_circle(np.vstack(outlines))
        if r_t >= r_max:
            problems.append(
                f"objects: minimum enclosing radius r_t = {r_t:.3f} m exceeds the size limit (4) "
                f"of {r_max:.3f} m for a {sc.tube.length} m tube with m = {sc.tube.markers} and "
                f"r_e = {r_e} m (best robot distance {d_best:.3f} m), by {r_t - r_max:.3f} m"
            )

    # Obstacles inside the arena.
    for k, ob in enumerate(sc.obstacles):
        pieces = obstacle_pieces(ob)
        if not all(arena.contains(p).all() for p in pieces):
            problems.append(f"obstacles[{k}] ({ob.type}): the obstacle must lie inside the arena")
        polys[f"obstacles[{k}]"] = pieces

    # Nothing overlaps at the start: robots, the tube (as the arc it starts in),
    # objects and obstacles.
    bodies: dict[str, list[np.ndarray]] = dict(polys)
    for i, c in enumerate(chi):
        bodies[f"robots.initial[{i}]"] = [_disc(c, r_e)]
    if sc.tube.length > d:
        q = arc_tube_markers(chi[0], chi[1], sc.tube.length, 41)
        line = np.vstack([chi[0], q, chi[1]])
        half = sc.tube.outer_diameter / 2
        bodies["tube"] = [
            _segment_poly(a, b, half) for a, b in zip(line[:-1], line[1:], strict=True)
        ]
        if not arena.contains(line, margin=half).all():
            problems.append(
                "robots.initial: the tube's starting arc, which bulges to the left of robot 1 "
                "-> robot 2, leaves the arena: move the robots away from the wall behind them"
            )
    names = list(bodies)
    boxes = {
        k: (np.min([p.min(axis=0) for p in v], axis=0), np.max([p.max(axis=0) for p in v], axis=0))
        for k, v in bodies.items()
    }
    for a_i, a in enumerate(names):
        for b in names[a_i + 1 :]:
            if {a, b} == {"robots.initial[0]", "robots.initial[1]"}:
                continue  # checked above
            if "tube" in (a, b) and ("robots" in a or "robots" in b):
                continue  # the tube is attached to the robots
            if a.startswith("obstacles") and b.startswith("obstacles"):
                continue  # static pieces may touch each other
            (lo_a, hi_a), (lo_b, hi_b) = boxes[a], boxes[b]
            if np.any(lo_a > hi_b) or np.any(lo_b > hi_a):
                continue  # bounding boxes apart: no overlap
            gap = min(polygon_distance(p, s) for p in bodies[a] for s in bodies[b])
            if gap <= 0:
                problems.append(f"{a} and {b} overlap at the start")
    return problems


def _disc(c: np.ndarray, r: float, n: int = 24) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return c + r * np.stack([np.cos(a), np.sin(a)], axis=1)


def _segment_poly(a: np.ndarray, b: np.ndarray, half: float) -> np.ndarray:
    t = b - a
    n = np.array([-t[1], t[0]]) / max(float(np.hypot(*t)), 1e-12) * half
    return np.array([a - n, b - n, b + n, a + n])
