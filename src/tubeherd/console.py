"""What the command line shows and where it writes: output folders that can be made,
the progress bar of a run, a run's summary in a few lines (shared by every command
that runs a mission, simulated or live)."""

from __future__ import annotations

from pathlib import Path

from tubeherd.errors import InputError

__all__ = ["Progress", "out_dir", "print_summary"]


def out_dir(path: str | Path, flag: str = "--out") -> Path:
    """An output folder that can be made: neither it nor any existing parent is a file."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists() and not q.is_dir():
            raise InputError(f"{flag} {path}: {q} is a file, not a folder")
    return p


class Progress:
    """A rich progress bar of simulated time, labelled with the stage."""

    def __init__(self, quiet: bool, total: float):
        self.quiet, self.total = quiet, total

    def __enter__(self):  # noqa: ANN204
        if self.quiet:
            return None
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self._p = Progress(
            TextColumn("{task.description:>10}"),
            BarColumn(),
            TextColumn("{task.completed:6.1f} / {task.total:.0f} s simulated"),
            TimeElapsedColumn(),
            transient=True,
        )
        self._p.start()
        self._task = self._p.add_task("envelop", total=self.total)
        return lambda stage, t: self._p.update(self._task, completed=t, description=stage)

    def __exit__(self, *exc: object) -> None:
        if not self.quiet:
            self._p.stop()


def print_summary(s: dict) -> None:
    t, sol = s["times"], s["solver"]
    print(f"{s['scenario']}: {s['outcome']} ({s['reason']})")
    print(
        f"  times: envelop {t['envelop_s']:.1f} s, transport {t['transport_s']:.1f} s, "
        f"total {t['total_s']:.1f} s simulated in {t['wall_s']:.1f} s"
    )
    e = s["envelop"]
    if e["final_distance_m"] is not None:
        print(
            f"  enveloping: ||p_v - p_t|| {e['final_distance_m']:.3f} m, theta "
            f"{e['final_theta_rad']:.3f} rad, min object clearance "
            + (
                "not known (no ground truth)"
                if e["min_object_clearance_m"] is None
                else f"{e['min_object_clearance_m']:.3f} m"
            )
        )
    c = s["clearance"]
    fmt = lambda v: "none near" if v is None or v == float("inf") else f"{v:.3f} m"  # noqa: E731
    print(f"  clearance: obstacles {fmt(c['min_obstacle_m'])}, walls {fmt(c['min_wall_m'])}")
    if sol["n_solves"]:
        print(
            f"  solver: {sol['n_solves']} solves, median {sol['median_ms']:.1f} ms, "
            f"p95 {sol['p95_ms']:.1f} ms, max {sol['max_ms']:.1f} ms, "
            f"{sol['failures']} failures, {sol['fallbacks']} fallbacks"
        )
