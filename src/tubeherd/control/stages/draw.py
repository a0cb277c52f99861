"""Drawing an object off a wall (tubeherd's recovery; not in the paper).

An object closer to a wall (or an obstacle) than the robots are wide cannot be
enveloped from the wall's side, and the tube cannot get between them: its loop would
have to pass a gap no robot passes. Two robots can draw it off instead: they come down
on either side of it to below its equator, close to the least robot distance d_min of
(7e), so that the gap between their rims is narrower than the object, and drive away
from the wall; the object rides on their fronts. Afterwards the enveloping starts again
from an object with room around it.

:func:`plan_draw` finds the way d to draw and the robots' targets, or none where the
robots do not fit; :class:`Drawer` runs the manoeuvre with a unicycle law per robot
(:func:`drive_to`), each step bounded in time. The MPC does not run meanwhile: the
manoeuvre is a few centimetres long and its targets are checked against the walls and
the obstacles before it starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tubeherd.core import Observation, Rect
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.model.kinematics import arc_tube_markers
from tubeherd.planning.grid import clearance, distance_to_convex

if TYPE_CHECKING:
    from tubeherd.scenario.schema import Scenario

__all__ = [
    "TILT",
    "DrawPlan",
    "Drawer",
    "draw_direction",
    "drive_to",
    "plan_draw",
    "scenario_draw",
    "segment",
]

_ROOM = 0.01  # the robots' rims keep this from walls and obstacles, m
_STEP = 0.005  # sampling of the paths checked, m
_UNDER = 0.012  # the robots' centres best this far beyond the object's point nearest the wall, m
TILT = 0.15  # the robots' lines of travel in the draw turn this toward each other, rad


def draw_direction(
    p_t: np.ndarray, r_t: float, arena: Rect, obstacles: Sequence[np.ndarray], reach: float
) -> np.ndarray | None:
    """The way to draw the object: away from the walls and obstacles within ``reach`` of
    its circle (p_t, r_t), each weighted by how close it is (the gradient of its
    distance, summed), as a unit vector; None when none is that close."""
    x, y = p_t
    near = [
        (x - arena.xmin, np.array([1.0, 0.0])),
        (arena.xmax - x, np.array([-1.0, 0.0])),
        (y - arena.ymin, np.array([0.0, 1.0])),
        (arena.ymax - y, np.array([0.0, -1.0])),
    ]
    h = 1e-4  # the obstacle pieces' gradients by central differences
    stencil = p_t + h * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    for piece in obstacles:
        e = distance_to_convex(np.vstack([p_t, stencil]), np.asarray(piece, dtype=float))
        near.append((float(e[0]), np.array([e[1] - e[2], e[3] - e[4]]) / (2 * h)))
    d = np.zeros(2)
    for dist, grad in near:
        if dist - r_t < reach:
            d += (reach - max(dist - r_t, 0.0)) * grad
    norm = float(np.linalg.norm(d))
    return None if norm < 1e-9 else d / norm


@dataclass(frozen=True)
class DrawPlan:
    """The manoeuvre: the way ``d`` (unit) the object is drawn, and per robot (rows in
    the robots' order) its target ``low`` beside the object at the wall's side, its
    target ``grip`` closed on the object, and ``end`` where the draw stops."""

    d: np.ndarray
    low: np.ndarray
    grip: np.ndarray
    end: np.ndarray

    @property
    def spacing(self) -> float:
        """The robots' distance at ``grip`` (d_min of (7e)), m."""
        return float(np.linalg.norm(self.grip[0] - self.grip[1]))

    @property
    def length(self) -> float:
        """How far the robots drive away from the wall, m."""
        return float((self.end[0] - self.grip[0]) @ self.d)


def _clear(points: np.ndarray, arena: Rect, obstacles: Sequence[np.ndarray], room: float) -> bool:
    return bool(np.all(clearance(points, arena, obstacles) >= room))


def segment(a: np.ndarray, b: np.ndarray, step: float = _STEP) -> np.ndarray:
    """Points along the straight way a-b, at most ``step`` apart, both ends included."""
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def plan_draw(
    outline: np.ndarray,
    chi: np.ndarray,
    arena: Rect,
    obstacles: Sequence[np.ndarray],
    r_e: float,
    d_min: float,
    reach: float,
    length: float,
    tube_length: float,
) -> DrawPlan | None:
    """The draw of the object ``outline`` (n, 2) by robots now at ``chi`` (2, 2), or
    None when no wall or obstacle is within ``reach`` of it or the robots do not fit.

    With the way d from :func:`draw_direction` and n normal to it, robot i passes the
    object on its side of n (the side it is on now) at r_e + 1 cm from the object's
    outline, down to ``low``: its centre 1.2 cm beyond the object's point nearest the
    wall, so that the object rests on the robots' fronts, or as far as the wall leaves
    room for, but not short of that point: level with the object's flanks, the robots
    would slide past them. It
    closes to ``grip``, d_min from the other robot, and drives ``length`` along d (less
    where the robots or the object would come within 1 cm of something else, or the
    tube's bight, within 1.5 cm: a band up to half the tube's slack ahead of the
    robots and as far to either side, and the arc of the tube's length over the robots
    at ``grip``, both swept along d; but not under half of it). The band alone fell
    2 cm short of the arc's 0.108 m at d_min = 0.12 m, and a tube met an obstacle in a
    standard run; the arc alone is narrower than the band, and let a draw start whose
    tube swung into an obstacle."""
    p_t, r_t = minimum_enclosing_circle(outline)
    d = draw_direction(p_t, r_t, arena, obstacles, reach)
    if d is None:
        return None
    n = np.array([-d[1], d[0]])
    across = (outline - p_t) @ n
    depth = float(-((outline - p_t) @ d).min())  # how far the object reaches to the wall
    side = np.sign((chi - p_t) @ n)
    if side[0] == side[1]:  # both on one side: the one further along n goes to +n
        side = np.array([1.0, -1.0]) if (chi[0] - chi[1]) @ n >= 0 else np.array([-1.0, 1.0])
    lateral = np.where(side > 0, across.max(), -across.min()) + r_e + 0.01
    room = r_e + _ROOM
    for h in np.arange(depth + _UNDER, depth - 0.003, -0.002):
        low = p_t - h * d + (side * lateral)[:, None] * n
        grip = p_t - h * d + (side * 0.5 * d_min)[:, None] * n
        beside = p_t + (side * lateral)[:, None] * n
        paths = [segment(beside[i], low[i]) for i in range(2)] + [
            segment(low[i], grip[i]) for i in range(2)
        ]
        if all(_clear(q, arena, obstacles, room) for q in paths):
            break
    else:
        return None
    # the tube's bight sweeps ahead of the robots: up to half its slack ahead and as far
    # to either side, and the arc of its length over the robots at grip (which rises
    # further, 0.108 m at d_min = 0.12 m)
    slack = max(tube_length - d_min, 0.0)
    half = 0.5 * d_min + 0.25 * slack
    bight = arc_tube_markers(grip[0], grip[1], tube_length, 24)
    if (bight.mean(axis=0) - grip.mean(axis=0)) @ d < 0:
        bight = arc_tube_markers(grip[0], grip[1], tube_length, 24, side=-1)
    for L in np.arange(length, 0.5 * length - 1e-9, -0.02):
        end = grip + L * d
        robots = [segment(grip[i], end[i]) for i in range(2)]
        carried = segment(p_t, p_t + L * d)
        k = np.arange(0.0, L + 0.5 * slack + 1e-9, 0.01)[:, None, None]
        a = np.linspace(-half, half, 7)[None, :, None]
        band = grip.mean(axis=0) + (k * d + a * n).reshape(-1, 2)
        k = np.arange(0.0, L + 1e-9, 0.01)[:, None, None]
        tube = np.vstack([band, (bight[None, :, :] + k * d).reshape(-1, 2)])
        if (
            all(_clear(q, arena, obstacles, room) for q in robots)
            and _clear(carried, arena, obstacles, r_t + _ROOM)
            and _clear(tube, arena, obstacles, 1.5 * _ROOM)
        ):
            return DrawPlan(d, low, grip, end)
    return None


def scenario_draw(scenario: Scenario, obs: Observation) -> DrawPlan | None:
    """:func:`plan_draw` for the object and robots of ``obs``, with the scenario's
    robots, tube, least robot distance and ``controller.guidance.draw_*``."""
    g = scenario.controller.guidance
    return plan_draw(
        obs.object_outline,
        obs.chi,
        scenario.arena.rect,
        obs.obstacles,
        scenario.robots.radius,
        scenario.controller.robot_distance[0],
        g.draw_reach,
        g.draw_distance,
        scenario.tube.length,
    )


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def drive_to(
    pose: np.ndarray,
    target: np.ndarray,
    v_max: float,
    w_max: float,
    axis: np.ndarray | None = None,
    tolerance: float = 0.004,
) -> tuple[float, float, bool]:
    """A unicycle law (1) to a point: turn on the spot toward ``target`` (facing it or
    backing to it, whichever is the smaller turn), then drive with the heading held;
    at the target, turn to lie along ``axis`` (either way) if one is given. Returns v,
    w and whether the robot is there (and aligned)."""
    x, y, th = pose
    e = np.asarray(target, dtype=float) - (x, y)
    rho = float(np.linalg.norm(e))
    if rho < tolerance:
        if axis is None:
            return 0.0, 0.0, True
        err = _wrap(np.arctan2(axis[1], axis[0]) - th)
        err = _wrap(err - np.pi) if abs(err) > np.pi / 2 else err
        return 0.0, float(np.clip(2.0 * err, -w_max, w_max)), abs(err) < 0.05
    err = _wrap(np.arctan2(e[1], e[0]) - th)
    sign = 1.0
    if abs(err) > np.pi / 2:
        err, sign = _wrap(err - np.pi), -1.0
    w = float(np.clip(2.0 * err, -w_max, w_max))
    v = 0.0 if abs(err) > 0.2 else sign * min(v_max, 1.5 * rho) * float(np.cos(err))
    return v, w, False


class Drawer:
    """Runs a :class:`DrawPlan` in four steps: ``descend`` to ``low``, ``grip`` (close
    to ``grip``), ``turn`` (both robots along d) and ``draw`` (both driven ``length``
    along d together). ``grip`` ends at its targets or when the robots stop moving (they
    are on the object); every step ends at its time limit, and a ``descend`` or ``turn``
    cut short ends the manoeuvre: ``failed`` names that step ("" when none failed)."""

    LIMITS = {"descend": 25.0, "grip": 15.0, "turn": 12.0}  # s; draw: length / speed + 10

    def __init__(self, plan: DrawPlan, t: float, speed: float, w_max: float, tilt: float = TILT):
        self.plan, self.speed, self.w_max, self.tilt = plan, speed, w_max, tilt
        self.step = "descend"
        self.failed = ""
        self._since = t
        self._poses: list[tuple[float, np.ndarray]] = []
        self._start = np.zeros(2)

    @property
    def done(self) -> bool:
        return self.step == "done"

    def _next(self, t: float, step: str) -> None:
        self.step, self._since, self._poses = step, t, []

    def _fail(self, t: float) -> None:
        self.failed = self.step
        self._next(t, "done")

    def _still(self, t: float, robots: np.ndarray, window: float = 1.5) -> bool:
        """Neither robot moved 3 mm nor turned 0.05 rad in the last ``window`` s."""
        self._poses.append((t, robots.copy()))
        while len(self._poses) > 1 and self._poses[1][0] <= t - window:
            self._poses.pop(0)
        t0, r0 = self._poses[0]
        moved = np.linalg.norm(robots[:, :2] - r0[:, :2], axis=1).max()
        turned = np.abs((robots[:, 2] - r0[:, 2] + np.pi) % (2 * np.pi) - np.pi).max()
        return t - t0 >= window - 1e-9 and moved < 0.003 and turned < 0.05

    def _axes(self, robots: np.ndarray) -> np.ndarray:
        """Each robot's line of travel in the draw: d turned ``tilt`` toward the other
        robot, so that the two keep pressing on the object, while they are more than
        2 mm further apart than at ``grip`` (d_min). With no object between them they
        come up to 6 mm under d_min while they turn back (a robot turns at 2 x its
        heading error: 0.15 rad x 0.5 s x 0.04 m/s each). Holding d_min exactly, by a
        tilt that fades over the last centimetre and turns outward below it, delivered
        2 fewer of the 15 standard runs that draw, with 2 more contacts."""
        p, chi = self.plan, robots[:, :2]
        n = np.array([-p.d[1], p.d[0]])
        tilt = self.tilt if np.linalg.norm(chi[0] - chi[1]) > p.spacing + 0.002 else 0.0
        inward = np.sign([(chi[1] - chi[0]) @ n, (chi[0] - chi[1]) @ n])
        return np.cos(tilt) * p.d + np.sin(tilt) * inward[:, None] * n

    def command(self, t: float, robots: np.ndarray) -> np.ndarray:
        """The inputs [v1, w1, v2, w2] at time t for robots at poses (2, 3)."""
        p, elapsed = self.plan, t - self._since
        out: list[tuple[float, float]] = [(0.0, 0.0), (0.0, 0.0)]
        if self.step == "draw":
            progress = float((robots[:, :2].mean(axis=0) - self._start) @ p.d)
            if progress >= p.length or elapsed > p.length / self.speed + 10.0:
                self._next(t, "done")
            elif self._still(t, robots, 2.5):
                self._next(t, "done")  # held: as far as it goes
            else:
                axes = self._axes(robots)
                for i in range(2):
                    _, w, _ = drive_to(robots[i], robots[i, :2], 0.0, self.w_max, axes[i])
                    ahead = np.cos(robots[i, 2]) * p.d[0] + np.sin(robots[i, 2]) * p.d[1]
                    out[i] = (self.speed * float(np.sign(ahead)), w)
        elif self.step == "turn":
            axes = self._axes(robots)
            res = [drive_to(robots[i], robots[i, :2], 0.0, self.w_max, axes[i]) for i in range(2)]
            out = [r[:2] for r in res]
            if all(r[2] for r in res):
                self._next(t, "draw")
                self._start = robots[:, :2].mean(axis=0)
            elif elapsed > self.LIMITS["turn"]:
                self._fail(t)
        else:
            target, v = (
                (p.low, self.speed) if self.step == "descend" else (p.grip, 0.5 * self.speed)
            )
            res = [drive_to(robots[i], target[i], v, self.w_max) for i in range(2)]
            out = [r[:2] for r in res]
            there = all(r[2] for r in res)
            if self.step == "descend" and there:
                self._next(t, "grip")
            elif self.step == "descend" and (
                self._still(t, robots) or elapsed > self.LIMITS["descend"]
            ):
                self._fail(t)
            elif self.step == "grip" and (
                there or self._still(t, robots) or elapsed > self.LIMITS["grip"]
            ):
                self._next(t, "turn")
        if self.step == "done":
            return np.zeros(4)
        return np.array([*out[0], *out[1]], dtype=float)
