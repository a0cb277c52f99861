"""Route guidance for the MPC stages: a global route over the observed scene for the
system's footprint, a carrot on it for the MPC's distance term, replanning, and a
progress monitor that detects dead-locks.

The controllers see only observations: the clearance map is built from the observed
arena and obstacle pieces (and, while approaching an object, the object itself).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tubeherd.core import Rect
from tubeherd.planning.grid import ClearanceMap, Route

__all__ = ["Guide", "Progress", "disc_polygon"]


def disc_polygon(centre: np.ndarray, radius: float, n: int = 12) -> np.ndarray:
    """A regular n-gon circumscribing the disc (a convex obstacle piece)."""
    a = np.arange(n) * 2 * np.pi / n
    r = radius / np.cos(np.pi / n)
    return np.asarray(centre) + r * np.column_stack([np.cos(a), np.sin(a)])


class Guide:
    """A route for a disc footprint from a start to a goal, and a carrot on it.

    Parameters
    ----------
    footprint : float
        The footprint's radius, m; when no route exists for it, smaller ones (down to
        ``min_footprint``) are tried.
    resolution : float
        Cell size of the clearance map, m.
    lookahead : float
        How far along the route the carrot is, m.
    prefer : float
        Length traded for clearance in the route cost, m.
    """

    def __init__(
        self,
        footprint: float,
        resolution: float = 0.02,
        lookahead: float = 0.35,
        prefer: float = 0.05,
        min_footprint: float = 0.07,
    ) -> None:
        self.footprint, self.resolution = footprint, resolution
        self.lookahead, self.prefer, self.min_footprint = lookahead, prefer, min_footprint
        self.route: Route | None = None
        self.goal: np.ndarray | None = None
        self.radius_used: float | None = None
        self._maps: dict[tuple, ClearanceMap] = {}

    def clearance_map(self, arena: Rect, obstacles: Sequence[np.ndarray]) -> ClearanceMap:
        """The clearance map of a scene (cached: a scene's obstacles do not move)."""
        key = (arena, tuple(np.asarray(o, dtype=float).tobytes() for o in obstacles))
        if key not in self._maps:
            if len(self._maps) > 8:
                self._maps.clear()
            self._maps[key] = ClearanceMap(arena, obstacles, self.resolution)
        return self._maps[key]

    def plan(
        self,
        arena: Rect,
        obstacles: Sequence[np.ndarray],
        start: np.ndarray,
        goal: np.ndarray,
        within: float = 0.3,
    ) -> Route | None:
        """Plan (and keep) a route from ``start`` to ``goal``; None when there is none even
        for the smallest footprint."""
        cmap = self.clearance_map(arena, obstacles)
        radius = self.footprint
        while radius >= self.min_footprint - 1e-9:
            route = cmap.route(start, goal, radius, within=within, prefer=self.prefer)
            if route is not None:
                self.route, self.goal, self.radius_used = route, np.asarray(goal, float), radius
                return route
            radius -= 0.02
        self.route, self.goal, self.radius_used = None, np.asarray(goal, float), None
        return None

    def _project(self, p: np.ndarray) -> tuple[float, float]:
        """Arc length of the route point nearest ``p``, and the distance to it."""
        pts = self.route.points
        seg = np.diff(pts, axis=0)
        L = np.linalg.norm(seg, axis=1)
        s0 = np.r_[0.0, np.cumsum(L)]
        t = np.clip(np.einsum("ij,ij->i", p - pts[:-1], seg) / np.maximum(L**2, 1e-18), 0, 1)
        feet = pts[:-1] + t[:, None] * seg
        d = np.linalg.norm(feet - p, axis=1)
        i = int(np.argmin(d))
        return float(s0[i] + t[i] * L[i]), float(d[i])

    def point_at(self, s: float) -> np.ndarray:
        pts = self.route.points
        seg = np.diff(pts, axis=0)
        L = np.linalg.norm(seg, axis=1)
        s0 = np.r_[0.0, np.cumsum(L)]
        if s >= s0[-1]:
            return pts[-1].copy()
        i = int(np.searchsorted(s0, s, side="right") - 1)
        return pts[i] + (s - s0[i]) / max(L[i], 1e-18) * seg[i]

    def carrot(
        self, p: np.ndarray, cmap: ClearanceMap | None = None, radius: float | None = None
    ) -> np.ndarray:
        """The route point ``lookahead`` beyond the one nearest ``p`` (the goal at the end).

        With a clearance map and a footprint ``radius``: the farthest route point up to
        ``lookahead`` ahead to which the straight way from ``p`` keeps that clearance (or
        ``p``'s own less one cell, when ``p`` has less; the plain carrot when that leaves
        no clearance to keep), one cell ahead at least. The
        distance term then leads the system round a corner of the route instead of across
        it (where the fixed hyperplane of (16) holds it against the obstacle).
        """
        if self.route is None:
            return self.goal.copy()
        p = np.asarray(p, float)
        s, _ = self._project(p)
        if cmap is None or radius is None:
            return self.point_at(s + self.lookahead)
        r = min(radius, cmap.clearance_at(p) - cmap.resolution)
        step = cmap.resolution
        for ahead in np.arange(self.lookahead, step - 1e-9, -step):
            c = self.point_at(s + ahead)
            if cmap.segment_clear(p, c, r):
                return c
        return self.point_at(s + step)

    def remaining(self, p: np.ndarray) -> float:
        """Route length left from the point nearest ``p``, m (straight distance without a route)."""
        if self.route is None:
            return float(np.linalg.norm(np.asarray(p) - self.goal))
        s, d = self._project(np.asarray(p, float))
        return self.route.length - s + d

    def passage(self, cmap: ClearanceMap, p: np.ndarray, ahead: float) -> float:
        """The least clearance of the route from the point nearest ``p`` to ``ahead``
        beyond it (the narrowest passage the system is about to take), m; the clearance
        at ``p`` without a route."""
        p = np.asarray(p, float)
        if self.route is None:
            return float(cmap.clearance_at(p))
        s0, _ = self._project(p)
        stations = np.arange(s0, min(s0 + ahead, self.route.length) + 1e-9, self.resolution)
        return float(min(cmap.clearance_at(self.point_at(s)) for s in stations))

    def deviation(self, p: np.ndarray) -> float:
        """Distance from ``p`` to the route, m."""
        return 0.0 if self.route is None else self._project(np.asarray(p, float))[1]


@dataclass
class Progress:
    """A dead-lock monitor: stalled when the distance to go has not dropped by
    ``progress`` within the last ``window`` seconds."""

    window: float
    progress: float
    history: list[tuple[float, float]] = field(default_factory=list)

    def reset(self) -> None:
        self.history.clear()

    def update(self, t: float, remaining: float) -> bool:
        h = self.history
        h.append((t, remaining))
        while len(h) >= 2 and h[1][0] <= t - self.window + 1e-9:
            h.pop(0)  # keep the newest sample at least a window old
        if t - h[0][0] < self.window - 1e-9:
            return False
        best_before = self.history[0][1]
        return best_before - min(r for _, r in self.history) < self.progress
