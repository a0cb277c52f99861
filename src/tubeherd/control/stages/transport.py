"""The transport stage: Problem 2 and its MPC (22), section III-B.

The transport system (the robots and the enveloped object, a flexible triangle
{chi_1, p_t, chi_2}) drags the object's centre p_t to the receptacle's centre T_z under
the pulling constraint (22f), avoiding obstacles with (24).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from tubeherd.avoidance import make_avoidance
from tubeherd.control.mpc import terms
from tubeherd.control.mpc.controller import (
    MPCController,
    fill_markers,
    inner_arena,
    object_circle,
    tightened,
)
from tubeherd.control.mpc.terms import Term
from tubeherd.control.mpc.transcription import (
    Constraint,
    MPCResult,
    ShootingProblem,
    StateLayout,
    robots_state,
)
from tubeherd.core import Command, Observation, Rect, Stage
from tubeherd.model.estimation import object_prior
from tubeherd.model.geometry import convex_hull, point_polygon_distance
from tubeherd.model.kinematics import relative_orientation
from tubeherd.scenario.schema import ControllerSettings, Robots, Scenario

__all__ = ["TransportController", "TransportProblem", "object_in_loop"]


class TransportProblem(ShootingProblem):
    """Problem 2: the transport MPC of eq. (22).

    State per stage ``[robot1, robot2, p_t]`` (8), input ``u = [v1, w1, v2, w2]``;
    p_t[k+1] = p_t[k] + J_t (psi[k+1] - psi[k]) (eq. 6). Objective (22a) with (8), (23)
    toward T_z and (24) over ``{chi_1, p_t, chi_2}`` with ``controller.transport``'s
    safe margin. Constraints (22b)-(22e) (the object centre inside the arena less r_t)
    and the pulling constraint (22f), y_t^b[k+1] >= 0 for k = 0..N-1.

    With (25)-(26), y_t^b = (-(y1 - y2) dx + (x1 - x2) dy) / ||chi_1 - chi_2|| where
    (dx, dy) = p_t[k+1] - p_t[k] and chi at step k. Since (22d) keeps
    ||chi_1 - chi_2|| >= d_min > 0, (22f) is imposed as the equivalent smooth
    (x1 - x2) dy - (y1 - y2) dx >= 0, without atan2 or a division. With
    (dx, dy) = J_t (psi[k+1] - psi[k]) and psi[k+1] from the dynamics it is a path
    constraint of stage k.

    Parameters
    ----------
    controller, robots, arena, n_obstacles, solver, dt, solver_options, jit
        As for :class:`~tubeherd.control.stages.envelop.EnvelopingProblem`; the
        weights are ``controller.transport``'s and d_min is its ``safe_margin``.
    """

    weight_names = ("alpha_u", "alpha_d", "alpha_o")

    def __init__(
        self,
        controller: ControllerSettings,
        robots: Robots,
        arena: Rect,
        n_obstacles: int | None = None,
        solver: str | None = None,
        *,
        dt: float = 0.15,
        solver_options: dict[str, Any] | None = None,
        jit: bool | None = None,
    ) -> None:
        super().__init__(
            controller,
            robots,
            arena,
            StateLayout("p_t", 2),
            backend=solver,
            dt=dt,
            jit=jit,
            solver_options=solver_options,
        )
        s = self.settings = controller.transport
        slots = controller.obstacle_slots if n_obstacles is None else n_obstacles
        self.n_obstacles = slots
        self.avoidance = make_avoidance(
            controller.avoidance,
            slots=slots,
            n_points=3,
            d_min=s.safe_margin,
            obstacle_range=controller.obstacle_range,
        )
        self.param("x_init", self.nx)
        J_t = ca.reshape(self.param("J_t", 8), 2, 4)
        self._T_z = self.param("T_z", 2)
        a = {name: self.param(name, 1)[0] for name in self.weight_names}
        self.avoidance.declare(self.param)
        self.build(J_t, {"F_u": a["alpha_u"], "F_d": a["alpha_d"], "F_o": a["alpha_o"]}, s.Q_u)

    def state_terms(self, x: ca.SX) -> list[Term]:
        L, w = self.layout, self._weights_sym
        chi1, chi2, p_t = x[L.chi(1)], x[L.chi(2)], x[L.rest]
        return [
            Term("F_d", w["F_d"], terms.residual_distance(p_t, self._T_z, self.settings.K_d)),
            Term(
                "F_o",
                w["F_o"],
                ca.vertcat(*self.avoidance.residuals([chi1, p_t, chi2]), ca.SX(0, 1)),
            ),
        ]

    def input_constraints(self, x: ca.SX, u: ca.SX) -> list[Constraint]:
        """(22f) times ||chi_1 - chi_2||: (x1 - x2) dy - (y1 - y2) dx >= 0."""
        L = self.layout
        _, dp = self.carried_step(x, u)
        d = x[L.chi(1)] - x[L.chi(2)]
        return [(d[0] * dp[1] - d[1] * dp[0], 0.0, np.inf)]

    def carried_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(22e), without r_t: each solve moves them r_t in (:meth:`solve`)."""
        a = self.arena
        return np.array([a.xmin, a.ymin]), np.array([a.xmax, a.ymax])

    def solve(
        self,
        robots: np.ndarray,
        p_t: np.ndarray,
        J_t: np.ndarray,
        T_z: np.ndarray,
        r_t: float,
        obstacles: Sequence = (),
        weights: dict[str, float] | None = None,
        warm: MPCResult | None = None,
        shift: int | None = None,
    ) -> MPCResult:
        """Solve problem (22) from the measured state.

        Parameters
        ----------
        robots : (2, 3)
            Measured robot poses.
        p_t : (2,)
            Measured object centre.
        J_t : (2, 4)
            Jacobian of eq. (6).
        T_z : (2,)
            Centre of the receptacle R_z.
        r_t : float
            Object radius; the object centre is kept r_t inside the arena (22e).
        obstacles : sequence
            The avoidance method's feedback for the points ``[chi_1, p_t, chi_2]``.
        weights : dict, optional
            Overrides of ``alpha_u``, ``alpha_d``, ``alpha_o``.
        warm, shift
            Warm start as for the enveloping problem.

        Returns
        -------
        MPCResult
            ``markers`` is None and ``p_t`` holds the predicted object centre.
        """
        N = self.N
        J_t = np.asarray(J_t, dtype=float)
        if J_t.shape != (2, 4):
            raise ValueError(f"J_t must be (2, 4), got {J_t.shape}")
        p_t = np.asarray(p_t, dtype=float).reshape(2)
        x_init = np.concatenate([robots_state(robots), p_t])
        values = {
            "x_init": x_init,
            "J_t": J_t.reshape(-1, order="F"),
            "T_z": np.asarray(T_z, dtype=float).reshape(2),
            **self.weight_values(self.settings, self.weight_names, weights),
            **self.avoidance.values(list(obstacles)),
        }
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        stride = self.nx + self.n_u
        r_t = float(r_t)
        rest = self.layout.rest.start
        for k in range(1, N + 1):  # (22e)
            i = k * stride + rest
            lbx[i : i + 2] = [self.arena.xmin + r_t, self.arena.ymin + r_t]
            ubx[i : i + 2] = [self.arena.xmax - r_t, self.arena.ymax - r_t]
        return self.solve_packed(
            self.pack(values),
            x_init,
            warm,
            shift,
            lbx,
            ubx,
            finish=lambda states: {"p_t": states[:, rest : rest + 2]},
        )


