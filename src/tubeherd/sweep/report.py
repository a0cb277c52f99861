"""A sweep's report: ``report.md``, ``results.json`` and its plots, from its result lines.

Success rates carry their Wilson 95 % interval, per difficulty class and variant; the
failure causes (:mod:`.taxonomy`) are counted; the time to deliver is compared with
the straight-line bound (robots to object to receptacle at v_max); solve times are
summarised; three plots: success by class and variant with the intervals, the CDF of
the time ratio, and thumbnails of the failed scenes.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.sweep.stats import percentiles, wilson

__all__ = ["summarise", "write_report"]

_CLASS_ORDER = ["easy", "medium", "hard", "paper", "listed"]


def _key_order(keys: Sequence[str]) -> list[str]:
    return sorted(keys, key=lambda k: (_CLASS_ORDER.index(k) if k in _CLASS_ORDER else 99, k))


def _rate(lines: Sequence[dict[str, Any]]) -> dict[str, Any]:
    n = len(lines)
    k = sum(bool(x["success"]) for x in lines)
    lo, hi = wilson(k, n)
    ratio = [x["time_ratio"] for x in lines if x.get("time_ratio") is not None]
    return {
        "runs": n,
        "delivered": k,
        "rate": k / n if n else None,
        "wilson95": [lo, hi],
        "time_ratio": percentiles(ratio, (50, 95)),
        "collisions": sum(x["cause"].startswith("collision") for x in lines),
    }


def summarise(lines: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Every figure of the report, from the result lines."""
    by: dict[tuple[str, str], list] = defaultdict(list)
    by_variant: dict[str, list] = defaultdict(list)
    for x in lines:
        by[(x["difficulty"], x["variant"])].append(x)
        by_variant[x["variant"]].append(x)
    variants = sorted(by_variant, key=lambda v: (v != "default", v))
    classes = _key_order({d for d, _ in by})
    causes = Counter(x["cause"] for x in lines)
    families = Counter(x["cause"].split(":")[0] for x in lines)
    solve_p50 = [x["solve_ms"]["p50"] for x in lines]
    solve_p95 = [x["solve_ms"]["p95"] for x in lines]
    solves = sum(x.get("solves", 0) for x in lines)
    limits = sum(x.get("iteration_limit", 0) for x in lines)
    return {
        "runs": len(lines),
        "overall": {v: _rate(by_variant[v]) for v in variants},
        "by_class": {c: {v: _rate(by[(c, v)]) for v in variants if by[(c, v)]} for c in classes},
        "causes": dict(causes.most_common()),
        "cause_families": dict(families.most_common()),
        "solve_ms": {"p50_of_runs": percentiles(solve_p50), "p95_of_runs": percentiles(solve_p95)},
        "iteration_limit_share": limits / solves if solves else None,
        "solves": solves,
        "wall_s": sum(x.get("wall_s") or 0.0 for x in lines),
        "peak_rss_mb": max((x.get("peak_rss_mb") or 0.0 for x in lines), default=0.0),
    }


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _f(v: float | None, n: int = 2) -> str:
    return "-" if v is None else f"{v:.{n}f}"


def _rate_cell(r: dict[str, Any]) -> str:
    lo, hi = r["wilson95"]
    return f"{r['delivered']}/{r['runs']} = {_pct(r['rate'])} [{_pct(lo)}, {_pct(hi)}]"


def render(d: dict[str, Any], title: str) -> str:
    variants = list(d["overall"])
    lines = [
        f"# {title}",
        "",
        f"{d['runs']} runs. Success is delivery (the scenario's criterion); the interval is "
        "Wilson's 95 %. The time ratio is the time to deliver over the straight-line bound "
        "(robots to object to receptacle centre at v_max), over the delivered runs.",
        "",
        "## Success by difficulty class",
        "",
        "| class | " + " | ".join(variants) + " |",
        "|---|" + "---|" * len(variants),
    ]
    for c, row in d["by_class"].items():
        lines.append(
            f"| {c} | "
            + " | ".join(_rate_cell(row[v]) if v in row else "-" for v in variants)
            + " |"
        )
    lines.append("| **all** | " + " | ".join(_rate_cell(d["overall"][v]) for v in variants) + " |")
    lines += [
        "",
        "## Time to deliver against the straight-line bound",
        "",
        "| class | variant | median ratio | p95 ratio | collisions |",
        "|---|---|---|---|---|",
    ]
    for c, row in d["by_class"].items():
        for v, r in row.items():
            tr = r["time_ratio"]
            lines.append(f"| {c} | {v} | {_f(tr['p50'])} | {_f(tr['p95'])} | {r['collisions']} |")
    lines += ["", "## Failure causes", "", "| cause | runs |", "|---|---|"]
    for cause, n in d["causes"].items():
        lines.append(f"| {cause} | {n} |")
    s = d["solve_ms"]
    lines += [
        "",
        "## Solver",
        "",
        f"{d['solves']} solves; median of the runs' median solve "
        f"{_f(s['p50_of_runs']['p50'], 1)} ms, of their p95 {_f(s['p95_of_runs']['p50'], 1)} ms "
        f"(p95 over runs {_f(s['p95_of_runs']['p95'], 1)} ms); "
        f"{_pct(d['iteration_limit_share'])} of the solves stopped at the iteration limit.",
        "",
        "![success by class](success.png)",
        "",
        "![time ratio CDF](time_ratio.png)",
        "",
        "![failed scenes](failures.png)",
        "",
    ]
    return "\n".join(lines)


