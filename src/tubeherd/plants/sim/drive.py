"""Scripted drives: open-loop command schedules for demos, benchmarks and tests."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# (duration s, [v1, w1, v2, w2]) legs; robot 1 is on the right of the pair when
# both face forward (the tube bulges behind them).
DEMO_DRIVE: tuple[tuple[float, tuple[float, float, float, float]], ...] = (
    (4.0, (0.10, 0.0, 0.10, 0.0)),  # straight ahead: the object enters the tube's U
    (3.93, (0.08, 0.4, 0.0, 0.4)),  # a quarter turn left as a rigid pair about robot 2
    (7.0, (0.10, 0.0, 0.10, 0.0)),  # drag the object towards the receptacle
    (1.0, (0.0, 0.0, 0.0, 0.0)),  # stop
)


def scripted_command(
    t: float, legs: Sequence[tuple[float, Sequence[float]]] = DEMO_DRIVE
) -> np.ndarray:
    """The command of the leg that contains time ``t`` (zero after the last leg)."""
    start = 0.0
    for duration, u in legs:
        if t < start + duration:
            return np.asarray(u, dtype=float)
        start += duration
    return np.zeros(4)


def drive_duration(legs: Sequence[tuple[float, Sequence[float]]] = DEMO_DRIVE) -> float:
    """Total duration of a schedule, s."""
    return float(sum(d for d, _ in legs))
