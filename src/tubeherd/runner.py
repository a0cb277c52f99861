"""The closed loop of a mission: world -> observation -> supervisor and controllers ->
command -> world, with a run log written as it goes and a summary at the end.

Stages (the supervisor): ``envelop`` -> ``transport`` -> ``delivered``. Enveloping
ends when ||p_v - p_t|| and theta fall within their thresholds; the mission is
delivered when p_t lies inside the receptacle (the paper's criterion); if the
object escapes the tube's loop during transport the supervisor goes back to
enveloping; past the time limit the run is a ``timeout``; a contact of the tube or
a robot with an obstacle or a wall (from the world's ground truth, which only the
runner reads) ends it as a ``collision``.

The run log is JSON Lines: a ``header`` record, one ``step`` record per control
period, flushed as it goes (a killed run leaves a readable log), and an ``end``
record. Figures are made from the log alone (:mod:`tubeherd.report`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tubeherd import __version__
from tubeherd.config import Scenario
from tubeherd.control.controllers import (
    EnvelopingController,
    SolverStats,
    TransportController,
    object_circle,
    object_in_loop,
)
from tubeherd.sim import GroundTruth, SimulationDiverged, World
from tubeherd.types import Observation

LOG_NAME = "run.jsonl"
SUMMARY_NAME = "summary.json"
STAGES = ("envelop", "transport", "delivered")


@dataclass
class Transition:
    t: float
    source: str
    target: str
    reason: str


@dataclass
class Supervisor:
    """The stage machine of a mission (pure: observations in, stage out)."""

    until: str = "delivered"  # "envelop" stops after the enveloping
    whole_object: bool = False  # delivered only when every outline point is inside
    stage: str = "envelop"
    transitions: list[Transition] = field(default_factory=list)
    escape_patience: int = 3
    _outside: int = 0

    def update(self, obs: Observation, enveloped: bool) -> str:
        """Advance the stage from the observation; ``enveloped`` is the enveloping
        controller's completion test."""
        p_t, r_t = object_circle(obs)
        if self.stage == "envelop" and enveloped:
            target = "done" if self.until == "envelop" else "transport"
            self._go(obs.t, target, "||p_v - p_t|| and theta within their thresholds")
        elif self.stage == "transport":
            if self.whole_object and obs.receptacle.contains(obs.object_outline).all():
                self._go(obs.t, "delivered", "the whole object inside the receptacle")
            elif not self.whole_object and obs.receptacle.contains(p_t):
                self._go(obs.t, "delivered", "p_t inside the receptacle")
            elif not object_in_loop(obs, p_t, r_t):
                self._outside += 1
                if self._outside >= self.escape_patience:
                    self._go(obs.t, "envelop", "the object left the tube's loop")
            else:
                self._outside = 0
        return self.stage

    def _go(self, t: float, target: str, reason: str) -> None:
        self.transitions.append(Transition(t, self.stage, target, reason))
        self.stage = target
        self._outside = 0


@dataclass
class Tally:
    """What a run accumulates from the ground truth and the predictions for its summary."""

    stage_time: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(("envelop", "transport"), 0.0)
    )
    min_clear: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(("object_envelop", "obstacle", "wall"), math.inf)
    )
    object_contact_envelop: bool = False
    d_range: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    tube_err: list[float] = field(default_factory=list)
    obj_err: list[float] = field(default_factory=list)
    env_errors: tuple[float, float] | None = None  # (||p_v - p_t||, theta), last enveloping

    def record(self, stage: str, obs: Observation, truth: GroundTruth, period: float) -> None:
        """One control period in ``stage``: clearances, contacts, robot distance, time."""
        c, mc = truth.clearance, self.min_clear
        if stage == "envelop":
            mc["object_envelop"] = min(mc["object_envelop"], c["tube_object"], c["robot_object"])
            self.object_contact_envelop |= (
                truth.contacts["tube_object"] or truth.contacts["robot_object"]
            )
        mc["obstacle"] = min(mc["obstacle"], c["tube_obstacle"], c["robot_obstacle"])
        mc["wall"] = min(mc["wall"], c["tube_wall"], c["robot_wall"])
        d = float(np.linalg.norm(obs.chi[0] - obs.chi[1]))
        self.d_range = [min(self.d_range[0], d), max(self.d_range[1], d)]
        self.stage_time[stage] += period


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (np.floating, np.integer)):
        return _jsonable(x.item())
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def observation_record(obs: Observation) -> dict[str, Any]:
    return {
        "t": obs.t,
        "robots": obs.robots,
        "markers": obs.markers,
        "objects": list(obs.objects),
    }


