"""Sweeps: every scene x variant x seed of a suite, on a process pool or a Ray cluster.

Each run writes its own folder (``runs/<scene>/<variant>/seed<k>/``: ``run.jsonl``,
``summary.json``, and ``error.txt`` when it raised) and one line of
``results.jsonl``. A run is written into ``<folder>.partial`` and renamed when it ends,
so a folder with a ``summary.json`` is a finished run. Rerunning the same command
skips finished runs (their lines are rebuilt from their folders when the sweep was
killed before writing them): ``kill -9`` of the sweep, or of a worker, loses at most
the runs in flight; a run whose worker dies is recorded as ``crashed`` and the sweep
goes on.

Back ends: ``local``, a pool of worker processes of this machine (no extra
dependency), and ``ray``, Ray tasks on a cluster (``--address``) or on a local Ray
started for the sweep (the ``tubeherd[cluster]`` extra). Both run the same
:func:`run_one`, so the same scenes and seeds give the same outcomes.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from tubeherd.errors import InputError, ScenarioError

__all__ = ["RunSpec", "SweepPlan", "plan_sweep", "run_one", "run_sweep", "FAULT_PROFILES"]

RESULTS = "results.jsonl"

#: Named variants: the fault profiles of the benchmark (a variant NAME with no keys).
FAULT_PROFILES: dict[str, tuple[str, ...]] = {
    "noise1": ("simulation.observation_noise=0.001",),
    "noise2": ("simulation.observation_noise=0.002",),
    "noise5": ("simulation.observation_noise=0.005",),
    "dropout10": ("simulation.marker_dropout=0.1",),
    "dropout30": ("simulation.marker_dropout=0.3",),
    "latency1": ("simulation.latency=1",),
    "latency2": ("simulation.latency=2",),
    "lag": ("simulation.actuation_lag=0.15",),
    "stiff": ("tube.young_modulus=4e7",),
    "soft": ("tube.young_modulus=1e7",),
    "heavy": ("objects.0.mass=0.6",),
    "slippery": ("objects.0.friction=0.1",),
    "grippy": ("objects.0.friction=0.8",),
    "camera": (
        "simulation.observation_noise=0.002",
        "simulation.marker_dropout=0.1",
        "simulation.latency=1",
    ),
}


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep (picklable: it crosses to worker processes)."""

    run_id: str
    scene: str
    difficulty: str
    scenario: str
    variant: str
    overrides: tuple[str, ...]
    seed: int
    out: str
    wall_limit: float = 1800.0
    stages: str | None = None  # "module:function" giving a user's stage table


@dataclass
class SweepPlan:
    """What a sweep will run."""

    out: Path
    specs: list[RunSpec]
    scenes: dict[str, str] = field(default_factory=dict)  # name -> difficulty
    scene_paths: dict[str, str] = field(default_factory=dict)  # name -> scenario file
    variants: dict[str, tuple[str, ...]] = field(default_factory=dict)
    generation: dict[str, Any] = field(default_factory=dict)
    suite: dict[str, Any] = field(default_factory=dict)


def parse_variant(text: str) -> tuple[str, tuple[str, ...]]:
    """``NAME:key=value,key=value`` (or a fault profile's NAME) as (name, overrides)."""
    name, sep, rest = text.partition(":")
    name = name.strip()
    if not name or "/" in name or name.startswith("."):
        raise InputError(f"--variant {text!r}: expected NAME:key=value,... with a plain NAME")
    if not sep:
        if name in FAULT_PROFILES:
            return name, FAULT_PROFILES[name]
        if name == "default":
            return name, ()
        raise InputError(
            f"--variant {text!r}: no keys, and not a fault profile "
            f"(profiles: {', '.join(FAULT_PROFILES)})"
        )
    items = tuple(s.strip() for s in rest.split(",") if s.strip())
    if not items or any("=" not in s for s in items):
        raise InputError(f"--variant {text!r}: expected key=value items after {name}:")
    return name, items


