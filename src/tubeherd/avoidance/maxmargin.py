"""The max-margin obstacle avoidance of the paper, eqs. (16)-(21).

The system is the convex polygon ``conv = {chi_1, q_1, ..., q_m, chi_2}`` and an obstacle
piece is a point set ``O``. The max-margin method separates the two by the hyperplanes
``H_+`` and ``H_-`` of the quadratic programme (16), computed from feedback before each
solve and held over the horizon; the MPC then penalises the predicted system points
``h_i`` that come closer than ``d_min`` to ``H_-`` with the bump (20) of the distance
(21), summed as in (19) (and (24) over the transport triangle and the tube's bight).
"""

from __future__ import annotations

import contextlib
import functools
import io
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from tubeherd.avoidance.base import (
    AvoidanceMethod,
    _closest_on_boundary,
    _edges,
    _finite,
    nearby_obstacles,
)
from tubeherd.model.geometry import convex_hull

__all__ = [
    "Hyperplane",
    "MaxMargin",
    "bump",
    "d_hyperplane",
    "hyperplanes",
    "max_margin_hyperplane",
    "obstacle_term",
    "r_h",
]


@dataclass(frozen=True, eq=False)
class Hyperplane:
    """The max-margin separating hyperplanes ``H_+`` and ``H_-`` of eq. (16).

    ``H_+ = {p : w^T p + b = 1}`` supports the system ``conv`` (z_i = +1) and
    ``H_- = {p : w^T p + b = -1}`` supports the obstacle ``O`` (z_i = -1); the
    mid-plane ``w^T p + b = 0`` is the separator.

    Attributes
    ----------
    w : np.ndarray, shape (2,)
        Normal of the hyperplanes, pointing from the obstacle towards the system.
        When the two are separated, ``||w|| = 2 / margin``; when they are not (the QP
        (16) is infeasible), ``w`` is the unit normal of the direction of minimum
        penetration (see :func:`max_margin_hyperplane`).
    b : float
        Offset of the hyperplanes.
    margin : float
        The margin ``d = 2 / ||w||`` of Sec. III-A-e, m, when separated. When not,
        minus the penetration depth (0 for touching hulls): the distance (21) of the
        deepest system point, which is <= 0.

    Notes
    -----
    In both cases :meth:`distance` is the signed distance of a point beyond the
    obstacle's supporting line ``H_-``, and its minimum over the system's points is
    ``margin``. Instances compare by identity (the fields hold arrays).
    """

    w: np.ndarray
    b: float
    margin: float

    def __post_init__(self) -> None:
        w = np.array(self.w, dtype=float).reshape(2)
        w.flags.writeable = False
        object.__setattr__(self, "w", w)
        object.__setattr__(self, "b", float(self.b))
        object.__setattr__(self, "margin", float(self.margin))

    @property
    def separated(self) -> bool:
        """Whether the system and the obstacle are strictly separated (QP (16) feasible)."""
        return self.margin > 0.0

    @property
    def normal(self) -> np.ndarray:
        """Unit normal ``w / ||w||``, pointing from the obstacle towards the system."""
        return self.w / np.linalg.norm(self.w)

    def distance(self, h: ArrayLike) -> float | np.ndarray:
        """Distance (21) of point(s) ``h`` to the obstacle-side hyperplane ``H_-``.

        ``d(h) = (w^T h + b + 1) / ||w||``, positive on the system's side.

        Parameters
        ----------
        h : array_like, shape (2,) or (n, 2)
            Point(s), e.g. the predicted system points h_i[k].

        Returns
        -------
        float or np.ndarray, shape (n,)
            Signed distance(s), m.
        """
        p = np.asarray(h, dtype=float)
        d = (p @ self.w + self.b + 1.0) / np.linalg.norm(self.w)
        return float(d) if np.ndim(d) == 0 else d


def _axes(hull: np.ndarray) -> np.ndarray:
    """Candidate separating axes of a hull (unit vectors, (k, 2), sign irrelevant).

    The edge normals; a segment adds its own direction (two collinear segments, or a
    point on the segment's line, are separated only along it); a point has none.
    """
    if len(hull) == 1:
        return np.empty((0, 2))
    a, b = _edges(hull)
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    normals = np.column_stack([d[:, 1], -d[:, 0]])
    return np.vstack([normals, d]) if len(hull) == 2 else normals


