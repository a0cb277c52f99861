"""The closed loop of a mission: plant -> perception -> observation -> the supervisor
and the stage controllers -> command -> plant, with a run log written as it goes and a
summary at the end.

The supervisor walks a stage table (by default enveloping, then transport): a stage
runs until its controller says it is ``done`` (the mission is then at the next stage,
or complete after the last), and may send the mission back to an earlier stage
(``regress``: the object escaped the tube's loop during transport). Past the time
limit the run is a ``timeout``; a contact of the tube or a robot with an obstacle or a
wall ends it as a ``collision``. Contacts and clearances come from the plant's ground
truth, which only the runner reads; a plant without one (hardware) runs without that
tally, and the summary says so.

The run log is JSON Lines: a ``header`` record, one ``step`` record per control period
(flushed as it goes: a killed run leaves a readable log) and an ``end`` record. The last
step of a run, whatever ended it, is recorded. Figures are made from the log alone
(:mod:`tubeherd.viz.report`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tubeherd import __version__
from tubeherd.control.mpc.controller import SolverStats, object_circle
from tubeherd.control.stages import default_stages
from tubeherd.core import (
    Command,
    GroundTruth,
    IdealPerception,
    Observation,
    Perception,
    Plant,
    PlantFault,
    Stage,
    StageController,
)
from tubeherd.plants import make_plant
from tubeherd.scenario.schema import Scenario

__all__ = [
    "DONE",
    "LOG_NAME",
    "SUMMARY_NAME",
    "MissionResult",
    "RunLog",
    "Supervisor",
    "Transition",
    "mission_end",
    "read_log",
    "run_mission",
]

LOG_NAME = "run.jsonl"
SUMMARY_NAME = "summary.json"
#: The supervisor's stage once the last stage of the table is done.
DONE = "done"
#: Contacts that end a run as a collision.
COLLISIONS = ("tube_obstacle", "robot_obstacle", "tube_wall", "robot_wall")


@dataclass
class Transition:
    t: float
    source: str
    target: str
    reason: str


@dataclass
class Supervisor:
    """The stage machine of a mission: walks a stage table (pure: observations in, the
    stage out; the tests of completion and regression are the controllers')."""

    stages: Sequence[str] = (Stage.ENVELOP, Stage.TRANSPORT)
    stage: str = ""
    transitions: list[Transition] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.stages = [str(s) for s in self.stages]
        if not self.stages or len(set(self.stages)) != len(self.stages):
            raise ValueError(f"the stage table needs distinct stage names, got {self.stages}")
        if not self.stage:
            self.stage = self.stages[0]

    def update(self, obs: Observation, controllers: Mapping[str, StageController]) -> str:
        """Advance the stage from the observation; returns the stage now (or DONE)."""
        if self.stage == DONE:
            return DONE
        ctrl = controllers[self.stage]
        reason = ctrl.done(obs)
        if reason is not None:
            i = self.stages.index(self.stage)
            self._go(obs.t, self.stages[i + 1] if i + 1 < len(self.stages) else DONE, reason)
        else:
            back = ctrl.regress(obs)
            if back is not None:
                target, why = back
                if target not in self.stages[: self.stages.index(self.stage)]:
                    raise ValueError(
                        f"stage {self.stage} went back to {target}, not an earlier stage"
                    )
                self._go(obs.t, str(target), why)
        return self.stage

    def advance(self, obs: Observation, controllers: Mapping[str, StageController]) -> str:
        """:meth:`update`, then :meth:`~StageController.reset` the controller of a stage
        just entered; returns the stage now (or DONE). The step of the closed loop that
        :func:`run_mission` and the Gymnasium environment share."""
        before = self.stage
        stage = self.update(obs, controllers)
        if stage != before and stage in controllers:
            controllers[stage].reset()
        return stage

    def _go(self, t: float, target: str, reason: str) -> None:
        self.transitions.append(Transition(t, self.stage, target, reason))
        self.stage = target


def mission_end(
    sup: Supervisor,
    controllers: Sequence[StageController],
    obs: Observation,
    truth: GroundTruth | None,
    time_limit: float,
) -> tuple[str, str] | None:
    """``(outcome, reason)`` when the run ends at ``obs`` (after :meth:`Supervisor.advance`),
    else None: the last stage done, then the time limit, then a collision, in that order."""
    if sup.stage == DONE:
        return controllers[-1].outcome, sup.transitions[-1].reason
    if obs.t >= time_limit:
        return "timeout", f"time limit {time_limit} s reached"
    hit = [k for k in COLLISIONS if truth is not None and truth.contacts[k]]
    if hit:
        return "collision", f"contact {', '.join(hit)} at t = {obs.t:.2f} s"
    return None


@dataclass
class Tally:
    """What a run accumulates from the ground truth and the predictions for its summary."""

    stage_time: dict[str, float] = field(default_factory=dict)
    min_clear: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(("object_envelop", "obstacle", "wall"), math.inf)
    )
    object_contact_envelop: bool = False
    d_range: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    tube_err: list[float] = field(default_factory=list)
    obj_err: list[float] = field(default_factory=list)

    def record(self, stage: str, obs: Observation, truth: GroundTruth | None) -> None:
        """The clearances, contacts and robot distance of one observed state in ``stage``."""
        d = float(np.linalg.norm(obs.chi[0] - obs.chi[1]))
        self.d_range = [min(self.d_range[0], d), max(self.d_range[1], d)]
        if truth is None:
            return
        c, mc = truth.clearance, self.min_clear
        if stage == Stage.ENVELOP:
            mc["object_envelop"] = min(mc["object_envelop"], c["tube_object"], c["robot_object"])
            self.object_contact_envelop |= (
                truth.contacts["tube_object"] or truth.contacts["robot_object"]
            )
        mc["obstacle"] = min(mc["obstacle"], c["tube_obstacle"], c["robot_obstacle"])
        mc["wall"] = min(mc["wall"], c["tube_wall"], c["robot_wall"])

    def elapse(self, stage: str, period: float) -> None:
        self.stage_time[stage] = self.stage_time.get(stage, 0.0) + period


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.floating | np.integer | np.bool_):
        return _jsonable(x.item())
    if isinstance(x, Command):
        return _jsonable(x.u)
    if isinstance(x, dict | Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def observation_record(obs: Observation) -> dict[str, Any]:
    return {
        "t": obs.t,
        "robots": obs.robots,
        "markers": obs.markers,
        "objects": list(obs.objects),
        **({"age": dict(obs.age)} if obs.age else {}),
    }


class RunLog:
    """A JSON Lines run log, flushed after every record."""

    def __init__(self, path: Path):
        self.path = path
        self._f: TextIO = path.open("w")

    def write(self, record: dict[str, Any]) -> None:
        """Write one record (numpy arrays and non-finite floats are converted)."""
        self.write_json(_jsonable(record))

    def write_json(self, record: dict[str, Any]) -> None:
        """Write one record that holds only JSON types."""
        self._f.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _points(x: Any, rows: int | None = None, cols: int = 2) -> bool:
    """Whether ``x`` is a list of ``rows`` lists of ``cols`` numbers (None allowed: NaN)."""
    return (
        isinstance(x, list)
        and (rows is None or len(x) == rows)
        and all(
            isinstance(r, list)
            and len(r) == cols
            and all(
                v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in r
            )
            for r in x
        )
    )


def _check_step(rec: dict[str, Any], line: int) -> None:
    """A step record's fields that the figures read, or ValueError naming the first bad one."""
    problems = []
    if not isinstance(rec.get("t"), int | float) or isinstance(rec.get("t"), bool):
        problems.append("t must be a number")
    if not isinstance(rec.get("stage"), str):
        problems.append("stage must be a string")
    if not _points(rec.get("robots"), 2, 3):
        problems.append("robots must be 2 rows of [x, y, theta]")
    if not _points(rec.get("markers")):
        problems.append("markers must be rows of [x, y]")
    objects = rec.get("objects")
    if not (isinstance(objects, list) and objects and all(_points(o) and o for o in objects)):
        problems.append("objects must be one or more lists of [x, y]")
    if problems:
        raise ValueError(f"line {line}: {problems[0]}")


def read_log(
    path: str | Path,
) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any] | None]:
    """Header, step records and end record (None for a run that was killed).

    A torn last line (a killed run) ends the log; a record that is not what the run
    writes raises ValueError naming its line and field."""
    header, steps, end = None, [], None
    try:
        with Path(path).open(encoding="utf-8") as f:
            for n, line in enumerate(f, start=1):
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except (json.JSONDecodeError, RecursionError):
                    break  # a torn last line of a killed run
                if not isinstance(rec, dict):
                    break  # not a record of ours
                kind = rec.get("type")
                if kind == "header":
                    header = rec
                elif kind == "step":
                    _check_step(rec, n)
                    steps.append(rec)
                elif kind == "end":
                    end = rec
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (offset {e.start})") from None
    if header is None:
        raise ValueError(f"{path}: not a tubeherd run log (no header record)")
    _check_header(header)
    return header, steps, end


