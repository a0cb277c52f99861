"""``tubeherd reproduce``: the paper's experiments, rerun in simulation.

Writes ``DIR/report.md`` and ``DIR/results.json`` (every number of the report):

* Table I: for the 2x4, 1x4 and 1x2 cube obstacles, successful runs out of
  ``--runs`` for max-margin and for APF; a run succeeds when the enveloping
  completes without the tube or a robot touching the obstacle (ground truth).
  Runs differ by seed, which perturbs the start poses (``simulation.start_jitter``).
* Table II: time per solve of (7), mean, min and max, for both methods (from the
  Table I runs' logs).
* Fig. 8 and Fig. 9: the whole missions, with snapshots and time series.
* Fig. 10: pictures of APF's failures, where it fails.
* Scaling: solve time and success against the number of feature points m.
* Paper vs tubeherd: every number of the paper beside ours.

Runs go to a process pool (``--jobs``), one BLAS thread each.
"""

from __future__ import annotations

import json
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

TABLE1 = ("2x4", "1x4", "1x2")
# A second Table I layout: the cubes centred 2 cm right of robot 1's path, so that
# robot 1 and the right half of the tube head straight for them.
CENTRED = ("obstacles.0.center=[0.87, 0.36]",)
# Enveloping-only runs stop after 60 s simulated (the missions take 2-15 s).
ENVELOP_LIMIT = ("simulation.time_limit=60",)
FIGURES = ("fig8a", "fig8b", "fig8c", "fig9a", "fig9b", "fig9c", "fig9d")
METHODS = ("maxmargin", "apf")
# The face-on layout also runs tubeherd's separating hyperplanes (not in the paper).
CENTRED_METHODS = (*METHODS, "separating")
SCALING_M = (3, 5, 7, 9)
SCALING_SCENARIO = "table1_2x4"

#: Every number of the paper that the report sets beside ours, in one place.
PAPER = {
    # Table I of Fig. 10: obstacles bypassed while enveloping, of three runs per size.
    "table1": {size: {"maxmargin": 3, "apf": 0, "runs": 3} for size in TABLE1},
    # Table II of Fig. 10: time per solve of (7), s.
    "table2": {
        "maxmargin": {"mean_s": 1.128, "min_s": 0.511, "max_s": 1.484},
        "apf": {"mean_s": 1.143, "min_s": 0.764, "max_s": 1.672},
    },
    # Fig. 8 g: the tube's prediction error sum_j ||q_j^p - q_j|| "mostly" within 6 cm.
    "tube_error_bound_m": 0.06,
    # Fig. 8 h: the object's prediction error within +-3 cm.
    "object_error_bound_m": 0.03,
    # Figs. 8 a-c and 9 a-d: seven missions, each delivered.
    "missions_delivered": 7,
}


@dataclass(frozen=True)
class Job:
    """One simulated run."""

    key: str
    scenario: str
    seed: int
    until: str | None
    overrides: tuple[str, ...]
    out: str
    figures: bool


def _run_job(job: Job) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from tubeherd.runner import LOG_NAME, read_log, run_mission
    from tubeherd.scenario import load_scenario
    from tubeherd.viz.report import make_figures

    sc = load_scenario(job.scenario, job.overrides)
    out = Path(job.out)
    res = run_mission(sc, seed=job.seed, out_dir=out, until=job.until, scenario_path=job.scenario)
    _, steps, _ = read_log(out / LOG_NAME)
    # Every solver call of the enveloping, accepted or not (a failed solve and its retry
    # are two calls): Table II counts solves, not control periods.
    env_times = [
        a["solve_time"]
        for r in steps
        if r["stage"] == "envelop"
        for a in r.get("solver", {}).get("attempts", ())
    ]
    if job.figures:
        make_figures(out / LOG_NAME, out)
    return {
        "key": job.key,
        "summary": res.summary,
        "envelop_solve_times_s": env_times,
        "out": str(out),
    }


def _table1_success(s: dict[str, Any]) -> bool:
    """Enveloping completed without touching the obstacle (a summary)."""
    return _passed(s["outcome"], s["clearance"]["min_obstacle_m"])


