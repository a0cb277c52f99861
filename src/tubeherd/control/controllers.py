"""Closed-loop controllers: an ``Observation`` in, a command ``[v1, w1, v2, w2]`` out.

Each controller holds its MPC problem (built once), its online Jacobian estimator
and its last plan. Every control period it feeds the estimator with the motion
observed since the previous period; every N_s periods (``control_steps``) it
solves its MPC from the current observation, warm-started from the previous plan
shifted by N_s, and then applies the plan's inputs one per period (the paper's
section IV-A). It never sees the simulator: only what a camera gives.

A failed solve never stops a run. The fallback chain, each case counted in
:class:`SolverStats`:

1. a solve that stopped early (iteration or time limit) with a feasible iterate
   (constraint violation <= 1e-6) is used as it is ("suboptimal");
2. else apply the previous plan for at most N_s more periods ("plan"; further into
   an old plan the open-loop prediction is not to be trusted);
3. else re-solve without the lower-weight task terms (the paper's remark on
   infeasibility: F_d and F_theta are dropped, the safety terms F_t and F_o and
   the input term stay) ("retry");
4. else command a safe stop, all zeros ("stop").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tubeherd import avoidance
from tubeherd.config import Controller, Scenario
from tubeherd.control import costs
from tubeherd.control.ocp import EnvelopingProblem, MPCResult, TransportProblem
from tubeherd.estimation import make_estimator, marker_prior, object_prior
from tubeherd.geometry import (
    convex_hull,
    minimum_enclosing_circle,
    point_polygon_distance,
    polygon_distance,
)
from tubeherd.system import relative_orientation, virtual_center
from tubeherd.types import Observation, Rect


@dataclass
class SolverStats:
    """Counts and times of the solves of one controller over a run.

    ``n_solves`` counts every solver call (retries included); ``failures`` the first
    solves of a period that did not converge, each then handled by exactly one of
    ``suboptimal``, ``plan_fallbacks``, a retry (``retries``; ``retries_ok`` of them
    usable) or, when the retry failed too, ``safe_stops``."""

    n_solves: int = 0
    failures: int = 0
    suboptimal: int = 0
    retries: int = 0
    retries_ok: int = 0
    plan_fallbacks: int = 0
    safe_stops: int = 0
    solve_times: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)

    @property
    def fallbacks(self) -> int:
        return self.retries_ok + self.plan_fallbacks + self.safe_stops

    def merge(self, other: SolverStats) -> SolverStats:
        return SolverStats(
            self.n_solves + other.n_solves,
            self.failures + other.failures,
            self.suboptimal + other.suboptimal,
            self.retries + other.retries,
            self.retries_ok + other.retries_ok,
            self.plan_fallbacks + other.plan_fallbacks,
            self.safe_stops + other.safe_stops,
            self.solve_times + other.solve_times,
            self.iterations + other.iterations,
        )


@dataclass(frozen=True)
class StepRecord:
    """What a controller did in one control period (for the run log).

    Attributes:
        command: the command applied.
        solved: whether an MPC solve ran this period.
        result: that solve's result (the accepted one, after any retry).
        fallback: "", "suboptimal", "plan", "retry" or "stop".
        p_t, r_t: object centre and radius (minimum enclosing circle).
        distance: ||p_v - p_t|| (enveloping) or ||p_t - T_z|| (transport).
        theta: relative orientation (5) with r_2 from (10).
        alpha_theta: the weight from (11) used by the last solve (enveloping).
        steer_active: whether the steer term was on.
        n_obstacles: obstacles within range at the last solve.
        predicted: the controller's prediction of the next observation's markers
            (enveloping, (m, 2)) or object centre (transport, (2,)), or None.
        excitation: the estimator's excitation measure.
    """

    command: np.ndarray
    solved: bool
    result: MPCResult | None
    fallback: str
    p_t: np.ndarray
    r_t: float
    distance: float
    theta: float
    alpha_theta: float
    steer_active: bool
    n_obstacles: int
    predicted: np.ndarray | None
    excitation: float


def _problem_args(scenario: Scenario, n_obstacles: int, solver: str | None) -> dict:
    """The constructor arguments both MPC problems take from a scenario."""
    return {
        "controller": _tightened(scenario),
        "robots": scenario.robots,
        "arena": _inner_arena(scenario),
        "n_obstacles": n_obstacles,
        "solver": solver,
        "dt": scenario.simulation.control_period,
    }


def _tightened(scenario: Scenario) -> Controller:
    """The controller settings with the robot-distance range (7e)/(22d) tightened by
    ``distance_margin`` on both sides, so that the real robots, which follow the plan
    with some lag, stay within the scenario's range."""
    c = scenario.controller
    lo, hi = c.robot_distance
    g = c.distance_margin
    return c.model_copy(update={"robot_distance": (lo + g, hi - g)})