def _best_axis(sys_hull: np.ndarray, obs_hull: np.ndarray) -> tuple[float, np.ndarray]:
    """Separating axis test: the largest separation over the candidate axes.

    For a unit ``n`` the separation is ``s(n) = min_conv n^T p - max_O n^T o``. By the
    separating axis theorem the hulls are disjoint iff some candidate has ``s > 0``,
    and when they overlap the largest ``s`` is minus the penetration depth (the
    Minkowski difference's facet normals are the hulls' edge normals).

    Returns
    -------
    s : float
        The largest separation, m.
    n : np.ndarray, shape (2,)
        Its unit axis, pointing from the obstacle towards the system.
    """
    axes = np.vstack([_axes(sys_hull), _axes(obs_hull)])
    if len(axes) == 0:  # two points
        diff = sys_hull[0] - obs_hull[0]
        norm = float(np.linalg.norm(diff))
        axes = (diff / norm)[None] if norm > 0.0 else np.array([[1.0, 0.0]])
    axes = np.vstack([axes, -axes])
    ps, po = sys_hull @ axes.T, obs_hull @ axes.T  # (k, n_axes)
    s = ps.min(axis=0) - po.max(axis=0)
    i = int(np.argmax(s))
    return float(s[i]), axes[i]


def _overlap_hyperplane(s: float, n: np.ndarray, obs_hull: np.ndarray) -> Hyperplane:
    """Hyperplane for hulls that are not separated: unit ``w = n``, ``H_-`` supporting O."""
    c = float(np.max(obs_hull @ n))
    return Hyperplane(w=n, b=-c - 1.0, margin=s)


def _exact_hyperplane(sys_hull: np.ndarray, obs_hull: np.ndarray) -> Hyperplane:
    """Max-margin hyperplane of two separated hulls from their closest points."""
    on_obs = _closest_on_boundary(sys_hull, obs_hull)
    on_sys = _closest_on_boundary(obs_hull, sys_hull)
    d_sys = np.linalg.norm(sys_hull - on_obs, axis=1)
    d_obs = np.linalg.norm(obs_hull - on_sys, axis=1)
    if d_sys.min() <= d_obs.min():
        i = int(np.argmin(d_sys))
        p_sys, p_obs = sys_hull[i], on_obs[i]
    else:
        i = int(np.argmin(d_obs))
        p_sys, p_obs = on_sys[i], obs_hull[i]
    diff = p_sys - p_obs
    gap = float(np.linalg.norm(diff))
    w = 2.0 * diff / gap**2  # along the closest-points direction, ||w|| = 2 / gap
    b = -float(w @ (p_sys + p_obs)) / 2.0  # mid-plane through the gap's midpoint
    return Hyperplane(w=w, b=b, margin=gap)


@functools.lru_cache(maxsize=64)
def _qp_solver(n_constraints: int, solver: str) -> Any:
    """CasADi conic solver of QP (16) in x = [w_1, w_2, b], built once per size."""
    import casadi as ca

    opts: dict[str, Any] = {"error_on_fail": False}
    if solver == "qpoases":
        opts["printLevel"] = "none"
    elif solver == "osqp":
        opts["osqp"] = {
            "verbose": False,
            "eps_abs": 1e-12,
            "eps_rel": 1e-12,
            "polish": True,
            "max_iter": 100_000,
        }
    elif solver == "highs":
        opts["highs"] = {"output_flag": False}
    h = ca.Sparsity.diag(3)
    a = ca.Sparsity.dense(n_constraints, 3)
    # qpOASES prints its licence banner on every construction whatever ``printLevel``;
    # CasADi routes its C++ output through Python's sys.stdout, so this silences it.
    with contextlib.redirect_stdout(io.StringIO()):
        return ca.conic("max_margin_qp", solver, {"h": h, "a": a}, opts)


def _qp_hyperplane(sys_pts: np.ndarray, obs_pts: np.ndarray, solver: str) -> Hyperplane | None:
    """Solve QP (16) over all the given points; None if the solver reports failure."""
    origin = np.vstack([sys_pts, obs_pts]).mean(axis=0)  # better conditioned offset b
    p = np.vstack([sys_pts, obs_pts]) - origin
    z = np.concatenate([np.ones(len(sys_pts)), -np.ones(len(obs_pts))])
    a = z[:, None] * np.column_stack([p, np.ones(len(p))])  # z_i [p_i^T, 1] x >= 1
    qp = _qp_solver(len(p), solver)
    sol = qp(
        h=np.diag([1.0, 1.0, 0.0]),
        g=np.zeros(3),
        a=a,
        lba=np.ones(len(p)),
        uba=np.full(len(p), np.inf),
    )
    if not qp.stats()["success"]:
        return None
    x = np.asarray(sol["x"], dtype=float).ravel()
    w = x[:2]
    return Hyperplane(w=w, b=x[2] - float(w @ origin), margin=2.0 / float(np.linalg.norm(w)))


