"""Why a run failed, from its summary and its run log.

The causes, one per run:

- ``delivered`` (the run succeeded);
- ``collision:<pair>``: what hit what first (``robot_obstacle``, ``tube_wall``, ...);
- ``object_lost``: the object left the tube's loop during transport and the run ended
  back in the enveloping;
- ``deadlock:<stage>``: at the time limit, no progress in the stage's distance-to-go
  (||p_v - p_t|| while enveloping, ||p_t - T_z|| in transport) over the last
  ``window`` seconds: it moved by less than ``progress``;
- ``solver_stop:<stage>``: at the time limit, most of the last window's periods were
  safe stops of the fallback chain;
- ``timeout:<stage>``: at the time limit, still making progress (too slow);
- ``simulation_diverged``, ``crashed`` (the run raised, or its worker died).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["CAUSES", "classify"]

#: The cause families, in the order of the report.
CAUSES = (
    "delivered",
    "timeout",
    "deadlock",
    "object_lost",
    "collision",
    "solver_stop",
    "simulation_diverged",
    "crashed",
)


def classify(
    summary: dict[str, Any],
    steps: Sequence[dict[str, Any]] = (),
    window: float = 30.0,
    progress: float = 0.02,
) -> str:
    """The cause of a run's outcome (see the module docstring)."""
    outcome = summary.get("outcome")
    if summary.get("success"):
        return "delivered"
    if outcome == "collision":
        reason = summary.get("reason", "")
        what = reason.removeprefix("contact ").split(" at ")[0].split(",")[0].strip()
        return f"collision:{what or 'unknown'}"
    if outcome in ("simulation_diverged", "crashed"):
        return outcome
    stage = steps[-1]["stage"] if steps else "unknown"
    lost = any(
        "left the tube's loop" in t.get("reason", "") for t in summary.get("transitions", [])
    )
    if lost and stage != "transport":
        return "object_lost"
    if steps:
        t_end = steps[-1]["t"]
        tail = [s for s in steps if s["t"] >= t_end - window and s.get("stage") == stage]
        if tail and tail[0]["t"] <= t_end - 0.9 * window:
            stops = sum(s.get("solver", {}).get("fallback") == "stop" for s in tail)
            if stops > 0.5 * len(tail):
                return f"solver_stop:{stage}"
            dist = [s["distance"] for s in tail if s.get("distance") is not None]
            if dist and max(dist) - min(dist) < progress:
                return f"deadlock:{stage}"
    return f"timeout:{stage}"