def _inner_arena(scenario: Scenario) -> Rect:
    """The arena less ``controller.wall_margin`` on every side: the bounds of (7c)-(7d),
    (22c) and (22e), so that the robots' rims and the tube stop short of the walls."""
    a, g = scenario.arena.rect, scenario.controller.wall_margin
    return Rect(a.xmin + g, a.ymin + g, a.xmax - g, a.ymax - g)


def _usable(res: MPCResult) -> bool:
    """A non-converged result whose iterate is feasible and finite."""
    return bool(
        res.constraint_violation <= 1e-6
        and np.isfinite(res.objective)
        and np.all(np.isfinite(res.inputs))
    )


def object_circle(obs: Observation) -> tuple[np.ndarray, float]:
    """p_t and r_t: centre and radius of the minimum enclosing circle of the objects."""
    return minimum_enclosing_circle(obs.object_outline)


def fill_markers(q: np.ndarray, chi: np.ndarray, fallback: np.ndarray | None) -> np.ndarray:
    """Markers with NaN rows (occluded) replaced by ``fallback`` rows (a prediction),
    else by the geometric prior: a blend of the robot positions."""
    q = np.array(q, dtype=float)
    bad = ~np.all(np.isfinite(q), axis=1)
    if np.any(bad):
        if fallback is not None and np.all(np.isfinite(fallback[bad])):
            q[bad] = fallback[bad]
        else:
            m = len(q)
            s = np.arange(1, m + 1) / (m + 1)
            blend = (1 - s)[:, None] * chi[0] + s[:, None] * chi[1]
            q[bad] = blend[bad]
    return q


class _MPCController:
    """Shared loop of both controllers: estimator, re-solve every N_s, fallbacks."""

    problem: EnvelopingProblem | TransportProblem

    def __init__(self, scenario: Scenario, estimator_prior: np.ndarray) -> None:
        self.scenario = scenario
        c = scenario.controller
        self.N_s = c.control_steps
        self.estimator = make_estimator(
            c.estimator.kind, estimator_prior, window=c.estimator.window, ridge=c.estimator.ridge
        )
        self.stats = SolverStats()
        self._plan: MPCResult | None = None
        self._plan_index = 0
        self._prev: Observation | None = None
        self._prev_points: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the estimate and the plan (a new stage); the solver statistics stay, so
        that they cover the whole run."""
        self.estimator.reset()
        self._plan, self._plan_index, self._prev, self._prev_points = None, 0, None, None
        self.last = None

    def _learn(self, obs: Observation, points: np.ndarray) -> None:
        """Feed the estimator with the motion since the previous observation."""
        if self._prev is not None and self._prev_points is not None:
            self.estimator.update(points - self._prev_points, obs.psi - self._prev.psi)
        self._prev, self._prev_points = obs, points

    def _solve_with_fallbacks(self, solve) -> tuple[MPCResult | None, str]:  # noqa: ANN001
        """Run ``solve(weights)``; on failure walk the fallback chain."""
        res = solve(None)
        self._count(res)
        if res.success:
            return res, ""
        self.stats.failures += 1
        if _usable(res):
            self.stats.suboptimal += 1
            return res, "suboptimal"
        if self._plan is not None and self._plan_index < min(2 * self.N_s, len(self._plan.inputs)):
            self.stats.plan_fallbacks += 1
            return None, "plan"
        retry = solve(self._retry_weights())
        self._count(retry)
        self.stats.retries += 1
        if retry.success or _usable(retry):
            self.stats.retries_ok += 1
            return retry, "retry"
        self.stats.safe_stops += 1
        return None, "stop"

    def _count(self, res: MPCResult) -> None:
        self.stats.n_solves += 1
        self.stats.solve_times.append(res.solve_time)
        self.stats.iterations.append(res.iterations)

    def _retry_weights(self) -> dict[str, float]:
        raise NotImplementedError

    def _next_input(self, res: MPCResult | None, fallback: str) -> np.ndarray:
        if res is not None:
            self._plan, self._plan_index = res, 0
        if fallback == "stop" or self._plan is None:
            self._plan = None
            return np.zeros(4)
        u = self._plan.inputs[self._plan_index]
        self._plan_index += 1
        return np.array(u, dtype=float)

    def _record(
        self, solved: bool, res: MPCResult | None, fallback: str, predicted: str, **fields
    ) -> np.ndarray:
        """The command of this period, kept with the period's :class:`StepRecord` in
        ``last``; ``predicted`` names the plan's quantity predicted for the next
        observation ("markers" or "p_t")."""
        u = self._next_input(res, fallback)
        self.last = StepRecord(
            command=u,
            solved=solved,
            result=res,
            fallback=fallback,
            predicted=self._plan_ahead(predicted),
            excitation=self.estimator.excitation,
            **fields,
        )
        return u

    def _plan_ahead(self, name: str) -> np.ndarray | None:
        """The current plan's prediction (``markers`` or ``p_t``) for the next period."""
        seq = None if self._plan is None else getattr(self._plan, name)
        return None if seq is None or self._plan_index >= len(seq) else seq[self._plan_index]

    def _due(self) -> bool:
        return (
            self._plan is None
            or self._plan_index >= self.N_s
            or self._plan_index >= len(self._plan.inputs)
        )


