"""Separating hyperplanes as decision variables: the max-margin avoidance without the
fixed-hyperplane dead-lock.

The paper's method (16)-(21) computes one hyperplane per obstacle from feedback and
holds it over the whole horizon, so a plan that would swerve around an obstacle earns
nothing within the horizon: the system stops in front of it. Here each obstacle slot
has its own hyperplane at every stage k, a decision variable of the MPC (in the manner
of the hyperplane-separation forms of Fan, Murgovski and Liang, lighter than the
dual form of Zhang, Liniger and Borrelli's OBCA): a unit-bounded normal a_k and an
offset b_k with

    a_k^T o + b_k <= 0 for every vertex o of the obstacle    (it lies on the far side)
    ||a_k||^2 <= 1,

so a_k^T h + b_k is at most h's distance to the obstacle, and the system points h pay
the paper's bump (20) of that distance. The hyperplanes rotate with the plan as it goes
around. They start from the max-margin hyperplane of the feedback (16), normalised;
the last stage, which has no inputs, keeps it fixed; a small regularisation toward it
keeps the variables determined where no point is near.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from tubeherd.avoidance.base import AvoidanceMethod
from tubeherd.avoidance.maxmargin import max_margin_hyperplane, r_h
from tubeherd.model.geometry import convex_hull

__all__ = ["Separating"]

#: Vertices of an obstacle piece a slot holds: tubeherd's pieces are rectangles; a hull
#: with more vertices is replaced by its bounding rectangle (conservative), one with
#: fewer is padded by repeating vertices (no duplicated constraint otherwise).
VERTICES = 4
#: Weight of the regularisation of the hyperplanes toward the feedback's, 1/m^2. At
#: 1e-2 the variables of a stage with no point near its obstacle were all but free,
#: and fatrop took 254 iterations on the cold start of the tests (10: 94).
REGULARISATION = 10.0


class Separating(AvoidanceMethod):
    """Per obstacle slot and stage, a separating hyperplane (a, b) as decision variables;
    the bump (20) of each system point's distance a^T h + b."""

    name = "separating"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.n_variables = 3 * self.slots

    def declare(self, param: Callable[[str, int], ca.SX]) -> None:
        self._slots = [
            (param(f"vertices{k}", 2 * VERTICES), param(f"plane{k}", 3), param(f"active{k}", 1)[0])
            for k in range(self.slots)
        ]

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.tile([-1.0, -1.0, -50.0], self.slots)
        return lo, -lo

    def _planes(self, z: ca.SX | None) -> list[tuple[ca.SX, ca.SX, ca.SX]]:
        out = []
        for k, (_, plane, active) in enumerate(self._slots):
            pk = plane if z is None else z[3 * k : 3 * k + 3]
            out.append((pk[0:2], pk[2], active))
        return out

    def residuals(self, points: Sequence[ca.SX], z: ca.SX | None = None) -> list[ca.SX]:
        res = [
            active * r_sep(ca.dot(a, h) + b, self.d_min)
            for a, b, active in self._planes(z)
            for h in points
        ]
        if z is not None:  # toward the feedback's hyperplanes
            ref = ca.vertcat(*[plane for _, plane, _ in self._slots])
            res.append(np.sqrt(REGULARISATION) * (z - ref))
        return res

    def constraints(self, z: ca.SX) -> list[tuple[Any, Any, Any]]:
        out = []
        for (vertices, _, _), (a, b, _) in zip(self._slots, self._planes(z), strict=True):
            o = ca.reshape(vertices, 2, VERTICES)
            out.append((ca.mtimes(a.T, o).T + b, -np.inf, 0.0))  # the obstacle beyond
            out.append((ca.dot(a, a), -np.inf, 1.0))
        return out

    def feedback(self, points: np.ndarray, obstacles: Sequence[np.ndarray]) -> list[Any]:
        near = self.in_range(points, obstacles)
        items = []
        for i in near:
            hull = convex_hull(np.asarray(obstacles[i], dtype=float))
            h = max_margin_hyperplane(points, hull)
            n = np.linalg.norm(h.w)
            a, b = h.w / n, (h.b + 1.0) / n  # a^T p + b: the distance beyond H_-
            items.append((h.margin, _pad(hull), np.array([a[0], a[1], b])))
        items.sort(key=lambda x: x[0])
        return [(v, plane) for _, v, plane in items[: self.slots]]

    def values(self, feedback: Sequence[Any]) -> dict[str, np.ndarray]:
        self._check_count(feedback)
        out: dict[str, np.ndarray] = {}
        for k in range(self.slots):
            if k < len(feedback):
                vertices, plane = feedback[k]
                used = 1.0
            else:  # a far square below the arena, and a plane between: inactive, well posed
                vertices = _pad(np.array([[0.0, -10.0], [1.0, -10.0], [1.0, -9.0], [0.0, -9.0]]))
                plane, used = np.array([0.0, 1.0, 8.0]), 0.0
            out[f"vertices{k}"] = np.asarray(vertices, float).reshape(
                -1
            )  # x0, y0, x1, ..., by vertex
            out[f"plane{k}"] = np.asarray(plane, float)
            out[f"active{k}"] = np.array([used])
        return out

    def initial(self, feedback: Sequence[Any]) -> np.ndarray:
        v = self.values(feedback)
        return np.concatenate([v[f"plane{k}"] for k in range(self.slots)])


def r_sep(d: ca.SX, d_min: float) -> ca.SX:
    """The residual of the bump (20) (:func:`~tubeherd.avoidance.maxmargin.r_h`) for
    d >= 0, continued for d < 0 by sqrt(2) (1 + (pi d / (2 d_min))^2 / 2), which grows
    where (20) held at 2 is flat: with the hyperplanes free, a plan whose point crossed
    one would find no gradient back, and the solver wandered (fatrop stopped at its
    iteration limit at 14 times the optimal cost on the tests' cold start). C1 at d = 0."""
    inside = np.sqrt(2.0) * (1.0 + 0.5 * (np.pi * ca.fmin(d, 0.0) / (2.0 * d_min)) ** 2)
    return ca.if_else(d < 0, inside, r_h(d, d_min))


def _pad(hull: np.ndarray) -> np.ndarray:
    """The hull's vertices as (VERTICES, 2): padded by repetition, or the hull's minimum
    area bounding rectangle when it has more."""
    h = np.asarray(hull, float).reshape(-1, 2)
    if len(h) <= VERTICES:
        return h[np.arange(VERTICES) % len(h)]
    best = None
    for a, b in zip(h, np.roll(h, -1, axis=0), strict=True):
        e = (b - a) / max(np.linalg.norm(b - a), 1e-12)
        n = np.array([-e[1], e[0]])
        s, t = h @ e, h @ n
        area = (s.max() - s.min()) * (t.max() - t.min())
        if best is None or area < best[0]:
            best = (area, e, n, s.min(), s.max(), t.min(), t.max())
    _, e, n, s0, s1, t0, t1 = best
    return np.array([s0 * e + t0 * n, s1 * e + t0 * n, s1 * e + t1 * n, s0 * e + t1 * n])
