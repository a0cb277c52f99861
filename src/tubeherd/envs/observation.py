"""The environment's observation space: an :class:`~tubeherd.core.Observation` as a
Gymnasium ``Dict`` of fixed-size arrays.

Positions are in the arena frame (m, REP-103 axes), headings in rad; every array is
float32 and clipped into its box (the boxes hold the arena with a margin).

========================  ===========  ====================================================
key                       shape        what
========================  ===========  ====================================================
``robots``                (2, 3)       ``[x, y, theta]`` of robot 1 and robot 2 (eq. 1)
``markers``               (m, 2)       the tube's feature points q_1..q_m, robot 1 to 2;
                                       a hidden one is the controller's prior (a blend
                                       of the robot positions)
``markers_visible``       (m,)         1 where the marker was seen (MultiBinary)
``object_circle``         (3,)         ``[x, y, r]``: p_t and r_t, the objects' minimum
                                       enclosing circle (Sec. II-B)
``object_outline``        (K, 2)       the objects' outline resampled to K points by arc
                                       length (``outline_points``, default 16)
``obstacles``             (S, V, 2)    the S nearest obstacle pieces to the system (its
                                       robots and markers), nearest first, each its
                                       outline resampled to V points (``obstacle_slots``
                                       4, ``obstacle_points`` 8); zeros in empty slots
``obstacles_present``     (S,)         1 where a slot holds a piece (MultiBinary)
``receptacle``            (4,)         ``[xmin, ymin, xmax, ymax]`` of R_z
``stage``                 ()           the supervisor's stage, an index into the stage
                                       table (Discrete)
``time``                  (1,)         t / time limit
========================  ===========  ====================================================

:func:`piece_distances` (the distances of the system's points to each obstacle piece)
serves the reward's obstacle term too.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from tubeherd.control.mpc.controller import fill_markers, object_circle
from tubeherd.core import Observation, Rect
from tubeherd.model.geometry import _point_segment_distance

__all__ = ["ObservationEncoder", "piece_distances", "resample_closed"]


def resample_closed(points: np.ndarray, k: int) -> np.ndarray:
    """``k`` points evenly spaced by arc length along the closed polyline ``points``
    (n, 2), starting at its first point."""
    p = np.asarray(points, dtype=float)
    if len(p) == 1:
        return np.repeat(p, k, axis=0)
    loop = np.vstack([p, p[:1]])
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(loop, axis=0).T))]
    if s[-1] == 0:
        return np.repeat(p[:1], k, axis=0)
    targets = s[-1] * np.arange(k) / k
    return np.stack([np.interp(targets, s, loop[:, 0]), np.interp(targets, s, loop[:, 1])], 1)


def _split(total: int, weights: np.ndarray) -> np.ndarray:
    """``total`` split in proportion to ``weights`` (largest remainder), at least 1 each."""
    n = len(weights)
    w = np.maximum(np.asarray(weights, dtype=float), 1e-12)
    raw = (total - n) * w / w.sum()
    out = np.floor(raw).astype(int) + 1
    out[np.argsort(raw - np.floor(raw))[::-1][: total - out.sum()]] += 1
    return out


class _Pieces:
    """The obstacle pieces of an observation, their edges stacked for distances."""

    def __init__(self, pieces: Sequence[np.ndarray], n_points: int) -> None:
        self.source = pieces
        self.pieces = [_ccw(np.asarray(p, dtype=float)) for p in pieces]
        self.outlines = np.array([resample_closed(p, n_points) for p in self.pieces]).reshape(
            -1, n_points, 2
        )
        if self.pieces:
            self.a = np.vstack(self.pieces)
            self.b = np.vstack([np.roll(p, -1, axis=0) for p in self.pieces])
            self.owner = np.repeat(np.arange(len(self.pieces)), [len(p) for p in self.pieces])
            self.starts = np.r_[0, np.cumsum([len(p) for p in self.pieces])[:-1]]


def piece_distances(points: np.ndarray, pieces: _Pieces) -> np.ndarray:
    """Distances (n, P) from each point (n, 2) to each convex piece, 0 inside."""
    if not pieces.pieces:
        return np.zeros((len(points), 0))
    d = _point_segment_distance(points, pieces.a, pieces.b)  # (n, E)
    e = pieces.b - pieces.a
    ap = points[:, None, :] - pieces.a[None]
    left = e[None, :, 0] * ap[..., 1] - e[None, :, 1] * ap[..., 0] >= 0  # (n, E)
    inside = np.logical_and.reduceat(left, pieces.starts, axis=1)
    return np.where(inside, 0.0, np.minimum.reduceat(d, pieces.starts, axis=1))


def _ccw(poly: np.ndarray) -> np.ndarray:
    """The polygon's vertices counter-clockwise."""
    x, y = poly[:, 0], poly[:, 1]
    return poly if np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) >= 0 else poly[::-1]


