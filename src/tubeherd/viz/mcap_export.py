"""``tubeherd export LOG --mcap FILE``: a run log as an MCAP file with Foxglove's schemas
(the channels of :mod:`tubeherd.viz.scene3d`), and the ``mcap`` reader's summary of one.

The file is written beside its target and moved into place when complete, so a failed
export leaves nothing half-written.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove

from tubeherd import __version__
from tubeherd.runner import read_log
from tubeherd.viz.scene3d import RunPublisher

__all__ = ["ExportReport", "export_mcap", "mcap_summary"]


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote: messages per topic, steps, bytes, wall time (s)."""

    path: Path
    counts: dict[str, int]
    steps: int
    bytes: int
    seconds: float
    missing_frames: int


def export_mcap(log: str | Path, out: str | Path) -> ExportReport:
    """Write the run log ``log`` (``run.jsonl``) as the MCAP file ``out``.

    Raises
    ------
    ValueError
        The log is not a readable run log (nothing is written).
    """
    t0 = time.perf_counter()
    log, out = Path(log), Path(out)
    header, steps, end = read_log(log)
    part = out.with_name(out.name + ".part")
    ctx = foxglove.Context()
    pub = RunPublisher(ctx, base_dir=log.parent)
    try:
        with foxglove.open_mcap(part, context=ctx, allow_overwrite=True) as writer:
            summary = (end or {}).get("summary", {})
            writer.write_metadata(
                "tubeherd",
                {
                    "version": __version__,
                    "scenario": str(header["scenario"]["name"]),
                    "seed": str(header.get("seed")),
                    "outcome": str(summary.get("outcome", "killed")),
                    "log": str(log),
                },
            )
            pub(header)
            for s in steps:
                pub(s)
            if end is not None:
                pub(end)
        part.replace(out)
    finally:
        part.unlink(missing_ok=True)
    return ExportReport(
        out,
        {k: v for k, v in pub.counts.items() if v},
        len(steps),
        out.stat().st_size,
        time.perf_counter() - t0,
        pub.missing_frames,
    )


def mcap_summary(path: str | Path) -> dict[str, Any]:
    """The ``mcap`` reader's summary: per topic its schema, encoding and message count,
    and the time span (s)."""
    from mcap.reader import make_reader

    with Path(path).open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{path}: an MCAP file without a summary section")
    stats = summary.statistics
    channels = {}
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        channels[ch.topic] = {
            "schema": schema.name if schema else "",
            "encoding": ch.message_encoding,
            "messages": stats.channel_message_counts.get(cid, 0),
        }
    return {
        "messages": stats.message_count,
        "start_s": stats.message_start_time / 1e9,
        "end_s": stats.message_end_time / 1e9,
        "channels": channels,
    }