class RunLog:
    """A JSON Lines run log, flushed after every record."""

    def __init__(self, path: Path):
        self.path = path
        self._f: TextIO = path.open("w")

    def write(self, record: dict[str, Any]) -> None:
        self._f.write(json.dumps(_jsonable(record), separators=(",", ":")) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def read_log(
    path: str | Path,
) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any] | None]:
    """Header, step records and end record (None for a run that was killed)."""
    header, steps, end = None, [], None
    with Path(path).open() as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                break  # a torn last line of a killed run
            if not isinstance(rec, dict):
                break  # not a record of ours
            kind = rec.get("type")
            if kind == "header":
                header = rec
            elif kind == "step":
                steps.append(rec)
            elif kind == "end":
                end = rec
    if header is None:
        raise ValueError(f"{path}: not a tubeherd run log (no header record)")
    return header, steps, end


def _percentile(x: list[float], q: float) -> float | None:
    return float(np.percentile(x, q)) if x else None


@dataclass
class MissionResult:
    summary: dict[str, Any]
    log_path: Path | None


def run_mission(
    scenario: Scenario,
    *,
    seed: int = 0,
    out_dir: Path | None = None,
    until: str = "delivered",
    progress: Callable[[str, float], None] | None = None,
    scenario_path: str = "",
) -> MissionResult:
    """Run one mission in simulation; return its summary (see ``shared/DESIGN.md``)."""
    wall0 = time.perf_counter()
    sim = scenario.simulation
    world = World(scenario)
    obs = world.reset(seed)  # may raise SimulationDiverged before anything is written
    envelop = EnvelopingController(scenario)
    transport = TransportController(scenario)
    sup = Supervisor(until=until, whole_object=sim.delivered_when == "object_inside")
    log = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        log = RunLog(out_dir / LOG_NAME)
    if log:
        log.write(
            {
                "type": "header",
                "version": __version__,
                "scenario": scenario.model_dump(mode="json"),
                "scenario_path": scenario_path,
                "seed": seed,
                "until": until,
                "obstacles": list(obs.obstacles),
                "receptacle": obs.receptacle.__dict__,
                "arena": obs.arena.__dict__,
                "robot_radius": scenario.robots.radius,
            }
        )
    outcome, reason = "timeout", f"time limit {sim.time_limit} s reached"
    tally = Tally()
    prev_pred: tuple[str, np.ndarray] | None = None
    try:
        while True:
            truth = world.truth()
            enveloped = False
            if sup.stage == "envelop":
                tally.env_errors = envelop.errors(obs)
                enveloped = envelop.done(*tally.env_errors)
            stage_before = sup.stage
            stage = sup.update(obs, enveloped)
            if stage != stage_before and stage == "transport":
                transport.reset()
            if stage == "envelop" and stage_before == "transport":
                envelop.reset()
            # Prediction errors of the previous step's prediction.
            pe_tube = pe_obj = None
            if prev_pred is not None:
                kind, pred = prev_pred
                if kind == "envelop" and np.all(np.isfinite(obs.markers)):
                    pe_tube = float(np.linalg.norm(pred - obs.markers, axis=1).sum())
                    tally.tube_err.append(pe_tube)
                elif kind == "transport":
                    pe_obj = pred - object_circle(obs)[0]
                    tally.obj_err.append(float(np.linalg.norm(pe_obj)))
            if stage in ("done", "delivered"):
                outcome = "delivered" if stage == "delivered" else "enveloped"
                reason = sup.transitions[-1].reason
                _log_step(log, obs, stage, None, None, truth, pe_tube, pe_obj)
                break
            if obs.t >= sim.time_limit:
                _log_step(log, obs, stage, None, None, truth, pe_tube, pe_obj)
                break
            hit = [
                k
                for k in ("tube_obstacle", "robot_obstacle", "tube_wall", "robot_wall")
                if truth.contacts[k]
            ]
            if hit:
                outcome, reason = "collision", f"contact {', '.join(hit)} at t = {obs.t:.2f} s"
                _log_step(log, obs, stage, None, None, truth, pe_tube, pe_obj)
                break
            ctrl = envelop if stage == "envelop" else transport
            u = ctrl.step(obs)
            rec = ctrl.last
            tally.record(stage, obs, truth, sim.control_period)
            _log_step(log, obs, stage, u, rec, truth, pe_tube, pe_obj)
            prev_pred = (stage, rec.predicted) if rec.predicted is not None else None
            if progress:
                progress(stage, obs.t)
            obs = world.step(u)
    except SimulationDiverged as e:
        outcome, reason = "simulation_diverged", str(e)
    finally:
        world.close()
    stats = envelop.stats.merge(transport.stats)
    summary = _summary(
        scenario,
        scenario_path,
        seed,
        until,
        outcome,
        reason,
        sup,
        obs,
        tally,
        stats,
        time.perf_counter() - wall0,
    )
    if log:
        log.write({"type": "end", "summary": summary})
        log.close()
        (out_dir / SUMMARY_NAME).write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    return MissionResult(summary=summary, log_path=log.path if log else None)


