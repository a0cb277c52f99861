"""The ``tubeherd`` command line.

Exit status: 0 success, 1 the task failed, 2 bad input (a message naming the
problem on stderr, no traceback, nothing written).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from tubeherd import __version__
from tubeherd.console import Progress as _progress
from tubeherd.console import out_dir as _out_dir
from tubeherd.console import print_summary as _print_summary
from tubeherd.errors import InputError, ScenarioError

#: The default mission (a scenario shipped with tubeherd).
DEFAULT_SCENARIO = "demo"


def _fail(msg: str) -> int:
    print(f"tubeherd: error: {msg}", file=sys.stderr)
    return 2


# ---------------------------------------------------------------------- commands


def cmd_validate(args: argparse.Namespace) -> int:
    from tubeherd.scenario import load_scenario

    status = 0
    for path in args.files:
        try:
            sc = load_scenario(path, args.set or ())
        except ScenarioError as e:
            for p in e.problems:
                print(f"{e.source}: {p}", file=sys.stderr)
            status = 2
            continue
        if not args.quiet:
            print(
                f"{path}: ok ({sc.name}: {len(sc.objects)} object(s), {len(sc.obstacles)} obstacle(s))"
            )
    return status


def _load(path: str, overrides: Sequence[str] = ()):  # noqa: ANN202
    from tubeherd.scenario import load_scenario

    return load_scenario(path, overrides)


def _out_path(path: str | Path, suffixes: tuple[str, ...]) -> Path:
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise InputError(f"--out {path}: expected a file ending in {' or '.join(suffixes)}")
    _out_dir(p.parent)
    return p


def cmd_show(args: argparse.Namespace) -> int:
    from tubeherd.plants.sim import World
    from tubeherd.viz.plots import scene_png

    sc = _load(args.scenario, args.set or ())
    out = _out_path(args.out, (".png",))
    with World(sc) as world:
        obs = world.reset(args.seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    scene_png(obs, out, robot_radius=sc.robots.radius, title=sc.name)
    print(f"wrote {out}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Run the default mission (``scenarios/demo.yaml``) and say where its outputs are;
    with ``--scripted``, drive the world open-loop instead (no controller)."""
    if not args.scripted:
        return cmd_run(
            argparse.Namespace(
                scenario=args.scenario,
                out=args.out,
                seed=args.seed,
                avoidance=None,
                solver=None,
                until="delivered",
                no_figures=False,
                quiet=False,
                set=args.set,
            )
        )
    return _scripted_demo(args)


def _scripted_demo(args: argparse.Namespace) -> int:
    """Validate and draw a scenario, then run the world under the scripted drive."""
    from tubeherd.plants.sim import World
    from tubeherd.plants.sim.drive import drive_duration, scripted_command
    from tubeherd.viz.plots import animate, scene_png, snapshot_figure

    sc = _load(args.scenario, args.set or ())
    out = _out_dir(args.out)
    print(f"{args.scenario}: valid ({sc.name})")
    with World(sc) as world:
        obs = world.reset(args.seed)
        frames = [obs]
        steps = round(drive_duration() / sc.simulation.control_period)
        t0 = time.perf_counter()
        worst_len = 0.0
        for _ in range(steps):
            obs = world.step(scripted_command(obs.t))
            frames.append(obs)
            worst_len = max(worst_len, abs(world.truth().tube_length - sc.tube.length))
        wall = time.perf_counter() - t0
        tr = world.truth()
    out.mkdir(parents=True, exist_ok=True)
    scene_png(
        frames[0], out / "scene.png", robot_radius=sc.robots.radius, title=f"{sc.name}: start"
    )
    snapshot_figure(
        frames,
        robot_radius=sc.robots.radius,
        title=f"{sc.name}: scripted drive",
        path=out / "snapshots.png",
    )
    animate(frames, out / "drive.gif", robot_radius=sc.robots.radius)
    x, y, _ = tr.object_poses[0]
    print(
        f"scripted drive: {obs.t:.1f} s simulated in {wall:.1f} s ({obs.t / wall:.0f}x real time); "
        f"object moved to ({x:.3f}, {y:.3f}) m; tube length within "
        f"{1000 * worst_len:.1f} mm of {sc.tube.length} m"
    )
    for name in ("scene.png", "snapshots.png", "drive.gif"):
        print(f"wrote {out / name}")
    return 0


def _run_dir(out: str | None, name: str) -> Path:
    return _out_dir(Path(out) if out else Path("out") / "runs" / name)