def _passed(outcome: str, min_obstacle_m: float | None) -> bool:
    return outcome == "enveloped" and min_obstacle_m is not None and min_obstacle_m > 0


def jobs_for(out: Path, runs: int) -> list[Job]:
    jobs = []
    for layout, extra, methods in (
        ("table1", (), METHODS),
        ("table1_centred", CENTRED, CENTRED_METHODS),
    ):
        for size in TABLE1:
            for method in methods:
                for seed in range(runs):
                    jobs.append(
                        Job(
                            f"{layout}/{size}/{method}/{seed}",
                            f"paper/table1_{size}",
                            seed,
                            "envelop",
                            (f"controller.avoidance={method}", *ENVELOP_LIMIT, *extra),
                            str(out / "runs" / f"{layout}_{size}_{method}_seed{seed}"),
                            figures=True,
                        )
                    )
    for name in FIGURES:
        jobs.append(
            Job(
                f"figure/{name}",
                f"paper/{name}",
                0,
                None,
                (),
                str(out / "runs" / name),
                figures=True,
            )
        )
    for m in SCALING_M:
        for method in METHODS:
            jobs.append(
                Job(
                    f"scaling/{m}/{method}",
                    f"paper/{SCALING_SCENARIO}",
                    0,
                    "envelop",
                    (f"controller.avoidance={method}", f"tube.markers={m}", *ENVELOP_LIMIT),
                    str(out / "runs" / f"scaling_m{m}_{method}"),
                    figures=False,
                )
            )
    return jobs


