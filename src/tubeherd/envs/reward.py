"""The environment's reward, shaped from the paper's costs.

For the step from observation s_k (stage sigma_k, where the action u_k was taken) to
s_{k+1} (stage sigma_{k+1}, after the supervisor), with the control period dt::

    r_k = w.progress * (Phi(s_{k+1}, sigma_{k+1}) - Phi(s_k, sigma_k))     task progress
          - dt * (w.effort * alpha_u F_u(u_k)                               (8)
                  + w.target * alpha_t F_t(s_{k+1})        enveloping only  (14)-(15)
                  + w.obstacle * alpha_o F_o(s_{k+1})                       (19)-(20), (24)
                  + w.constraint * C(s_{k+1}))                              (7c)-(7e), (22c)-(22e)
          - w.contact  [the tube or a robot touched the object while enveloping]
          + w.stage_done [sigma_k completed for the first time, not the last stage]
          + w.success    [the last stage completed: delivered (or enveloped)]
          - w.collision  [the run ends in a collision with an obstacle or a wall]

The potential Phi is minus the remaining task, in metres: while enveloping,
-(sqrt(F_d) + w.theta * g * (1 - cos theta) + sqrt(F~_d)) with F_d of (9) (||p_v - p_t||
for K_d = I), theta of (5) with r_2 of (10), the steer gate g = clip(1 - ||p_v - p_t|| / d_a,
0, 1) (the paper's steer term, active near the object) and F~_d of (23) (||p_t - T_z||; only
when the table has a transport stage); during transport and after, -sqrt(F~_d). A
difference of potentials changes no optimal policy (Ng, Harada and Russell, 1999) and
adds up to the task's progress, so stalling, or ending the episode early, earns nothing.

The penalty terms are the MPC's own, with the scenario's weights alpha of the stage
(``controller.envelop`` or ``controller.transport``): F_u = u^T Q_u u; F_t of (15) with
r_0 = r_t (markers) and r_t + r_e (robots) about p_t; F_o = sum over the system's points
(conv of (19), conv_t of (24) with the tube's bight when ``controller.transport.bight``)
and the obstacle pieces of the bump (20) of the point's
distance to the piece, with the stage's d_min (the paper's d(h_i) is the distance to the
max-margin hyperplane, which needs a QP per obstacle; the distance to the piece itself is
what that hyperplane bounds). C is the metres by which the robots lie outside
[d_min, d_max] of (7e)/(22d) plus the metres by which the robots and markers lie outside the
arena less ``wall_margin`` (7c)-(7d). F_t, F_u and F_d are evaluated by the residuals of
:mod:`tubeherd.control.mpc.terms`, the very expressions of the MPC.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from tubeherd.avoidance.maxmargin import bump
from tubeherd.control.mpc import terms
from tubeherd.control.mpc.controller import fill_markers, inner_arena, object_circle
from tubeherd.control.stages.transport import tube_bight
from tubeherd.core import Command, Observation, Stage
from tubeherd.runner import DONE
from tubeherd.scenario.schema import Scenario

__all__ = ["TERMS", "Reward", "RewardWeights", "log_return"]

#: The parts of a step's reward, as ``info["reward_terms"]`` gives them.
TERMS = (
    "progress",
    "effort",
    "target",
    "obstacle",
    "constraint",
    "contact",
    "stage_done",
    "success",
    "collision",
)


@dataclass(frozen=True)
class RewardWeights:
    """The weights of the reward (see the module). A frozen setting: pass a new one.

    Attributes:
        progress: reward per metre of progress of the potential Phi, 1/m.
        theta: metres of Phi per unit of (1 - cos theta) near the object, m.
        effort: scale of the input term alpha_u F_u (8), per second.
        target: scale of the target collision term alpha_t F_t (14)-(15), per second.
        obstacle: scale of the obstacle term alpha_o F_o (19)-(20), (24), per second.
        constraint: penalty per metre of violation of (7c)-(7e), (22c)-(22e), per second.
        contact: penalty per control period with the object touched while enveloping.
        stage_done: bonus for completing a stage before the last (enveloping), once.
        success: bonus for completing the last stage (the delivery).
        collision: penalty for a collision with an obstacle or a wall (ends the episode).
    """

    progress: float = 10.0
    theta: float = 0.1
    effort: float = 1.0
    target: float = 0.1
    obstacle: float = 0.01
    constraint: float = 10.0
    contact: float = 0.1
    stage_done: float = 10.0
    success: float = 100.0
    collision: float = 100.0


class Reward:
    """The reward of one scene and stage table (see the module): built once per scene's
    controller settings, then called once per step.

    Parameters
    ----------
    scenario : Scenario
        Supplies the weights alpha, Q_u, K_d, k_t, d_a, the safe margins, the robot
        distance range, the arena and the control period.
    stages : sequence of str
        The stage table of the episode.
    weights : RewardWeights
    """

    def __init__(
        self, scenario: Scenario, stages: Sequence[str], weights: RewardWeights | None = None
    ) -> None:
        self.w = weights or RewardWeights()
        self.stages = [str(s) for s in stages]
        c = scenario.controller
        self.env, self.tr = c.envelop, c.transport
        self.dt = scenario.simulation.control_period
        self.r_e = scenario.robots.radius
        self.d_range = c.robot_distance
        self.inner = inner_arena(scenario)
        self.with_transport = Stage.TRANSPORT in self.stages
        m = scenario.tube.markers
        env, tr, r_e = self.env, self.tr, self.r_e

        def costs(u, c1, c2, q, p_t, r_t, T_z):  # noqa: ANN001, ANN202 - CasADi symbols
            q_M = q[m - 1 : m + 1]
            return ca.vertcat(
                ca.sumsqr(terms.residual_distance(terms.p_v(c1, c2, q), p_t, env.K_d)),  # (9)
                ca.sumsqr(terms.residual_steer(c1, c2, q_M, p_t)),  # 1 - cos(theta), (5), (10)
                ca.sumsqr(terms.residual_target(c1, c2, q, p_t, r_t, r_e, env.k_t)),  # (14)
                ca.sumsqr(terms.residual_distance(p_t, T_z, tr.K_d)),  # (23)
                ca.sumsqr(terms.residual_input(u, env.Q_u)),  # (8)
                ca.sumsqr(terms.residual_input(u, tr.Q_u)),
            )

        sizes = {"u": 4, "c1": 2, "c2": 2, "q": 2 * m, "p_t": 2, "r_t": 1, "T_z": 2}
        sym = {k: ca.SX.sym(k, n) for k, n in sizes.items()}
        self._costs = ca.Function("costs", list(sym.values()), [costs(**sym)])
        self._first_done: set[str] = set()

    def reset(self) -> None:
        """A new episode: the stage bonuses may be earned again."""
        self._first_done = set()

    # ----------------------------------------------------------------- parts

    def _parts(self, obs: Observation, u: np.ndarray) -> dict[str, Any]:
        p_t, r_t = object_circle(obs)
        q = fill_markers(obs.markers, obs.chi, None)
        F_d, steer, F_t, F_d_tr, F_u, F_u_tr = np.asarray(
            self._costs(u, obs.chi[0], obs.chi[1], q.reshape(-1), p_t, r_t, obs.receptacle.center)
        ).ravel()
        return {
            "p_t": p_t,
            "r_t": r_t,
            "q": q,
            "d_env": np.sqrt(F_d),
            "steer": steer,
            "F_t": F_t,
            "d_tr": np.sqrt(F_d_tr),
            "F_u": {Stage.ENVELOP: F_u, Stage.TRANSPORT: F_u_tr},
        }

    def potential(self, obs: Observation, stage: str, parts: dict[str, Any] | None = None) -> float:
        """Phi(s, sigma): minus the remaining task, m."""
        p = parts or self._parts(obs, np.zeros(4))
        if stage == Stage.ENVELOP or (stage == DONE and not self.with_transport):
            gate = min(max(1.0 - p["d_env"] / self.env.d_a, 0.0), 1.0)
            phi = p["d_env"] + self.w.theta * gate * p["steer"]
            return -float(phi + (p["d_tr"] if self.with_transport else 0.0))
        return -float(p["d_tr"])

    def _constraint(self, obs: Observation, q: np.ndarray) -> float:
        lo, hi = self.d_range
        d = float(np.linalg.norm(obs.chi[0] - obs.chi[1]))
        pts = np.vstack([obs.chi, q])
        a = self.inner
        out = np.maximum.reduce(
            [
                a.xmin - pts[:, 0],
                pts[:, 0] - a.xmax,
                a.ymin - pts[:, 1],
                pts[:, 1] - a.ymax,
                np.zeros(len(pts)),
            ]
        )
        return max(lo - d, 0.0) + max(d - hi, 0.0) + float(out.sum())

    def _obstacle(self, obs: Observation, stage: str, p: dict[str, Any], distances: Any) -> float:
        if not obs.obstacles:
            return 0.0
        q, p_t = p["q"], p["p_t"]
        if stage == Stage.TRANSPORT:
            hull = [obs.chi[0], p_t, obs.chi[1]]
            if self.tr.bight:
                hull.append(tube_bight(obs.chi[0], obs.chi[1], p_t, p["r_t"]))
            pts, d_min = np.vstack(hull), self.tr.safe_margin
        else:
            pts, d_min = np.vstack([obs.chi[0], q, obs.chi[1]]), self.env.safe_margin
        return float(np.sum(bump(distances(pts), d_min)))

    # ------------------------------------------------------------------ step

    def start(self, obs: Observation, stage: str) -> float:
        """The potential of an episode's first observation (call after :meth:`reset`)."""
        self._phi = self.potential(obs, stage)
        return self._phi

    def step(
        self,
        stage_before: str,
        u: np.ndarray,
        obs: Observation,
        stage: str,
        contacts: Mapping[str, bool] | None,
        outcome: str,
        distances: Any,
    ) -> tuple[float, dict[str, float]]:
        """The reward of one step and its parts (:data:`TERMS`).

        Parameters
        ----------
        stage_before : str
            sigma_k, the stage in which ``u`` was applied.
        u : (4,)
            The command applied.
        obs : Observation
            s_{k+1}.
        stage : str
            sigma_{k+1}, after the supervisor (DONE once the last stage is complete).
        contacts : mapping or None
            The ground truth's contacts of the period (None without ground truth).
        outcome : str
            How the run ended at s_{k+1} ("" while it goes on).
        distances : callable
            ``distances(points) -> (n, P)`` distances of points to the obstacle pieces.
        """
        w, a = self.w, self.env if stage_before != Stage.TRANSPORT else self.tr
        p = self._parts(obs, u)
        phi = self.potential(obs, stage, p)
        F_u = p["F_u"][Stage.TRANSPORT if stage_before == Stage.TRANSPORT else Stage.ENVELOP]
        enveloping = stage_before == Stage.ENVELOP
        F_o = self._obstacle(obs, stage_before, p, distances)
        parts = {
            "progress": w.progress * (phi - self._phi),
            "effort": -self.dt * w.effort * a.alpha_u * F_u,
            "target": -self.dt * w.target * self.env.alpha_t * p["F_t"] if enveloping else 0.0,
            "obstacle": -self.dt * w.obstacle * a.alpha_o * F_o,
            "constraint": -self.dt * w.constraint * self._constraint(obs, p["q"]),
            "contact": -w.contact
            if enveloping
            and contacts is not None
            and (contacts.get("tube_object") or contacts.get("robot_object"))
            else 0.0,
            "stage_done": 0.0,
            "success": 0.0,
            "collision": -w.collision if outcome == "collision" else 0.0,
        }
        if stage != stage_before and stage_before in self.stages:
            i = self.stages.index(stage_before)
            finished = stage == DONE or (stage in self.stages and self.stages.index(stage) == i + 1)
            if finished and stage == DONE:
                parts["success"] = w.success
            elif finished and stage_before not in self._first_done:
                parts["stage_done"] = w.stage_done
                self._first_done.add(stage_before)
        self._phi = phi
        parts = {k: float(v) for k, v in parts.items()}
        return sum(parts.values()), parts


