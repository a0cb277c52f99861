"""The enveloping stage: Problem 1 and its MPC (7), section III-A.

The system drives its virtual centre p_v (3) onto the object's centre p_t and turns
its open side to the object (theta of (5) to 0) without touching it, avoiding
obstacles with a registered avoidance method (max-margin (16)-(21) by default).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from scipy.spatial import ConvexHull

from tubeherd.avoidance import avoidance_residuals, make_avoidance
from tubeherd.control.mpc import terms
from tubeherd.control.mpc.controller import (
    MPCController,
    fill_markers,
    folded,
    inner_arena,
    measured,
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
from tubeherd.control.stages.draw import Drawer, DrawPlan, scenario_draw
from tubeherd.control.stages.nudge import Nudger, plan_nudge
from tubeherd.control.stages.push import Pusher, plan_push
from tubeherd.core import Command, Observation, Rect, Stage
from tubeherd.model.estimation import marker_prior
from tubeherd.model.geometry import points_in_polygon
from tubeherd.model.kinematics import R_R, relative_orientation, virtual_center
from tubeherd.planning.grid import clearance
from tubeherd.planning.guidance import Guide, Progress, disc_polygon
from tubeherd.scenario.schema import ControllerSettings, Robots, Scenario

__all__ = [
    "ENCLOSED_DEPTH",
    "FOLD",
    "MOUTH_DEPTH",
    "EnvelopingController",
    "EnvelopingProblem",
    "enclosed",
    "loop_depth",
]

#: The tube has folded onto the open side when its middle marker lies this far on it, m.
FOLD = 0.02

#: :func:`enclosed`: p_t lies at least this many r_t behind the open side. The paper's
#: test ends large objects' envelopings at 0.21-0.25 r_t (the fewest of 234 in the
#: standard suite), and their equilibrium of (9) and (15) holds at 0.18-0.24 r_t just
#: outside its 2 cm: half r_t left 16 of them stalled there for 10-110 s.
ENCLOSED_DEPTH = 0.15

#: An enveloping dead-locked with p_t at most this many r_t in front of the open side,
#: between the robots (:func:`loop_depth`), is complete: the robots, blocked by walls or
#: obstacles at the object's sides, hold it in the loop's mouth.
MOUTH_DEPTH = 0.3


class EnvelopingProblem(ShootingProblem):
    """Problem 1: the enveloping MPC of eq. (7).

    State per stage ``[robot1, robot2, q]`` (6 + 2m: the poses and the stacked markers
    q_1..q_m), input ``u = [v1, w1, v2, w2]``. Objective (7a) with the terms (8), (9),
    the steer term with (10), (14)-(15) and the obstacle term of the avoidance method
    ((19)-(21) for max-margin); constraints (7b)-(7e), with (7e) written as
    d_min^2 <= ||chi_1 - chi_2||^2 <= d_max^2 (smooth, same set). The markers follow
    q[k+1] = q[k] + J (psi[k+1] - psi[k]), eq. (2) with J fixed over the horizon.

    Parameters
    ----------
    controller : ControllerSettings
        Horizon, limits, solver and the weights of ``controller.envelop``.
    robots : Robots
        Radius r_e and the input limits of (7b).
    arena : Rect
        The bounded environment of (7c)-(7d).
    m : int
        Number of markers (odd).
    n_obstacles : int, optional
        Obstacle slots (default ``controller.obstacle_slots``); unused slots are off.
    solver : str, optional
        A registered back end (default ``controller.solver``).
    dt : float
        Time step of the prediction, s (the control period, 0.15 s in the paper).
    solver_options : dict, optional
        Extra options of the solver plugin.
    jit : bool, optional
        Compile the problem's functions (cached on disk). None, the default: the
        back end's default (the SQP's, seconds once; not fatrop's or IPOPT's).
    """

    weight_names = ("alpha_u", "alpha_d", "alpha_t", "alpha_o", "alpha_w")

    def __init__(
        self,
        controller: ControllerSettings,
        robots: Robots,
        arena: Rect,
        m: int,
        n_obstacles: int | None = None,
        solver: str | None = None,
        *,
        dt: float = 0.15,
        solver_options: dict[str, Any] | None = None,
        jit: bool | None = None,
    ) -> None:
        if m < 1 or m % 2 == 0:
            raise ValueError(f"m must be a positive odd number, got {m}")
        super().__init__(
            controller,
            robots,
            arena,
            StateLayout("q", 2 * m),
            backend=solver,
            dt=dt,
            jit=jit,
            solver_options=solver_options,
        )
        self.m = m
        s = self.settings = controller.envelop
        slots = controller.obstacle_slots if n_obstacles is None else n_obstacles
        self.n_obstacles = slots
        self.avoidance = make_avoidance(
            controller.avoidance,
            slots=slots,
            n_points=m + 2,
            d_min=s.safe_margin,
            obstacle_range=controller.obstacle_range,
        )
        self.n_z = self.avoidance.n_variables
        self.param("x_init", self.nx)
        J = ca.reshape(self.param("J", 2 * m * 4), 2 * m, 4)
        self._p_t = self.param("p_t", 2)
        self._target = self.param("target", 2)
        self._r_t = self.param("r_t", 1)[0]
        a = {name: self.param(name, 1)[0] for name in ("alpha_u", "alpha_d", "alpha_theta")}
        a.update({name: self.param(name, 1)[0] for name in ("alpha_t", "alpha_o", "alpha_w")})
        steer_active = self.param("steer_active", 1)[0]
        self._facing = (self.param("facing_on", 1)[0], self.param("facing", 2))
        self.avoidance.declare(self.param)
        self.build(
            J,
            {
                "F_u": a["alpha_u"],
                "F_d": a["alpha_d"],
                "F_theta": a["alpha_theta"] * steer_active,
                "F_t": a["alpha_t"],
                "F_o": a["alpha_o"],
                "F_w": a["alpha_w"],
            },
            s.Q_u,
        )

    def _points(self, x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, list[ca.SX]]:
        L, m = self.layout, self.m
        chi1, chi2, q = x[L.chi(1)], x[L.chi(2)], x[L.rest]
        return chi1, chi2, q, [chi1] + [q[2 * j : 2 * j + 2] for j in range(m)] + [chi2]

    def state_terms(self, x: ca.SX, z: ca.SX | None = None) -> list[Term]:
        s, w, M = self.settings, self._weights_sym, (self.m - 1) // 2
        chi1, chi2, q, pts = self._points(x)
        p_t = self._p_t
        return [
            Term(
                "F_d",
                w["F_d"],
                terms.residual_distance(terms.p_v(chi1, chi2, q), self._target, s.K_d),
            ),
            Term(
                "F_theta",
                w["F_theta"],
                terms.residual_steer(chi1, chi2, q[2 * M : 2 * M + 2], p_t, facing=self._facing),
                offset=1.0,
            ),
            Term(
                "F_t",
                w["F_t"],
                terms.residual_target(chi1, chi2, q, p_t, self._r_t, self.robots.radius, s.k_t),
            ),
            Term(
                "F_o",
                w["F_o"],
                ca.vertcat(*avoidance_residuals(self.avoidance, pts, z), ca.SX(0, 1)),
            ),
            Term("F_w", w["F_w"], self._wall_residuals(chi1, chi2, q)),
        ]

    def _wall_residuals(self, chi1: ca.SX, chi2: ca.SX, q: ca.SX) -> ca.SX:
        """The wall term of the approach: the robots' rims and the feature points (the
        tube sags between them, so they keep the whole margin)."""
        r_e = self.robots.radius
        markers = [(q[2 * j : 2 * j + 2], 0.0) for j in range(self.m)]
        return self.wall_residuals([(chi1, r_e), (chi2, r_e), *markers])

    def input_constraints(self, x: ca.SX, u: ca.SX) -> list[Constraint]:
        """The avoidance method's constraints on its variables (none for max-margin)."""
        return self.avoidance.constraints(u[N_COMMANDS:]) if self.n_z else []

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.avoidance.variable_bounds()

    def carried_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(7d): the markers inside the arena."""
        a, m = self.arena, self.m
        return np.array([a.xmin, a.ymin] * m), np.array([a.xmax, a.ymax] * m)

    def solve(
        self,
        robots: np.ndarray,
        q: np.ndarray,
        J: np.ndarray,
        p_t: np.ndarray,
        r_t: float,
        obstacles: Sequence = (),
        alpha_theta: float = 0.0,
        steer_active: bool = False,
        weights: dict[str, float] | None = None,
        warm: MPCResult | None = None,
        shift: int | None = None,
        target: np.ndarray | None = None,
        explore: bool = False,
        facing: np.ndarray | None = None,
    ) -> MPCResult:
        """Solve problem (7) from the measured state.

        Parameters
        ----------
        robots : (2, 3)
            Measured ``[x, y, theta]`` of robot 1 and robot 2.
        q : (m, 2)
            Measured markers, robot 1 to robot 2.
        J : (2m, 4)
            Jacobian of eq. (2) (estimated from feedback).
        p_t : (2,)
            Object centre (centre of its minimum enclosing circle).
        r_t : float
            Radius of the minimum enclosing circle (the controller adds its margin).
        obstacles : sequence
            The avoidance method's feedback, one item per obstacle
            (:meth:`~tubeherd.avoidance.AvoidanceMethod.feedback`): a ``(w, b)``
            hyperplane for max-margin, an (m + 2, 2) array of closest points for APF.
        alpha_theta : float
            Weight of the steer term, eq. (11) (see :func:`terms.alpha_theta`).
        steer_active : bool
            Whether the steer term is on (the caller's ||p^v - p_t|| < d_a test).
        weights : dict, optional
            Overrides of ``alpha_u``, ``alpha_d``, ``alpha_t``, ``alpha_o``
            (e.g. zeros for an infeasibility retry); other keys are errors.
        warm : MPCResult, optional
            A previous result to warm-start from, shifted by ``shift``.
        shift : int, optional
            Steps to shift the warm start (default ``controller.control_steps``).
        target : (2,), optional
            The point the distance term (9) draws p_v to (default p_t, the paper's): a
            carrot of a route, or an approach point.
        explore : bool
            Solve again from every pursuit guess (the robots stand still away from
            their goal; :meth:`ShootingProblem.solve_packed`).
        facing : (2,), optional
            The direction the steer term turns the open side to (an approach's u),
            instead of the way from q_M to p_t of (5), the paper's (the default).

        Returns
        -------
        MPCResult
            Never raises on a solver failure: ``success`` is then False.
        """
        m, N = self.m, self.N
        q = np.asarray(q, dtype=float)
        if q.shape != (m, 2):
            raise ValueError(f"q must be ({m}, 2), got {q.shape}")
        J = np.asarray(J, dtype=float)
        if J.shape != (2 * m, 4):
            raise ValueError(f"J must be ({2 * m}, 4), got {J.shape}")
        x_init = np.concatenate([robots_state(robots), q.reshape(-1)])
        obstacles = list(obstacles)
        values = {
            "x_init": x_init,
            "J": J.reshape(-1, order="F"),
            "p_t": np.asarray(p_t, dtype=float).reshape(2),
            "target": np.asarray(p_t if target is None else target, dtype=float).reshape(2),
            "r_t": float(r_t),
            "alpha_theta": float(alpha_theta),
            "steer_active": 1.0 if steer_active else 0.0,
            "facing_on": 0.0 if facing is None else 1.0,
            "facing": np.zeros(2) if facing is None else np.asarray(facing, float).reshape(2),
            **self.weight_values(self.settings, self.weight_names, weights),
            **self.avoidance.values(obstacles),
        }
        return self.solve_packed(
            self.pack(values),
            x_init,
            warm,
            shift,
            finish=lambda states: {"markers": states[:, self.layout.rest].reshape(N + 1, m, 2)},
            z0=self.avoidance.initial(obstacles) if self.n_z else None,
            pursuit=values["target"] - virtual_center(x_init[:6].reshape(2, 3)[:, :2], q)
            if self.controller.restart
            else None,
            explore=explore,
        )


def loop_depth(obs: Observation) -> float:
    """How far p_t lies behind the open side (the segment chi_1 chi_2), in r_t: positive
    inside the loop {chi_1, q_1..q_m, chi_2} (closed across the open side), negative
    outside it; -inf when a marker is missing or p_t is not between the robots (its
    projection on chi_1 chi_2 off the segment's middle 80 %) and outside the loop."""
    if not np.all(np.isfinite(obs.markers)):
        return -np.inf
    p_t, r_t = object_circle(obs)
    loop = np.vstack([obs.chi[0], obs.markers, obs.chi[1]])
    a, b = obs.chi
    t = float((p_t - a) @ (b - a) / max(float((b - a) @ (b - a)), 1e-18))
    depth = float(np.linalg.norm(p_t - (a + np.clip(t, 0.0, 1.0) * (b - a)))) / r_t
    if points_in_polygon(p_t, loop)[0]:
        return depth
    return -depth if 0.1 <= t <= 0.9 else -np.inf


def enclosed(obs: Observation) -> bool:
    """Whether the tube's loop holds the object: p_t at least ``ENCLOSED_DEPTH`` r_t
    behind the open side (:func:`loop_depth`; a part of the object may still reach past
    it, as at the paper's completion for large objects)."""
    return loop_depth(obs) >= ENCLOSED_DEPTH


class EnvelopingController(MPCController):
    """Problem 1 in closed loop (section III-A): drive p_v to p_t and theta to 0 without
    touching the object, avoiding obstacles.

    With guidance on (``controller.guidance.enabled``), the enveloping has two phases.
    ``approach``: among ``directions`` approach directions u, the one whose approach point
    A = p_t - u (r_t + approach_distance) has room for the system, whose enveloped pose
    (the robots on either side of the object) has room for the robots, and whose
    (route length to A + turn_cost x the turn of the open side to u + transport_cost x
    the angle between u and the way to the receptacle) is the least; (9) then draws p_v
    along a route to A (its carrot, in sight of p_v), the object kept approach_margin
    further off by (15) and the steer term on, turning the open side to u (not to p_t,
    whose way from q_M turns as the system moves round an obstacle), so that the system
    arrives with its open side facing the object. When this search finds none (mostly where no direction has
    room for the robots beside the object: a corner, a pocket between obstacles and
    walls) and no draw starts, the direction of least cost whose A the system reaches, on a route for the system's whole extent where
    there is one (the room beside the object is then the enveloping's to find).
    ``envelop``: the paper's MPC, p_v drawn to p_t. No progress for ``deadlock_time`` in
    either phase is a dead-lock: the approach direction is marked bad and another is
    chosen. With guidance off, the paper's MPC from the start.

    An object that no approach has room for, within ``draw_reach`` of a wall or an
    obstacle, is first drawn off it (:mod:`tubeherd.control.stages.draw`): an approach
    from the side away from the wall, the paper's MPC until the robots are level with
    p_t, then the manoeuvre (phase ``draw``), then a new approach. An object in a pocket
    between a wall and an obstacle, on which the enveloping dead-locked
    ``guidance.push_after`` times, is pushed along the wall out of it
    (:mod:`tubeherd.control.stages.push`, phase ``push``), then a new approach.
    """

    #: Draws tried per entry into the stage, at most.
    DRAWS = 2
    #: Pushes along a wall per entry into the stage, at most.
    PUSHES = 2
    #: Nudges out of a standstill per approach direction, at most.
    NUDGES = 2
    #: A standstill before a nudge: neither robot moved ``STILL_MOTION`` m in this time, s.
    STILL_TIME = 5.0

    name = Stage.ENVELOP
    outcome = "enveloped"

    def __init__(
        self, scenario: Scenario, *, n_obstacles: int | None = None, solver: str | None = None
    ):
        m = scenario.tube.markers
        super().__init__(scenario, marker_prior(m))
        self.m = m
        self.settings = scenario.controller.envelop
        self.guidance = scenario.controller.guidance
        self.problem = EnvelopingProblem(
            tightened(scenario.controller),
            scenario.robots,
            inner_arena(scenario),
            m,
            n_obstacles,
            solver,
            dt=scenario.simulation.control_period,
        )
        g = self.guidance
        self.guide = Guide(g.footprint_envelop, g.resolution, g.lookahead)
        self.progress = Progress(g.deadlock_time, g.deadlock_progress)
        self.deadlocks: list[dict[str, Any]] = []
        self.draws: list[dict[str, Any]] = []
        self.nudges: list[dict[str, Any]] = []
        self.pushes: list[dict[str, Any]] = []
        self._reset_phase()

    def _reset_phase(self) -> None:
        self.phase = "approach" if self.guidance.enabled else "envelop"
        self._approach: np.ndarray | None = None  # A
        self._route_map = None  # the clearance map the approach's route was planned on
        self._u: np.ndarray | None = None
        self._bad: list[np.ndarray] = []  # approach directions that dead-locked
        self._planned_at = -np.inf
        self.progress.reset()
        self._poses: list[tuple[float, np.ndarray]] = []  # (t, chi): the settling test
        self._draw_d: np.ndarray | None = None  # a draw pending: the way to draw
        self._draw_since = 0.0
        self._drawer: Drawer | None = None
        self._draw_tries = 0
        self._mouth = False  # dead-locked with the object in the loop's mouth
        self._nudger: Nudger | None = None
        self._nudged = 0  # nudges at the approach direction self._u
        self._pusher: Pusher | None = None
        self._pushed = 0  # pushes in this entry into the stage
        self._stuck = 0  # dead-locks of the enveloping in it
        self._trail = []

    def reset(self) -> None:
        super().reset()
        self._reset_phase()

    def errors(self, obs: Observation) -> tuple[float, float]:
        """The two targets of Problem 1: ||p_v - p_t|| (3) and theta (5) with r_2 from (10)."""
        p_t, _ = object_circle(obs)
        q = fill_markers(obs.markers, obs.chi, None)
        dist = float(np.linalg.norm(virtual_center(obs.chi, q) - p_t))
        return dist, relative_orientation(p_t, obs.chi, q, use_eq10=True)

    def done(self, obs: Observation) -> str | None:
        """Enveloping is complete: ||p_v - p_t|| and theta within their thresholds (the
        paper's test), or (``done_in_loop``) p_t inside the loop, ``ENCLOSED_DEPTH`` r_t
        behind the open side (:func:`enclosed`), theta within its threshold and the
        robots settled: an
        equilibrium of (9) and (15) can hold p_v more than ``done_distance`` from p_t;
        or (with the guidance) a dead-lock of the enveloping with p_t at most
        ``MOUTH_DEPTH`` r_t in front of the open side, between the robots, and theta
        within its threshold: the robots, blocked at the object's sides by walls or
        obstacles (an object in a corner), hold it in the loop's mouth, and the
        transport draws it out.
        Not while a draw is pending or running, or a push runs; and an enveloping complete with the
        open side facing a wall within ``draw_reach`` starts a draw instead (the
        transport could only drag the object along the wall)."""
        obs = self.labels.view(obs)
        distance, theta = self._errors = self.errors(obs)
        if self._draw_d is not None or self._drawer is not None or self._pusher is not None:
            return None
        s = self.settings
        self._poses.append((obs.t, obs.chi.copy()))
        while len(self._poses) >= 2 and self._poses[1][0] <= obs.t - s.settle_time + 1e-9:
            self._poses.pop(0)  # keep the newest pose at least settle_time old
        reason = None
        if distance <= s.done_distance and theta <= s.done_theta:
            reason = "||p_v - p_t|| and theta within their thresholds"
        elif self._mouth and theta <= s.done_theta:
            reason = "dead-locked with the object in the loop's mouth, between the robots"
        elif s.done_in_loop and obs.t - self._poses[0][0] >= s.settle_time - 1e-9:
            moved = max(float(np.linalg.norm(c - obs.chi, axis=1).max()) for _, c in self._poses)
            if moved < s.settle_motion and theta <= s.done_theta and enclosed(obs):
                reason = (
                    "the object inside the loop, theta within its threshold, the robots settled"
                )
        if reason is not None and self.guidance.enabled and self._draw_way(obs) is not None:
            plan = self._plan_draw(obs)
            r2 = R_R @ (obs.chi[0] - obs.chi[1])
            if plan is not None and r2 @ plan.d < 0 and self._can_descend(obs, plan):
                self._draw_tries += 1
                self._start_draw(obs, plan)
                return None
        return reason

    def summary(self) -> dict[str, Any]:
        """The errors of the last completion test (the final ||p_v - p_t|| and theta) and
        the dead-locks detected."""
        e = getattr(self, "_errors", None)
        return {
            "final_distance_m": None if e is None else e[0],
            "final_theta_rad": None if e is None else e[1],
            "deadlocks": list(self.deadlocks),
            "draws": list(self.draws),
            "nudges": list(self.nudges),
            "pushes": list(self.pushes),
        }

    def _retry_weights(self) -> dict[str, float]:
        s = self.settings
        return {
            "alpha_u": s.alpha_u,
            "alpha_d": 0.0,
            "alpha_t": s.alpha_t,
            "alpha_o": s.alpha_o,
            "alpha_w": s.alpha_w if self.phase == "approach" else 0.0,
        }

    # -------------------------------------------------------------- the approach

    #: The approach relaxed when no direction has room: the approach point slid along
    #: its direction (as multiples of ``approach_distance``, nearest first), then the
    #: route's footprint 2 cm smaller (never below ``Guide.min_footprint``).
    SLIDE = (1.0, 0.8, 1.25, 0.65, 1.5, 1.75)

    def _choose_approach(
        self,
        obs: Observation,
        p_v: np.ndarray,
        p_t: np.ndarray,
        r_t: float,
        only: np.ndarray | None = None,
        beside: bool = True,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The approach direction u and point A of least cost (see the class docstring);
        when none has room as configured, the first of the relaxations of ``SLIDE`` and of
        the footprint (2 cm smaller; a draw's approach or one without ``beside`` also
        4 cm; one without ``beside`` first from the system's whole extent down) that
        gives one. ``only``: that direction alone, with no test of room for
        the robots beside the object (a draw's approach); ``beside`` False: any
        direction, with no such test (an object in a corner or a pocket)."""
        g = self.guidance
        arena = inner_arena(self.scenario)
        scene = self.guide.clearance_map(arena, obs.obstacles)
        blocked = self.guide.clearance_map(
            arena, (*obs.obstacles, disc_polygon(p_t, r_t + g.approach_margin))
        )
        to_goal = self._transport_direction(scene, p_t, obs.receptacle.center)
        levels = [(g.footprint_envelop, self.SLIDE[:1]), (g.footprint_envelop, self.SLIDE[1:])]
        if not beside:
            # first the system's whole extent (half d_max of (7e) plus r_e), 2 cm a step:
            # a route for the usual footprint leads the robots, spread, onto obstacles
            spread = 0.5 * tightened(self.scenario.controller).robot_distance[1]
            spread += self.scenario.robots.radius
            wide = np.arange(spread, g.footprint_envelop + 1e-9, -0.02)
            levels = [(float(f), self.SLIDE) for f in wide if f > g.footprint_envelop] + levels
        # smaller footprints, 2 cm a step: one for any approach, two for a draw's (which
        # only has to bring the system to the object's side away from the wall)
        for k in (1,) if only is None and beside else (1, 2):
            if g.footprint_envelop - 0.02 * k >= self.guide.min_footprint - 1e-9:
                levels.append((g.footprint_envelop - 0.02 * k, self.SLIDE))
        for footprint, slide in levels:
            tree = blocked.tree(p_v, footprint, within=0.3)
            if tree is None:
                continue
            best = self._best_approach(
                obs, scene, blocked, tree[0], p_t, r_t, footprint, slide, to_goal, only, beside
            )
            if best is not None:
                u, A = best
                self.guide.route = tree[1](A)
                self.guide.goal, self.guide.radius_used = A, footprint
                self._route_map = blocked
                return u, A
        return None

    def _best_approach(
        self, obs, scene, blocked, cost_map, p_t, r_t, footprint, slide, to_goal, only, beside
    ):  # noqa: ANN001
        """The direction of least cost among those with room at one level of the search;
        per direction, the first approach point of ``slide`` with room."""
        g, r_e = self.guidance, self.scenario.robots.radius
        chi = obs.chi
        r2 = R_R @ (chi[0] - chi[1])
        r2 = r2 / max(np.linalg.norm(r2), 1e-9)
        # the robots pass the object on either side, as close as (7e) and the object allow
        d_lo = tightened(self.scenario.controller).robot_distance[0]
        half = max(0.5 * d_lo, r_t + r_e + 0.01)
        best = None
        phis = 2 * np.pi * np.arange(g.directions) / g.directions
        for u in [np.array([np.cos(a), np.sin(a)]) for a in phis] if only is None else [only]:
            if only is None and any(u @ b > np.cos(np.pi / g.directions) for b in self._bad):
                continue
            n = np.array([-u[1], u[0]])
            robots_there = [p_t + 0.02 * u + side * half * n for side in (1.0, -1.0)]
            room = min(scene.clearance_at(c) for c in robots_there)
            if only is None and beside and room < r_e + 0.005:
                continue  # no room for the robots on either side of the object
            for k in slide:
                A = p_t - u * (r_t + k * g.approach_distance)
                c = cost_map[blocked.cell(A)]
                if blocked.clearance_at(A) >= footprint - 0.02 and np.isfinite(c):
                    break
            else:
                continue
            turn = float(np.arccos(np.clip(r2 @ u, -1, 1)))
            away = float(np.arccos(np.clip(to_goal @ u, -1, 1)))
            cost = c + g.turn_cost * turn + g.transport_cost * away
            if self._u is not None and u @ self._u > np.cos(np.pi / g.directions):
                cost -= 0.15  # keep the approach chosen unless another is clearly better
            if best is None or cost < best[0]:
                best = (cost, u, A)
        return None if best is None else best[1:]

    # -------------------------------------------------------------- the draw

    def _plan_draw(self, obs: Observation) -> DrawPlan | None:
        return scenario_draw(self.scenario, obs)

    def _draw_way(self, obs: Observation) -> np.ndarray | None:
        """The way d to draw the object, when a draw is allowed and one has room."""
        if self.guidance.draw_reach <= 0 or self._draw_tries >= self.DRAWS:
            return None
        plan = self._plan_draw(obs)
        return None if plan is None else plan.d

    def _start_draw(self, obs: Observation, plan: DrawPlan) -> None:
        self._draw_d = None
        self._drawer = Drawer(plan, obs.t, self.guidance.draw_speed, self.scenario.robots.w_max)
        self.phase = "draw"
        self.draws.append({"t": obs.t, "d": [round(float(x), 3) for x in plan.d]})

    def _can_descend(self, obs: Observation, plan: DrawPlan) -> bool:
        """Whether the robots are beside the object (neither more than r_t + 3 cm beyond
        p_t away from the wall, nor 6 cm further to the side than ``low``) and each one's
        straight way to its ``low`` target keeps its rim 3 mm clear of the object (its
        convex hull), the walls and the obstacles."""
        p_t, r_t = object_circle(obs)
        n = np.array([-plan.d[1], plan.d[0]])
        if np.any((obs.chi - p_t) @ plan.d > r_t + 0.03):
            return False
        if np.any(np.abs((obs.chi - p_t) @ n) > np.abs((plan.low - p_t) @ n) + 0.06):
            return False
        hull = obs.object_outline[ConvexHull(obs.object_outline).vertices]
        pieces = (*obs.obstacles, hull)
        for a, b in zip(obs.chi, plan.low, strict=True):
            way = a + np.linspace(0.0, 1.0, 40)[:, None] * (b - a)
            if clearance(way, obs.arena, pieces).min() < self.scenario.robots.radius + 0.003:
                return False
        return True

    # -------------------------------------------------------------- the nudge

    def _start_nudge(self, obs: Observation, goal: np.ndarray) -> bool:
        """Plan a nudge toward ``goal`` (:func:`plan_nudge`, the object's hull one of
        the pieces kept clear) and start it; False when none has room."""
        q = fill_markers(obs.markers, obs.chi, None)
        hull = obs.object_outline[ConvexHull(obs.object_outline).vertices]
        plan = plan_nudge(
            obs.chi, q, goal, obs.arena, (*obs.obstacles, hull), self.scenario.robots.radius
        )
        if plan is None:
            return False
        r = self.scenario.robots
        self._nudger = Nudger(plan, obs.t, 0.5 * r.v_max, r.w_max)
        self._nudged += 1
        self.nudges.append(
            {"t": obs.t, "u": [round(float(x), 3) for x in plan.u], "length": plan.length}
        )
        return True

    def _nudge_step(self, obs: Observation, **fields: Any) -> Command | None:
        """The nudge's command while one runs, else None."""
        if self._nudger is None:
            return None
        note = ""
        u = self._nudger.command(obs.t, obs.robots)
        if self._nudger.done:
            self.nudges[-1].update(t_end=obs.t, held=self._nudger.held)
            note = "the nudge was held" if self._nudger.held else "nudged"
            self._nudger = None
            self.progress.reset()
            self._planned_at = -np.inf  # replan the route from here
        fields.update(alpha_theta=0.0, steer_active=False, n_obstacles=0)
        return self._scripted(u, phase="nudge", note=note, **fields)

    def _start_push(self, obs: Observation) -> bool:
        """Plan a push along the wall (:func:`plan_push`) after ``guidance.push_after``
        dead-locks of the enveloping, at most ``PUSHES`` per entry, and start it; False
        when none is due or none has room."""
        g = self.guidance
        if g.push_after <= 0 or self._stuck < g.push_after or self._pushed >= self.PUSHES:
            return False
        r = self.scenario.robots
        plan = plan_push(obs.object_outline, obs.chi, obs.arena, obs.obstacles, r.radius)
        if plan is None:
            return False
        self._pushed += 1
        self._pusher = Pusher(
            plan,
            obs.t,
            g.draw_speed,
            0.5 * r.v_max,
            r.w_max,
            self.scenario.tube.length,
            obs.obstacles,
            r.radius,
        )
        self.phase = "push"
        robot = (2, 1) if self.labels.swapped else (1, 2)  # the robots' own names
        self.pushes.append(
            {
                "t": obs.t,
                "robot": robot[plan.pusher],
                "t_way": [round(float(x), 3) for x in plan.t],
                "length": round(plan.length, 3),
            }
        )
        return True

    def _push_step(self, obs: Observation, **fields: Any) -> Command | None:
        """The push's command while one runs, else None; when it ends, a new approach."""
        if self._pusher is None:
            return None
        note = ""
        u = self._pusher.command(obs.t, obs.robots, fields["p_t"])
        if self._pusher.done:
            failed = self._pusher.failed
            self.pushes[-1].update(t_end=obs.t, failed=failed)
            note = f"the push stopped at its {failed}" if failed else "pushed along the wall"
            note += ": a new approach"
            self._pusher = None
            self.phase, self._approach, self._u, self._bad = "approach", None, None, []
            self._planned_at = -np.inf
            self.progress.reset()
            self._stuck = 0
        fields.update(alpha_theta=0.0, steer_active=False, n_obstacles=0)
        return self._scripted(u, phase="push", note=note, **fields)

    def _draw_step(self, obs: Observation, **fields: Any) -> Command | None:
        """The draw's command while one runs, else None. A pending draw (its approach
        done, the paper's MPC enveloping toward the wall) starts when the robots are
        level with p_t, or after half ``deadlock_time``, if :meth:`_can_descend`; after
        ``deadlock_time`` without, it is a dead-lock, and no draw is tried again in this
        entry into the stage."""
        g, note = self.guidance, ""
        if self._draw_d is not None and self.phase == "envelop":
            p_t = fields["p_t"]
            level = float(((obs.chi - p_t) @ self._draw_d).max())
            waited = obs.t - self._draw_since
            if level > 0.01 and waited < 0.5 * g.deadlock_time:
                return None
            plan = self._plan_draw(obs)
            if plan is None or not self._can_descend(obs, plan):
                if waited >= g.deadlock_time:
                    # the robots cannot get beside the object: a dead-lock, and no more
                    # draws from here
                    self.deadlocks.append({"t": obs.t, "phase": "envelop"})
                    self._draw_d, self._draw_tries = None, self.DRAWS
                    if self._u is not None:
                        self._bad.append(self._u)
                    self.phase, self._approach = "approach", None
                    self.progress.reset()
                return None
            self._start_draw(obs, plan)
        if self._drawer is None:
            return None
        if obs.t == self.draws[-1]["t"]:
            note = "beside the object: draw it off the wall"
        u = self._drawer.command(obs.t, obs.robots)
        if self._drawer.done:
            failed = self._drawer.failed
            self.draws[-1].update(t_end=obs.t, failed=failed)
            note = f"the draw stopped at its {failed}" if failed else "drawn off"
            self._drawer = None
            self.phase, self._approach, self._u, self._bad = "approach", None, None, []
            self._planned_at = -np.inf
            self.progress.reset()
            note += ": a new approach"
        fields.update(alpha_theta=0.0, steer_active=False, n_obstacles=0)
        return self._scripted(u, phase="draw", note=note, **fields)

    def _transport_direction(self, scene, p_t: np.ndarray, T_z: np.ndarray) -> np.ndarray:  # noqa: ANN001
        """The direction the transport will first take: along its route from the object,
        0.3 m out (straight to T_z when there is no route)."""
        g = self.guidance
        tree = scene.tree(p_t, g.footprint_transport, within=0.3)
        route = None if tree is None else tree[1](T_z)
        if route is not None:
            guide = Guide(g.footprint_transport, g.resolution, 0.3)
            guide.route, guide.goal = route, T_z
            ahead = guide.point_at(0.3)
        else:
            ahead = T_z
        d = ahead - p_t
        return d / max(np.linalg.norm(d), 1e-9)

    def _carrot(self, p_v: np.ndarray) -> np.ndarray:
        """The carrot of the approach's route, in sight of p_v for the route's footprint."""
        return self.guide.carrot(p_v, self._route_map, self.guide.radius_used)

    def _target(self, obs: Observation, p_v: np.ndarray, p_t: np.ndarray, r_t: float, theta: float):
        """The phase now, the point (9) draws p_v to, the object margin of (15) and a
        note of what changed."""
        g, s = self.guidance, self.settings
        note = ""
        if not g.enabled:
            return p_t, s.object_margin, note
        if self.phase == "approach":
            stale = obs.t - self._planned_at > g.replan_period or (
                self._approach is not None and self.guide.deviation(p_v) > g.off_route
            )
            if self._approach is None or stale:
                only = None if self._draw_d is None else -self._draw_d
                choice = self._choose_approach(obs, p_v, p_t, r_t, only)
                self._planned_at = obs.t
                if choice is None and self._draw_d is None:
                    d = self._draw_way(obs)
                    choice = None if d is None else self._choose_approach(obs, p_v, p_t, r_t, -d)
                    if choice is not None:
                        self._draw_d, self._draw_tries = d, self._draw_tries + 1
                        note = "no approach pose has room: first draw the object off the wall"
                if choice is None and self._draw_d is None:
                    choice = self._choose_approach(obs, p_v, p_t, r_t, beside=False)
                    if choice is not None and self._approach is None:
                        note = (
                            "no approach pose has room as configured: approach where the "
                            "system fits, without the room beside the object"
                        )
                if choice is None:
                    self.phase, self._draw_d = "envelop", None  # the paper's MPC
                    return p_t, s.object_margin, "no approach pose has room: envelop directly"
                if self._u is None or choice[0] @ self._u < 1.0 - 1e-9:
                    self._nudged = 0
                self._u, self._approach = choice
            A = self._approach
            if np.linalg.norm(p_v - A) <= g.approach_tolerance and theta <= g.approach_theta:
                self.phase = "envelop"
                self.progress.reset()
                self._draw_since = obs.t
                note = "at the approach point: envelop"
            else:
                if self.progress.update(obs.t, self.guide.remaining(p_v)):
                    self.deadlocks.append({"t": obs.t, "phase": "approach"})
                    if np.linalg.norm(p_v - A) <= g.approach_tolerance:
                        # at A, the open side held short of approach_theta: the steer
                        # term of the enveloping turns it from here
                        self.phase, self._draw_since = "envelop", obs.t
                        self.progress.reset()
                        return p_t, s.object_margin, "dead-lock at the approach point: envelop"
                    carrot = self._carrot(p_v)
                    if (
                        self._still(self.STILL_TIME)
                        and self._nudged < self.NUDGES
                        and self._start_nudge(obs, carrot)
                    ):
                        self.progress.reset()
                        return (
                            carrot,
                            g.approach_margin,
                            "dead-lock standing still: a nudge toward the carrot",
                        )
                    self._bad.append(self._u)
                    self._approach, self._draw_d = None, None  # a draw's approach too
                    self.progress.reset()
                    return carrot, g.approach_margin, "dead-lock: a new approach"
                return self._carrot(p_v), g.approach_margin, note
        # enveloping: p_v to p_t (a pending draw has its own patience, see _draw_step)
        if self._draw_d is None and self.progress.update(obs.t, float(np.linalg.norm(p_v - p_t))):
            self.deadlocks.append({"t": obs.t, "phase": "envelop"})
            self.progress.reset()
            if theta <= s.done_theta and loop_depth(obs) >= -MOUTH_DEPTH:
                self._mouth = True
                return p_t, s.object_margin, "dead-lock with the object in the loop's mouth"
            self._stuck += 1
            if self._start_push(obs):
                return p_t, s.object_margin, "dead-lock in a pocket: push the object along the wall"
            if self._u is not None:
                self._bad.append(self._u)
            self.phase, self._approach = "approach", None
            return p_t, s.object_margin, "dead-lock: back to an approach"
        return p_t, s.object_margin, note

    def step(self, obs: Observation) -> Command:
        """The command for the next control period."""
        s, m = self.settings, self.m
        relabelled = ""
        if (
            self.guidance.enabled
            and self.phase == "approach"
            and folded(self.labels.view(obs), FOLD)
        ):
            # the tube lies on the open side: swap the robots' labels, and start the
            # approach again from what the controller learnt under the old ones
            self.labels.swapped = not self.labels.swapped
            MPCController.reset(self)
            self._approach, self._u, self._planned_at = None, None, -np.inf
            self.progress.reset()
            relabelled = "the tube folded onto the open side: robots relabelled"
        obs = self.labels.view(obs)
        stale = self._stale(obs)
        if not stale:
            self._learn(obs, _measured(obs).reshape(-1))
        obs = self._ahead(obs, "markers")
        predicted = self._plan_ahead("markers")
        q = fill_markers(obs.markers, obs.chi, predicted)
        p_t, r_t = object_circle(obs)
        chi = obs.chi
        p_v = virtual_center(chi, q)
        distance = float(np.linalg.norm(p_v - p_t))
        theta = relative_orientation(p_t, chi, q, use_eq10=True)
        if stale:
            return self._stale_stop(
                p_t=p_t,
                r_t=r_t,
                distance=distance,
                theta=theta,
                alpha_theta=0.0,
                steer_active=distance < s.d_a,
                n_obstacles=0,
                phase=self.phase,
            )
        self._track(obs)
        drawn = self._draw_step(obs, p_t=p_t, r_t=r_t, distance=distance, theta=theta)
        if drawn is not None:
            return drawn
        nudged = self._nudge_step(obs, p_t=p_t, r_t=r_t, distance=distance, theta=theta)
        if nudged is not None:
            return nudged
        pushed = self._push_step(obs, p_t=p_t, r_t=r_t, distance=distance, theta=theta)
        if pushed is not None:
            return pushed
        target, margin, note = self._target(obs, p_v, p_t, r_t, theta)
        note = "; ".join(x for x in (relabelled, note) if x)
        steer = distance < s.d_a or (self.phase == "approach" and self.guidance.enabled)
        # the approach turns the open side to its direction u, wherever the route goes
        facing = self._u if self.phase == "approach" else None
        res, fallback = None, ""
        a_theta = self.last.alpha_theta if self.last else 0.0
        n_obs = self.last.n_obstacles if self.last else 0
        solved = self._due() or bool(note)
        if solved:
            J = self.estimator.J
            a_theta = 0.0
            if steer:
                M = (m - 1) // 2
                g_d = terms.grad_F_d(chi, q, target, s.K_d, J, m)
                g_t = terms.grad_F_theta(chi, q[M], p_t, J, m, facing)
                a_theta = terms.alpha_theta(s.alpha_d, g_d, g_t)
            points = np.vstack([chi[0], q, chi[1]])
            obstacles = self.problem.avoidance.feedback(points, obs.obstacles)
            n_obs = len(obstacles)

            walls = {} if self.phase == "approach" else {"alpha_w": 0.0}
            explore = self._explore(obs.t)

            def solve(weights: dict[str, float] | None) -> MPCResult:
                return self.problem.solve(
                    obs.robots,
                    q,
                    J,
                    p_t,
                    r_t + margin,
                    obstacles,
                    alpha_theta=a_theta if weights is None else 0.0,
                    steer_active=steer and weights is None,
                    weights={**(weights or {}), **walls} or None,
                    warm=self._plan,
                    shift=self._plan_index,
                    target=target,
                    explore=explore and weights is None,
                    facing=facing,
                )

            res, fallback = self._solve_with_fallbacks(solve)
        return self._record(
            solved,
            res,
            fallback,
            "markers",
            p_t=p_t,
            r_t=r_t,
            distance=distance,
            theta=theta,
            alpha_theta=a_theta,
            steer_active=steer,
            n_obstacles=n_obs,
            phase=self.phase,
            target=target,
            note=note,
        )


def _measured(obs: Observation) -> np.ndarray:
    """The markers of this observation that were measured: NaN rows for those that a
    camera's tracker predicted (``age["marker_j"]`` above the frame's)."""
    q = np.array(obs.markers, dtype=float)
    for j in range(len(q)):
        if not measured(obs, (f"marker_{j + 1}",)):
            q[j] = np.nan
    return q
