"""The ``live`` and ``robot-sim`` commands (added to the parser by :func:`add_commands`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tubeherd.errors import InputError

#: Exit status of a live mission ended by SIGINT or SIGTERM (as a shell reports Ctrl-C).
INTERRUPTED = 130


def cmd_live(args: argparse.Namespace) -> int:
    """Run the rig's mission live: 0 delivered, 1 failed (a fault included), 2 bad input,
    130 interrupted."""
    from tubeherd.console import Progress, out_dir, print_summary
    from tubeherd.plants.hardware.config import load_rig
    from tubeherd.plants.hardware.live import rig_scenario, run_live
    from tubeherd.runner import LOG_NAME, SUMMARY_NAME

    cfg = load_rig(args.config)
    sc = rig_scenario(cfg, args.set or ())  # checked before anything is written
    out = out_dir(Path(args.out) if args.out else Path("out") / "live" / sc.name)
    with Progress(args.quiet, sc.simulation.time_limit) as progress:
        result = run_live(
            cfg, out_dir=out, seed=args.seed, overrides=args.set or (), progress=progress
        )
    s = result.summary
    figures = []
    if not args.no_figures:
        from tubeherd.viz.report import make_figures

        figures = make_figures(out / LOG_NAME, out)
    if not args.quiet:
        print_summary(s)
        lv = s.get("live", {})
        lat = lv.get("latency_beyond_solve_ms", {})
        if lat.get("p95") is not None:
            print(
                f"  live: {lv['periods']} periods, {lv['missed_periods']} missed, latency beyond "
                f"the solve p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms, max {lat['max']:.1f} ms; "
                f"{lv['answers_late']} answers late (solve overran its period)"
            )
        for name in [SUMMARY_NAME, LOG_NAME] + [f.name for f in figures]:
            print(f"wrote {out / name}")
    if s["outcome"] == "interrupted":
        return INTERRUPTED
    return 0 if s["success"] else 1


def cmd_robot_sim(args: argparse.Namespace) -> int:
    """Serve the stand-in until --duration or a signal; print its end record."""
    from tubeherd.plants.hardware.config import load_rig
    from tubeherd.plants.hardware.live import rig_scenario
    from tubeherd.plants.hardware.protocol import load_key
    from tubeherd.plants.hardware.standin import NetEmSettings, RobotSim, install_stop_signals

    cfg = load_rig(args.config)
    sc = rig_scenario(cfg, args.set or ())
    key = load_key(cfg.key_file, cfg.key_env)
    netem = NetEmSettings(args.loss, args.delay, args.jitter, args.reorder)
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration {args.duration}: must be positive")
    robots = None
    if not args.serial_pty:
        if cfg.link.kind != "udp":
            raise InputError(f"{args.config}: a serial link's robots are served with --serial-pty")
        robots = {r.id: (r.host, r.port) for r in cfg.link.robots}
    events = Path(args.events) if args.events else None
    sim = RobotSim(
        sc,
        key,
        robots,
        (cfg.camera.host, cfg.camera.port),
        limits=cfg.robots.limits,
        netem=netem,
        seed=args.seed,
        fps=args.fps,
        events=events,
        serial=args.serial_pty,
        camera_stops_after=args.camera_stops_after,
    )
    install_stop_signals(sim)
    where = (
        f"serial {sim.serial_path}"
        if sim.serial_path
        else ", ".join(f"robot {r} {h}:{p}" for r, (h, p) in (robots or {}).items())
    )
    if not args.quiet:
        print(
            f"robot-sim: {sc.name}: {where}, camera {cfg.camera.host}:{cfg.camera.port} "
            f"({args.fps:g} fps); loss {args.loss:g}, delay {args.delay:g} s, jitter {args.jitter:g} s, "
            f"reorder {args.reorder:g}",
            flush=True,
        )
    try:
        end = sim.run(args.duration)
    finally:
        sim.close()
    if not args.quiet:
        print(
            json.dumps({k: end[k] for k in ("why", "seconds", "counters", "network", "max_lag_s")}),
            flush=True,
        )
    return 0


def add_commands(sub: argparse._SubParsersAction, overrides) -> None:  # noqa: ANN001
    """Add ``live`` and ``robot-sim`` to the command line's subparsers."""
    q = sub.add_parser(
        "live", help="run a mission on the real rig (or robot-sim), paced by the clock"
    )
    q.add_argument("config", metavar="CONFIG", help="the rig config (YAML)")
    q.add_argument("--out", help="output folder (default out/live/NAME)")
    q.add_argument("--seed", type=int, default=0, help="recorded in the log (the world is real)")
    q.add_argument("--no-figures", action="store_true", help="write the log and summary only")
    q.add_argument("--quiet", action="store_true", help="no progress bar, no report")
    overrides(q)
    q.set_defaults(func=cmd_live)

    q = sub.add_parser(
        "robot-sim",
        help="a stand-in for the two robots and the camera on loopback (the simulation)",
    )
    q.add_argument("config", metavar="CONFIG", help="the rig config (its addresses on 127.0.0.1)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--loss", type=float, default=0.0, help="packet loss probability, each way")
    q.add_argument("--delay", type=float, default=0.0, help="packet delay, s")
    q.add_argument("--jitter", type=float, default=0.0, help="uniform extra delay up to this, s")
    q.add_argument("--reorder", type=float, default=0.0, help="probability a packet is overtaken")
    q.add_argument("--fps", type=float, default=30.0, help="camera frames per second")
    q.add_argument("--duration", type=float, help="serve this long, s (default: until a signal)")
    q.add_argument("--events", help="write events (JSON Lines) to this file")
    q.add_argument(
        "--serial-pty", action="store_true", help="serve both robots on a pseudo-terminal"
    )
    q.add_argument(
        "--camera-stops-after",
        type=float,
        help="fault injection: the camera goes quiet S s after its first subscriber",
    )
    q.add_argument("--quiet", action="store_true")
    overrides(q)
    q.set_defaults(func=cmd_robot_sim)