def object_in_loop(obs: Observation, p_t: np.ndarray, r_t: float) -> bool:
    """Whether the object's centre lies within the tube's loop: inside (or within r_t of)
    the convex polygon {chi_1, q_1..q_m, chi_2}. False means it escaped."""
    q = fill_markers(obs.markers, obs.chi, None)
    hull = convex_hull(np.vstack([obs.chi[0], q, obs.chi[1]]))
    return point_polygon_distance(p_t, hull) <= r_t


class TransportController(MPCController):
    """Problem 2 in closed loop (section III-B): drag the object's centre p_t to the
    receptacle's centre T_z under the pulling constraint (22f).

    It is done when p_t lies inside the receptacle (the paper's criterion) or, with
    ``simulation.delivered_when: object_inside``, the whole object does; it sends the
    mission back to enveloping when the object has been outside the tube's loop for
    ``escape_patience`` periods in a row.
    """

    name = Stage.TRANSPORT
    outcome = "delivered"

    def __init__(
        self, scenario: Scenario, *, n_obstacles: int | None = None, solver: str | None = None
    ):
        super().__init__(scenario, object_prior())
        self.settings = scenario.controller.transport
        self.whole_object = scenario.simulation.delivered_when == "object_inside"
        self.problem = TransportProblem(
            tightened(scenario.controller),
            scenario.robots,
            inner_arena(scenario),
            n_obstacles,
            solver,
            dt=scenario.simulation.control_period,
        )
        self._outside = 0

    def reset(self) -> None:
        super().reset()
        self._outside = 0

    def done(self, obs: Observation) -> str | None:
        if self.whole_object:
            if obs.receptacle.contains(obs.object_outline).all():
                return "the whole object inside the receptacle"
            return None
        p_t, _ = object_circle(obs)
        return "p_t inside the receptacle" if obs.receptacle.contains(p_t) else None

    def regress(self, obs: Observation) -> tuple[str, str] | None:
        p_t, r_t = object_circle(obs)
        if object_in_loop(obs, p_t, r_t):
            self._outside = 0
            return None
        self._outside += 1
        if self._outside >= self.settings.escape_patience:
            self._outside = 0
            return Stage.ENVELOP, "the object left the tube's loop"
        return None

    def _retry_weights(self) -> dict[str, float]:
        s = self.settings
        return {"alpha_u": s.alpha_u, "alpha_d": 0.0, "alpha_o": s.alpha_o}

    def step(self, obs: Observation) -> Command:
        p_t, r_t = object_circle(obs)
        stale = self._stale(obs)
        if not stale:
            self._learn(obs, p_t, ("objects",))
        T_z = obs.receptacle.center
        q = fill_markers(obs.markers, obs.chi, None)
        theta = relative_orientation(p_t, obs.chi, q, use_eq10=True)
        fields = {
            "p_t": p_t,
            "r_t": r_t,
            "distance": float(np.linalg.norm(p_t - T_z)),
            "theta": theta,
            "alpha_theta": 0.0,
            "steer_active": False,
        }
        if stale:
            return self._stale_stop(**fields, n_obstacles=0)
        res, fallback = None, ""
        n_obs = self.last.n_obstacles if self.last else 0
        solved = self._due()
        if solved:
            points = np.vstack([obs.chi[0], p_t, obs.chi[1]])
            obstacles = self.problem.avoidance.feedback(points, obs.obstacles)
            n_obs = len(obstacles)
            J_t = self.estimator.J

            def solve(weights: dict[str, float] | None) -> MPCResult:
                return self.problem.solve(
                    obs.robots,
                    p_t,
                    J_t,
                    T_z,
                    r_t,
                    obstacles,
                    weights=weights,
                    warm=self._plan,
                    shift=self._plan_index,
                )

            res, fallback = self._solve_with_fallbacks(solve)
        return self._record(solved, res, fallback, "p_t", **fields, n_obstacles=n_obs)