class EnvelopingController(_MPCController):
    """Problem 1 in closed loop (section III-A): drive p_v to p_t and theta to 0 without
    touching the object, avoiding obstacles with the max-margin term (or APF)."""

    def __init__(self, scenario: Scenario, *, n_obstacles: int = 4, solver: str | None = None):
        m = scenario.tube.markers
        super().__init__(scenario, marker_prior(m))
        self.m = m
        self.settings = scenario.controller.envelop
        self.problem = EnvelopingProblem(m=m, **_problem_args(scenario, n_obstacles, solver))
        self.last: StepRecord | None = None

    def errors(self, obs: Observation) -> tuple[float, float]:
        """The two targets of Problem 1: ||p_v - p_t|| (3) and theta (5) with r_2 from (10)."""
        p_t, _ = object_circle(obs)
        q = fill_markers(obs.markers, obs.chi, None)
        dist = float(np.linalg.norm(virtual_center(obs.chi, q) - p_t))
        return dist, relative_orientation(p_t, obs.chi, q, use_eq10=True)

    def done(self, distance: float, theta: float) -> bool:
        """Enveloping is complete: ||p_v - p_t|| and theta (from :meth:`errors`) within
        their thresholds."""
        return distance <= self.settings.done_distance and theta <= self.settings.done_theta

    def _retry_weights(self) -> dict[str, float]:
        s = self.settings
        return {"alpha_u": s.alpha_u, "alpha_d": 0.0, "alpha_t": s.alpha_t, "alpha_o": s.alpha_o}

    def step(self, obs: Observation) -> np.ndarray:
        """The command for the next control period."""
        s, m = self.settings, self.m
        predicted = self._plan_ahead("markers")
        q = fill_markers(obs.markers, obs.chi, predicted)
        self._learn(obs, obs.markers.reshape(-1))
        p_t, r_t = object_circle(obs)
        chi = obs.chi
        p_v = virtual_center(chi, q)
        distance = float(np.linalg.norm(p_v - p_t))
        theta = relative_orientation(p_t, chi, q, use_eq10=True)
        steer = distance < s.d_a
        res, fallback, a_theta, n_obs = None, "", self.last.alpha_theta if self.last else 0.0, 0
        solved = self._due()
        if solved:
            J = self.estimator.J
            a_theta = 0.0
            if steer:
                M = (m - 1) // 2
                g_d = costs.grad_F_d(chi, q, p_t, s.K_d, J, m)
                g_t = costs.grad_F_theta(chi, q[M], p_t, J, m)
                a_theta = costs.alpha_theta(s.alpha_d, g_d, g_t)
            obstacles = self._obstacle_feedback(chi, q, obs)
            n_obs = len(obstacles)

            def solve(weights):  # noqa: ANN001, ANN202
                return self.problem.solve(
                    obs.robots,
                    q,
                    J,
                    p_t,
                    r_t + s.object_margin,
                    obstacles,
                    alpha_theta=a_theta if weights is None else 0.0,
                    steer_active=steer and weights is None,
                    weights=weights,
                    warm=self._plan,
                    shift=self._plan_index,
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
        )

    def _obstacle_feedback(self, chi: np.ndarray, q: np.ndarray, obs: Observation) -> list:
        """Per nearby obstacle, the max-margin hyperplane (16) between conv = {chi_1, q_1..q_m,
        chi_2} and it, or (APF) the obstacle's points closest to each system point; the
        nearest ``n_obstacles`` of them."""
        points = np.vstack([chi[0], q, chi[1]])
        return _obstacle_feedback(points, obs, self.scenario, self.problem.n_obstacles)