def _success_plot(d: dict[str, Any], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    variants = list(d["overall"])
    classes = list(d["by_class"]) + ["all"]
    fig = Figure(figsize=(1.2 + 1.1 * len(classes) * max(1, len(variants)) / 2, 3.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    width = 0.8 / max(len(variants), 1)
    for j, v in enumerate(variants):
        xs, ys, lo, hi = [], [], [], []
        for i, c in enumerate(classes):
            r = d["overall"][v] if c == "all" else d["by_class"][c].get(v)
            if r is None or not r["runs"]:
                continue
            xs.append(i + (j - (len(variants) - 1) / 2) * width)
            ys.append(100 * r["rate"])
            lo.append(max(0.0, 100 * (r["rate"] - r["wilson95"][0])))
            hi.append(max(0.0, 100 * (r["wilson95"][1] - r["rate"])))
        ax.bar(xs, ys, width * 0.9, yerr=[lo, hi], capsize=3, label=v)
    ax.set_xticks(range(len(classes)), classes)
    ax.set_ylim(0, 105)
    ax.set_ylabel("delivered, % (Wilson 95 %)")
    ax.grid(axis="y", alpha=0.3)
    if len(variants) > 1:
        ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)


def _ratio_plot(lines: Sequence[dict[str, Any]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.2, 3.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    groups: dict[str, list[float]] = defaultdict(list)
    for x in lines:
        if x.get("time_ratio") is not None:
            groups[f"{x['difficulty']} / {x['variant']}"].append(x["time_ratio"])
    for name in sorted(groups):
        r = np.sort(groups[name])
        ax.step(r, np.arange(1, len(r) + 1) / len(r), where="post", label=name)
    for bound in (1.5, 3.0):
        ax.axvline(bound, color="0.6", lw=0.8, ls="--")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("time to deliver / straight-line bound")
    ax.set_ylabel("fraction of delivered runs")
    ax.grid(alpha=0.3)
    if groups:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def _failures_plot(lines: Sequence[dict[str, Any]], runs: dict[str, str], path: Path) -> None:
    """Thumbnails of the failed runs: the start light, where each run ended dark."""
    from tubeherd.runner import LOG_NAME, read_log
    from tubeherd.viz.plots import thumbnail_grid
    from tubeherd.viz.report import observations

    obs, titles = [], []
    for x in [x for x in lines if not x["success"]][:30]:
        try:
            header, steps, _ = read_log(Path(runs[x["run_id"]]) / LOG_NAME)
            seq = observations(header, [steps[0], steps[-1]])
        except (OSError, ValueError, KeyError, IndexError):
            continue  # a crashed run has no log to draw
        obs.append(seq)
        titles.append(f"{x['scene']} {x['variant']} s{x['seed']}: {x['cause']}")
    if obs:
        thumbnail_grid(obs, titles, path, robot_radius=0.04)
        return
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4, 1), dpi=100)
    FigureCanvasAgg(fig)
    fig.text(0.5, 0.5, "no failed run with a log", ha="center", va="center")
    fig.savefig(path)


def write_report(
    out: Path, lines: Sequence[dict[str, Any]], runs: dict[str, str], title: str
) -> dict[str, Any]:
    """Write ``report.md``, ``results.json`` and the plots into ``out``; the figures.
    ``runs`` maps each run's id to its folder."""
    d = summarise(lines)
    (out / "results.json").write_text(
        json.dumps({"summary": d, "runs": list(lines)}, indent=1) + "\n"
    )
    _success_plot(d, out / "success.png")
    _ratio_plot(lines, out / "time_ratio.png")
    _failures_plot(lines, runs, out / "failures.png")
    (out / "report.md").write_text(render(d, title))
    return d
