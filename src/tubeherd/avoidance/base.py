"""What every obstacle-avoidance method shares: the interface of a method, the hull
helpers and the choice of the obstacles in range.

A method holds, together, its numpy feedback computed from an observation before each
MPC solve (:meth:`AvoidanceMethod.feedback`) and its CasADi terms in the problem
(:meth:`AvoidanceMethod.residuals`: least-squares residuals whose squares sum to the
obstacle term F_o of (19) or (24)). The MPC passes each solve's feedback in as
parameters (:meth:`AvoidanceMethod.values`), so the problem is built once.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from tubeherd.model.geometry import polygon_distance

__all__ = ["AvoidanceMethod", "avoidance_residuals", "nearby_obstacles"]


class AvoidanceMethod(ABC):
    """One obstacle-avoidance method of the MPC (a registry entry of :mod:`tubeherd.avoidance`).

    Parameters
    ----------
    slots : int
        Obstacles the problem considers at once; unused slots are switched off.
    n_points : int
        System points h_i per stage: m + 2 for (19) ({chi_1, q_1..q_m, chi_2}), 3 for
        (24) ({chi_1, p_t, chi_2}), 4 with the tube's bight.
    d_min : float
        The safe margin of (20) or (24), m.
    obstacle_range : float
        Obstacles whose hull lies within this of the system's are in range, m.
    """

    #: The name in the registry, the scenario's ``controller.avoidance`` and ``--avoidance``.
    name: ClassVar[str]

    def __init__(self, *, slots: int, n_points: int, d_min: float, obstacle_range: float):
        if slots < 0:
            raise ValueError(f"slots must be non-negative, got {slots}")
        self.slots, self.n_points = int(slots), int(n_points)
        self.d_min, self.obstacle_range = float(d_min), float(obstacle_range)

    @abstractmethod
    def declare(self, param: Callable[[str, int], ca.SX]) -> None:
        """Declare the method's parameters with ``param(name, size)`` (once, at build)."""

    #: Decision variables of the method per stage (0: it has only parameters).
    n_variables: int = 0

    @abstractmethod
    def residuals(self, points: Sequence[ca.SX], z: ca.SX | None = None) -> list[ca.SX]:
        """The residuals at one stage's system points h_i; their squares sum to F_o. ``z``
        is the stage's decision variables (None at the last stage, and for a method
        without any)."""

    @abstractmethod
    def feedback(self, points: np.ndarray, obstacles: Sequence[np.ndarray]) -> list[Any]:
        """From the measured system points (n_points, 2) and the obstacle pieces, one item
        per obstacle in range (at most ``slots``, the most pressing first)."""

    @abstractmethod
    def values(self, feedback: Sequence[Any]) -> dict[str, np.ndarray]:
        """The parameter values of a solve for ``feedback`` (unused slots switched off)."""

    def relax(self, feedback: Sequence[Any], delta: float) -> list[Any]:
        """The feedback with the safe margin lowered by ``delta`` m (a narrow passage
        that the route takes); a method that cannot do so returns it unchanged."""
        return list(feedback)

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the decision variables of a stage."""
        return np.zeros(self.n_variables), np.zeros(self.n_variables)

    def constraints(self, z: ca.SX) -> list[tuple[Any, Any, Any]]:
        """Constraints ``(g, lo, hi)`` on a stage's decision variables (none by default)."""
        return []

    def initial(self, feedback: Sequence[Any]) -> np.ndarray:
        """The decision variables' starting values for a solve with ``feedback``."""
        return np.zeros(self.n_variables)

    def in_range(self, points: np.ndarray, obstacles: Sequence[np.ndarray]) -> list[int]:
        """Indices of the obstacles within ``obstacle_range`` of the system points."""
        if not len(obstacles) or self.slots == 0:
            return []
        return nearby_obstacles(points, obstacles, self.obstacle_range)

    def _check_count(self, feedback: Sequence[Any]) -> None:
        if len(feedback) > self.slots:
            raise ValueError(
                f"{len(feedback)} obstacles given but the problem has {self.slots} slots"
            )


def avoidance_residuals(
    method: AvoidanceMethod, points: Sequence[ca.SX], z: ca.SX | None
) -> list[ca.SX]:
    """A method's residuals at one stage: with its decision variables when it has any
    (a method without them may define ``residuals(points)`` alone)."""
    return method.residuals(points, z) if method.n_variables else method.residuals(points)


def _finite(points: ArrayLike) -> np.ndarray:
    """The finite rows of ``points`` as an (n, 2) array (occluded markers are NaN rows)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return p[np.all(np.isfinite(p), axis=1)]


def _edges(hull: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points of a CCW hull's boundary segments.

    A point (k = 1) is one zero-length segment, a segment (k = 2) is itself.
    """
    if len(hull) <= 2:
        return hull[:1], hull[-1:]
    return hull, np.roll(hull, -1, axis=0)


def _closest_on_boundary(points: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """For each of ``points`` (n, 2), the closest point (n, 2) of the hull's boundary."""
    a, b = _edges(hull)
    ab = b - a  # (e, 2)
    den = np.einsum("ej,ej->e", ab, ab)
    ap = points[:, None, :] - a[None, :, :]  # (n, e, 2)
    t = np.einsum("nej,ej->ne", ap, ab) / np.where(den > 0.0, den, 1.0)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]  # (n, e, 2)
    best = np.argmin(np.linalg.norm(points[:, None, :] - foot, axis=-1), axis=1)
    return foot[np.arange(len(points)), best]


def _inside(points: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """Whether each of ``points`` (n, 2) lies in (or on) a CCW hull of >= 3 vertices."""
    if len(hull) < 3:
        return np.zeros(len(points), dtype=bool)
    a, b = _edges(hull)
    ab = b - a
    ap = points[:, None, :] - a[None]
    cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
    return np.all(cross >= 0.0, axis=1)


def nearby_obstacles(
    system_points: ArrayLike, obstacles: Sequence[ArrayLike], radius: float
) -> list[int]:
    """Indices of the obstacles whose hull lies within ``radius`` of the system's hull.

    Parameters
    ----------
    system_points : array_like, shape (n, 2)
        Points of ``conv``; NaN rows are ignored.
    obstacles : sequence of array_like, shape (K_i, 2)
        One point set per convex obstacle piece; a piece without finite points is
        never near.
    radius : float
        Sensing radius, m; overlapping hulls have distance 0.

    Returns
    -------
    list of int
        Indices into ``obstacles``, ascending.
    """
    sys_pts = _finite(system_points)
    if len(sys_pts) == 0:
        raise ValueError("system_points has no finite row")
    out = []
    for i, ob in enumerate(obstacles):
        pts = _finite(ob)
        if len(pts) and polygon_distance(sys_pts, pts) <= radius:
            out.append(i)
    return out
