"""The command line of the Foxglove extra: ``tubeherd export LOG --mcap FILE`` and the
``--live-view [PORT]`` option of ``tubeherd run``.

:func:`add_commands` adds both to the parser (one call in
:func:`tubeherd.cli.build_parser`); :func:`live_observer` is what ``tubeherd run`` passes
to :func:`tubeherd.run_mission`. Without the extra, each says what to install (exit 2).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tubeherd.errors import InputError

__all__ = ["add_commands", "cmd_export", "live_observer"]

#: Foxglove's usual port.
DEFAULT_PORT = 8765
_HINT = "pip install 'tubeherd[foxglove]'"


def _need_foxglove(what: str) -> None:
    try:
        import foxglove  # noqa: F401
        import mcap  # noqa: F401
    except ImportError:
        raise InputError(f"{what} needs the Foxglove SDK and mcap: {_HINT}") from None


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535 (0: any free one), got {port}")
    return port


def add_commands(sub: Any) -> None:
    """Add ``export`` to the subcommands ``sub`` and ``--live-view`` to its ``run``."""
    q = sub.add_parser("export", help="write a run log as MCAP for Foxglove")
    q.add_argument("log", metavar="LOG", help="run.jsonl, or the run's folder")
    q.add_argument("--mcap", required=True, metavar="FILE", help="the MCAP file to write")
    q.add_argument("--quiet", action="store_true", help="no summary")
    q.set_defaults(func=cmd_export)
    run = sub.choices["run"]
    run.add_argument(
        "--live-view",
        nargs="?",
        const=DEFAULT_PORT,
        type=_port,
        metavar="PORT",
        help=f"serve the run live to Foxglove on 127.0.0.1:PORT (default {DEFAULT_PORT})",
    )
    run.add_argument(
        "--live-wait",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="with --live-view: wait up to this long for a viewer before the run starts",
    )


def cmd_export(args: argparse.Namespace) -> int:
    """Write a run log as MCAP; print the reader's summary of the file."""
    log = Path(args.log)
    if log.is_dir():
        log = log / "run.jsonl"
    if not log.is_file():
        raise InputError(f"{args.log}: no run log there")
    out = Path(args.mcap)
    if out.suffix.lower() != ".mcap":
        raise InputError(f"--mcap {args.mcap}: expected a file ending in .mcap")
    if out.is_dir() or any(p.exists() and not p.is_dir() for p in out.parents):
        raise InputError(f"--mcap {args.mcap}: not a file path that can be written")
    _need_foxglove("tubeherd export")
    from tubeherd.viz.mcap_export import export_mcap, mcap_summary

    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        report = export_mcap(log, out)
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"{log}: not a readable run log ({e})") from None
    if not args.quiet:
        s = mcap_summary(out)
        print(
            f"wrote {out}: {s['messages']} messages on {len(s['channels'])} channels, "
            f"{s['start_s']:.2f}-{s['end_s']:.2f} s of the run, {report.bytes / 1e6:.2f} MB "
            f"in {report.seconds:.2f} s"
        )
        for topic, c in s["channels"].items():
            print(f"  {topic:<14} {c['schema']:<26} {c['messages']:6d}")
        if report.missing_frames:
            print(f"  ({report.missing_frames} camera frames named in the log were not found)")
    return 0


@contextlib.contextmanager
def live_observer(args: argparse.Namespace) -> Iterator[Any]:
    """The live view asked for by ``args`` (``--live-view``), or None; closed at the end."""
    port = getattr(args, "live_view", None)
    if port is None:
        yield None
        return
    _need_foxglove("--live-view")
    from tubeherd.viz.live import LiveView

    try:
        view = LiveView(port)
    except RuntimeError as e:
        raise InputError(f"--live-view {port}: {e}") from None
    with view:
        print(f"live view: open {view.url} in Foxglove (Open connection)", file=sys.stderr)
        wait = getattr(args, "live_wait", 0.0)
        if wait > 0 and not view.wait_for_viewer(wait):
            print(f"live view: no viewer within {wait:g} s, running anyway", file=sys.stderr)
        yield view
