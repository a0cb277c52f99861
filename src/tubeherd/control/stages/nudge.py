"""A nudge out of a standstill (tubeherd's recovery; not in the paper).

An approach can dead-lock with the system standing still: near obstacles the soft
terms (20) of max-margin's fixed hyperplanes and the pull of (9) toward the carrot
balance, every solve converges, and the plan is to stay. A new approach direction
changes the carrot but not the balance, so the system stood for 100-270 s in such
states (hard_040: 270 s between two boxes with a straight way to its carrot free).

:func:`plan_nudge` finds a short straight move of the whole system (both robots and
the tube's feature points by the same vector) toward the carrot whose way keeps the
robots' rims and the feature points clear of the walls, the obstacles and the object;
:class:`Nudger` drives it with the unicycle law of the draw (:func:`drive_to`), bounded
in time. Then the MPC takes over again from where the system stands.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tubeherd.control.stages.draw import drive_to
from tubeherd.core import Rect
from tubeherd.planning.grid import clearance

__all__ = ["NudgePlan", "Nudger", "plan_nudge"]

LENGTHS = (0.12, 0.08, 0.05)  # the moves tried, longest first, m
DIRECTIONS = 16
ROOM = 0.004  # the robots' rims keep this from walls, obstacles and the object, m
TUBE_ROOM = 0.02  # and the tube this (its polyline through the feature points: it sags
# between them and trails the robots), m
LEAST_PROGRESS = 0.3  # cosine of the move to the way to the carrot, at least


@dataclass(frozen=True)
class NudgePlan:
    """The move: unit direction ``u``, length ``length`` (m), the robots' targets
    ``end`` (2, 2)."""

    u: np.ndarray
    length: float
    end: np.ndarray


def plan_nudge(
    chi: np.ndarray,
    markers: np.ndarray,
    goal: np.ndarray,
    arena: Rect,
    pieces: Sequence[np.ndarray],
    r_e: float,
) -> NudgePlan | None:
    """The move of the system (robots ``chi`` (2, 2), feature points ``markers``
    (m, 2)) toward ``goal`` with the most progress, (u . way to goal) x length, over
    ``DIRECTIONS`` directions within arccos(``LEAST_PROGRESS``) of the way and the
    ``LENGTHS``, whose straight way keeps the rims ``ROOM`` and the tube's polyline
    {chi_1, q_1..q_m, chi_2} ``TUBE_ROOM`` from the walls and ``pieces`` (convex polygons: the obstacles and the
    object); None when none does."""
    way = np.asarray(goal, dtype=float) - chi.mean(axis=0)
    if np.linalg.norm(way) < 1e-6 or not np.all(np.isfinite(markers)):
        return None
    way = way / np.linalg.norm(way)
    loop = np.vstack([chi[0], markers, chi[1]])
    k = np.linspace(0.0, 1.0, 6)[:-1, None]
    tube = np.vstack([a + k * (b - a) for a, b in zip(loop[:-1], loop[1:], strict=True)])
    best: tuple[float, NudgePlan] | None = None
    for a in np.arange(DIRECTIONS) * 2.0 * np.pi / DIRECTIONS:
        u = np.array([np.cos(a), np.sin(a)])
        if u @ way < LEAST_PROGRESS:
            continue
        for length in LENGTHS:
            s = np.linspace(0.0, length, 25)[:, None, None]
            robots = (chi[None] + s * u).reshape(-1, 2)
            points = (tube[None] + s * u).reshape(-1, 2)
            if (
                clearance(robots, arena, pieces).min() - r_e >= ROOM
                and clearance(points, arena, pieces).min() >= TUBE_ROOM
            ):
                gain = float(u @ way) * length
                if best is None or gain > best[0]:
                    best = (gain, NudgePlan(u, length, chi + length * u))
                break
    return None if best is None else best[1]


class Nudger:
    """Drives each robot to its ``end`` of a :class:`NudgePlan` at ``speed`` (turning on
    the spot first, forward or backward); done when both are there, when neither moved 3
    mm in the last 2 s, from 4 s on (held), or after length / speed + 10 s."""

    def __init__(self, plan: NudgePlan, t: float, speed: float, w_max: float):
        self.plan, self.speed, self.w_max = plan, speed, w_max
        self._since = t
        self._poses: list[tuple[float, np.ndarray]] = []
        self.done = False
        self.held = False

    def command(self, t: float, robots: np.ndarray) -> np.ndarray:
        """The inputs [v1, w1, v2, w2] at time t for robots at poses (2, 3)."""
        res = [drive_to(robots[i], self.plan.end[i], self.speed, self.w_max) for i in range(2)]
        self._poses.append((t, robots[:, :2].copy()))
        while len(self._poses) > 1 and self._poses[1][0] <= t - 2.0:
            self._poses.pop(0)
        t0, p0 = self._poses[0]
        elapsed = t - self._since
        held = (
            elapsed > 4.0
            and t - t0 >= 2.0 - 1e-9
            and float(np.linalg.norm(robots[:, :2] - p0, axis=1).max()) < 0.003
        )
        if all(r[2] for r in res) or held or elapsed > self.plan.length / self.speed + 10.0:
            self.done, self.held = True, held
            return np.zeros(4)
        return np.array([res[0][0], res[0][1], res[1][0], res[1][1]])
