"""The transport stage: Problem 2 and its MPC (22), section III-B.

The transport system (the robots and the enveloped object, a flexible triangle
{chi_1, p_t, chi_2}) drags the object's centre p_t to the receptacle's centre T_z under
the pulling constraint (22f), avoiding obstacles with (24) over that triangle and, with
``controller.transport.bight``, the tube's bight beyond the object (:func:`tube_bight`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from tubeherd.avoidance import avoidance_residuals, make_avoidance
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
    N_COMMANDS,
    Constraint,
    MPCResult,
    ShootingProblem,
    StateLayout,
    robots_state,
)
from tubeherd.core import Command, Observation, Rect, Stage
from tubeherd.model.estimation import object_prior
from tubeherd.model.geometry import convex_hull, point_polygon_distance
from tubeherd.model.kinematics import R_R, max_robot_distance, relative_orientation
from tubeherd.planning.guidance import Guide, Progress, disc_polygon
from tubeherd.scenario.schema import ControllerSettings, Robots, Scenario

__all__ = ["TransportController", "TransportProblem", "object_in_loop", "tube_bight"]

#: The tube's bight lies this far beyond the object's circle, m: the default tube's
#: radius (3 mm) and 2 mm of play.
BIGHT_GAP = 0.005


class TransportProblem(ShootingProblem):
    """Problem 2: the transport MPC of eq. (22).

    State per stage ``[robot1, robot2, p_t]`` (8), input ``u = [v1, w1, v2, w2]``;
    p_t[k+1] = p_t[k] + J_t (psi[k+1] - psi[k]) (eq. 6). Objective (22a) with (8), (23)
    toward T_z and (24) over :meth:`hull` (``{chi_1, p_t, chi_2}``, and the bight) with ``controller.transport``'s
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

    weight_names = ("alpha_u", "alpha_d", "alpha_o", "alpha_w")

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
        markers: int = 0,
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
            n_points=(4 if s.bight else 3) + markers,
            d_min=s.safe_margin,
            obstacle_range=controller.obstacle_range,
        )
        self.n_z = self.avoidance.n_variables
        self.param("x_init", self.nx)
        J_t = ca.reshape(self.param("J_t", 8), 2, 4)
        self._T_z = self.param("T_z", 2)
        self._r_t = self.param("r_t", 1)[0]
        self.markers = markers
        self._tube = self.param("tube", 2 * markers) if markers else None
        a = {name: self.param(name, 1)[0] for name in self.weight_names}
        self.avoidance.declare(self.param)
        self.build(
            J_t,
            {"F_u": a["alpha_u"], "F_d": a["alpha_d"], "F_o": a["alpha_o"], "F_w": a["alpha_w"]},
            s.Q_u,
        )

    def state_terms(self, x: ca.SX, z: ca.SX | None = None) -> list[Term]:
        L, w = self.layout, self._weights_sym
        chi1, chi2, p_t = x[L.chi(1)], x[L.chi(2)], x[L.rest]
        return [
            Term("F_d", w["F_d"], terms.residual_distance(p_t, self._T_z, self.settings.K_d)),
            Term(
                "F_o",
                w["F_o"],
                ca.vertcat(
                    *avoidance_residuals(self.avoidance, self.hull(chi1, chi2, p_t), z), ca.SX(0, 1)
                ),
            ),
            Term("F_w", w["F_w"], self._wall_residuals(p_t)),
        ]

    def hull(self, chi1, chi2, p_t, r_t=None, tube=None) -> list:  # noqa: ANN001 - SX or arrays
        """The points whose hull conv_t is kept d_min from the obstacles by (24): the
        paper's {chi_1, p_t, chi_2} and, with ``controller.transport.bight``, the tube's
        bight (:func:`tube_bight`); with ``markers``, the markers carried in the robots'
        frame (:func:`tube_points`; ``tube`` their coordinates, the parameter's by
        default)."""
        points = [chi1, p_t, chi2]
        if self.settings.bight:
            points.append(tube_bight(chi1, chi2, p_t, self._r_t if r_t is None else r_t))
        if self.markers:
            points += tube_points(chi1, chi2, self._tube if tube is None else tube)
        return points

    def _wall_residuals(self, p_t: ca.SX, r_t: ca.SX | None = None) -> ca.SX:
        """The wall term of the transport, on the object's circle only. The robots' rims
        are kept off the walls by (22c); a soft term on them too pushed them away from
        a wall that the open side faces, against (22f) (the object would have to move
        back with them), and the solves stopped at the iteration limit: on the
        transports that start facing a wall, 100 % of those solves against 13-60 %
        with the object's term alone (hard_012, medium_053/057/074 at e08acaa)."""
        return self.wall_residuals([(p_t, self._r_t if r_t is None else r_t)])

    def input_constraints(self, x: ca.SX, u: ca.SX) -> list[Constraint]:
        """(22f) times ||chi_1 - chi_2||: (x1 - x2) dy - (y1 - y2) dx >= 0; and the
        avoidance method's constraints on its variables."""
        L = self.layout
        _, dp = self.carried_step(x, u)
        d = x[L.chi(1)] - x[L.chi(2)]
        pull = [(d[0] * dp[1] - d[1] * dp[0], 0.0, np.inf)]
        return pull + (self.avoidance.constraints(u[N_COMMANDS:]) if self.n_z else [])

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.avoidance.variable_bounds()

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
        r_hi: float | None = None,
        explore: bool = False,
        tube: np.ndarray | None = None,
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
            The avoidance method's feedback for the points of :meth:`hull`.
        weights : dict, optional
            Overrides of ``alpha_u``, ``alpha_d``, ``alpha_o``.
        warm, shift
            Warm start as for the enveloping problem.
        r_hi : float, optional
            The upper end of F_r at the horizon's last stage (default d_max of (22d);
            see :meth:`ShootingProblem.distance_term`): the loop distance.
        explore : bool
            Solve again from every pursuit guess (the robots stand still away from
            the receptacle; :meth:`ShootingProblem.solve_packed`).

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
        obstacles = list(obstacles)
        values = {
            "x_init": x_init,
            "J_t": J_t.reshape(-1, order="F"),
            "T_z": np.asarray(T_z, dtype=float).reshape(2),
            "r_t": float(r_t),
            **self.weight_values(self.settings, self.weight_names, weights),
            **self.avoidance.values(obstacles),
        }
        if r_hi is not None:
            values["r_hi"] = float(r_hi)
        if self.markers:
            values["tube"] = np.asarray(tube, dtype=float).reshape(2 * self.markers)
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
            z0=self.avoidance.initial(obstacles) if self.n_z else None,
            pursuit=values["T_z"] - p_t if self.controller.restart else None,
            explore=explore,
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

    With guidance on, (23) draws p_t to the carrot of a route from p_t to T_z for the
    transport system's footprint (replanned every ``replan_period`` and when p_t is
    ``off_route``), and the walls repel the object (``wall_margin``). No
    progress along the route for ``deadlock_time`` is a dead-lock: the object is first
    drawn for ``escape_time`` toward the point of most room within ``escape_reach``
    (as it is when the route turns back where there is no room to turn), then the
    route's next stretch is blocked off (a disc on it) and the route replanned around
    it. A point the object was not drawn toward is not chosen again (``FAILED_REACH``).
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
            markers=scenario.tube.markers if scenario.controller.transport.tube_points else 0,
        )
        self._outside = 0
        g = self.guidance = scenario.controller.guidance
        self.guide = Guide(g.footprint_transport, g.resolution, g.lookahead)
        self.progress = Progress(g.deadlock_time, g.deadlock_progress)
        self.deadlocks: list[dict[str, Any]] = []
        self._blocks: list[np.ndarray] = []
        self._planned_at = -np.inf
        self._escape: tuple[float, np.ndarray, np.ndarray] | None = None  # (until, point, from)
        self._failed: list[np.ndarray] = []  # escape points the object was not drawn toward
        self._loop_d: dict[float, float] = {}  # loop_distance by r_t (mm)

    def reset(self) -> None:
        super().reset()
        self._outside = 0
        self._blocks = []
        self._escape = None
        self._failed = []
        self._planned_at = -np.inf
        self.guide.route = self.guide.goal = None
        self.progress.reset()

    def summary(self) -> dict[str, Any]:
        return {"deadlocks": list(self.deadlocks)}

    def loop_distance(self, r_t: float) -> float:
        """The robots' largest distance at which the loop holds the object: where (4)
        still holds for r_t with the tube an arc (:func:`max_robot_distance`); further
        apart the loop is too flat (16 of the 23 escapes of a standard sweep came with
        the robots beyond it). F_r ends every plan inside it. Cached by r_t to the
        millimetre (rounded up)."""
        key = float(np.ceil(r_t * 1000.0) / 1000.0)
        if key not in self._loop_d:
            c, sc = tightened(self.scenario.controller), self.scenario
            self._loop_d[key] = max_robot_distance(
                key, sc.tube.length, sc.tube.markers, sc.robots.radius, *c.robot_distance
            )
        return self._loop_d[key]

    def _turn_room(self) -> float:
        """The clearance the transport system needs to turn about the object, m."""
        c = self.scenario.controller
        return 0.5 * c.robot_distance[1] + self.scenario.robots.radius + 0.02

    #: Escape points within this of one the object was not drawn toward are not chosen, m.
    FAILED_REACH = 0.15

    def _room(self, obs: Observation, p_t: np.ndarray) -> np.ndarray | None:
        """Where to draw the object to get room: the nearest point within ``escape_reach``
        with room to turn, ahead of the system (where it can go without turning) rather
        than behind; the roomiest one when none has room. Not within ``FAILED_REACH`` of
        an escape point that the object was not drawn toward (None when no other is
        within reach)."""
        g = self.guidance
        cmap = self.guide.clearance_map(inner_arena(self.scenario), obs.obstacles)
        X, Y = np.meshgrid(cmap.xs, cmap.ys, indexing="ij")
        d = np.hypot(X - p_t[0], Y - p_t[1])
        fwd = R_R @ (obs.chi[0] - obs.chi[1])
        fwd = fwd / max(np.linalg.norm(fwd), 1e-9)
        ahead = ((X - p_t[0]) * fwd[0] + (Y - p_t[1]) * fwd[1]) / np.maximum(d, 1e-9)
        room = np.minimum(cmap.clearance, self._turn_room())
        allowed = d <= g.escape_reach
        for f in self._failed:
            allowed &= np.hypot(X - f[0], Y - f[1]) > self.FAILED_REACH
        if not allowed.any():
            return None
        score = np.where(allowed, room - 0.1 * d + 0.03 * ahead, -np.inf)
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        return cmap.point(i, j)

    def _turn_needed(self, obs: Observation, p_t: np.ndarray) -> np.ndarray | None:
        """A point to get room first, when the route turns back on the system's heading
        (by more than 100 degrees) and there is no room to turn where the object is."""
        if self.guide.route is None or len(self.guide.route.points) < 2:
            return None
        fwd = R_R @ (obs.chi[0] - obs.chi[1])
        way = self.guide.point_at(0.25) - p_t
        n_f, n_w = np.linalg.norm(fwd), np.linalg.norm(way)
        if n_f < 1e-9 or n_w < 1e-9 or fwd @ way / (n_f * n_w) > np.cos(np.radians(100)):
            return None
        cmap = self.guide.clearance_map(inner_arena(self.scenario), obs.obstacles)
        if cmap.clearance_at(p_t) >= self._turn_room():
            return None
        room = self._room(obs, p_t)
        if room is None or np.linalg.norm(room - p_t) <= 0.05:
            return None  # none better near
        return room

    def _relaxation(self, obs: Observation, p_t: np.ndarray) -> float:
        """How far below d_min of (24) the margin must go for the system, at its least
        width, to take the route's narrowest passage within the next ``passage_ahead``
        (0 without guidance): d_min - (clearance - d_min(22d) / 2 - 1 cm), and never
        below r_e + 1 cm."""
        g = self.guidance
        if not g.enabled or g.passage_ahead <= 0 or self.guide.route is None:
            return 0.0
        cmap = self.guide.clearance_map(inner_arena(self.scenario), obs.obstacles)
        c = self.guide.passage(cmap, p_t, g.passage_ahead)
        d_min = self.settings.safe_margin
        half = 0.5 * tightened(self.scenario.controller).robot_distance[0]
        floor = self.scenario.robots.radius + 0.01
        return float(np.clip(d_min - (c - half - 0.01), 0.0, max(d_min - floor, 0.0)))

    def _target(self, obs: Observation, p_t: np.ndarray) -> tuple[np.ndarray, str]:
        """The point (23) draws p_t to now, and a note of what changed."""
        g, T_z = self.guidance, obs.receptacle.center
        if not g.enabled:
            return T_z, ""
        note = ""
        if self.guide.goal is not None and self.progress.update(obs.t, self.guide.remaining(p_t)):
            self.deadlocks.append({"t": obs.t, "phase": "transport"})
            self.progress.reset()
            if self.guide.route is not None:
                ahead = self.guide.point_at(self.guide._project(p_t)[0] + 0.2)
                if np.linalg.norm(ahead - T_z) > 0.25:
                    self._blocks.append(disc_polygon(ahead, 0.08))
            self._planned_at = -np.inf
            room = self._room(obs, p_t)
            if room is not None:
                self._escape = (obs.t + g.escape_time, room, p_t.copy())
                note = "dead-lock: out to the nearest room, then a new route"
            else:
                note = "dead-lock: a new route"
        if self._escape is not None:
            until, room, start = self._escape
            gap = float(np.linalg.norm(p_t - room))
            if obs.t < until and gap > 0.04:
                return room, note
            self._escape = None
            self.progress.reset()
            if gap > 0.04 and np.linalg.norm(start - room) - gap < g.deadlock_progress:
                # the object was not drawn toward it: not that way again
                self._failed.append(room)
                note = "the object was not drawn out to the room: not that way again"
        stale = (
            self.guide.goal is None
            or obs.t - self._planned_at > g.replan_period
            or (self.guide.route is not None and self.guide.deviation(p_t) > g.off_route)
        )
        if stale:
            arena = inner_arena(self.scenario)
            self.guide.plan(arena, (*obs.obstacles, *self._blocks), p_t, T_z, within=0.3)
            self._planned_at = obs.t
            turn = self._turn_needed(obs, p_t)
            if turn is not None:
                self._escape = (obs.t + g.escape_time, turn, p_t.copy())
                self.progress.reset()
                turned = "a sharp turn and no room: first forward to where there is"
                return turn, "; ".join(x for x in (note, turned) if x)
        return self.guide.carrot(p_t), note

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
        return {"alpha_u": s.alpha_u, "alpha_d": 0.0, "alpha_o": s.alpha_o, "alpha_w": s.alpha_w}

    def step(self, obs: Observation) -> Command:
        obs = self.labels.view(obs)
        stale = self._stale(obs)
        if not stale:
            self._learn(obs, object_circle(obs)[0], ("objects",))
        obs = self._ahead(obs, "objects")
        p_t, r_t = object_circle(obs)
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
            "phase": "transport",
        }
        if stale:
            return self._stale_stop(**fields, n_obstacles=0)
        self._track(obs)
        target, note = self._target(obs, p_t)
        res, fallback = None, ""
        n_obs = self.last.n_obstacles if self.last else 0
        solved = self._due() or bool(note)
        if solved:
            tube = tube_frame(obs.chi[0], obs.chi[1], fill_markers(obs.markers, obs.chi, None))
            points = np.vstack(self.problem.hull(obs.chi[0], obs.chi[1], p_t, r_t, tube))
            obstacles = self.problem.avoidance.feedback(points, obs.obstacles)
            delta = self._relaxation(obs, p_t)
            if delta > 0:
                obstacles = self.problem.avoidance.relax(obstacles, delta)
            n_obs = len(obstacles)
            J_t = self.estimator.J

            near_goal = np.linalg.norm(p_t - T_z) < self.guidance.goal_radius
            walls_off = {"alpha_w": 0.0} if near_goal or not self.guidance.enabled else {}
            explore = self._explore(obs.t)

            def solve(weights: dict[str, float] | None) -> MPCResult:
                return self.problem.solve(
                    obs.robots,
                    p_t,
                    J_t,
                    target,
                    r_t,
                    obstacles,
                    weights={**(weights or {}), **walls_off} or None,
                    warm=self._plan,
                    shift=self._plan_index,
                    r_hi=self.loop_distance(r_t) if self.guidance.enabled else None,
                    explore=explore and weights is None,
                    tube=tube,
                )

            res, fallback = self._solve_with_fallbacks(solve)
        return self._record(
            solved, res, fallback, "p_t", **fields, n_obstacles=n_obs, target=target, note=note
        )