def _check_header(h: dict[str, Any]) -> None:
    rect = ("xmin", "ymin", "xmax", "ymax")
    ok = (
        isinstance(h.get("scenario"), dict)
        and isinstance(h["scenario"].get("name"), str)
        and isinstance(h.get("robot_radius"), int | float)
        and all(
            isinstance(h.get(k), dict) and set(h[k]) == set(rect) for k in ("receptacle", "arena")
        )
        and isinstance(h.get("obstacles"), list)
        and all(_points(o) for o in h["obstacles"])
    )
    if not ok:
        raise ValueError(
            "the header record lacks the scene (scenario, arena, receptacle, obstacles)"
        )


def _percentile(x: Sequence[float], q: float) -> float | None:
    return float(np.percentile(x, q)) if len(x) else None


@dataclass
class MissionResult:
    summary: dict[str, Any]
    log_path: Path | None


def run_mission(
    scenario: Scenario,
    *,
    plant: Plant[Any] | None = None,
    perception: Perception[Any] | None = None,
    stages: Sequence[StageController] | None = None,
    seed: int = 0,
    out_dir: Path | None = None,
    until: str | None = None,
    progress: Callable[[str, float], None] | None = None,
    scenario_path: str = "",
    observer: Callable[[dict[str, Any]], None] | None = None,
) -> MissionResult:
    """Run one mission in closed loop; return its summary (see the README).

    Parameters
    ----------
    scenario : Scenario
    plant : Plant, optional
        Default: the scenario's MuJoCo world with the fault wrappers its ``simulation``
        section asks for (:func:`tubeherd.plants.make_plant`), closed at the end; a
        plant passed in is left open.
    perception : Perception, optional
        Turns the plant's readings into observations (default: they are observations).
    stages : sequence of StageController, optional
        The stage table (default: enveloping then transport, :func:`default_stages`).
    seed : int
        Seed of the plant's reset.
    out_dir : Path, optional
        Where ``run.jsonl`` and ``summary.json`` go (nothing is written without it).
    until : str, optional
        With the default table, the last stage to run (``"envelop"``).
    progress : callable, optional
        ``progress(stage, t)`` after every control period.
    scenario_path : str
        The scenario's file, for the log and the summary.
    observer : callable, optional
        ``observer(record)`` with every record of the run log (header, steps, end) as it
        is made, JSON-ready, with or without ``out_dir`` (the live view is one).
    """
    wall0 = time.perf_counter()
    sim = scenario.simulation
    own_plant = plant is None
    if plant is None:
        plant = make_plant(scenario)
    perception = perception or IdealPerception()
    controllers = list(stages) if stages is not None else default_stages(scenario, until)
    sup = Supervisor([c.name for c in controllers])
    by_name = {str(c.name): c for c in controllers}
    period = float(getattr(plant, "control_period", sim.control_period))
    try:
        perception.reset()
        obs = perception.perceive(plant.reset(seed))  # may raise before anything is written
    except BaseException:
        if own_plant:
            plant.close()
        raise
    log = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        log = RunLog(out_dir / LOG_NAME)
    records = _Records(log, observer)
    if records:
        records.write(
            {
                "type": "header",
                "version": __version__,
                "scenario": scenario.model_dump(mode="json"),
                "scenario_path": scenario_path,
                "seed": seed,
                "stages": sup.stages,
                "until": until,
                "obstacles": list(obs.obstacles),
                "receptacle": obs.receptacle.__dict__,
                "arena": obs.arena.__dict__,
                "robot_radius": scenario.robots.radius,
            }
        )
    outcome, reason = "timeout", f"time limit {sim.time_limit} s reached"
    tally = Tally()
    has_truth = True
    prev_pred: np.ndarray | None = None
    try:
        while True:
            truth = plant.truth()
            has_truth &= truth is not None
            stage_before = sup.stage
            stage = sup.advance(obs, by_name)
            pe_tube, pe_obj = _prediction_errors(prev_pred, obs, tally)
            tally.record(stage_before if stage == DONE else stage, obs, truth)
            end = mission_end(sup, controllers, obs, truth, sim.time_limit)
            if end is not None:
                outcome, reason = end
                _log_step(records, obs, stage, None, None, truth, pe_tube, pe_obj)
                break
            ctrl = by_name[stage]
            u = ctrl.step(obs)
            rec = ctrl.last
            tally.elapse(stage, period)
            _log_step(records, obs, stage, u, rec, truth, pe_tube, pe_obj)
            prev_pred = getattr(rec, "predicted", None)
            if progress:
                progress(stage, obs.t)
            obs = perception.perceive(plant.step(u))
    except PlantFault as e:  # the simulation diverged, a robot went silent, ...
        outcome, reason = e.outcome, str(e)
    finally:
        if own_plant:
            plant.close()
    stats = SolverStats()
    for c in controllers:
        if isinstance(getattr(c, "stats", None), SolverStats):
            stats = stats.merge(c.stats)
    summary = _summary(
        scenario,
        scenario_path,
        seed,
        controllers,
        outcome,
        reason,
        sup,
        obs,
        tally,
        stats,
        has_truth,
        time.perf_counter() - wall0,
    )
    summary["perception"] = str(getattr(perception, "name", "ideal"))
    if callable(getattr(perception, "summary", None)):
        summary["perception_stats"] = perception.summary()
    report = getattr(plant, "report", None)
    if callable(report):  # a plant's own figures (a live plant's latency and periods)
        summary.update(report())
    if records:
        records.write({"type": "end", "summary": summary})
    if log:
        log.close()
        (out_dir / SUMMARY_NAME).write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    return MissionResult(summary=summary, log_path=log.path if log else None)