def max_margin_hyperplane(
    system_points: ArrayLike,
    obstacle_points: ArrayLike,
    method: Literal["exact", "qp"] = "exact",
    qp_solver: str = "qpoases",
) -> Hyperplane:
    """The max-margin hyperplanes between the system and one obstacle, eq. (16).

    Parameters
    ----------
    system_points : array_like, shape (n, 2)
        Points of ``conv`` (z_i = +1): chi_1, q_1, ..., q_m, chi_2. NaN rows (occluded
        markers) are ignored.
    obstacle_points : array_like, shape (K, 2)
        The obstacle's point set ``O`` (z_i = -1); NaN rows are ignored.
    method : {"exact", "qp"}
        ``"exact"``: from the closest points of the two convex hulls. In the plane their
        distance is attained vertex-to-edge (or vertex-to-vertex), so it is computed
        exactly; the max-margin ``w`` of two convex sets is along the closest-points
        direction with ``||w|| = 2 / gap`` and ``b`` puts the mid-plane at the gap's
        midpoint (the SVM optimum). Points and segments are handled.
        ``"qp"``: solve the QP (16) over all the points with CasADi's ``conic``
        interface (reference and cross-check; same result to solver precision).
    qp_solver : str
        CasADi conic plugin for ``method="qp"``: ``"qpoases"`` (default, active set,
        exact on this 3-variable QP with a semidefinite Hessian), ``"osqp"`` or
        ``"highs"``.

    Returns
    -------
    Hyperplane
        ``w``, ``b`` and ``margin``; ``w^T p + b >= 1`` on the system's points and
        ``<= -1`` on the obstacle's.

        If the hulls overlap or touch, the QP is infeasible. Then, with either method,
        no error is raised: the separating axis theorem over both hulls' edge normals
        (and a segment's direction) gives the direction ``n`` of minimum penetration,
        and the result has ``w = n`` (unit), ``b = -max_O n^T o - 1`` and
        ``margin = -(penetration depth) <= 0``, so ``distance(h)`` is the signed
        distance beyond the obstacle's supporting line ``H_-``: <= 0 for the system's
        points inside the overlap, and its minimum over ``conv`` equals ``margin``.
        ``separated`` is then False. This continues eq. (21) through contact: for
        separated hulls ``distance`` is also ``n^T h - max_O n^T o``.

    Raises
    ------
    ValueError
        If either point set has no finite row, or ``method`` is unknown.

    Notes
    -----
    If the QP solver reports failure for separated hulls (a numerically tiny gap),
    a ``RuntimeWarning`` is issued and the exact result is returned.
    """
    if method not in ("exact", "qp"):
        raise ValueError(f"method must be 'exact' or 'qp', got {method!r}")
    sys_pts, obs_pts = _finite(system_points), _finite(obstacle_points)
    if len(sys_pts) == 0 or len(obs_pts) == 0:
        raise ValueError("system_points and obstacle_points need at least one finite row")
    sys_hull, obs_hull = convex_hull(sys_pts), convex_hull(obs_pts)
    s, n = _best_axis(sys_hull, obs_hull)
    if s <= 0.0:
        return _overlap_hyperplane(s, n, obs_hull)
    if method == "qp":
        plane = _qp_hyperplane(sys_pts, obs_pts, qp_solver)
        if plane is not None:
            return plane
        warnings.warn(
            f"QP (16) solver {qp_solver!r} failed on separated hulls; using the exact result",
            RuntimeWarning,
            stacklevel=2,
        )
    return _exact_hyperplane(sys_hull, obs_hull)


def hyperplanes(
    system_points: ArrayLike,
    obstacles: Sequence[ArrayLike],
    radius: float,
    method: Literal["exact", "qp"] = "exact",
) -> list[Hyperplane]:
    """Max-margin hyperplanes (16) against every obstacle within ``radius``.

    Parameters
    ----------
    system_points, obstacles, radius
        As in :func:`nearby_obstacles`.
    method : {"exact", "qp"}
        As in :func:`max_margin_hyperplane`.

    Returns
    -------
    list of Hyperplane
        One per index of :func:`nearby_obstacles`, in the same order.
    """
    return [
        max_margin_hyperplane(system_points, obstacles[i], method=method)
        for i in nearby_obstacles(system_points, obstacles, radius)
    ]


def bump(d: ArrayLike, d_min: float) -> float | np.ndarray:
    """The bump function F_h of eq. (20) of the distance d = d(h_i) of eq. (21).

    ``1 + cos(pi d / d_min)`` for ``0 <= d < d_min``, 0 for ``d >= d_min``, and 2 for
    ``d < 0``. The clamp at 2 is an addition to (20): the raw formula decreases again
    for negative ``d`` and would push a penetrating system further in. The function is
    C1 at ``d = 0`` and at ``d = d_min`` (slope 0 on both sides).

    Parameters
    ----------
    d : array_like
        Distances, m; NaN gives 0.
    d_min : float
        The minimum safe margin ``d_min > 0``, m.

    Returns
    -------
    float or np.ndarray
        Same shape as ``d``.
    """
    x = np.asarray(d, dtype=float)
    out = np.where(x < 0.0, 2.0, np.where(x < d_min, 1.0 + np.cos(np.pi * x / d_min), 0.0))
    return float(out) if out.ndim == 0 else out


