"""Benchmarks of many runs: suite files (:mod:`.suite`), the scene generator
(:mod:`.generator`), sweeps on a process pool or a Ray cluster (:mod:`.runner`), the
failure taxonomy (:mod:`.taxonomy`) and the report (:mod:`.report`).

From Python, :func:`run_suite` scores a controller of your own (a stage table
factory, ``scenario -> [StageController, ...]``, given as ``"module:function"``) on the
same scenes and seeds as tubeherd's.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tubeherd.sweep.generator import generate, write_scenes
from tubeherd.sweep.runner import FAULT_PROFILES, RunSpec, plan_sweep, run_one, run_sweep
from tubeherd.sweep.stats import wilson
from tubeherd.sweep.suite import CLASSES, Suite, load_suite

__all__ = [
    "CLASSES",
    "FAULT_PROFILES",
    "RunSpec",
    "Suite",
    "generate",
    "load_suite",
    "plan_sweep",
    "run_one",
    "run_suite",
    "run_sweep",
    "wilson",
    "write_scenes",
]


def run_suite(
    suite: str | Path,
    out: str | Path,
    *,
    variants: Sequence[str] = (),
    seeds: int = 1,
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    stages: str | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    """Run a suite and write its report; the report's figures (see :mod:`.report`).

    ``stages`` is ``"module:function"``: a function of a scenario returning the stage
    table of a controller of your own (default: tubeherd's)."""
    from tubeherd.sweep.report import write_report

    out = Path(out)
    plan = plan_sweep(suite, out, variants, seeds, stages)
    lines = run_sweep(plan, jobs=jobs, backend=backend, address=address, progress=progress)
    return write_report(
        out, lines, {x.run_id: x.out for x in plan.specs}, f"Sweep of suite {plan.suite['name']}"
    )