def plan_sweep(
    suite_path: str | Path,
    out: Path,
    variants: Sequence[str] = (),
    seeds: int = 1,
    stages: str | None = None,
) -> SweepPlan:
    """Load the suite, generate its scenes into ``out/scenes``, check every scene under
    every variant (an error names the key before anything runs) and list the runs."""
    from tubeherd.scenario import load_scenario
    from tubeherd.sweep.generator import generate, write_scenes
    from tubeherd.sweep.suite import load_suite

    if seeds < 1:
        raise InputError(f"--seeds {seeds}: must be at least 1")
    suite = load_suite(suite_path)
    parsed = [parse_variant(v) for v in variants] or [("default", ())]
    names = [n for n, _ in parsed]
    if len(set(names)) != len(names):
        raise InputError(f"--variant: names must differ, got {names}")
    if stages is not None:
        _stage_factory(stages)  # fails now with a clear message if it cannot be imported
    gen = generate(suite)
    scenes: dict[str, tuple[str, str]] = {}
    for name in suite.scenarios:
        sc = load_scenario(name)
        scenes[sc.name] = (name, "paper" if name.startswith("paper/") else "listed")
    # A sweep's scenes go into its own folder (written only once every check passed).
    tmp_scenes = out / "scenes.partial"
    paths = write_scenes(gen, tmp_scenes)
    for scene, p in zip(gen.scenes, paths, strict=True):
        scenes[scene.name] = (str(out / "scenes" / p.name), scene.difficulty)
    base = (f"simulation.time_limit={suite.time_limit}", *suite.overrides)
    for scene, (path, _) in scenes.items():
        for vname, over in parsed:
            src = tmp_scenes / Path(path).name if path.startswith(str(out / "scenes")) else path
            try:
                load_scenario(src, [*base, *over])
            except ScenarioError as e:
                shutil.rmtree(tmp_scenes, ignore_errors=True)
                raise InputError(f"variant {vname}, scene {scene}: {e.problems[0]}") from None
    final = out / "scenes"
    if final.exists():
        shutil.rmtree(final)
    tmp_scenes.rename(final)
    specs = [
        RunSpec(
            run_id=f"{scene}/{vname}/seed{k}",
            scene=scene,
            difficulty=difficulty,
            scenario=path,
            variant=vname,
            overrides=(*base, *over),
            seed=k,
            out=str(out / "runs" / scene / vname / f"seed{k}"),
            wall_limit=max(600.0, 12.0 * suite.time_limit),
            stages=stages,
        )
        for scene, (path, difficulty) in scenes.items()
        for vname, over in parsed
        for k in range(seeds)
    ]
    return SweepPlan(
        out=out,
        specs=specs,
        scenes={s: d for s, (_, d) in scenes.items()},
        scene_paths={s: p for s, (p, _) in scenes.items()},
        variants=dict(parsed),
        generation=gen.summary(),
        suite=suite.model_dump(mode="json"),
    )


def _stage_factory(ref: str) -> Callable[[Any], Any]:
    import importlib

    module, _, attr = ref.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as e:
        raise InputError(f"--stages {ref}: cannot import it ({e})") from None


# ------------------------------------------------------------------------ one run


class _WallLimit(Exception):
    pass


def _alarm(signum: int, frame: Any) -> None:
    raise _WallLimit()


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Run one mission of a sweep into its folder; its line of ``results.jsonl``. Never
    raises: a run that raises (or overruns ``wall_limit``) is a ``crashed`` line, its
    traceback in ``error.txt``."""
    import resource

    from tubeherd.runner import LOG_NAME, read_log, run_mission
    from tubeherd.scenario import load_scenario
    from tubeherd.sweep.taxonomy import classify

    final, partial = Path(spec.out), Path(spec.out + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    t0 = time.perf_counter()
    try:
        old = signal.signal(signal.SIGALRM, _alarm)
    except (AttributeError, ValueError):  # no alarms here (not the main thread)
        old = None
    if old is not None:
        signal.setitimer(signal.ITIMER_REAL, spec.wall_limit)
    try:
        sc = load_scenario(spec.scenario, spec.overrides)
        stages = _stage_factory(spec.stages)(sc) if spec.stages else None
        summary = run_mission(
            sc, seed=spec.seed, out_dir=partial, stages=stages, scenario_path=spec.scenario
        ).summary
        _, steps, _ = read_log(partial / LOG_NAME)
        line = _line(spec, sc, summary, classify(summary, steps))
    except BaseException as e:  # noqa: BLE001 - a run never stops the sweep
        if isinstance(e, KeyboardInterrupt):
            raise
        why = f"wall time over {spec.wall_limit:.0f} s" if isinstance(e, _WallLimit) else repr(e)
        (partial / "error.txt").write_text(traceback.format_exc())
        line = _crashed(spec, f"the run raised: {why}")
    finally:
        if old is not None:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    line["wall_s"] = time.perf_counter() - t0
    line["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if line["outcome"] == "crashed":
        (partial / "summary.json").write_text(json.dumps(line, indent=2) + "\n")
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return line


def _straight_line_s(sc: Any) -> float:
    """The straight-line bound: robots' midpoint to the object, plus the object to the
    receptacle's centre, at v_max."""
    import numpy as np

    mid = np.mean([p[:2] for p in sc.robots.initial], axis=0)
    p_t = np.asarray(sc.objects[0].pose[:2])
    T_z = np.asarray(sc.receptacle.center)
    return float((np.linalg.norm(mid - p_t) + np.linalg.norm(p_t - T_z)) / sc.robots.v_max)


