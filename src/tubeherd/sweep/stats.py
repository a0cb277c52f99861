"""Statistics of a sweep's results."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["percentiles", "wilson"]


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default).

    (p + z^2 / 2n -+ z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n), p = k / n;
    (0, 1) for n = 0.
    """
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, {n}], got {successes}")
    p = successes / n
    zz = z * z
    centre = p + zz / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + zz / (4 * n * n))
    den = 1 + zz / n
    return max(0.0, (centre - half) / den), min(1.0, (centre + half) / den)


def percentiles(x: Sequence[float], qs: Sequence[float] = (50, 95)) -> dict[str, float | None]:
    """``{"p50": ..., "p95": ...}`` of the finite values of ``x`` (None when empty)."""
    a = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=float)
    return {f"p{q:g}": (float(np.percentile(a, q)) if a.size else None) for q in qs}
