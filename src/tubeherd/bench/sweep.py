"""``tubeherd bench sweep``: throughput and memory of sweeps, process pool against Ray.

The smoke suite (10 scenes) is swept with 1 and 2 jobs on the local process pool and
on a local Ray, in the same run; each prints its runs per minute, the peak resident
memory of its workers and of the sweep's own process. Ray's overhead is its wall time
over the pool's with as many jobs. From the measured per-run cost the benchmark
projects the wall time of a suite on a cluster of ``--cores`` cores.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["bench_sweep", "run"]


def run(args: argparse.Namespace) -> dict[str, Any]:
    return bench_sweep(quiet=args.json, results=getattr(args, "results", None))


def _sweep(suite: str, out: Path, jobs: int, backend: str) -> dict[str, Any]:
    from tubeherd.sweep import plan_sweep, run_sweep

    plan = plan_sweep(suite, out, (), 1)
    t0 = time.perf_counter()
    lines = run_sweep(plan, jobs=jobs, backend=backend)
    wall = time.perf_counter() - t0
    per_run = [x["wall_s"] for x in lines if x.get("wall_s")]
    return {
        "backend": backend,
        "jobs": jobs,
        "runs": len(lines),
        "wall_s": wall,
        "runs_per_minute": 60.0 * len(lines) / wall,
        "run_wall_s_total": sum(per_run),
        "worker_peak_rss_mb": max((x.get("peak_rss_mb") or 0.0) for x in lines),
        "outcomes": sorted((x["run_id"], x["cause"]) for x in lines),
    }


def bench_sweep(
    suite: str = "smoke", quiet: bool = False, cores: int = 64, results: str | None = None
) -> dict[str, Any]:
    """Sweep ``suite`` on both back ends with 1 and 2 jobs; throughput, memory, and, from
    the ``results.jsonl`` of a sweep of another suite (the standard one), a projection of
    its wall time on ``cores`` cores of a Ray cluster."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="tubeherd-bench-sweep-") as tmp:
        for backend in ("local", "ray"):
            for jobs in (1, 2):
                if backend == "ray":
                    try:
                        import ray  # noqa: F401
                    except ImportError:
                        continue
                row = _sweep(suite, Path(tmp) / f"{backend}{jobs}", jobs, backend)
                rows.append(row)
                if not quiet:
                    print(
                        f"{backend:5s} {jobs} job(s): {row['runs']} runs in {row['wall_s']:6.1f} s, "
                        f"{row['runs_per_minute']:5.2f} runs/min, worker peak RSS "
                        f"{row['worker_peak_rss_mb']:.0f} MB",
                        flush=True,
                    )
    parent_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result: dict[str, Any] = {
        "suite": suite,
        "sweeps": rows,
        "sweep_process_peak_rss_mb": parent_mb,
    }
    pool = {r["jobs"]: r for r in rows if r["backend"] == "local"}
    ray_rows = {r["jobs"]: r for r in rows if r["backend"] == "ray"}
    result["ray_overhead"] = {
        j: ray_rows[j]["wall_s"] / pool[j]["wall_s"] - 1 for j in ray_rows if j in pool
    }
    result["same_outcomes"] = all(
        ray_rows[j]["outcomes"] == pool[j]["outcomes"] for j in ray_rows if j in pool
    )
    # Per task, what a back end adds to the runs themselves (1 job: no overlap).
    result["per_task_overhead_s"] = {
        b: (r["wall_s"] - r["run_wall_s_total"]) / max(r["runs"], 1)
        for b, r in (("local", pool.get(1)), ("ray", ray_rows.get(1)))
        if r
    }
    if results:
        overhead = result["per_task_overhead_s"].get("ray", 0.0)
        result["projection"] = project(results, cores, max(overhead, 0.0))
    if not quiet:
        for j, o in result["ray_overhead"].items():
            print(f"Ray's overhead with {j} job(s): {100 * o:+.1f} % of the pool's wall time")
        print(f"same outcomes on both back ends: {result['same_outcomes']}")
        print(f"the sweep's own process: peak RSS {parent_mb:.0f} MB")
        if "projection" in result:
            p = result["projection"]
            print(
                f"projection: {p['runs']} runs ({p['cpu_s'] / 3600:.1f} CPU hours) on "
                f"{p['cores']} cores: {p['wall_s'] / 60:.1f} min"
            )
    return result


def project(
    results_jsonl: str | Path, cores: int = 64, per_task_overhead_s: float = 0.0
) -> dict[str, float]:
    """The wall time of a sweep on ``cores`` cores from its measured runs: the longest
    of (the total run time over the cores) and (the longest run), plus the scheduling
    overhead per task spread over the cores."""
    import json

    lines = [json.loads(x) for x in Path(results_jsonl).read_text().splitlines() if x.strip()]
    walls = [x["wall_s"] for x in lines if x.get("wall_s")]
    total = sum(walls)
    est = max(total / cores, max(walls, default=0.0)) + per_task_overhead_s * len(walls) / cores
    return {"runs": len(walls), "cpu_s": total, "cores": cores, "wall_s": est}