def _prediction_errors(
    pred: np.ndarray | None, obs: Observation, tally: Tally
) -> tuple[float | None, np.ndarray | None]:
    """The previous period's prediction against this observation: the tube's summed
    marker error (a prediction of the markers) or the object's (a prediction of p_t)."""
    if pred is None:
        return None, None
    pred = np.asarray(pred)
    if pred.ndim == 2:
        if pred.shape == obs.markers.shape and np.all(np.isfinite(obs.markers)):
            e = float(np.linalg.norm(pred - obs.markers, axis=1).sum())
            tally.tube_err.append(e)
            return e, None
        return None, None
    e_obj = pred - object_circle(obs)[0]
    tally.obj_err.append(float(np.linalg.norm(e_obj)))
    return None, e_obj


class _Records:
    """Where a run's records go: the run log and the observer, each optional; a record
    is made JSON-ready once for both."""

    def __init__(
        self, log: RunLog | None, observer: Callable[[dict[str, Any]], None] | None
    ) -> None:
        self.log, self.observer = log, observer

    def __bool__(self) -> bool:
        return self.log is not None or self.observer is not None

    def write(self, record: dict[str, Any]) -> None:
        rec = _jsonable(record)
        if self.log is not None:
            self.log.write_json(rec)
        if self.observer is not None:
            self.observer(rec)


