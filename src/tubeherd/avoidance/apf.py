"""The artificial-potential-field baseline of the paper's comparison (section IV-B 3):
Khatib's repulsive potential [27] of every system point from the closest point of every
obstacle, measured from feedback and held over the horizon."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from tubeherd.avoidance.base import AvoidanceMethod, _closest_on_boundary, _inside
from tubeherd.model.geometry import convex_hull, polygon_distance

__all__ = ["APF", "apf_potential", "closest_obstacle_points", "r_apf"]


def closest_obstacle_points(points: ArrayLike, obstacles: Sequence[ArrayLike]) -> np.ndarray:
    """For each system point and obstacle, the closest point of the obstacle's hull.

    This is the feedback of the APF baseline (Sec. IV-B-3, Khatib's potential [27]):
    in prediction, ``rho_k = ||h[k] - o*||`` with ``o*`` held fixed over the horizon.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        System points chi_1, q_1, ..., q_m, chi_2. NaN rows give NaN rows.
    obstacles : sequence of array_like, shape (K_i, 2)
        Point sets; the closest point of each one's convex hull (the filled region) is
        returned, so a point inside an obstacle is its own closest point (rho = 0).

    Returns
    -------
    np.ndarray, shape (n_obs, n, 2)
        ``out[i, j]`` is the point of obstacle ``i`` closest to ``points[j]``.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.full((len(obstacles), len(p), 2), np.nan)
    ok = np.all(np.isfinite(p), axis=1)
    for i, ob in enumerate(obstacles):
        hull = convex_hull(ob)
        q = p[ok]
        foot = _closest_on_boundary(q, hull)
        inside = _inside(q, hull)
        foot[inside] = q[inside]
        out[i, ok] = foot
    return out


def apf_potential(points: ArrayLike, closest: ArrayLike, rho0: float, eta: float) -> float:
    """Khatib's repulsive potential summed over system points and obstacles [27].

    ``U = sum_{i, j} 0.5 eta (1 / rho_ij - 1 / rho0)^2`` over the pairs with
    ``rho_ij = ||points[j] - closest[i, j]|| < rho0``; 0 for the others.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        System points (e.g. predicted h[k]); NaN rows contribute 0.
    closest : array_like, shape (n_obs, n, 2)
        Obstacle points, as from :func:`closest_obstacle_points`.
    rho0 : float
        Distance of influence (the safe margin), m.
    eta : float
        Repulsive gain.

    Returns
    -------
    float
        The potential; ``inf`` if some ``rho_ij`` is 0.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    c = np.asarray(closest, dtype=float).reshape(-1, len(p), 2)
    rho = np.linalg.norm(p[None] - c, axis=-1)
    active = rho < rho0
    with np.errstate(divide="ignore"):
        terms = 0.5 * eta * (1.0 / rho[active] - 1.0 / rho0) ** 2
    return float(np.sum(terms))


# ------------------------------------------------------------------ the MPC's terms


def r_apf(h: ca.SX, o: ca.SX, eta: float, rho0: float, eps: float = 1e-12) -> ca.SX:
    """Residual of Khatib's repulsion: r^2 = 0.5 eta (1/rho - 1/rho0)^2 for rho < rho0,
    else 0, with rho = ||h - o|| (guarded by ``eps``); r^2 is C1 at rho = rho0."""
    rho = ca.sqrt(ca.dot(h - o, h - o) + eps)
    return np.sqrt(0.5 * eta) * ca.fmin(0.0, 1.0 / rho0 - 1.0 / rho)


class APF(AvoidanceMethod):
    """The APF baseline: per obstacle slot, the closest obstacle point to each system
    point (fixed over the horizon) and a 0/1 switch as parameters; the nearest obstacles
    first.

    The range rho_0 is the safe margin d_min (the paper: "the same safe margin") and the
    gain eta = 2 rho_0^2, which makes the penalty at rho_0 / 2 equal to 1, the value of
    the bump (20) at d_min / 2.
    """

    name = "apf"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.rho0 = self.d_min
        self.eta = 2.0 * self.rho0**2

    def declare(self, param: Callable[[str, int], ca.SX]) -> None:
        self._slots = [
            (param(f"o{k}", 2 * self.n_points), param(f"active{k}", 1)[0])
            for k in range(self.slots)
        ]

    def residuals(self, points: Sequence[ca.SX], z: ca.SX | None = None) -> list[ca.SX]:
        return [
            active * r_apf(h, o[2 * i : 2 * i + 2], self.eta, self.rho0)
            for o, active in self._slots
            for i, h in enumerate(points)
        ]

    def feedback(self, points: np.ndarray, obstacles: Sequence[np.ndarray]) -> list[Any]:
        near = self.in_range(points, obstacles)
        if not near:
            return []
        dist = [polygon_distance(points, obstacles[i]) for i in near]
        order = [near[k] for k in np.argsort(dist)[: self.slots]]
        return list(closest_obstacle_points(points, [obstacles[i] for i in order]))

    def values(self, feedback: Sequence[Any]) -> dict[str, np.ndarray]:
        self._check_count(feedback)
        out: dict[str, np.ndarray] = {}
        for k in range(self.slots):
            used = k < len(feedback)
            if used:
                o = np.asarray(feedback[k], dtype=float)
                if o.shape != (self.n_points, 2):
                    raise ValueError(
                        f"obstacle {k}: expected ({self.n_points}, 2) closest points, got {o.shape}"
                    )
            else:
                o = np.full((self.n_points, 2), 1e3)  # far away, switched off by active = 0
            out[f"o{k}"] = o.reshape(-1)
            out[f"active{k}"] = np.array([1.0 if used else 0.0])
        return out
