"""Benchmarks (``tubeherd bench TARGET``): they print figures; tests never time anything.

Each target is a module of this package with ``run(args) -> dict``; every benchmark
measures its baseline in the same run, because the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

from tubeherd.errors import InputError

#: The benchmark targets, each a module of this package.
TARGETS = ("world", "estimation", "solver", "sweep", "live", "gym", "perception", "draw")


def run(target: str, args: argparse.Namespace) -> dict[str, Any]:
    if target not in TARGETS:
        raise InputError(f"unknown benchmark {target!r} (choose from {', '.join(TARGETS)})")
    if getattr(args, "runs", 1) < 1:
        raise InputError(f"--runs {args.runs}: must be at least 1")
    if not getattr(args, "seconds", 1.0) > 0:
        raise InputError(f"--seconds {args.seconds}: must be positive")
    module = importlib.import_module(f"tubeherd.bench.{target}")
    return module.run(args)