def cmd_run(args: argparse.Namespace) -> int:
    """Run one mission in simulation: exit 0 delivered (or enveloped with --until envelop),
    1 failed."""
    from tubeherd.runner import LOG_NAME, SUMMARY_NAME, run_mission
    from tubeherd.viz.mcap_cli import live_observer
    from tubeherd.viz.report import make_figures

    overrides = list(args.set or ())
    if args.avoidance:
        overrides.append(f"controller.avoidance={args.avoidance}")
    if args.solver:
        overrides.append(f"controller.solver={args.solver}")
    sc = _load(args.scenario, overrides)
    out = _run_dir(args.out, sc.name)
    until = None if args.until == "delivered" else args.until
    plant, perception = None, None
    if getattr(args, "perception", "ideal") != "ideal":
        from tubeherd.perception import make_sensor

        plant, perception = make_sensor(args.perception, sc)
    try:
        with (
            live_observer(args) as live,
            _progress(args.quiet, sc.simulation.time_limit) as progress,
        ):
            result = run_mission(
                sc,
                plant=plant,
                perception=perception,
                seed=args.seed,
                out_dir=out,
                until=until,
                progress=progress,
                scenario_path=str(args.scenario),
                observer=live,
            )
    finally:
        if plant is not None:
            plant.close()
    s = result.summary
    figures = [] if args.no_figures else make_figures(out / LOG_NAME, out)
    if not args.quiet:
        _print_summary(s)
        for name in [SUMMARY_NAME, LOG_NAME] + [f.name for f in figures]:
            print(f"wrote {out / name}")
    return 0 if s["success"] else 1