class ObservationEncoder:
    """An :class:`~tubeherd.core.Observation` as the ``Dict`` of the module's table.

    Parameters
    ----------
    arena : Rect
        The arena of the scenes; the position boxes hold it with ``margin``.
    markers : int
        m, the tube's feature points.
    stages : sequence of str
        The stage table (the ``stage`` key indexes it).
    outline_points, obstacle_slots, obstacle_points : int
        K, S and V of the table.
    margin : float
        How far outside the arena a position may be, m.
    """

    def __init__(
        self,
        arena: Rect,
        markers: int,
        stages: Sequence[str],
        *,
        outline_points: int = 16,
        obstacle_slots: int = 4,
        obstacle_points: int = 8,
        margin: float = 0.25,
    ) -> None:
        if min(outline_points, obstacle_points) < 1 or obstacle_slots < 0:
            raise ValueError(
                "outline_points and obstacle_points must be positive, obstacle_slots >= 0"
            )
        self.arena, self.m, self.stages = arena, markers, list(stages)
        self.K, self.S, self.V = outline_points, obstacle_slots, obstacle_points
        lo = np.array([arena.xmin - margin, arena.ymin - margin], dtype=np.float32)
        hi = np.array([arena.xmax + margin, arena.ymax + margin], dtype=np.float32)
        self._lo, self._hi = lo, hi
        diag = float(np.hypot(*(hi - lo)))

        def xy(*shape: int) -> spaces.Box:
            return spaces.Box(
                np.broadcast_to(lo, (*shape, 2)).copy(), np.broadcast_to(hi, (*shape, 2)).copy()
            )

        pose_lo = np.tile(np.r_[lo, -np.pi].astype(np.float32), (2, 1))
        pose_hi = np.tile(np.r_[hi, np.pi].astype(np.float32), (2, 1))
        self.space = spaces.Dict(
            {
                "robots": spaces.Box(pose_lo, pose_hi),
                "markers": xy(markers),
                "markers_visible": spaces.MultiBinary(markers),
                "object_circle": spaces.Box(
                    np.r_[lo, 0.0].astype(np.float32), np.r_[hi, diag].astype(np.float32)
                ),
                "object_outline": xy(outline_points),
                "obstacles": xy(obstacle_slots, obstacle_points),
                "obstacles_present": spaces.MultiBinary(obstacle_slots),
                "receptacle": spaces.Box(np.tile(lo, 2), np.tile(hi, 2)),
                "stage": spaces.Discrete(len(self.stages)),
                "time": spaces.Box(0.0, 2.0, (1,), np.float32),
            }
        )
        self._pieces: _Pieces | None = None

    def check_arena(self, arena: Rect) -> None:
        """Raise ValueError for a scene whose arena the boxes do not hold."""
        if (
            arena.xmin < self.arena.xmin
            or arena.ymin < self.arena.ymin
            or arena.xmax > self.arena.xmax
            or arena.ymax > self.arena.ymax
        ):
            raise ValueError(
                f"a scene's arena {arena} is larger than the environment's {self.arena}: "
                "give the largest arena first, or bounds="
            )

    def pieces(self, obs: Observation) -> _Pieces:
        """The obstacle pieces of ``obs`` (kept while the observation's tuple is the same)."""
        if self._pieces is None or self._pieces.source is not obs.obstacles:
            self._pieces = _Pieces(obs.obstacles, self.V)
        return self._pieces

    def system_points(self, obs: Observation) -> np.ndarray:
        """{chi_1, q_1..q_m, chi_2} with hidden markers filled (the polygon conv of (19))."""
        q = fill_markers(obs.markers, obs.chi, None)
        return np.vstack([obs.chi[0], q, obs.chi[1]])

    def encode(self, obs: Observation, stage: int, time_fraction: float) -> dict[str, np.ndarray]:
        """The observation as the space's dict (new arrays every call)."""
        lo, hi = self._lo, self._hi
        pts = self.system_points(obs)
        p_t, r_t = object_circle(obs)
        outlines = obs.objects
        counts = _split(self.K, [len(o) for o in outlines])
        outline = np.vstack([resample_closed(o, k) for o, k in zip(outlines, counts, strict=True)])
        pieces = self.pieces(obs)
        slots = np.zeros((self.S, self.V, 2))
        present = np.zeros(self.S, dtype=np.int8)
        if pieces.pieces and self.S:
            nearest = np.argsort(piece_distances(pts, pieces).min(axis=0), kind="stable")
            chosen = nearest[: self.S]
            slots[: len(chosen)] = pieces.outlines[chosen]
            present[: len(chosen)] = 1
        rz = obs.receptacle
        robots = obs.robots.astype(np.float32)
        robots[:, :2] = np.clip(robots[:, :2], lo, hi)
        return {
            "robots": robots,
            "markers": np.clip(pts[1:-1], lo, hi).astype(np.float32),
            "markers_visible": np.all(np.isfinite(obs.markers), axis=1).astype(np.int8),
            "object_circle": np.clip(
                np.r_[p_t, r_t], np.r_[lo, 0.0], np.r_[hi, self.space["object_circle"].high[2]]
            ).astype(np.float32),
            "object_outline": np.clip(outline, lo, hi).astype(np.float32),
            "obstacles": np.where(present[:, None, None], np.clip(slots, lo, hi), 0.0).astype(
                np.float32
            ),
            "obstacles_present": present,
            "receptacle": np.clip(
                [rz.xmin, rz.ymin, rz.xmax, rz.ymax], np.tile(lo, 2), np.tile(hi, 2)
            ).astype(np.float32),
            "stage": np.int64(min(stage, len(self.stages) - 1)),
            "time": np.array([min(time_fraction, 2.0)], dtype=np.float32),
        }