class TransportController(_MPCController):
    """Problem 2 in closed loop (section III-B): drag the object's centre p_t to the
    receptacle's centre T_z under the pulling constraint (22f)."""

    def __init__(self, scenario: Scenario, *, n_obstacles: int = 4, solver: str | None = None):
        super().__init__(scenario, object_prior())
        self.settings = scenario.controller.transport
        self.problem = TransportProblem(**_problem_args(scenario, n_obstacles, solver))
        self.last: StepRecord | None = None

    def _retry_weights(self) -> dict[str, float]:
        s = self.settings
        return {"alpha_u": s.alpha_u, "alpha_d": 0.0, "alpha_o": s.alpha_o}

    def step(self, obs: Observation) -> np.ndarray:
        p_t, r_t = object_circle(obs)
        self._learn(obs, p_t)
        T_z = obs.receptacle.center
        q = fill_markers(obs.markers, obs.chi, None)
        theta = relative_orientation(p_t, obs.chi, q, use_eq10=True)
        res, fallback, n_obs = None, "", 0
        solved = self._due()
        if solved:
            points = np.vstack([obs.chi[0], p_t, obs.chi[1]])
            obstacles = _obstacle_feedback(points, obs, self.scenario, self.problem.n_obstacles)
            n_obs = len(obstacles)
            J_t = self.estimator.J

            def solve(weights):  # noqa: ANN001, ANN202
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
        return self._record(
            solved,
            res,
            fallback,
            "p_t",
            p_t=p_t,
            r_t=r_t,
            distance=float(np.linalg.norm(p_t - T_z)),
            theta=theta,
            alpha_theta=0.0,
            steer_active=False,
            n_obstacles=n_obs,
        )


def object_in_loop(obs: Observation, p_t: np.ndarray, r_t: float) -> bool:
    """Whether the object's centre lies within the tube's loop: inside (or within r_t of)
    the convex polygon {chi_1, q_1..q_m, chi_2}. False means it escaped."""
    q = fill_markers(obs.markers, obs.chi, None)
    hull = convex_hull(np.vstack([obs.chi[0], q, obs.chi[1]]))
    return point_polygon_distance(p_t, hull) <= r_t


def _obstacle_feedback(
    points: np.ndarray, obs: Observation, scenario: Scenario, slots: int
) -> list:
    c = scenario.controller
    if not obs.obstacles or slots == 0:
        return []
    near = avoidance.nearby_obstacles(points, obs.obstacles, c.obstacle_range)
    if not near:
        return []
    if c.avoidance == "apf":
        dist = [polygon_distance(points, obs.obstacles[i]) for i in near]
        order = [near[k] for k in np.argsort(dist)[:slots]]
        closest = avoidance.closest_obstacle_points(points, [obs.obstacles[i] for i in order])
        return list(closest)
    planes = [avoidance.max_margin_hyperplane(points, obs.obstacles[i]) for i in near]
    planes.sort(key=lambda h: h.margin)
    return [(h.w, h.b) for h in planes[:slots]]