def obstacle_term(points: ArrayLike, planes: Sequence[Hyperplane], d_min: float) -> float:
    """The obstacle avoidance term F_o of eq. (19), summed over the hyperplanes.

    ``F_o = sum_planes sum_{h_i in conv} F_h(d(h_i))`` with F_h of eq. (20)
    (:func:`bump`) and d of eq. (21) (:meth:`Hyperplane.distance`).

    Parameters
    ----------
    points : array_like, shape (n, 2)
        The (predicted) system points h_i; NaN rows contribute 0.
    planes : sequence of Hyperplane
        One per nearby obstacle, e.g. from :func:`hyperplanes`.
    d_min : float
        Minimum safe margin, m.

    Returns
    -------
    float
        F_o.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return float(sum(np.sum(bump(plane.distance(p), d_min)) for plane in planes))


# ------------------------------------------------------------------ the MPC's terms


def d_hyperplane(h: ca.SX, w: ca.SX, b: ca.SX) -> ca.SX:
    """Distance of ``h`` from the hyperplane H_- : w^T p + b = -1, eq. (21).

    d(h) = (w^T h + b + 1) / ||w||, positive on the system's side of (16).
    """
    return (ca.dot(w, h) + b + 1.0) / ca.sqrt(ca.dot(w, w))


def r_h(d: ca.SX, d_min: float) -> ca.SX:
    """Residual of the bump (20): r^2 = F_h, since 1 + cos(pi d / d_min) = 2 cos^2(pi d / (2 d_min)).

    The printed (20) falls again for d < 0 (it is 0 at d = -d_min), which would reward
    crossing the hyperplane; here d is clipped to [0, d_min], so the residual is held at
    sqrt(2) (F_h at its maximum 2) for d <= 0 and is 0 for d >= d_min. r^2 is C1 at both
    ends (:func:`bump` is its numpy value). The clip (fmin, fmax) keeps the expression
    and its derivatives small, which the NLP's Hessian pays for at every iteration.
    """
    return np.sqrt(2.0) * ca.cos(np.pi / (2.0 * d_min) * ca.fmax(0.0, ca.fmin(d, d_min)))


class MaxMargin(AvoidanceMethod):
    """Max-margin avoidance (16)-(21): per obstacle slot a hyperplane (w, b) and a 0/1
    switch as parameters; the feedback of an obstacle is its ``(w, b)``, the tightest
    margins first."""

    name = "maxmargin"

    def declare(self, param: Callable[[str, int], ca.SX]) -> None:
        self._slots = [
            (param(f"w{k}", 2), param(f"b{k}", 1)[0], param(f"active{k}", 1)[0])
            for k in range(self.slots)
        ]

    def residuals(self, points: Sequence[ca.SX], z: ca.SX | None = None) -> list[ca.SX]:
        """Eq. (19)/(24): one residual per slot and point, active r_h(d(h_i)) (active 0 or
        1, so its square is active F_h)."""
        return [
            active * r_h(d_hyperplane(h, w, b), self.d_min)
            for w, b, active in self._slots
            for h in points
        ]

    def feedback(self, points: np.ndarray, obstacles: Sequence[np.ndarray]) -> list[Any]:
        planes = [
            max_margin_hyperplane(points, obstacles[i]) for i in self.in_range(points, obstacles)
        ]
        planes.sort(key=lambda h: h.margin)
        return [(h.w, h.b) for h in planes[: self.slots]]

    def relax(self, feedback: Sequence[Any], delta: float) -> list[Any]:
        """H_- moved ``delta`` toward the obstacle: d(h) of (21) grows by delta, so the
        bump (20) starts at d_min - delta from the obstacle."""
        return [(w, b + delta * float(np.linalg.norm(w))) for w, b in feedback]

    def values(self, feedback: Sequence[Any]) -> dict[str, np.ndarray]:
        self._check_count(feedback)
        out: dict[str, np.ndarray] = {}
        for k in range(self.slots):
            used = k < len(feedback)
            if used:
                w, b = feedback[k]
                w = np.asarray(w, dtype=float).reshape(2)
                if not np.linalg.norm(w) > 0:
                    raise ValueError(f"obstacle {k}: hyperplane normal w must be non-zero")
            else:
                w, b = np.array([1.0, 0.0]), 0.0  # harmless, switched off by active = 0
            out[f"w{k}"] = w
            out[f"b{k}"] = np.array([float(b)])
            out[f"active{k}"] = np.array([1.0 if used else 0.0])
        return out