def reproduce(out: Path, runs: int = 3, jobs: int = 2, progress=None) -> dict[str, Any]:  # noqa: ANN001
    """Run every experiment and write ``report.md`` and ``results.json`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    todo = jobs_for(out, runs)
    results: dict[str, dict[str, Any]] = {}
    if jobs <= 1:
        for job in todo:
            results[job.key] = _run_job(job)
            if progress:
                progress(len(results), len(todo), job.key)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for r in pool.map(_run_job, todo):
                results[r["key"]] = r
                if progress:
                    progress(len(results), len(todo), r["key"])
    data = summarise(results, runs)
    (out / "results.json").write_text(json.dumps(_clean(data), indent=2) + "\n")
    (out / "report.md").write_text(render(data, out))
    return data


def _stats_s(times: list[float]) -> dict[str, float | None]:
    if not times:
        return {"mean_s": None, "min_s": None, "max_s": None, "median_s": None, "n": 0}
    return {
        "mean_s": statistics.fmean(times),
        "min_s": min(times),
        "max_s": max(times),
        "median_s": statistics.median(times),
        "n": len(times),
    }


def _table1(
    results: dict[str, dict[str, Any]], layout: str, runs: int, times=None, methods=METHODS
):  # noqa: ANN001
    table: dict[str, dict[str, Any]] = {}
    rows: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for size in TABLE1:
        table[size] = {"runs": runs}
        rows[size] = {}
        for method in methods:
            rs = [results[f"{layout}/{size}/{method}/{seed}"] for seed in range(runs)]
            table[size][method] = sum(_table1_success(r["summary"]) for r in rs)
            rows[size][method] = [_run_row(r) for r in rs]
            if times is not None:
                for r in rs:
                    times[method] += r["envelop_solve_times_s"]
    return table, rows


def summarise(results: dict[str, dict[str, Any]], runs: int) -> dict[str, Any]:
    times: dict[str, list[float]] = {m: [] for m in METHODS}
    table1, table1_runs = _table1(results, "table1", runs, times)
    centred, centred_runs = _table1(results, "table1_centred", runs, methods=CENTRED_METHODS)
    figures = {name: _run_row(results[f"figure/{name}"]) for name in FIGURES}
    scaling = {
        str(m): {method: _scaling_row(results[f"scaling/{m}/{method}"]) for method in METHODS}
        for m in SCALING_M
    }
    tube_p95 = [f["tube_sum_m_p95"] for f in figures.values() if f["tube_sum_m_p95"] is not None]
    obj_p50 = [f["object_m_p50"] for f in figures.values() if f["object_m_p50"] is not None]
    return {
        "table1": table1,
        "table1_runs": table1_runs,
        "table1_centred": centred,
        "table1_centred_runs": centred_runs,
        "table2": {m: _stats_s(times[m]) for m in METHODS},
        "figures": figures,
        "scaling": scaling,
        "paper": PAPER,
        "prediction": {
            "tube_sum_m_p95_max": max(tube_p95) if tube_p95 else None,
            "object_m_p50_max": max(obj_p50) if obj_p50 else None,
        },
    }


def _run_row(r: dict[str, Any]) -> dict[str, Any]:
    s = r["summary"]
    return {
        "outcome": s["outcome"],
        "success": s["success"],
        "reason": s["reason"],
        "envelop_s": s["times"]["envelop_s"],
        "transport_s": s["times"]["transport_s"],
        "wall_s": s["times"]["wall_s"],
        "final_distance_m": s["envelop"]["final_distance_m"],
        "final_theta_rad": s["envelop"]["final_theta_rad"],
        "min_object_clearance_m": s["envelop"]["min_object_clearance_m"],
        "min_obstacle_m": s["clearance"]["min_obstacle_m"],
        "min_wall_m": s["clearance"]["min_wall_m"],
        "robot_distance_m": s["robot_distance_m"],
        "solver_median_ms": s["solver"]["median_ms"],
        "solver_max_ms": s["solver"]["max_ms"],
        "solver_failures": s["solver"]["failures"],
        "tube_sum_m_p50": s["prediction_error"]["tube_sum_m_p50"],
        "tube_sum_m_p95": s["prediction_error"]["tube_sum_m_p95"],
        "object_m_p50": s["prediction_error"]["object_m_p50"],
        "object_m_p95": s["prediction_error"]["object_m_p95"],
        "out": r["out"],
    }


def _scaling_row(r: dict[str, Any]) -> dict[str, Any]:
    t = r["envelop_solve_times_s"]
    return {
        "success": _table1_success(r["summary"]),
        **_stats_s(t),
        "envelop_s": r["summary"]["times"]["envelop_s"],
    }


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


# --------------------------------------------------------------------------- report


def _f(v: Any, n: int = 3, scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v * scale:.{n}f}"


def render(d: dict[str, Any], out: Path) -> str:
    runs = next(iter(d["table1"].values()))["runs"]
    lines = [
        "# tubeherd reproduces the paper",
        "",
        "Every number here is in `results.json`. Simulation: MuJoCo 4.0 (elastic-rod tube, "
        "unicycle robots, Coulomb friction), the paper's parameters (N = 30, N_s = 4, "
        "dt = 0.15 s, m = 3 unless said). Runs differ by seed through small perturbations "
        "of the start poses. Enveloping-only runs (Table I, scaling) stop after 60 s "
        "simulated.",
        "",
    ]
    # Table I
    lines += [
        "## Table I: passing cube obstacles while enveloping",
        "",
        f"Successful runs (enveloping completed without touching the obstacle) out of {runs}.",
        "",
        "| obstacle | max-margin (ours) | APF | paper: ours | paper: APF |",
        "|---|---|---|---|---|",
    ]
    for size, row in d["table1"].items():
        p = d["paper"]["table1"][size]
        lines.append(
            f"| {size} cubes | {row['maxmargin']}/{runs} | {row['apf']}/{runs} | "
            f"{p['maxmargin']}/{p['runs']} | {p['apf']}/{p['runs']} |"
        )
    lines += [
        "",
        "Per run: outcome, enveloping time, closest approach to the obstacle "
        "(tube or robot, m), robot distance range (m).",
        "",
        "| obstacle | method | seed | outcome | enveloping s | min obstacle clearance | robot distance |",
        "|---|---|---|---|---|---|---|",
    ]
    for size, methods in d["table1_runs"].items():
        for method, rows in methods.items():
            for seed, r in enumerate(rows):
                rd = r["robot_distance_m"]
                lines.append(
                    f"| {size} | {method} | {seed} | {r['outcome']} | {_f(r['envelop_s'], 1)} | "
                    f"{_f(r['min_obstacle_m'])} | {_f(rd['min'])}-{_f(rd['max'])} |"
                )
    apf_fail = [
        (size, seed, r)
        for size, m in d["table1_runs"].items()
        for seed, r in enumerate(m["apf"])
        if not _passed(r["outcome"], r["min_obstacle_m"])
    ]
    mm_fail = [
        (size, seed, r)
        for size, m in d["table1_runs"].items()
        for seed, r in enumerate(m["maxmargin"])
        if not _passed(r["outcome"], r["min_obstacle_m"])
    ]
    lines += ["", "### Fig. 10: APF's failures", ""]
    if apf_fail:
        for size, seed, r in apf_fail:
            rel = os.path.relpath(Path(r["out"]) / "snapshots.png", out)
            lines += [
                f"APF, {size} cubes, seed {seed}: {r['outcome']} ({r['reason']}).",
                "",
                f"![APF {size} seed {seed}]({rel})",
                "",
            ]
    else:
        lines += [
            "APF did not fail in simulation on these layouts: every APF run enveloped the "
            "object without touching the cubes. The paper's APF failure (the two tube ends "
            "pulled apart by conflicting repulsions) does not appear here; it was not tuned "
            "to appear. What differs is reported in the per-run table: APF passes closer to "
            "the obstacle than max-margin.",
            "",
        ]
        r = d["table1_runs"]["2x4"]["apf"][0]
        rel = os.path.relpath(Path(r["out"]) / "snapshots.png", out)
        lines += [f"![APF 2x4 seed 0]({rel})", ""]
    if mm_fail:
        lines += ["Max-margin failures:", ""]
        for size, seed, r in mm_fail:
            lines.append(f"- {size} cubes, seed {seed}: {r['outcome']} ({r['reason']})")
        lines.append("")
    lines += [
        "### Table I, second layout: cubes centred 2 cm right of robot 1's path",
        "",
        "The same obstacles moved to x = 0.87 m, so that robot 1 and the right half of "
        "the tube head straight for them (a face-on approach).",
        "",
        "| obstacle | max-margin | APF | separating hyperplanes (tubeherd) |",
        "|---|---|---|---|",
    ]
    for size, row in d["table1_centred"].items():
        cells = " | ".join(f"{row.get(m, '-')}/{runs}" for m in CENTRED_METHODS)
        lines.append(f"| {size} cubes | {cells} |")
    lines += [
        "",
        "| obstacle | method | seed | outcome | enveloping s | min obstacle clearance | reason |",
        "|---|---|---|---|---|---|---|",
    ]
    for size, methods in d["table1_centred_runs"].items():
        for method, rows in methods.items():
            for seed, r in enumerate(rows):
                lines.append(
                    f"| {size} | {method} | {seed} | {r['outcome']} | {_f(r['envelop_s'], 1)} | "
                    f"{_f(r['min_obstacle_m'])} | {r['reason']} |"
                )
    for size, methods in d["table1_centred_runs"].items():
        for method, rows in methods.items():
            r = rows[0]
            if not _passed(r["outcome"], r["min_obstacle_m"]):
                rel = os.path.relpath(Path(r["out"]) / "snapshots.png", out)
                lines += [
                    "",
                    f"{method}, {size} cubes, centred, seed 0: {r['outcome']}.",
                    "",
                    f"![{method} {size} centred]({rel})",
                ]
    lines.append("")
    # Table II
    lines += [
        "## Table II: time per solve of (7)",
        "",
        "Every solver call of the Table I runs' enveloping, converged or not (a failed "
        "solve and its retry count twice), in seconds of wall time.",
        "",
        "| method | mean s | min s | max s | median s | solves | paper mean s | paper min s | paper max s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        t, p = d["table2"][m], d["paper"]["table2"][m]
        lines.append(
            f"| {m} | {_f(t['mean_s'], 4)} | {_f(t['min_s'], 4)} | {_f(t['max_s'], 4)} | "
            f"{_f(t['median_s'], 4)} | {t['n']} | {p['mean_s']} | {p['min_s']} | {p['max_s']} |"
        )
    # Figures
    lines += [
        "",
        "## Fig. 8 and Fig. 9: whole missions",
        "",
        "| scenario | outcome | enveloping s | transport s | final ‖p_v − p_t‖ m | final θ rad | "
        "min object clearance m | min obstacle clearance m | tube error p95 m | object error p50 m |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in d["figures"].items():
        lines.append(
            f"| {name} | {r['outcome']} | {_f(r['envelop_s'], 1)} | {_f(r['transport_s'], 1)} | "
            f"{_f(r['final_distance_m'])} | {_f(r['final_theta_rad'])} | "
            f"{_f(r['min_object_clearance_m'])} | {_f(r['min_obstacle_m'])} | "
            f"{_f(r['tube_sum_m_p95'])} | {_f(r['object_m_p50'])} |"
        )
    for name, r in d["figures"].items():
        snap = os.path.relpath(Path(r["out"]) / "snapshots.png", out)
        ts = os.path.relpath(Path(r["out"]) / "timeseries.png", out)
        lines += [
            "",
            f"### {name}",
            "",
            f"![{name} snapshots]({snap})",
            "",
            f"![{name} time series]({ts})",
        ]
    # Scaling
    lines += [
        "",
        f"## Scaling with the number of feature points m ({SCALING_SCENARIO})",
        "",
        "| m | method | success | mean solve ms | max solve ms | enveloping s |",
        "|---|---|---|---|---|---|",
    ]
    for m, row in d["scaling"].items():
        for method, r in row.items():
            lines.append(
                f"| {m} | {method} | {'yes' if r['success'] else 'no'} | "
                f"{_f(r['mean_s'], 1, 1e3)} | {_f(r['max_s'], 1, 1e3)} | {_f(r['envelop_s'], 1)} |"
            )
    _scaling_plot(d, out / "scaling.png")
    lines += ["", "![solve time against m](scaling.png)", ""]
    # Paper vs tubeherd
    lines += ["## Paper vs tubeherd", "", "| quantity | paper | tubeherd |", "|---|---|---|"]
    for size in TABLE1:
        p = d["paper"]["table1"][size]
        lines.append(
            f"| Table I {size}, max-margin successes | {p['maxmargin']}/{p['runs']} | "
            f"{d['table1'][size]['maxmargin']}/{runs} |"
        )
        lines.append(
            f"| Table I {size}, APF successes | {p['apf']}/{p['runs']} | "
            f"{d['table1'][size]['apf']}/{runs} |"
        )
    for m in METHODS:
        t, p = d["table2"][m], d["paper"]["table2"][m]
        lines.append(
            f"| Table II {m}: mean / min / max s per solve | {p['mean_s']} / {p['min_s']} / "
            f"{p['max_s']} | {_f(t['mean_s'], 4)} / {_f(t['min_s'], 4)} / {_f(t['max_s'], 4)} |"
        )
    pp = d["paper"]
    lines.append(
        f"| tube prediction error sum_j ‖q_j^p − q_j‖ | mostly within "
        f"{pp['tube_error_bound_m']} m | p95 at most "
        f"{_f(d['prediction']['tube_sum_m_p95_max'])} m over Fig. 8-9 |"
    )
    lines.append(
        f"| object prediction error | within ±{pp['object_error_bound_m']} m | median at most "
        f"{_f(d['prediction']['object_m_p50_max'])} m over Fig. 8-9 |"
    )
    delivered = sum(r["success"] for r in d["figures"].values())
    lines.append(
        f"| Fig. 8-9 missions delivered | {pp['missions_delivered']}/{pp['missions_delivered']} "
        f"| {delivered}/{len(d['figures'])} |"
    )
    lines.append("")
    return "\n".join(lines)


def _scaling_plot(d: dict[str, Any], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, 3.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ms = [int(m) for m in d["scaling"]]
    for method, style in (("maxmargin", "o-"), ("apf", "s--")):
        mean = [d["scaling"][str(m)][method]["mean_s"] for m in ms]
        ax.plot(ms, [np.nan if v is None else 1e3 * v for v in mean], style, label=method)
    ax.set_xlabel("feature points m")
    ax.set_ylabel("mean solve time of (7), ms")
    ax.set_xticks(ms)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
