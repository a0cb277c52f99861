"""The closed loop of an MPC stage: an ``Observation`` in, a ``Command`` out.

A stage controller (:mod:`tubeherd.control.stages`) holds its MPC problem (built
once), its online Jacobian estimator and its last plan. Every control period it feeds
the estimator with the motion observed since the previous period; every N_s periods
(``control_steps``) it solves its MPC from the current observation, warm-started from
the previous plan shifted by N_s, and then applies the plan's inputs one per period
(the paper's section IV-A). It never sees the simulator: only what a camera gives.

A failed solve never stops a run. The fallback chain, each case counted in
:class:`SolverStats` and every solver call timed in the period's record:

1. a solve that stopped early (iteration or time limit) with a feasible iterate
   (constraint violation <= 1e-6) is used as it is ("suboptimal");
2. else apply the previous plan while it has inputs left within 2 N_s periods of its
   solve ("plan"; further into an old plan the open-loop prediction is not to be
   trusted);
3. else re-solve without the lower-weight task terms (the paper's remark on
   infeasibility: F_d and F_theta are dropped, the safety terms F_t and F_o and the
   input term stay) ("retry");
4. else command a safe stop, all zeros ("stop"). From the ``HOLD_AFTER``-th stop in a
   row on, the stop is held until the next solve of the cadence, N_s periods on, and
   twice as long with each further stop, up to 4 N_s: the failures that last are
   repeated at every period from where the robots stand (a transport wedged among
   obstacles failed twice in each of 1,294 periods), while every run of stops that
   ended in the standard suite was at most 9 periods long, and holding from the
   first stop slowed three of their recoveries by 12-77 s.

Without a plan (a stop, held or not), a robot the tube dragged beyond its bound (22c)
is not left standing: :func:`~tubeherd.control.shield.unpin` takes it back inside
(the period's note says so, ``unpins`` counts the periods), since its problem is
infeasible until it is; once it is inside, a held stop ends and the next period solves.

Every command then goes through the shield (:mod:`tubeherd.control.shield`).

Whatever the solver, the robots are stopped while their observed poses are older than
``controller.stale_limit`` (a camera that lost their tags: ``Observation.age``); the
plan is then dropped and the estimator learns nothing across the gap ("stale").

A late frame (``age["frame"] > 0``: a camera that lags) teaches the estimator as any
other, and is then brought forward to the present before the stage uses it
(``controller.latency_compensation``): the robots by the unicycle model (1) under the
commands sent since the frame (:class:`CommandHistory`, shared by a mission's stages),
the markers or the object by the estimated Jacobian, q + J (psi_now - psi_frame) as in
(2) and (6).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from tubeherd.control.mpc.transcription import MPCResult
from tubeherd.control.shield import shield, unpin
from tubeherd.core import Command, Observation, Rect
from tubeherd.model.estimation import JacobianEstimator, make_estimator
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.model.kinematics import R_R, unicycle_step
from tubeherd.scenario.schema import ControllerSettings, Scenario

__all__ = [
    "FEASIBLE",
    "CommandHistory",
    "Labels",
    "MPCController",
    "SolveRecord",
    "SolverStats",
    "StepRecord",
    "fill_markers",
    "folded",
    "inner_arena",
    "measured",
    "object_circle",
    "tightened",
]

#: Largest constraint violation of an early-stopped iterate that is still used, 1.
FEASIBLE = 1e-6

#: Safe stops in a row from which a stop is held (see the fallback chain), count.
HOLD_AFTER = 10


@dataclass
class SolverStats:
    """Counts and times of the solves of one controller over a run.

    ``n_solves`` counts every solver call (retries included), and ``solve_times`` and
    ``iterations`` hold one entry per call; ``failures`` the first solves of a period
    that did not converge, each then handled by exactly one of ``suboptimal``,
    ``plan_fallbacks``, a retry (``retries``; ``retries_ok`` of them usable) or, when
    the retry failed too, ``safe_stops``. ``restarts`` counts the solves followed by a
    second one from the pursuit guess, ``restarts_kept`` those whose second plan won;
    ``explorations`` the solves of a standstill followed by one from every pursuit
    guess (their calls' iterations in ``exploration_iterations``, apart from the
    periods' solves above), ``explorations_kept`` those where one of these won;
    ``shielded`` the commands the shield changed (:mod:`tubeherd.control.shield`);
    ``unpins`` the periods without a plan that took a robot back inside its bound."""

    n_solves: int = 0
    failures: int = 0
    suboptimal: int = 0
    retries: int = 0
    retries_ok: int = 0
    plan_fallbacks: int = 0
    safe_stops: int = 0
    stale_stops: int = 0
    restarts: int = 0
    restarts_kept: int = 0
    explorations: int = 0
    explorations_kept: int = 0
    shielded: int = 0
    unpins: int = 0
    solve_times: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)
    exploration_iterations: list[int] = field(default_factory=list)

    @property
    def fallbacks(self) -> int:
        return self.retries_ok + self.plan_fallbacks + self.safe_stops

    def merge(self, other: SolverStats) -> SolverStats:
        return SolverStats(
            **{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)}
        )


@dataclass(frozen=True)
class SolveRecord:
    """One solver call: whether it converged, its status, iterations and wall time (s)."""

    success: bool
    status: str
    iterations: int
    solve_time: float


@dataclass(frozen=True)
class StepRecord:
    """What a controller did in one control period (for the run log).

    Attributes:
        command: the command applied.
        solved: whether an MPC solve ran this period.
        result: that solve's result (the accepted one, after any retry), or None.
        attempts: every solver call of the period, accepted or not.
        fallback: "", "suboptimal", "plan", "retry", "stop" or "stale" (stopped: the
            robots' poses were older than ``controller.stale_limit``).
        p_t, r_t: object centre and radius (minimum enclosing circle).
        distance: ||p_v - p_t|| (enveloping) or ||p_t - T_z|| (transport).
        theta: relative orientation (5) with r_2 from (10).
        alpha_theta: the weight from (11) used by the last solve (enveloping).
        steer_active: whether the steer term was on.
        n_obstacles: obstacles within range at the last solve.
        predicted: the controller's prediction of the next observation's markers
            (enveloping, (m, 2)) or object centre (transport, (2,)), or None.
        excitation: the estimator's excitation measure.
        phase: the stage's phase (``approach``, ``envelop``, ``transport``), for guidance.
        target: the point the distance term (9) or (23) drew to this period (the
            carrot of the route, the approach point, p_t or T_z).
        note: what happened this period beyond the plan (a dead-lock, a replan).
    """

    command: np.ndarray
    solved: bool
    result: MPCResult | None
    attempts: tuple[SolveRecord, ...]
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
    phase: str = ""
    target: np.ndarray | None = None
    note: str = ""


def tightened(c: ControllerSettings) -> ControllerSettings:
    """The settings with the robot-distance range (7e)/(22d) tightened by
    ``distance_margin`` on both sides, so that the real robots, which follow the plan
    with some lag, stay within the scenario's range."""
    lo, hi = c.robot_distance
    g = c.distance_margin
    return c.model_copy(update={"robot_distance": (lo + g, hi - g)})


def inner_arena(scenario: Scenario) -> Rect:
    """The arena less ``controller.wall_margin`` on every side: the bounds of (7c)-(7d),
    (22c) and (22e), so that the robots' rims and the tube stop short of the walls."""
    return scenario.arena.rect.shrunk(scenario.controller.wall_margin)


def object_circle(obs: Observation) -> tuple[np.ndarray, float]:
    """p_t and r_t: centre and radius of the minimum enclosing circle of the objects.

    The loop asks for it several times per observation (the stages' tests, the step, the
    log): the last few observations' circles are kept (the centre is read-only)."""
    hit = _CIRCLES.get(id(obs))
    if hit is not None and hit[0]() is obs:
        return hit[1]
    p_t, r_t = minimum_enclosing_circle(obs.object_outline)
    p_t.flags.writeable = False
    if len(_CIRCLES) >= 8:
        _CIRCLES.pop(next(iter(_CIRCLES)))
    _CIRCLES[id(obs)] = (weakref.ref(obs), (p_t, r_t))
    return p_t, r_t


#: id(observation) -> (a weak reference to it, its circle): the cache of object_circle.
_CIRCLES: dict[int, tuple[weakref.ref, tuple[np.ndarray, float]]] = {}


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


@dataclass
class Labels:
    """Which of the two robots the stage controllers call robot 1, shared by a mission's
    stages. The system's open side is R_r (chi_1 - chi_2) (section II), the side away
    from the tube: when the tube has folded onto it, swapping the robots' labels (and
    the markers' order) turns the open side back away from the tube."""

    swapped: bool = False

    def view(self, obs: Observation) -> Observation:
        """The observation as the controllers see it."""
        if not self.swapped:
            return obs
        m = len(obs.markers)
        age = dict(obs.age)
        for a, b in (
            ("robot_1", "robot_2"),
            *((f"marker_{j + 1}", f"marker_{m - j}") for j in range(m // 2)),
        ):
            if a in age or b in age:
                age[a], age[b] = obs.age.get(b, 0.0), obs.age.get(a, 0.0)
        return replace(
            obs, robots=obs.robots[::-1].copy(), markers=obs.markers[::-1].copy(), age=age
        )

    def inputs(self, u: np.ndarray) -> np.ndarray:
        """Inputs [v1, w1, v2, w2] (rows of them) from the controllers' labels to the
        robots' own, or back."""
        u = np.asarray(u, dtype=float)
        return u[..., [2, 3, 0, 1]] if self.swapped else u

    def markers(self, q: np.ndarray | None) -> np.ndarray | None:
        """Markers (m, 2) from the controllers' order to the observation's, or back."""
        return q[::-1].copy() if self.swapped and q is not None else q


@dataclass
class CommandHistory:
    """The commands sent to the robots (in the robots' own order), each with the time
    from which it was applied, shared by a mission's stages: what a late frame is
    brought forward with."""

    sent: list[tuple[float, np.ndarray]] = field(default_factory=list)
    keep: float = 5.0  #: s of history kept

    def add(self, t: float, u: np.ndarray) -> None:
        self.sent.append((float(t), np.asarray(u, dtype=float)))
        while self.sent and self.sent[0][0] < t - self.keep:
            self.sent.pop(0)

    def robots_at(self, robots: np.ndarray, t0: float, t1: float) -> np.ndarray:
        """The poses at ``t1`` of robots at ``robots`` (2, 3) at ``t0``: eq. (1) under the
        commands held over [t0, t1) (each from its time to the next one's; zero before
        the first)."""
        p = np.array(robots, dtype=float)
        times = [t for t, _ in self.sent] + [np.inf]
        for (t, u), t_next in zip(self.sent, times[1:], strict=True):
            dt = min(t_next, t1) - max(t, t0)
            if dt > 1e-12:
                p = unicycle_step(p, u, dt)
        return p


def folded(obs: Observation, tolerance: float) -> bool:
    """Whether the tube has folded onto the open side: its middle marker q_M lies more
    than ``tolerance`` on the side R_r (chi_1 - chi_2) of the robots' chord."""
    chi, q = obs.chi, obs.markers
    q_M = q[(len(q) - 1) // 2]
    n = R_R @ (chi[0] - chi[1])
    length = float(np.linalg.norm(n))
    if not np.all(np.isfinite(q_M)) or length < 1e-9:
        return False
    return bool((q_M - chi.mean(axis=0)) @ n / length > tolerance)


def measured(obs: Observation, parts: tuple[str, ...]) -> bool:
    """Whether the ``parts`` (names of ``Observation.age``) were measured in this frame:
    none older than the frame itself (a tracker's prediction across a lost tag is)."""
    frame = obs.age.get("frame", 0.0)
    return all(obs.age.get(k, 0.0) <= frame + 1e-9 for k in parts)


def _usable(res: MPCResult) -> bool:
    """A non-converged result whose iterate is feasible and finite."""
    return bool(
        res.constraint_violation <= FEASIBLE
        and np.isfinite(res.objective)
        and np.all(np.isfinite(res.inputs))
    )


class MPCController:
    """The loop every MPC stage shares: estimator, re-solve every N_s, fallbacks.

    A stage subclass sets ``name``, ``outcome`` and ``problem`` and implements
    :meth:`step` (calling :meth:`_learn`, :meth:`_due`, :meth:`_solve_with_fallbacks`
    and :meth:`_record`), :meth:`done`, :meth:`regress` and :meth:`_retry_weights`.
    """

    name: str
    outcome: str
    problem: Any

    #: A standstill (:meth:`_still`): neither robot moved ``STILL_MOTION`` m in a time.
    STILL_MOTION = 0.005
    #: The poses kept for :meth:`_still`, s.
    TRAIL_TIME = 5.0
    #: Still this long, a solve explores (at most once in this time): it is solved again
    #: from every pursuit guess (:meth:`ShootingProblem.solve_packed`), s.
    EXPLORE_TIME = 2.0

    def __init__(self, scenario: Scenario, estimator_prior: np.ndarray) -> None:
        self.scenario = scenario
        c = scenario.controller
        self.N_s = c.control_steps
        self.estimator: JacobianEstimator = make_estimator(
            c.estimator.kind, estimator_prior, window=c.estimator.window, ridge=c.estimator.ridge
        )
        self.stats = SolverStats()
        self.last: StepRecord | None = None
        self._plan: MPCResult | None = None
        self._plan_index = 0
        self._prev: Observation | None = None
        self._prev_points: np.ndarray | None = None
        self._attempts: list[SolveRecord] = []
        self._hold = 0  # periods the robots stay stopped after a safe stop
        self._stops = 0  # safe stops in a row
        self._unpinning = False  # the last period took a robot back inside its bound
        self.labels = Labels()
        self.history = CommandHistory()
        self._now = 0.0
        #: the observation this period's command came from: the labels' view, brought
        #: forward to the present (:meth:`_ahead`)
        self.seen: Observation | None = None
        self._trail: list[tuple[float, np.ndarray]] = []  # (t, chi) over TRAIL_TIME
        self._explored_at = -np.inf

    def summary(self) -> dict[str, Any]:
        """The stage's own figures for the run's summary (none by default)."""
        return {}

    def reset(self) -> None:
        """Forget the estimate and the plan (a new entry into the stage); the solver
        statistics stay, so that they cover the whole run."""
        self.estimator.reset()
        self._plan, self._plan_index, self._prev, self._prev_points = None, 0, None, None
        self._hold = self._stops = 0
        self._unpinning = False
        self.last = None
        self._trail, self._explored_at = [], -np.inf

    def regress(self, obs: Observation) -> tuple[str, str] | None:
        """No way back by default."""
        return None

    def _learn(self, obs: Observation, points: np.ndarray, parts: tuple[str, ...] = ()) -> None:
        """Feed the estimator with the motion since the previous observation that was
        measured: an observation whose robots or whose ``parts`` (names of
        ``Observation.age``) are older than the observation itself (a camera's
        prediction across a lost frame or tag) teaches nothing, and the next measured one
        is compared with the last measured one."""
        if not measured(obs, ("robots", *parts)):
            return
        if self._prev is not None and self._prev_points is not None:
            self.estimator.update(points - self._prev_points, obs.psi - self._prev.psi)
        self._prev, self._prev_points = obs, points

    def _ahead(self, obs: Observation, carried: str) -> Observation:
        """``obs`` (the labels' view) brought forward over ``age["frame"]`` to the
        present: the robots by (1) under the commands sent since the frame, the
        ``carried`` part (``"markers"`` or ``"objects"``) by the estimated Jacobian,
        J (psi_now - psi_frame). Unchanged without a late frame, or with
        ``controller.latency_compensation`` off."""
        late = obs.age.get("frame", 0.0)
        self._now = obs.t + late
        if late <= 0 or not self.scenario.controller.latency_compensation:
            self.seen = obs
            return obs
        raw = self.labels.view(obs)  # the robots' own order, as the history's commands
        robots = self.labels.view(
            replace(raw, robots=self.history.robots_at(raw.robots, obs.t, self._now))
        ).robots
        d = np.asarray(self.estimator.J) @ (robots[:, :2].reshape(4) - obs.psi)
        if carried == "markers":
            moved = {"markers": obs.markers + d.reshape(-1, 2)}
        else:
            moved = {"objects": tuple(o + d for o in obs.objects)}
        age = {k: max(0.0, v - late) for k, v in obs.age.items() if k != "frame"}
        self.seen = replace(obs, t=self._now, robots=robots, age=age, **moved)
        return self.seen

    def _track(self, obs: Observation) -> None:
        """Keep the robots' positions of the last ``TRAIL_TIME`` s for :meth:`_still`."""
        self._trail.append((obs.t, obs.chi.copy()))
        while len(self._trail) > 1 and self._trail[1][0] <= obs.t - self.TRAIL_TIME + 1e-9:
            self._trail.pop(0)

    def _still(self, time: float) -> bool:
        """Neither robot is ``STILL_MOTION`` from where it was ``time`` s ago (at most
        ``TRAIL_TIME``; the poses :meth:`_track` saw)."""
        if not self._trail:
            return False
        t1, chi1 = self._trail[-1]
        then = [chi for t, chi in self._trail if t <= t1 - time + 1e-9]
        return (
            bool(then) and float(np.linalg.norm(chi1 - then[-1], axis=1).max()) < self.STILL_MOTION
        )

    def _explore(self, t: float) -> bool:
        """Whether this solve explores: the robots still for ``EXPLORE_TIME``, and no
        exploration within it."""
        if t - self._explored_at < self.EXPLORE_TIME - 1e-9 or not self._still(self.EXPLORE_TIME):
            return False
        self._explored_at = t
        return True

    def _stale(self, obs: Observation) -> bool:
        """Whether the robots' observed poses are older than ``controller.stale_limit``."""
        return obs.age.get("robots", 0.0) > self.scenario.controller.stale_limit

    def _stale_stop(self, **fields: Any) -> Command:
        """Stop the robots (their poses are stale): the plan is dropped and the
        estimator's last sample forgotten, so that nothing is learnt across the gap."""
        self.stats.stale_stops += 1
        self._prev, self._prev_points = None, None
        self._attempts = []
        return self._scripted(np.zeros(4), "stale", **fields)

    def _scripted(self, u: np.ndarray, fallback: str = "", **fields: Any) -> Command:
        """A command ``u`` (in the labels' order) that no solve planned: a stop, or a
        recovery manoeuvre's. The plan is dropped, so the next solve starts afresh."""
        self._plan, self._plan_index = None, 0  # pragma: no mutate (no plan: no index)
        if fallback != "stale":  # not on poses the controller no longer trusts
            u = self._shield(u, fields)
        u = self.labels.inputs(u)  # as floats
        self.history.add(self._now, u)
        self.last = StepRecord(
            command=u,
            solved=False,
            result=None,
            attempts=(),
            fallback=fallback,
            predicted=None,
            excitation=self.estimator.excitation,
            **fields,
        )
        return Command(u)

    def _shield(self, u: np.ndarray, fields: dict[str, Any]) -> np.ndarray:
        """``u`` (the labels' order) through the shield (``controller.shield``), against
        the observation of this period and the command sent before; a cut is noted in
        ``fields["note"]`` and drops the plan, so that the next period solves from where
        the robots are."""
        s = self.scenario.controller.shield
        if s.margin <= 0 or self.seen is None:
            return u
        sent = self.history.sent
        previous = self.labels.inputs(sent[-1][1]) if sent else np.zeros(4)
        out, cut = shield(
            self.seen.robots,
            u,
            previous,
            self.seen.obstacles,
            self.scenario.robots.radius,
            s.margin,
            self.scenario.simulation.control_period,
            s.deceleration,
            self.seen.arena,
        )
        if cut:
            self.stats.shielded += 1
            self._plan, self._plan_index = None, 0
            robot = [2, 1] if self.labels.swapped else [1, 2]  # the robots' own names
            said = ", ".join(
                f"robot {robot[i]} backs off"
                if a is None
                else f"robot {robot[i]}'s speed to {100 * a:.0f} %"
                for i, a in cut
            )
            fields["note"] = "; ".join(x for x in (fields.get("note", ""), f"shield: {said}") if x)
        return out

    def _solve_with_fallbacks(
        self, solve: Callable[[dict[str, float] | None], MPCResult]
    ) -> tuple[MPCResult | None, str]:
        """Run ``solve(weights)``; on failure walk the fallback chain."""
        res = solve(None)
        self._count(res)
        if res.success:
            self._stops = self._hold = 0
            return res, ""
        self.stats.failures += 1
        if _usable(res):
            self._stops = self._hold = 0
            self.stats.suboptimal += 1
            return res, "suboptimal"
        if self._plan is not None and self._plan_index < min(2 * self.N_s, len(self._plan.inputs)):
            self.stats.plan_fallbacks += 1
            return None, "plan"
        retry = solve(self._retry_weights())
        self._count(retry)
        self.stats.retries += 1
        if retry.success or _usable(retry):
            self._stops = self._hold = 0
            self.stats.retries_ok += 1
            return retry, "retry"
        self.stats.safe_stops += 1
        self._stops += 1
        if self._stops >= HOLD_AFTER:
            k = self._stops - HOLD_AFTER
            self._hold = min(self.N_s << k, 4 * self.N_s) - 1
        return None, "stop"

    def _count(self, res: MPCResult) -> None:
        if res.explored:  # a standstill's search: counted apart from the periods' solves
            self.stats.explorations += 1
            self.stats.explorations_kept += res.restarted
            self.stats.exploration_iterations.extend(o[2] for o in res.others)
        elif res.others:  # a restart: two solver calls
            self.stats.restarts += 1
            self.stats.restarts_kept += res.restarted
        for ok, status, iterations, seconds in () if res.explored else res.others:
            self.stats.n_solves += 1
            self.stats.solve_times.append(seconds)
            self.stats.iterations.append(iterations)
            self.stats.statuses.append(status)
            self._attempts.append(SolveRecord(ok, status, iterations, seconds))
        self.stats.n_solves += 1
        self.stats.solve_times.append(res.solve_time)
        self.stats.iterations.append(res.iterations)
        self.stats.statuses.append(res.status)
        self._attempts.append(SolveRecord(res.success, res.status, res.iterations, res.solve_time))

    def _retry_weights(self) -> dict[str, float]:
        raise NotImplementedError

    def _next_input(self, res: MPCResult | None, fallback: str) -> tuple[np.ndarray, str]:
        """The input of this period (the labels' order) and a note: the plan's next, or
        without one a stop, but for a robot beyond its bound (22c) (:meth:`_unpin`)."""
        if res is not None:
            self._plan, self._plan_index = res, 0
        if fallback == "stop" or self._plan is None:
            self._plan = None
            return self._unpin()
        u = self._plan.inputs[self._plan_index]
        self._plan_index += 1
        return np.array(u, dtype=float), ""  # pragma: no mutate (floats)

    def _unpin(self) -> tuple[np.ndarray, str]:
        """Zeros, but for a robot whose rim is within ``controller.wall_margin`` of a
        wall: the way back inside its bound (22c), and a note naming it. The period
        after the last such way, a held stop ends: the problem is feasible again."""
        u = np.zeros(4)
        if self.seen is not None and self.seen.arena is not None:
            r = self.scenario.robots
            u = unpin(
                self.seen.robots,
                self.seen.arena,
                r.radius,
                self.scenario.controller.wall_margin,
                r.v_max,
                r.w_max,
                self.scenario.simulation.control_period,
            )
        moving = [i for i in (0, 1) if u[2 * i : 2 * i + 2].any()]
        if not moving:
            if self._unpinning:
                self._hold = 0
            self._unpinning = False
            return u, ""
        self._unpinning = True
        self.stats.unpins += 1
        robot = [2, 1] if self.labels.swapped else [1, 2]  # the robots' own names
        said = ", ".join(f"robot {robot[i]}" for i in moving)
        return u, f"unpin: {said} back inside the bound (22c)"

    def _record(
        self, solved: bool, res: MPCResult | None, fallback: str, predicted: str, **fields: Any
    ) -> Command:
        """The command of this period, kept with the period's :class:`StepRecord` in
        ``last``; ``predicted`` names the plan's quantity predicted for the next
        observation ("markers" or "p_t")."""
        u, said = self._next_input(res, fallback)
        if said:
            fields["note"] = "; ".join(x for x in (fields.get("note", ""), said) if x)
        u = self.labels.inputs(self._shield(u, fields))
        self.history.add(self._now, u)
        ahead = self._plan_ahead(predicted)
        self.last = StepRecord(
            command=u,
            solved=solved,
            result=res,
            attempts=tuple(self._attempts),
            fallback=fallback,
            predicted=self.labels.markers(ahead) if predicted == "markers" else ahead,
            excitation=self.estimator.excitation,
            **fields,
        )
        self._attempts = []
        return Command(u)

    def planned_inputs(self) -> np.ndarray:
        """The inputs the plan holds for the periods after the last step's, next first,
        as far as the plan is trusted (2 N_s periods from its solve, as in the fallback
        chain); (0, 4) without a plan. A live loop sends these on time while a solve
        runs late."""
        if self._plan is None:
            return np.zeros((0, 4))
        end = min(len(self._plan.inputs), 2 * self.N_s)
        u = np.array(self._plan.inputs[self._plan_index : end], dtype=float).reshape(-1, 4)
        return self.labels.inputs(u)

    def _plan_ahead(self, name: str) -> np.ndarray | None:
        """The current plan's prediction (``markers`` or ``p_t``) for the next period."""
        seq = None if self._plan is None else getattr(self._plan, name)
        return None if seq is None or self._plan_index >= len(seq) else seq[self._plan_index]

    def _due(self) -> bool:
        """Whether this period solves: no plan, or its N_s inputs used up; not while a
        safe stop is held (the robots stand meanwhile, but for an unpin: solving
        again every period, from where they stand, repeats the failure)."""
        if self._hold > 0:
            self._hold -= 1
            return False
        return (
            self._plan is None
            or self._plan_index >= self.N_s
            or self._plan_index >= len(self._plan.inputs)
        )