def _log_step(log: _Records, obs, stage, u, rec, truth, pe_tube, pe_obj) -> None:  # noqa: ANN001
    if not log:
        return
    r: dict[str, Any] = {"type": "step", "stage": stage, **observation_record(obs)}
    r["command"] = None if u is None else np.asarray(u)
    if rec is not None:
        res = getattr(rec, "result", None)
        r.update(
            {
                k: getattr(rec, k)
                for k in (
                    "p_t",
                    "r_t",
                    "distance",
                    "theta",
                    "alpha_theta",
                    "steer_active",
                    "n_obstacles",
                    "predicted",
                    "excitation",
                    "phase",
                    "target",
                    "note",
                )
                if hasattr(rec, k)
            }
        )
        attempts = getattr(rec, "attempts", ())
        r["solver"] = {
            "solved": getattr(rec, "solved", False),
            "fallback": getattr(rec, "fallback", ""),
            "attempts": [a.__dict__ for a in attempts],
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
        }
    r["prediction_error"] = {"tube_sum_m": pe_tube, "object_xy_m": pe_obj}
    if truth is not None:
        r["truth"] = {
            "object_poses": truth.object_poses,
            "tube_nodes": truth.tube_nodes,
            "tube_length": truth.tube_length,
            "clearance": truth.clearance,
            "contacts": truth.contacts,
            "penetration": truth.penetration,
            "warnings": list(truth.warnings),
        }
    log.write(r)


