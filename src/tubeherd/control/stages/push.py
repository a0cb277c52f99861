"""Pushing an object along a wall, out of a pocket (tubeherd's recovery; not in the paper).

An object nearer a wall than a robot is wide, with an obstacle on its open side, lies
in a pocket: no approach has room for the robots on either side of it, the draw
(:mod:`tubeherd.control.stages.draw`) has no room to come down beside it, and the
enveloping dead-locks again and again. One robot can push it along the wall instead.
It drives a route (on a clearance map, the object one of the obstacles) to a lane
along the wall behind the object, turns along the wall and drives on, the object riding
on its front, until the object is a robot's width and more clear of the obstacles and of
the other walls. The other robot follows on the pusher's trail, ``LAG`` behind, so that
its way is one a robot was routed along, and the pusher waits while it is further than
the tube allows. Then the enveloping starts again, from an object with room around it.

:func:`plan_push` finds the push (wall, way, pusher, route, length) of least length, or
none; :class:`Pusher` drives it with the unicycle law of the draw (:func:`drive_to`),
each step bounded in time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tubeherd.control.stages.draw import drive_to, segment
from tubeherd.core import Rect
from tubeherd.model.geometry import convex_hull, minimum_enclosing_circle
from tubeherd.planning.grid import ClearanceMap, clearance, distance_to_convex

__all__ = ["LAG", "PushPlan", "Pusher", "plan_push"]

ROOM = 0.01  # the robots' rims keep this from walls and obstacles (and from the object, routed), m
OBJECT_ROOM = 0.005  # the object's circle keeps this from them (or what it has, if less), m
FREE = 0.015  # pushed until its circle is 2 r_e + this clear of the obstacles and other walls, m
GAP = 0.02  # the pusher's rim starts this behind the object, m
RUN_UP = 0.06  # and turns along the wall this further back, m
LAG = 0.25  # the follower's distance behind the pusher along its trail, m
PUSH_LAG = 0.24  # and behind it along the wall while it pushes, m
CLOSE_LAG = 0.12  # on the trail with an obstacle between the robots, m
SPREAD = 0.23  # the follower makes for its lane only this far from the pusher or further, m
OFFSETS = (0.10, 0.06, 0.03, 0.0)  # the follower's lane then, off the pusher's, first clear, m
LENGTHS = np.arange(0.06, 0.405, 0.02)  # the pushes tried, shortest first, m
BEYOND = 0.04  # pushed on this beyond the first length that frees the object, m


@dataclass(frozen=True)
class PushPlan:
    """The push: robot ``pusher`` (0 or 1) drives ``route`` (k, 2) to ``start`` (its
    last point), in the lane along the wall ``RUN_UP`` + ``GAP`` behind the object,
    then along the unit way ``t`` to ``end``; the object's centre is to come to
    ``object_end``; ``away`` is the wall's normal into the arena. While it pushes, the
    other robot follows ``PUSH_LAG`` behind it along the wall, ``offset`` further from
    the wall than the pusher's lane (the tube
    between them then sags less toward the wall)."""

    pusher: int
    t: np.ndarray
    route: np.ndarray
    start: np.ndarray
    end: np.ndarray
    object_end: np.ndarray
    away: np.ndarray
    offset: float

    @property
    def length(self) -> float:
        """How far the pusher drives along the wall, m."""
        return float((self.end - self.start) @ self.t)


def _walls(arena: Rect) -> list[tuple[np.ndarray, float]]:
    """Each wall as (n, c): its inward unit normal n and offset c, points p inside
    having p . n - c >= 0."""
    return [
        (np.array([1.0, 0.0]), arena.xmin),
        (np.array([-1.0, 0.0]), -arena.xmax),
        (np.array([0.0, 1.0]), arena.ymin),
        (np.array([0.0, -1.0]), -arena.ymax),
    ]


def _without(arena: Rect, n: np.ndarray) -> Rect:
    """The arena with the wall of inward normal n moved far out."""
    far = 1e3
    xmin, ymin, xmax, ymax = arena.xmin, arena.ymin, arena.xmax, arena.ymax
    if n[0] > 0.5:
        xmin = -far
    elif n[0] < -0.5:
        xmax = far
    elif n[1] > 0.5:
        ymin = -far
    else:
        ymax = far
    return Rect(xmin, ymin, xmax, ymax)


def _lane_push(
    outline: np.ndarray,
    hull: np.ndarray,
    arena: Rect,
    pieces: Sequence[np.ndarray],
    r_e: float,
    n: np.ndarray,
    c: float,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The push along the wall (n, c) of :func:`_walls` in the way t: the pusher's
    ``start`` and ``end`` and the length, or None (see :func:`plan_push`)."""
    p_t, r_t = minimum_enclosing_circle(outline)
    foot = r_e + ROOM
    lane = (c + max(foot, float(p_t @ n) - c - 0.01)) * n
    back = float(((outline - p_t) @ t).min())  # the object's back, along t
    s0 = float(p_t @ t) + back - r_e - GAP  # the pusher's centre at contact
    start = (s0 - RUN_UP) * t + lane
    if clearance(start[None], arena, (*pieces, hull))[0] < foot:
        return None
    keep = min(r_t + OBJECT_ROOM, float(clearance(p_t[None], arena, pieces)[0])) - 1e-9
    others = _without(arena, n)

    def clear(L: float) -> bool:
        """The object's and the pusher's ways of a push of L keep their room."""
        way_o = segment(p_t, p_t + L * t)
        way_e = segment(start, (s0 + GAP + L) * t + lane)
        return bool(
            clearance(way_o, arena, pieces).min() >= keep
            and clearance(way_e, arena, pieces).min() >= foot
        )

    for L in LENGTHS:
        if not clear(L):
            return None  # the object or the pusher would come up against something
        if clearance((p_t + L * t)[None], others, pieces)[0] >= r_t + 2 * r_e + FREE:
            L = L + BEYOND if clear(L + BEYOND) else L
            return start, (s0 + GAP + L) * t + lane, float(L)
    return None