def _log_step(log: RunLog | None, obs, stage, u, rec, truth, pe_tube, pe_obj) -> None:  # noqa: ANN001
    if log is None:
        return
    r: dict[str, Any] = {"type": "step", "stage": stage, **observation_record(obs)}
    r["command"] = u
    if rec is not None:
        res = rec.result
        r.update(
            p_t=rec.p_t,
            r_t=rec.r_t,
            distance=rec.distance,
            theta=rec.theta,
            alpha_theta=rec.alpha_theta,
            steer_active=rec.steer_active,
            n_obstacles=rec.n_obstacles,
            predicted=rec.predicted,
            excitation=rec.excitation,
            solver={
                "solved": rec.solved,
                "fallback": rec.fallback,
                **(
                    {
                        "success": res.success,
                        "status": res.status,
                        "iterations": res.iterations,
                        "solve_time_s": res.solve_time,
                        "objective": res.objective,
                        "costs": res.costs,
                        "plan_robots": res.robots[:, :, :2],
                    }
                    if res is not None
                    else {}
                ),
            },
        )
    r["prediction_error"] = {"tube_sum_m": pe_tube, "object_xy_m": pe_obj}
    r["truth"] = {
        "object_poses": truth.object_poses,
        "tube_length": truth.tube_length,
        "clearance": truth.clearance,
        "contacts": truth.contacts,
        "penetration": truth.penetration,
    }
    log.write(r)


def _summary(
    sc: Scenario,
    path: str,
    seed: int,
    until: str,
    outcome: str,
    reason: str,
    sup: Supervisor,
    obs: Observation,
    tally: Tally,
    stats: SolverStats,
    wall: float,
) -> dict[str, Any]:
    """summary.json: the design note's keys and more (see the README)."""
    p_t, _ = object_circle(obs)
    stage_time, min_clear, env_errors = tally.stage_time, tally.min_clear, tally.env_errors
    ms = [1e3 * t for t in stats.solve_times]
    rz = obs.receptacle
    whole_inside = bool(all(rz.contains(o).all() for o in obs.objects))
    success = outcome == ("delivered" if until == "delivered" else "enveloped")
    env_done = [tr.t for tr in sup.transitions if tr.source == "envelop"]
    return {
        "scenario": sc.name,
        "scenario_path": path,
        "avoidance": sc.controller.avoidance,
        "solver_name": sc.controller.solver,
        "seed": seed,
        "until": until,
        "success": success,
        "outcome": outcome,
        "reason": reason,
        "times": {
            "envelop_s": stage_time["envelop"],
            "transport_s": stage_time["transport"],
            "total_s": obs.t,
            "wall_s": wall,
            "envelop_done_s": env_done[0] if env_done else None,
        },
        "transitions": [tr.__dict__ for tr in sup.transitions],
        "envelop": {
            "final_distance_m": env_errors[0] if env_errors else None,
            "final_theta_rad": env_errors[1] if env_errors else None,
            "min_object_clearance_m": min_clear["object_envelop"],
            "object_contact": tally.object_contact_envelop,
        },
        "transport": {
            "object_final_xy": p_t,
            "in_receptacle": bool(rz.contains(p_t)),
            "whole_object_in_receptacle": whole_inside,
        },
        "clearance": {"min_obstacle_m": min_clear["obstacle"], "min_wall_m": min_clear["wall"]},
        "robot_distance_m": {"min": tally.d_range[0], "max": tally.d_range[1]},
        "solver": {
            "n_solves": stats.n_solves,
            "median_ms": _percentile(ms, 50),
            "p95_ms": _percentile(ms, 95),
            "max_ms": max(ms) if ms else None,
            "iterations_median": _percentile(stats.iterations, 50),
            "failures": stats.failures,
            "fallbacks": stats.fallbacks,
            "suboptimal": stats.suboptimal,
            "retries": stats.retries,
            "retries_ok": stats.retries_ok,
            "plan_fallbacks": stats.plan_fallbacks,
            "safe_stops": stats.safe_stops,
        },
        "prediction_error": {
            "tube_sum_m_p50": _percentile(tally.tube_err, 50),
            "tube_sum_m_p95": _percentile(tally.tube_err, 95),
            "object_m_p50": _percentile(tally.obj_err, 50),
            "object_m_p95": _percentile(tally.obj_err, 95),
        },
    }