def tube_bight(chi1, chi2, p_t, r_t):  # noqa: ANN001 - CasADi SX or NumPy arrays
    """The far side of the tube's loop round the object: p_t + (r_t + BIGHT_GAP) along
    the way from the robots' midpoint through p_t. The triangle {chi_1, p_t, chi_2} of
    (24) ends at p_t, so without it the loop's far side (and the object's own far half)
    may touch an obstacle that the hull keeps d_min from. The way has a direction while
    the object is in the loop, behind the robots' chord; on the chord (the object out of
    the loop) the 1e-6 under the square root keeps the point finite, at p_t."""
    d = p_t - 0.5 * (chi1 + chi2)
    return p_t + (r_t + BIGHT_GAP) * d / (d[0] ** 2 + d[1] ** 2 + 1e-6) ** 0.5


def _chord_frame(chi1, chi2):  # noqa: ANN001, ANN202 - CasADi SX or NumPy arrays
    """The robots' midpoint, the unit e along chi_1 - chi_2 and n = R_r e (10)."""
    d = chi1 - chi2
    e = d / (d[0] ** 2 + d[1] ** 2 + 1e-12) ** 0.5
    return 0.5 * (chi1 + chi2), e, [-e[1], e[0]]


def tube_frame(chi1: np.ndarray, chi2: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The markers' coordinates (along e, along n) in the robots' frame (:func:`_chord_frame`),
    stacked (2m,)."""
    mid, e, n = _chord_frame(np.asarray(chi1, float), np.asarray(chi2, float))
    d = np.asarray(q, float).reshape(-1, 2) - mid
    return np.column_stack([d @ e, d @ np.asarray(n)]).reshape(-1)


def tube_points(chi1, chi2, tube):  # noqa: ANN001, ANN201 - CasADi SX or NumPy arrays
    """The markers carried rigidly in the robots' frame: mid + a_j e + b_j n for the
    coordinates (a_j, b_j) of :func:`tube_frame`. The loop's sides bulge 3.5-5.6 cm
    outside {chi_1, p_t, chi_2, b}, and a tube touched an obstacle that the hull kept
    5-8 cm from."""
    mid, e, n = _chord_frame(chi1, chi2)
    out = []
    for j in range(int(tube.shape[0]) // 2):
        a, b = tube[2 * j], tube[2 * j + 1]
        out.append(mid + a * e + b * _stack(n, chi1))
    return out


def _stack(n, like):  # noqa: ANN001, ANN202
    return ca.vertcat(*n) if isinstance(like, (ca.SX, ca.MX)) else np.array(n)