def plan_push(
    outline: np.ndarray,
    chi: np.ndarray,
    arena: Rect,
    obstacles: Sequence[np.ndarray],
    r_e: float,
    resolution: float = 0.02,
) -> PushPlan | None:
    """The push of the object ``outline`` (n, 2) by one of the robots at ``chi`` (2, 2),
    or None when there is none.

    Per wall nearer the outline than ``2 (r_e + ROOM)`` (no robot passes between them)
    and per way t along it: the lane is the line ``max(r_e + ROOM, y_o - 1 cm)`` from the
    wall (y_o: the object's centre's distance from it; below the centre, the push draws
    the object along and off the wall, never into it); ``start`` is in the lane, the
    pusher's rim ``GAP`` + ``RUN_UP`` behind the object's back. The length pushed is the
    first of ``LENGTHS`` after which the object's enclosing circle is ``2 r_e + FREE``
    clear of the obstacles and of the other walls, plus ``BEYOND`` where that has room;
    the pusher's way keeps its rim ``ROOM`` clear of the walls and obstacles, and the
    object's circle keeps ``OBJECT_ROOM`` (or what it has now, if less) from them. The
    pusher's route to ``start`` keeps its rim ``ROOM`` clear of the object's outline
    too, and the follower's lane (``OFFSETS``) its rim ``ROOM`` clear of the walls and
    obstacles. Of all, the push of least route length plus length."""
    outline = np.asarray(outline, dtype=float)
    pieces = [np.asarray(p, dtype=float) for p in obstacles]
    hull = convex_hull(outline)
    cmap = ClearanceMap(arena, (*pieces, hull), resolution)
    trees = [cmap.tree(np.asarray(c, dtype=float), r_e + ROOM, within=0.1) for c in chi]
    best: tuple[float, PushPlan] | None = None
    for n, c in _walls(arena):
        if float((outline @ n).min()) - c >= 2 * (r_e + ROOM):
            continue  # a robot passes between the object and this wall
        t0 = np.array([-n[1], n[0]])
        for t in (t0, -t0):
            push = _lane_push(outline, hull, arena, pieces, r_e, n, c, t)
            if push is None:
                continue
            start, end, length = push
            p_t = minimum_enclosing_circle(outline)[0]
            offset = next(
                (
                    h
                    for h in OFFSETS
                    if clearance(segment(start, end) - PUSH_LAG * t + h * n, arena, pieces).min()
                    >= r_e + ROOM
                ),
                None,
            )
            if offset is None:
                continue
            for i, tree in enumerate(trees):
                route = None if tree is None else tree[1](start, 0.02)
                if route is None:
                    continue
                object_end = p_t + length * t
                plan = PushPlan(i, t, route.points, start, end, object_end, n, offset)
                if best is None or route.length + length < best[0]:
                    best = (route.length + length, plan)
    return None if best is None else best[1]


