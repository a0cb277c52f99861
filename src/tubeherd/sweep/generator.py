"""The scene generator: valid scenarios drawn from a suite's difficulty classes.

Each scene is drawn from its own generator, seeded by (suite seed, class, index,
attempt), so the same suite file and seed give the same scenes whatever else changes.
A drawn scene is kept only if it passes the scenario checks (geometry, size limit (4),
nothing overlapping) and a footprint of ``suite.footprint_radius`` can travel, on a
clearance map of the arena (:class:`tubeherd.planning.ClearanceMap`), from the robots
to the object and from the object to the receptacle; every rejection is counted with
its reason.

What is drawn (each range is the class's, :class:`~.suite.ClassRanges`):

- the arena's size; the receptacle, square, in a corner or along a wall;
- the object: a convex polygon (5-8 vertices) or a non-convex one (a star of 5-7
  points, or an L), of a minimum enclosing radius r_t in range, any orientation, mass
  and friction in range; its gap to the nearest wall in range, or (``near_wall``)
  4-10 cm from a wall, half of those in a corner; at least 0.3 m from the receptacle;
- the robots: their midpoint at a distance in range from the object in any direction,
  their distance in range, the pair at any angle and each robot at any heading (facing
  away from the object too);
- the obstacles: boxes, rectangles of cubes and snake walls (polylines), each either
  across the straight way robots -> object -> receptacle (``across``) or beside it
  (the footprint's radius plus 5-25 cm from it), and with chance ``narrow`` a narrow
  passage: two boxes across the way leaving a gap of 0.28-0.40 m.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tubeherd.errors import ScenarioError
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.planning import ClearanceMap
from tubeherd.scenario import Scenario, obstacle_pieces, parse_scenario
from tubeherd.sweep.suite import ClassRanges, Suite

__all__ = ["GeneratedScene", "Generation", "draw_scene", "generate", "write_scenes"]

#: Attempts per scene before the generator gives up (and says so).
MAX_ATTEMPTS = 400
_CLASS_INDEX = {"easy": 0, "medium": 1, "hard": 2}


@dataclass(frozen=True)
class GeneratedScene:
    """A scene of a suite: its name, difficulty class and scenario mapping."""

    name: str
    difficulty: str
    data: dict[str, Any]
    attempts: int

    @property
    def scenario(self) -> Scenario:
        return parse_scenario(self.data, self.name)


@dataclass
class Generation:
    """The scenes of a suite and what the generator rejected on the way, by reason."""

    scenes: list[GeneratedScene] = field(default_factory=list)
    rejected: dict[str, Counter] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for cls in sorted({s.difficulty for s in self.scenes} | set(self.rejected)):
            rej = self.rejected.get(cls, Counter())
            out[cls] = {
                "scenes": sum(s.difficulty == cls for s in self.scenes),
                "rejected": sum(rej.values()),
                "rejected_by_reason": dict(rej.most_common()),
            }
        return out


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def _round(x: Any) -> Any:
    """Plain Python numbers rounded to 0.1 mm / 0.1 mrad, so the file is what was checked."""
    if isinstance(x, float | np.floating):
        return round(float(x), 4)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_round(v) for v in x]
    return x


def _object_outline(rng: np.random.Generator, r_t: float, non_convex: bool) -> np.ndarray:
    """An outline whose minimum enclosing circle has radius ``r_t`` about the origin."""
    if non_convex and rng.random() < 0.7:
        n = int(rng.integers(5, 8))
        inner = rng.uniform(0.45, 0.7)
        ang = np.arange(2 * n) * np.pi / n + rng.uniform(0, np.pi)
        rad = np.where(np.arange(2 * n) % 2 == 0, 1.0, inner) * rng.uniform(0.85, 1.0, 2 * n)
        pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    elif non_convex:
        a, b, t = rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.5)
        pts = np.array([[0, 0], [a, 0], [a, t], [t, t], [t, b], [0, b]], dtype=float)
    else:
        n = int(rng.integers(5, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.7, 1.0, n)
        pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
        from tubeherd.model.geometry import convex_hull

        pts = convex_hull(pts)
        if len(pts) < 3:
            pts = np.array([[1.0, 0.0], [-0.5, 0.8], [-0.5, -0.8]])
    c, r = minimum_enclosing_circle(pts)
    return (pts - c) * (r_t / r)


def _place_object(rng, W: float, H: float, r_t: float, cr: ClassRanges) -> np.ndarray | None:
    if rng.random() < cr.near_wall:
        gap = rng.uniform(0.04, 0.10)
        d = r_t + gap
        if rng.random() < 0.5:  # a corner
            x = d if rng.random() < 0.5 else W - d
            y = d if rng.random() < 0.5 else H - d
        else:
            wall = int(rng.integers(4))
            along = rng.uniform(0.25, 0.75)
            x, y = [(d, along * H), (W - d, along * H), (along * W, d), (along * W, H - d)][wall]
        return np.array([x, y])
    g0, g1 = cr.object_wall_gap
    for _ in range(50):
        x = rng.uniform(r_t + g0, W - r_t - g0)
        y = rng.uniform(r_t + g0, H - r_t - g0)
        gap = min(x, W - x, y, H - y) - r_t
        if g0 <= gap <= g1:
            return np.array([x, y])
    return None


def _receptacle(rng, W: float, H: float, cr: ClassRanges) -> tuple[np.ndarray, float]:
    s = _u(rng, cr.receptacle_size)
    h = s / 2 + 0.001  # against the walls, 1 mm in (the file's rounding stays inside)
    spot = int(rng.integers(8))
    if spot < 4:  # a corner
        x = h if spot in (0, 3) else W - h
        y = h if spot in (0, 1) else H - h
    else:  # along a wall
        wall = spot - 4
        t = rng.uniform(0.2, 0.8)
        x, y = [(h, t * H), (W - h, t * H), (t * W, h), (t * W, H - h)][wall]
    return np.array([x, y]), s


def _obstacle(rng, way: list[np.ndarray], across: bool, footprint: float) -> dict[str, Any]:
    """One obstacle across or beside the straight way (a polyline of two segments)."""
    k = int(rng.integers(len(way) - 1))
    a, b = way[k], way[k + 1]
    seg = b - a
    L = float(np.linalg.norm(seg)) or 1.0
    t, n = seg / L, np.array([-seg[1], seg[0]]) / L
    p = a + rng.uniform(0.3, 0.7) * seg
    kind = rng.choice(["box", "box", "cubes", "polyline"])
    if kind == "box":
        length, width = rng.uniform(0.06, 0.25), rng.uniform(0.04, 0.12)
        extent = width if across else length
    elif kind == "cubes":
        nx, ny = int(rng.integers(1, 5)), int(rng.integers(1, 3))
        extent = 0.03 * max(nx, ny)
    else:
        length = rng.uniform(0.2, 0.45)
        extent = 0.02
    if across:
        centre = p + n * rng.uniform(-0.05, 0.05)
        angle = math.atan2(n[1], n[0])  # the long side across the way
    else:
        side = 1.0 if rng.random() < 0.5 else -1.0
        half = (length if kind == "box" else (0.2 if kind == "polyline" else 0.06)) / 2
        centre = p + side * n * (footprint + half + extent / 2 + rng.uniform(0.05, 0.25))
        angle = math.atan2(t[1], t[0]) + rng.normal(0, 0.3)
    if kind == "box":
        return {"type": "box", "center": list(centre), "size": [length, width], "angle": angle}
    if kind == "cubes":
        return {
            "type": "cubes",
            "center": list(centre),
            "nx": nx,
            "ny": ny,
            "side": 0.03,
            "angle": angle,
        }
    # a snake: three points, bent
    u = np.array([math.cos(angle), math.sin(angle)])
    v = np.array([-u[1], u[0]])
    bend = rng.uniform(-0.08, 0.08)
    pts = [centre - u * length / 2, centre + v * bend, centre + u * length / 2]
    return {"type": "polyline", "points": [list(q) for q in pts], "thickness": 0.02}


def _narrow(rng, way: list[np.ndarray]) -> list[dict[str, Any]]:
    k = int(rng.integers(len(way) - 1))
    a, b = way[k], way[k + 1]
    seg = b - a
    L = float(np.linalg.norm(seg)) or 1.0
    n = np.array([-seg[1], seg[0]]) / L
    p = a + rng.uniform(0.35, 0.65) * seg + n * rng.uniform(-0.05, 0.05)
    gap = rng.uniform(0.28, 0.40)
    angle = math.atan2(n[1], n[0])
    out = []
    for side in (1.0, -1.0):
        length, width = rng.uniform(0.15, 0.3), rng.uniform(0.04, 0.08)
        centre = p + side * n * (gap / 2 + length / 2)
        out.append({"type": "box", "center": list(centre), "size": [length, width], "angle": angle})
    return out


def draw_scene(
    rng: np.random.Generator, name: str, cr: ClassRanges, suite: Suite
) -> dict[str, Any]:
    """One scenario mapping drawn from the ranges ``cr`` (not yet validated)."""
    W, H = _u(rng, cr.arena_width), _u(rng, cr.arena_height)
    T_z, s = _receptacle(rng, W, H, cr)
    r_t = _u(rng, cr.object_radius)
    outline = _object_outline(rng, r_t, rng.random() < cr.non_convex)
    for _ in range(50):  # the object, at least 0.3 m from the receptacle
        p_t = _place_object(rng, W, H, r_t, cr)
        if p_t is None:
            raise _Reject("object: no place in the gap range")
        if max(abs(p_t[0] - T_z[0]) - s / 2, abs(p_t[1] - T_z[1]) - s / 2) - r_t >= 0.3:
            break
    else:
        raise _Reject("object: too near the receptacle")
    D = _u(rng, cr.start_distance)
    d, psi = _u(rng, cr.robot_distance), rng.uniform(-np.pi, np.pi)
    e = 0.5 * d * np.array([math.cos(psi), math.sin(psi)])
    margin = 0.05 + d / 2 + 0.04  # the pair and its tube's bulge inside the walls
    for _ in range(100):  # the robots' midpoint inside the arena
        phi = rng.uniform(-np.pi, np.pi)
        M = p_t + D * np.array([math.cos(phi), math.sin(phi)])
        if margin <= M[0] <= W - margin and margin <= M[1] <= H - margin:
            break
    else:
        raise _Reject("robots: no start in the distance range inside the arena")
    robots = [[*(M + e), rng.uniform(-np.pi, np.pi)], [*(M - e), rng.uniform(-np.pi, np.pi)]]
    way = [M, p_t, T_z]
    obstacles = []
    if rng.random() < cr.narrow:
        obstacles += _narrow(rng, way)
    n_obs = int(rng.integers(cr.obstacles[0], cr.obstacles[1] + 1))
    while len(obstacles) < n_obs:
        obstacles.append(_obstacle(rng, way, rng.random() < cr.across, suite.footprint_radius))
    data = {
        "schema_version": 1,
        "name": name,
        "description": f"generated by suite {suite.name} (seed {suite.seed})",
        "arena": {"width": W, "height": H},
        "robots": {"initial": robots},
        "objects": [
            {
                "name": "object",
                "vertices": [list(v) for v in outline],
                "pose": [p_t[0], p_t[1], rng.uniform(-np.pi, np.pi)],
                "mass": _u(rng, cr.object_mass),
                "friction": _u(rng, cr.object_friction),
            }
        ],
        "obstacles": obstacles,
        "receptacle": {"center": list(T_z), "size": [s, s]},
        "simulation": {"time_limit": suite.time_limit},
    }
    return _round(data)


class _Reject(Exception):
    """A drawn scene that is not kept; the message is the reason counted."""


def _route_check(sc: Scenario, radius: float) -> None:
    """Raise _Reject unless the footprint can travel robots -> object -> receptacle."""
    arena = sc.arena.rect
    pieces = [p for ob in sc.obstacles for p in obstacle_pieces(ob)]
    cmap = ClearanceMap(arena, pieces, resolution=0.02)
    start = np.mean([p[:2] for p in sc.robots.initial], axis=0)
    p_t = np.asarray(sc.objects[0].pose[:2])
    if not cmap.connected(start, p_t, radius, within=0.25):
        raise _Reject("no route for the footprint from the robots to the object")
    if not cmap.connected(p_t, np.asarray(sc.receptacle.center), radius, within=0.25):
        raise _Reject("no route for the footprint from the object to the receptacle")


def _reason(e: ScenarioError) -> str:
    """A short category of a scenario check's first problem, for the counts: the part
    of the scene (robots, tube, objects, obstacles, receptacle) and the rule."""
    import re

    text = e.problems[0]
    part = re.sub(r"\[\d+\]|\.\w+|\s.*", "", text.split(" ")[0]).rstrip(":")
    for rule in ("overlap", "size limit", "leaves the arena", "inside the arena", "robot distance"):
        if rule in text:
            return f"geometry: {part} {rule}"
    return f"geometry: {part}"


def generate(suite: Suite) -> Generation:
    """Every generated scene of ``suite`` (explicit scenarios are not included)."""
    out = Generation()
    for cls, count in suite.classes.items():
        cr = suite.class_ranges(cls)
        rejected: Counter = Counter()
        for i in range(count):
            name = f"{suite.name}_{cls}_{i:03d}"
            for attempt in range(MAX_ATTEMPTS):
                rng = np.random.default_rng([suite.seed, _CLASS_INDEX[cls], i, attempt])
                try:
                    data = draw_scene(rng, name, cr, suite)
                    sc = parse_scenario(data, name)
                    _route_check(sc, suite.footprint_radius)
                except _Reject as e:
                    rejected[str(e)] += 1
                    continue
                except ScenarioError as e:
                    rejected[_reason(e)] += 1
                    continue
                out.scenes.append(GeneratedScene(name, cls, data, attempt + 1))
                break
            else:
                raise ScenarioError(
                    [f"no valid scene after {MAX_ATTEMPTS} attempts: the ranges are too tight"],
                    f"{suite.name}: {cls}[{i}]",
                )
        out.rejected[cls] = rejected
    return out


def write_scenes(gen: Generation, out: Path) -> list[Path]:
    """Write each scene as ``out/<name>.yaml`` and the rejection counts as
    ``out/generation.json``; the paths written."""
    import json

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for scene in gen.scenes:
        p = out / f"{scene.name}.yaml"
        header = f"# {scene.difficulty} scene, drawn in {scene.attempts} attempt(s)\n"
        p.write_text(header + yaml.safe_dump(scene.data, sort_keys=False, default_flow_style=None))
        paths.append(p)
    (out / "generation.json").write_text(json.dumps(gen.summary(), indent=2) + "\n")
    return paths