def _identity(spec: RunSpec) -> dict[str, Any]:
    """The fields of a result line that name its run."""
    return {
        "run_id": spec.run_id,
        "scene": spec.scene,
        "difficulty": spec.difficulty,
        "variant": spec.variant,
        "seed": spec.seed,
    }


def _line(spec: RunSpec, sc: Any, s: dict[str, Any], cause: str) -> dict[str, Any]:
    sol = s["solver"]
    bound = _straight_line_s(sc)
    total = s["times"]["total_s"]
    return {
        **_identity(spec),
        "outcome": s["outcome"],
        "success": bool(s["success"]),
        "cause": cause,
        "reason": s["reason"],
        "times": {k: s["times"].get(k) for k in ("envelop_s", "transport_s", "total_s")},
        "straight_line_s": bound,
        "time_ratio": total / bound if s["success"] and bound > 0 else None,
        "solve_ms": {"p50": sol["median_ms"], "p95": sol["p95_ms"], "max": sol["max_ms"]},
        "solves": sol["n_solves"],
        "iteration_limit": sol.get("iteration_limit", 0),
        "clearance": {
            "obstacle_m": s["clearance"]["min_obstacle_m"],
            "wall_m": s["clearance"]["min_wall_m"],
        },
    }


def _crashed(spec: RunSpec, reason: str) -> dict[str, Any]:
    return {
        **_identity(spec),
        "outcome": "crashed",
        "success": False,
        "cause": "crashed",
        "reason": reason,
        "times": {"envelop_s": None, "transport_s": None, "total_s": None},
        "straight_line_s": None,
        "time_ratio": None,
        "solve_ms": {"p50": None, "p95": None, "max": None},
        "solves": 0,
        "iteration_limit": 0,
        "clearance": {"obstacle_m": None, "wall_m": None},
    }


# ------------------------------------------------------------------------ back ends