class Pusher:
    """Runs a :class:`PushPlan`: ``route`` (the pusher drives its waypoints, the other
    robot on its trail), ``align`` (the pusher turns along t, either way: a round robot pushes
    with its back as well) and ``push`` (it drives
    along t at ``speed``, steering back to the lane). The route ends when the pusher
    neither moves nor turns for 2.5 s short of ``start``, or after ``ROUTE_LIMIT`` s, and the align
    after ``ALIGN_LIMIT`` s: ``failed`` names the step; the push ends at ``end``, held
    2.5 s, or after length / speed + 10 s."""

    ROUTE_LIMIT = 40.0
    ALIGN_LIMIT = 10.0

    def __init__(
        self,
        plan: PushPlan,
        t: float,
        speed: float,
        v_max: float,
        w_max: float,
        tube_length: float,
        obstacles: Sequence[np.ndarray] = (),
        radius: float = 0.04,
    ):
        self.plan, self.speed, self.v_max, self.w_max = plan, speed, v_max, w_max
        self.reach = tube_length - 0.02  # the pusher waits beyond this from the follower
        self.obstacles = [np.asarray(o, dtype=float) for o in obstacles]
        self.radius = radius  # the robots' r_e
        self.step = "route"
        self.failed = ""
        self._since = t
        self._waypoint = 1
        self._trail: list[np.ndarray] = []
        self._poses: list[tuple[float, np.ndarray]] = []

    @property
    def done(self) -> bool:
        return self.step == "done"

    def _next(self, t: float, step: str) -> None:
        self.step, self._since, self._poses = step, t, []

    def _held(self, t: float, pose: np.ndarray, window: float = 2.5) -> bool:
        """The pusher (at ``pose``) neither moved 3 mm nor turned 0.05 rad in the last
        ``window`` s."""
        self._poses.append((t, np.array(pose, dtype=float)))
        while len(self._poses) > 1 and self._poses[1][0] <= t - window:
            self._poses.pop(0)
        t0, p0 = self._poses[0]
        moved = float(np.linalg.norm(pose[:2] - p0[:2]))
        turned = abs((pose[2] - p0[2] + np.pi) % (2 * np.pi) - np.pi)
        return t - t0 >= window - 1e-9 and moved < 0.003 and turned < 0.05

    def _follow(self, pose: np.ndarray, pusher: np.ndarray) -> tuple[float, float]:
        """The follower's input. Once the pusher is along the wall: to ``PUSH_LAG``
        behind it along the wall, ``offset`` further from the wall than its lane (the
        tube between them sags less toward the wall), when the straight way there keeps
        its rim 5 mm clear of the obstacles; it stands while it is closer than
        ``SPREAD`` to the pusher with no obstacle between them (the tube slack between them: driving over it, the
        follower swept it onto the wall). Else, while it is further than ``LAG``
        from the pusher, to the pusher's trail point ``LAG`` behind it (the trail's
        first point while the trail is shorter), or ``CLOSE_LAG`` while an obstacle is
        within 1 cm of the line between them: a way a robot was routed along."""
        p = self.plan
        blocked = not self._clear(pose[:2], pusher, 0.01 - self.radius)
        if self.step in ("align", "push"):
            target = p.start + ((pusher - p.start) @ p.t - PUSH_LAG) * p.t + p.offset * p.away
            if self._clear(pose[:2], target, 0.005):
                if np.linalg.norm(pose[:2] - pusher) < SPREAD and not blocked:
                    return 0.0, 0.0  # until the pusher has drawn the tube taut
                return drive_to(pose, target, self.v_max, self.w_max, tolerance=0.01)[:2]
        if np.linalg.norm(pose[:2] - pusher) <= LAG and not blocked:
            return 0.0, 0.0
        trail = np.array(self._trail)
        seg = np.linalg.norm(np.diff(trail, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        goal = max(s[-1] - (CLOSE_LAG if blocked else LAG), 0.0)
        if len(s) == 1:
            target = trail[0]
        else:
            k = min(max(int(np.searchsorted(s, goal)), 1), len(s) - 1)
            f = (goal - s[k - 1]) / max(seg[k - 1], 1e-12)
            target = trail[k - 1] + f * (trail[k] - trail[k - 1])
        return drive_to(pose, target, self.v_max, self.w_max, tolerance=0.01)[:2]

    def _clear(self, a: np.ndarray, b: np.ndarray, room: float) -> bool:
        """Whether a robot's rim on the straight way a-b keeps ``room`` from the
        obstacles."""
        if not self.obstacles:
            return True
        way = segment(a, b)
        return (
            min(float(distance_to_convex(way, o).min()) for o in self.obstacles)
            >= self.radius + room
        )

    def _apart(self, a: np.ndarray, b: np.ndarray) -> bool:
        """The robots at a and b are too far apart for the tube, or an obstacle is
        within 1 cm of the straight line between them (the tube would wrap round it)."""
        return bool(np.linalg.norm(a - b) > self.reach or not self._clear(a, b, 0.01 - self.radius))

    def command(self, t: float, robots: np.ndarray, p_t: np.ndarray | None = None) -> np.ndarray:
        """The inputs [v1, w1, v2, w2] at time t for robots at poses (2, 3), the object's
        centre ``p_t`` observed (None: not seen)."""
        p, elapsed = self.plan, t - self._since
        i, j = p.pusher, 1 - p.pusher
        xy = robots[i, :2]
        if not self._trail or np.linalg.norm(xy - self._trail[-1]) > 0.005:
            self._trail.append(xy.copy())
        out = np.zeros(4)
        if self.step == "route":
            target = p.route[self._waypoint]
            last = self._waypoint == len(p.route) - 1
            v, w, there = drive_to(
                robots[i], target, 0.5 * self.v_max, self.w_max, tolerance=0.004 if last else 0.02
            )
            if there and not last:
                self._waypoint += 1
            elif there:
                self._next(t, "align")
            elif self._held(t, robots[i]) or elapsed > self.ROUTE_LIMIT:
                self.failed = "route"
                self._next(t, "done")
            out[2 * i : 2 * i + 2] = v, w
        elif self.step == "align":
            _, w, there = drive_to(robots[i], xy, 0.0, self.w_max, p.t)  # either way
            if there:
                self._next(t, "push")
            elif elapsed > self.ALIGN_LIMIT:
                self.failed = "align"
                self._next(t, "done")
            out[2 * i + 1] = w
        elif self.step == "push":
            gone = float((xy - p.start) @ p.t)
            there = p_t is not None and float((p_t - p.object_end) @ p.t) >= 0.0
            if (
                gone >= p.length
                or there
                or elapsed > p.length / self.speed + 10.0
                or self._held(t, robots[i])
            ):
                self._next(t, "done")
            elif p_t is not None and float((p_t - xy) @ p.t) > 0.0:
                # behind the object's centre: push it on, at it, wherever it slid
                aim = p_t + 0.1 * p.t
            else:
                n = np.array([-p.t[1], p.t[0]])
                aim = xy + 0.1 * p.t - ((xy - p.start) @ n) * n  # back to the lane
            if self.step == "push":
                v, w, _ = drive_to(robots[i], aim, self.speed, self.w_max)
                out[2 * i : 2 * i + 2] = v, w  # forward or back: the robot is round
        if self.step == "done":
            return np.zeros(4)
        if self._apart(robots[i, :2], robots[j, :2]):
            # the pusher waits for the follower (and is not held meanwhile): the tube
            # does not wrap round an obstacle
            out[2 * i] = 0.0
            self._poses = []
        out[2 * j : 2 * j + 2] = self._follow(robots[j], robots[i, :2])
        return out