def cmd_replay(args: argparse.Namespace) -> int:
    """Make a run's figures and GIF again from its log alone."""
    from tubeherd.viz.report import make_figures

    log = Path(args.log)
    if log.is_dir():
        log = log / "run.jsonl"
    if not log.is_file():
        raise InputError(f"{args.log}: no run log there")
    out = _out_dir(args.out) if args.out else log.parent
    try:
        written = make_figures(log, out)
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"{log}: not a readable run log ({e})") from None
    for p in written:
        print(f"wrote {p}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Rerun the paper's experiments; write report.md and results.json."""
    from tubeherd.reproduce import jobs_for, reproduce
    from tubeherd.scenario import load_scenario

    if args.runs < 1:
        raise InputError(f"--runs {args.runs}: must be at least 1")
    if args.jobs < 1:
        raise InputError(f"--jobs {args.jobs}: must be at least 1")
    out = _out_dir(args.out)
    jobs = jobs_for(out, args.runs)
    for job in jobs:  # every scenario is checked before anything runs or is written
        load_scenario(job.scenario, job.overrides)
    print(f"reproduce: {len(jobs)} runs on {args.jobs} process(es) into {out}")

    def progress(done: int, total: int, key: str) -> None:
        print(f"  [{done:3d}/{total}] {key}", flush=True)

    data = reproduce(out, runs=args.runs, jobs=args.jobs, progress=progress)
    for size, row in data["table1"].items():
        print(
            f"Table I {size}: max-margin {row['maxmargin']}/{row['runs']}, APF {row['apf']}/{row['runs']}"
        )
    print(f"wrote {out / 'report.md'}")
    print(f"wrote {out / 'results.json'}")
    return 0


def cmd_generate(args: argparse.Namespace) -> int:
    """Draw a suite's scenes into a folder: one scenario file each and generation.json."""
    from tubeherd.sweep import generate, load_suite, write_scenes

    suite = load_suite(args.suite)
    out = _out_dir(args.out)
    gen = generate(suite)
    paths = write_scenes(gen, out)
    for cls, row in gen.summary().items():
        reasons = ", ".join(f"{n} {r}" for r, n in row["rejected_by_reason"].items()) or "none"
        print(f"{cls}: {row['scenes']} scenes, {row['rejected']} drawn scenes rejected ({reasons})")
    print(f"wrote {len(paths)} scenarios and {out / 'generation.json'}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run a suite's scenes x variants x seeds; write results.jsonl, report.md, results.json."""
    from tubeherd.sweep import plan_sweep, run_sweep
    from tubeherd.sweep.report import write_report

    out = _out_dir(args.out)
    existed = out.exists()
    try:
        plan = plan_sweep(args.suite, out, args.variant or (), args.seeds, args.stages)
    except Exception:
        if not existed:
            import shutil

            shutil.rmtree(out, ignore_errors=True)  # nothing half-written
        raise
    n = len(plan.specs)
    if not args.quiet:
        print(
            f"sweep {plan.suite['name']}: {len(plan.scenes)} scenes x {len(plan.variants)} "
            f"variant(s) x {args.seeds} seed(s) = {n} runs, {args.jobs} job(s), {args.backend}"
        )

    def progress(done: int, total: int, line: dict) -> None:
        if not args.quiet:
            print(f"  [{done:4d}/{total}] {line['run_id']}: {line['cause']}", flush=True)

    lines = run_sweep(plan, args.jobs, args.backend, args.address, progress)
    d = write_report(
        out, lines, {x.run_id: x.out for x in plan.specs}, f"Sweep of suite {plan.suite['name']}"
    )
    if not args.quiet:
        for v, r in d["overall"].items():
            lo, hi = r["wilson95"]
            print(
                f"{v}: delivered {r['delivered']}/{r['runs']} ({100 * r['rate']:.0f} %, "
                f"95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
            )
        for name in ("results.jsonl", "results.json", "report.md"):
            print(f"wrote {out / name}")
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    """Print the JSON Schema of a scenario file."""
    if args.markdown:
        from tubeherd.scenario.docs import reference_markdown

        print(reference_markdown(), end="")
        return 0
    from tubeherd.scenario import json_schema

    print(json.dumps(json_schema(), indent=2))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from tubeherd import bench

    result = bench.run(args.target, args)
    if args.json:
        print(json.dumps(result, indent=2))
    return 0


# ------------------------------------------------------------------------ parser


def build_parser() -> argparse.ArgumentParser:
    from tubeherd.avoidance import AVOIDANCE
    from tubeherd.bench import TARGETS as BENCH_TARGETS
    from tubeherd.control.mpc.backends import BACKENDS
    from tubeherd.perception import SENSORS
    from tubeherd.perception.cli import add_commands as add_camera_commands
    from tubeherd.plants.hardware.cli import add_commands as add_robot_commands
    from tubeherd.viz.mcap_cli import add_commands

    p = argparse.ArgumentParser(
        prog="tubeherd",
        description="Two robots and a flexible tube envelop an object and drag it into a "
        "receptacle, under model predictive control.",
    )
    p.add_argument("--version", action="version", version=f"tubeherd {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def overrides(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--set",
            action="append",
            metavar="KEY=VALUE",
            help="override a scenario key, e.g. controller.horizon=20 (repeatable)",
        )

    q = sub.add_parser(
        "validate", help="check scenario files (exit 0, or 2 with one line a problem)"
    )
    q.add_argument("files", nargs="+", metavar="FILE")
    q.add_argument("--quiet", action="store_true")
    overrides(q)
    q.set_defaults(func=cmd_validate)

    q = sub.add_parser("show", help="draw a scenario's start as a top view (PNG)")
    q.add_argument("scenario", metavar="SCENARIO")
    q.add_argument("--out", default="scene.png")
    q.add_argument("--seed", type=int, default=0)
    overrides(q)
    q.set_defaults(func=cmd_show)

    q = sub.add_parser("demo", help="run the default mission (what make demo runs)")
    q.add_argument("--scenario", default=DEFAULT_SCENARIO)
    q.add_argument("--out", default="out/demo")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument(
        "--scripted",
        action="store_true",
        help="drive the world open-loop (no controller): scene, snapshots, GIF",
    )
    overrides(q)
    q.set_defaults(func=cmd_demo)

    q = sub.add_parser("run", help="run one mission in simulation (exit 0 delivered, 1 failed)")
    q.add_argument("scenario", metavar="SCENARIO")
    q.add_argument("--out", help="output folder (default out/runs/NAME)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--avoidance", choices=sorted(AVOIDANCE))
    q.add_argument("--solver", choices=sorted(BACKENDS))
    q.add_argument(
        "--until",
        choices=["envelop", "delivered"],
        default="delivered",
        help="stop after the enveloping, or run the whole mission (default)",
    )
    q.add_argument("--no-figures", action="store_true", help="write the log and summary only")
    q.add_argument("--quiet", action="store_true", help="no progress bar, no report")
    q.add_argument(
        "--perception",
        choices=sorted(SENSORS),
        default="ideal",
        help="what the controller sees: the simulator's ideal observation (default) or the "
        "rendered top-view camera's frames through the detector and tracker",
    )
    overrides(q)
    q.set_defaults(func=cmd_run)

    q = sub.add_parser("replay", help="make a run's figures and GIF again from its log")
    q.add_argument("log", metavar="LOG", help="run.jsonl, or the run's folder")
    q.add_argument("--out", help="output folder (default: the log's folder)")
    q.set_defaults(func=cmd_replay)

    q = sub.add_parser("reproduce", help="rerun the paper's experiments: report.md, results.json")
    q.add_argument("--out", default="out/reproduce")
    q.add_argument("--runs", type=int, default=3, help="seeds per Table I cell (default 3)")
    q.add_argument(
        "--jobs",
        type=int,
        default=max(1, min(2, os.cpu_count() or 1)),
        help="parallel processes (default: up to 2)",
    )
    q.set_defaults(func=cmd_reproduce)

    q = sub.add_parser("generate", help="draw a suite's scenes into a folder of scenarios")
    q.add_argument("suite", metavar="SUITE", help="a suite file, or a shipped suite's name")
    q.add_argument("--out", required=True)
    q.set_defaults(func=cmd_generate)

    q = sub.add_parser(
        "sweep", help="run a suite: scenes x variants x seeds; results.jsonl, report.md"
    )
    q.add_argument("suite", metavar="SUITE", help="a suite file, or a shipped suite's name")
    q.add_argument(
        "--variant",
        action="append",
        metavar="NAME:key=value,...",
        help="a variant of every scene (repeatable), or a fault profile's NAME",
    )
    q.add_argument("--seeds", type=int, default=1, help="seeds per scene and variant")
    q.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    q.add_argument("--backend", choices=["local", "ray"], default="local")
    q.add_argument("--address", help="ray: the cluster's address (default: start a local Ray)")
    q.add_argument("--stages", metavar="MODULE:FUNCTION", help="a stage table of your own")
    q.add_argument("--out", required=True)
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=cmd_sweep)

    q = sub.add_parser("schema", help="print the JSON Schema of scenario files")
    q.add_argument(
        "--markdown", action="store_true", help="print the scenario reference as Markdown"
    )
    q.set_defaults(func=cmd_schema)

    add_robot_commands(sub, overrides)
    add_camera_commands(sub)

    q = sub.add_parser("bench", help="benchmarks that print figures")
    q.add_argument("target", choices=list(BENCH_TARGETS))
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.add_argument("--runs", type=int, default=5)
    q.add_argument("--seconds", type=float, default=15.0, help="simulated seconds a run")
    q.add_argument(
        "--closed-loop",
        action="store_true",
        help="solver: also run the paper scenarios with each solver (minutes)",
    )
    q.add_argument(
        "--methods", help="solver: a comma-separated subset of the methods (default: all)"
    )
    q.add_argument("--problems", type=int, help="solver: replay only the first N recorded problems")
    q.add_argument(
        "--no-scaling", action="store_true", help="solver: skip the scaling table and the floor"
    )
    q.add_argument(
        "--results", help="sweep: a standard sweep's results.jsonl, to project onto 64 cores"
    )
    q.set_defaults(func=cmd_bench)
    add_commands(sub)  # export, run --live-view (tubeherd[foxglove])
    return p


def _show_progress_notes() -> None:
    """The library's one-time notes (a compile of the MPC functions) on stderr."""
    import logging

    class Stderr(logging.Handler):  # sys.stderr as it is when a note comes
        def emit(self, record: logging.LogRecord) -> None:
            print(f"tubeherd: {record.getMessage()}", file=sys.stderr)

    log = logging.getLogger("tubeherd")
    if not log.handlers:
        log.addHandler(Stderr())
        log.setLevel(logging.INFO)


def main(argv: Sequence[str] | None = None) -> int:
    from tubeherd.plants.sim import SimulationDiverged

    parser = build_parser()
    args = parser.parse_args(argv)
    if not (getattr(args, "quiet", False) or getattr(args, "json", False)):
        _show_progress_notes()
    try:
        return int(args.func(args))
    except ScenarioError as e:
        for problem in e.problems:
            print(f"tubeherd: error: {e.source}: {problem}", file=sys.stderr)
        return 2
    except InputError as e:
        return _fail(str(e))
    except OSError as e:  # an output path that cannot be written
        return _fail(f"{e.filename or ''}: {e.strerror or e}")
    except SimulationDiverged as e:
        print(f"tubeherd: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