def _summary(
    sc: Scenario,
    path: str,
    seed: int,
    controllers: Sequence[StageController],
    outcome: str,
    reason: str,
    sup: Supervisor,
    obs: Observation,
    tally: Tally,
    stats: SolverStats,
    has_truth: bool,
    wall: float,
) -> dict[str, Any]:
    """summary.json: the design note's keys and more (see the README)."""
    p_t, _ = object_circle(obs)
    min_clear = tally.min_clear
    ms = [1e3 * t for t in stats.solve_times]
    rz = obs.receptacle
    whole_inside = bool(all(rz.contains(o).all() for o in obs.objects))
    success = outcome == controllers[-1].outcome
    first = str(controllers[0].name)
    first_done = [tr.t for tr in sup.transitions if tr.source == first]
    truth = (lambda v: v) if has_truth else (lambda v: None)  # noqa: E731
    stage_summaries = {str(c.name): dict(c.summary() or {}) for c in controllers}
    envelop = stage_summaries.get(Stage.ENVELOP, {})
    envelop.setdefault("final_distance_m", None)
    envelop.setdefault("final_theta_rad", None)
    stage_summaries[Stage.ENVELOP] = {
        **envelop,
        "min_object_clearance_m": truth(min_clear["object_envelop"]),
        "object_contact": truth(tally.object_contact_envelop),
    }
    stage_summaries[Stage.TRANSPORT] = {
        **stage_summaries.get(Stage.TRANSPORT, {}),
        "object_final_xy": p_t,
        "in_receptacle": bool(rz.contains(p_t)),
        "whole_object_in_receptacle": whole_inside,
    }
    times = {f"{name}_s": tally.stage_time.get(name, 0.0) for name in sup.stages}
    times.setdefault("envelop_s", 0.0)
    times.setdefault("transport_s", 0.0)
    return {
        "scenario": sc.name,
        "scenario_path": path,
        "avoidance": sc.controller.avoidance,
        "solver_name": sc.controller.solver,
        "seed": seed,
        "stages": list(sup.stages),
        "until": sup.stages[-1],
        "success": success,
        "outcome": outcome,
        "reason": reason,
        "times": {
            **times,
            "total_s": obs.t,
            "wall_s": wall,
            "envelop_done_s": first_done[0] if first_done else None,
        },
        "transitions": [tr.__dict__ for tr in sup.transitions],
        **stage_summaries,
        "ground_truth": has_truth,
        **(
            {}
            if has_truth
            else {"note": "the plant has no ground truth: contacts and clearances not tallied"}
        ),
        "clearance": {
            "min_obstacle_m": truth(min_clear["obstacle"]),
            "min_wall_m": truth(min_clear["wall"]),
        },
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
            "stale_stops": stats.stale_stops,
            "unpins": stats.unpins,
            "restarts": stats.restarts,
            "restarts_kept": stats.restarts_kept,
            "explorations": stats.explorations,
            "explorations_kept": stats.explorations_kept,
            "exploration_calls": len(stats.exploration_iterations),
            "exploration_iteration_limit": sum(
                i >= sc.controller.max_iter for i in stats.exploration_iterations
            ),
            "shielded": stats.shielded,
            "iteration_limit": sum(i >= sc.controller.max_iter for i in stats.iterations),
        },
        "prediction_error": {
            "tube_sum_m_p50": _percentile(tally.tube_err, 50),
            "tube_sum_m_p95": _percentile(tally.tube_err, 95),
            "object_m_p50": _percentile(tally.obj_err, 50),
            "object_m_p95": _percentile(tally.obj_err, 95),
        },
    }