def _worker(conn: Any) -> None:
    """A pool worker: runs the specs it is sent until it is sent None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the sweep's process handles Ctrl-C
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    while True:
        spec = conn.recv()
        if spec is None:
            return
        conn.send(run_one(spec))


def run_local(
    specs: Sequence[RunSpec], jobs: int, on_result: Callable[[dict[str, Any]], None]
) -> None:
    """Run ``specs`` on ``jobs`` worker processes; a worker that dies costs only its run
    (recorded as crashed) and is replaced."""
    ctx = mp.get_context("forkserver" if os.environ.get("TUBEHERD_FORKSERVER") else "fork")
    queue = deque(specs)
    workers: dict[Any, tuple[Any, Any, RunSpec | None]] = {}

    def start() -> None:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child,), daemon=True)
        proc.start()
        child.close()
        workers[proc.sentinel] = (proc, parent, None)
        assign(proc.sentinel)

    def assign(key: Any) -> None:
        proc, conn, _ = workers[key]
        if queue:
            spec = queue.popleft()
            conn.send(spec)
            workers[key] = (proc, conn, spec)
        else:
            conn.send(None)
            workers[key] = (proc, conn, None)

    try:
        for _ in range(min(jobs, len(queue))):
            start()
        while any(spec is not None for _, _, spec in workers.values()):
            by_conn = {conn: key for key, (_, conn, _) in workers.items()}
            ready = wait([*by_conn, *workers])
            for r in ready:
                if r in by_conn and r in {c for _, c, _ in workers.values()}:
                    key = by_conn[r]
                    try:
                        line = r.recv()
                    except (EOFError, OSError):
                        continue  # the process died: its sentinel says so
                    on_result(line)
                    assign(key)
            for key in [k for k in ready if k in workers]:
                proc, conn, spec = workers[key]
                if proc.is_alive():
                    continue
                proc.join()
                del workers[key]
                if spec is not None:
                    code = proc.exitcode
                    why = f"signal {-code}" if code is not None and code < 0 else f"exit {code}"
                    on_result(_crashed_dir(spec, f"the worker died ({why})"))
                    if queue:
                        start()
    finally:
        for _proc, conn, _ in workers.values():
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for proc, _, _ in workers.values():
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()


def _crashed_dir(spec: RunSpec, reason: str) -> dict[str, Any]:
    """A crashed line for a run whose worker died, with its folder marked finished."""
    final, partial = Path(spec.out), Path(spec.out + ".partial")
    partial.mkdir(parents=True, exist_ok=True)
    (partial / "error.txt").write_text(reason + "\n")
    line = _crashed(spec, reason)
    line["wall_s"], line["peak_rss_mb"] = None, None
    (partial / "summary.json").write_text(json.dumps(line, indent=2) + "\n")
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return line


def run_ray(
    specs: Sequence[RunSpec],
    jobs: int,
    address: str | None,
    on_result: Callable[[dict[str, Any]], None],
) -> None:
    """Run ``specs`` as Ray tasks (one CPU each) on the cluster at ``address``, or on a
    local Ray started with ``jobs`` CPUs."""
    try:
        import ray
    except ImportError:
        raise InputError("--backend ray needs Ray: pip install 'tubeherd[cluster]'") from None
    started = not ray.is_initialized()
    if started and address and address != "auto":
        _check_reachable(address)
    if started:
        try:
            if address:
                ray.init(address=address, log_to_driver=False, include_dashboard=False)
            else:
                ray.init(num_cpus=jobs, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise InputError(
                f"--address {address}: cannot reach a Ray cluster there ({e})"
            ) from None
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_run)
    try:
        pending = {task.remote(spec): spec for spec in specs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                spec = pending.pop(ref)
                try:
                    line = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a worker that died, or Ray's errors
                    line = _crashed_dir(spec, f"the Ray task failed: {type(e).__name__}")
                on_result(line)
    finally:
        if started:
            ray.shutdown()


def _check_reachable(address: str, timeout: float = 3.0) -> None:
    """Refuse an address where nothing listens (Ray would retry for minutes)."""
    import socket

    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as e:
        raise InputError(f"--address {address}: cannot reach a Ray cluster there ({e})") from None


def _ray_run(spec: RunSpec) -> dict[str, Any]:
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    return run_one(spec)


# ---------------------------------------------------------------------- the sweep


def _read_results(path: Path) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a torn last line of a killed sweep
        if isinstance(rec, dict) and "run_id" in rec:
            out[rec["run_id"]] = rec
    return out


def _recover(spec: RunSpec) -> dict[str, Any] | None:
    """The line of a finished run whose line was not written (the sweep was killed)."""
    from tubeherd.runner import LOG_NAME, read_log
    from tubeherd.scenario import load_scenario
    from tubeherd.sweep.taxonomy import classify

    d = Path(spec.out)
    summary_path = d / "summary.json"
    if not summary_path.exists():
        return None
    s = json.loads(summary_path.read_text())
    if s.get("outcome") == "crashed" and "run_id" in s:
        return s
    _, steps, _ = read_log(d / LOG_NAME)
    line = _line(spec, load_scenario(spec.scenario, spec.overrides), s, classify(s, steps))
    line["wall_s"], line["peak_rss_mb"] = s["times"].get("wall_s"), None
    return line


def run_sweep(
    plan: SweepPlan,
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run the plan's runs not yet finished; every run's line, in the plan's order."""
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: must be at least 1")
    if backend not in ("local", "ray"):
        raise InputError(f"--backend {backend}: choose local or ray")
    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "plan.json").write_text(
        json.dumps(
            {
                "suite": plan.suite,
                "variants": plan.variants,
                "scenes": plan.scenes,
                "generation": plan.generation,
                "runs": [asdict(s) for s in plan.specs],
            },
            indent=1,
        )
    )
    results_path = out / RESULTS
    done = _read_results(results_path)
    by_id = {s.run_id: s for s in plan.specs}
    done = {k: v for k, v in done.items() if k in by_id}
    f = results_path.open("a")
    total, count = len(plan.specs), len(done)

    def record(line: dict[str, Any]) -> None:
        nonlocal count
        if line["run_id"] in done:
            return
        done[line["run_id"]] = line
        f.write(json.dumps(line) + "\n")
        f.flush()
        os.fsync(f.fileno())
        count += 1
        if progress:
            progress(count, total, line)

    try:
        todo = []
        for spec in plan.specs:
            if spec.run_id in done:
                continue
            line = _recover(spec)
            if line is not None:
                record(line)
            else:
                shutil.rmtree(spec.out + ".partial", ignore_errors=True)
                todo.append(spec)
        if backend == "local":
            run_local(todo, jobs, record)
        else:
            run_ray(todo, jobs, address, record)
    finally:
        f.close()
    return [done[s.run_id] for s in plan.specs if s.run_id in done]