def log_return(path: str | Path, weights: RewardWeights | None = None) -> dict[str, Any]:
    """The return a run log earns under the environment's reward: the same function
    evaluated on the logged observations, commands, stages and contacts.

    Returns
    -------
    dict
        ``return``, ``steps`` (actions applied), ``outcome`` (of the end record, or
        "killed") and ``terms`` (each part summed).
    """
    from tubeherd.envs.observation import _Pieces, piece_distances
    from tubeherd.runner import read_log
    from tubeherd.scenario import parse_scenario
    from tubeherd.viz.report import observations

    header, steps, end = read_log(path)
    scenario = parse_scenario(header["scenario"], str(path))
    reward = Reward(scenario, header["stages"], weights)
    obs = observations(header, steps)
    outcome = end["summary"]["outcome"] if end else "killed"
    total, sums = 0.0, dict.fromkeys(TERMS, 0.0)
    reward.reset()
    if obs:
        pieces = _Pieces(obs[0].obstacles, 1)
        reward.start(obs[0], steps[0]["stage"])
    for k in range(len(steps) - 1):
        truth = steps[k + 1].get("truth")
        r, parts = reward.step(
            steps[k]["stage"],
            Command(steps[k]["command"]).clipped(scenario.robots.limits).u,  # as applied
            obs[k + 1],
            steps[k + 1]["stage"],
            truth["contacts"] if truth else None,
            outcome if k + 2 == len(steps) else "",
            lambda pts: piece_distances(pts, pieces),
        )
        total += r
        for name, v in parts.items():
            sums[name] += v
    return {"return": total, "steps": max(len(steps) - 1, 0), "outcome": outcome, "terms": sums}
