"""A clearance map of the arena and routes for a disc-shaped footprint on it.

The arena is sampled on a grid of cell centres; each cell holds its exact distance to
the nearest obstacle piece or wall (the clearance). A footprint of radius R fits where
the clearance is at least R; two points are connected for it when they lie in one
8-connected component of those cells; a route is the shortest path through them
(Dijkstra on the grid graph, :func:`scipy.sparse.csgraph.dijkstra`), with a cost that
prefers clearance, shortened by line-of-sight.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from tubeherd.core import Rect

__all__ = ["ClearanceMap", "Route", "clearance", "distance_to_convex"]

_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def distance_to_convex(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 2) to a convex polygon (k, 2) (0 inside)."""
    a = np.asarray(poly, dtype=float)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None]
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("nij,ij->ni", ap, ab) / L2, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(points[:, None, :] - foot, axis=-1).min(axis=1)
    cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
    area = np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])
    inside = np.all(cross >= 0, axis=1) if area > 0 else np.all(cross <= 0, axis=1)
    return np.where(inside, 0.0, d)


def clearance(points: np.ndarray, arena: Rect, obstacles: Sequence[np.ndarray]) -> np.ndarray:
    """The exact distance of each point (n, 2) to the nearest wall of ``arena`` or
    obstacle piece (0 inside a piece)."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    clear = np.minimum.reduce(
        [
            pts[:, 0] - arena.xmin,
            arena.xmax - pts[:, 0],
            pts[:, 1] - arena.ymin,
            arena.ymax - pts[:, 1],
        ]
    )
    for piece in obstacles:
        clear = np.minimum(clear, distance_to_convex(pts, np.asarray(piece, dtype=float)))
    return clear


@dataclass(frozen=True)
class Route:
    """A route found on a :class:`ClearanceMap`: its waypoints (from start to goal), its
    length (m) and the smallest clearance along the grid path (m)."""

    points: np.ndarray
    length: float
    min_clearance: float


class ClearanceMap:
    """The exact clearance of every grid cell of an arena with obstacles.

    Parameters
    ----------
    arena : Rect
        The walled rectangle.
    obstacles : sequence of (k, 2) arrays
        Convex obstacle pieces.
    resolution : float
        Cell size, m.
    """

    def __init__(self, arena: Rect, obstacles: Sequence[np.ndarray], resolution: float = 0.02):
        if not resolution > 0:
            raise ValueError(f"resolution must be positive, got {resolution}")
        self.arena, self.resolution = arena, float(resolution)
        self.nx = max(2, int(np.ceil((arena.xmax - arena.xmin) / resolution)))
        self.ny = max(2, int(np.ceil((arena.ymax - arena.ymin) / resolution)))
        xs = arena.xmin + (np.arange(self.nx) + 0.5) * (arena.xmax - arena.xmin) / self.nx
        ys = arena.ymin + (np.arange(self.ny) + 0.5) * (arena.ymax - arena.ymin) / self.ny
        self.xs, self.ys = xs, ys
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        pts = np.column_stack([X.ravel(), Y.ravel()])
        clear = clearance(pts, arena, obstacles)
        self.clearance = clear.reshape(self.nx, self.ny)

    # ------------------------------------------------------------------ cells

    def cell(self, p: np.ndarray) -> tuple[int, int]:
        """The index of the cell holding point ``p`` (clamped to the grid)."""
        a = self.arena
        i = int((p[0] - a.xmin) / (a.xmax - a.xmin) * self.nx)
        j = int((p[1] - a.ymin) / (a.ymax - a.ymin) * self.ny)
        return min(max(i, 0), self.nx - 1), min(max(j, 0), self.ny - 1)

    def point(self, i: int, j: int) -> np.ndarray:
        return np.array([self.xs[i], self.ys[j]])

    def clearance_at(self, p: np.ndarray) -> float:
        """The clearance of the cell holding ``p``, m."""
        return float(self.clearance[self.cell(p)])

    def free(self, radius: float) -> np.ndarray:
        """Cells where a footprint of ``radius`` fits."""
        return self.clearance >= radius

    def components(self, radius: float) -> np.ndarray:
        """Labels of the 8-connected components of the free cells (0: not free)."""
        labels, _ = ndimage.label(self.free(radius), structure=np.ones((3, 3), dtype=bool))
        return labels

    def nearest_free(self, p: np.ndarray, radius: float, within: float) -> tuple[int, int] | None:
        """The free cell nearest ``p`` no farther than ``within`` (None if there is none)."""
        free = self.free(radius)
        i, j = self.cell(p)
        if free[i, j]:
            return i, j
        r = int(np.ceil(within / self.resolution))
        i0, i1, j0, j1 = (
            max(i - r, 0),
            min(i + r + 1, self.nx),
            max(j - r, 0),
            min(j + r + 1, self.ny),
        )
        sub = free[i0:i1, j0:j1]
        if not sub.any():
            return None
        ii, jj = np.nonzero(sub)
        d = np.hypot(self.xs[ii + i0] - p[0], self.ys[jj + j0] - p[1])
        k = int(np.argmin(d))
        return (int(ii[k] + i0), int(jj[k] + j0)) if d[k] <= within else None

    def connected(self, a: np.ndarray, b: np.ndarray, radius: float, within: float = 0.0) -> bool:
        """Whether a footprint of ``radius`` can travel from ``a`` to ``b`` (each taken as
        the nearest free cell within ``within`` of it)."""
        ca, cb = self.nearest_free(a, radius, within), self.nearest_free(b, radius, within)
        if ca is None or cb is None:
            return False
        labels = self.components(radius)
        return bool(labels[ca] == labels[cb] != 0)

    # ------------------------------------------------------------------ routes

    def _graph(self, radius: float, prefer: float):
        """The 8-connected graph of the free cells (cached per radius and preference)."""
        key = (round(radius, 6), round(prefer, 6))
        cache = self.__dict__.setdefault("_graphs", {})
        if key in cache:
            return cache[key]
        free = self.free(radius)
        idx = -np.ones((self.nx, self.ny), dtype=np.int64)
        cells = np.argwhere(free)
        idx[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
        rows, cols, w = [], [], []
        slack = self.clearance - radius + self.resolution
        for di, dj in _NEIGHBOURS:
            ni, nj = cells[:, 0] + di, cells[:, 1] + dj
            ok = (ni >= 0) & (ni < self.nx) & (nj >= 0) & (nj < self.ny)
            ok[ok] &= free[ni[ok], nj[ok]]
            src, dst = idx[cells[ok, 0], cells[ok, 1]], idx[ni[ok], nj[ok]]
            step = self.resolution * np.hypot(di, dj)
            sl = 0.5 * (slack[cells[ok, 0], cells[ok, 1]] + slack[ni[ok], nj[ok]])
            rows.append(src)
            cols.append(dst)
            w.append(step * (1.0 + prefer / sl))
        graph = sparse.csr_matrix(
            (np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
            shape=(len(cells), len(cells)),
        )
        cache[key] = (graph, idx, cells)
        return cache[key]

    def tree(self, a: np.ndarray, radius: float, within: float = 0.0, prefer: float = 0.05):
        """Shortest paths of the footprint from ``a`` to every cell: ``(cost, to)`` where
        ``cost`` (nx, ny) holds the path cost to each cell (inf: unreachable) and
        ``to(b)`` gives the :class:`Route` to a point (None if unreachable); one Dijkstra."""
        ca = self.nearest_free(a, radius, within)
        if ca is None:
            return None
        graph, idx, cells = self._graph(radius, prefer)
        start = int(idx[ca])
        dist, pred = csgraph.dijkstra(graph, indices=start, return_predecessors=True)
        cost = np.full((self.nx, self.ny), np.inf)
        cost[cells[:, 0], cells[:, 1]] = dist

        def to(b: np.ndarray, within_b: float = within) -> Route | None:
            cb = self.nearest_free(b, radius, within_b)
            if cb is None or not np.isfinite(cost[cb]):
                return None
            goal = int(idx[cb])
            path = [goal]
            while path[-1] != start:
                path.append(int(pred[path[-1]]))
            grid_pts = np.array([self.point(*cells[k]) for k in path[::-1]])
            min_clear = float(min(self.clearance[tuple(cells[k])] for k in path))
            pts = np.vstack([a, grid_pts[1:-1], b]) if len(grid_pts) > 2 else np.vstack([a, b])
            pts = self._shortcut(pts, radius)
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            return Route(points=pts, length=length, min_clearance=min_clear)

        return cost, to

    def route(
        self,
        a: np.ndarray,
        b: np.ndarray,
        radius: float,
        within: float = 0.0,
        prefer: float = 0.05,
    ) -> Route | None:
        """The shortest route of a footprint of ``radius`` from ``a`` to ``b``, or None.

        Each grid step costs its length times ``1 + prefer / (clearance - radius +
        resolution)``: ``prefer`` (m) trades length for clearance. The grid path is
        shortened by line-of-sight (a waypoint is skipped when the straight segment past
        it keeps the footprint's clearance). ``a`` and ``b`` are taken as the nearest free
        cells within ``within`` and kept as the route's ends.
        """
        t = self.tree(a, radius, within, prefer)
        return None if t is None else t[1](b)

    def segment_clear(self, p: np.ndarray, q: np.ndarray, radius: float) -> bool:
        """Whether the straight segment p-q keeps the footprint's clearance."""
        n = max(2, int(np.ceil(np.linalg.norm(q - p) / (0.5 * self.resolution))) + 1)
        for s in np.linspace(0.0, 1.0, n):
            if self.clearance_at(p + s * (q - p)) < radius:
                return False
        return True

    def _shortcut(self, pts: np.ndarray, radius: float) -> np.ndarray:
        out = [pts[0]]
        i = 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not self.segment_clear(pts[i], pts[j], radius):
                j -= 1
            out.append(pts[j])
            i = j
        return np.array(out)
