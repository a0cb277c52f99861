"""``check_plant``: does a plant keep the :class:`~tubeherd.core.Plant` protocol?

In the manner of Gymnasium's ``check_env``, for anyone who writes a plant: it resets
and steps the plant and checks what comes back (types and shapes, the clock, the
command limits, determinism for a seed, the scene against the scenario, the ground
truth) and raises :class:`PlantCheckError` listing every problem found.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tubeherd.core import PAIRS, Command, GroundTruth, Observation, Perception, Plant, Rect
from tubeherd.scenario.checks import obstacle_pieces
from tubeherd.scenario.schema import Scenario

__all__ = ["PlantCheckError", "check_plant"]


class PlantCheckError(AssertionError):
    """A plant that breaks the protocol; ``problems`` lists what was found."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("the plant breaks the protocol:\n" + "\n".join(f"- {p}" for p in problems))


def _observation_problems(obs: Any, where: str) -> list[str]:
    if not isinstance(obs, Observation):
        return [f"{where}: gave {type(obs).__name__}, not an Observation (pass a perception)"]
    out = []
    robots = np.asarray(obs.robots)
    if robots.shape != (2, 3) or not np.all(np.isfinite(robots)):
        out.append(f"{where}: robots must be a finite (2, 3) array, got shape {robots.shape}")
    markers = np.asarray(obs.markers)
    if markers.ndim != 2 or markers.shape[1] != 2 or markers.shape[0] % 2 == 0:
        out.append(f"{where}: markers must be (m, 2) with m odd, got shape {markers.shape}")
    if not obs.objects or any(np.asarray(o).ndim != 2 or len(o) < 3 for o in obs.objects):
        out.append(f"{where}: objects must be one or more (K, 2) outlines of K >= 3 points")
    elif not all(np.all(np.isfinite(o)) for o in obs.objects):
        out.append(f"{where}: an object outline has non-finite points")
    if any(np.asarray(o).ndim != 2 or np.asarray(o).shape[1] != 2 for o in obs.obstacles):
        out.append(f"{where}: obstacles must be (K, 2) point sets")
    if not (isinstance(obs.receptacle, Rect) and isinstance(obs.arena, Rect)):
        out.append(f"{where}: receptacle and arena must be Rect")
    if not math.isfinite(obs.t):
        out.append(f"{where}: the time stamp is not finite")
    return out


def _same(a: Observation, b: Observation) -> bool:
    return (
        a.t == b.t
        and np.array_equal(a.robots, b.robots)
        and np.array_equal(a.markers, b.markers, equal_nan=True)
        and len(a.objects) == len(b.objects)
        and all(np.array_equal(x, y) for x, y in zip(a.objects, b.objects, strict=True))
    )


def check_plant(
    plant: Plant[Any],
    scenario: Scenario | None = None,
    *,
    perception: Perception[Any] | None = None,
    seed: int = 0,
    steps: int = 8,
    deterministic: bool = True,
    noise: float = 0.0,
) -> None:
    """Check that ``plant`` keeps the plant protocol; raise :class:`PlantCheckError` if not.

    Parameters
    ----------
    plant : Plant
        The plant to check; it is reset and stepped (and not closed).
    scenario : Scenario, optional
        When given, the observed scene (arena, receptacle, obstacles, m, the robots'
        start) is checked against it.
    perception : Perception, optional
        Turns the plant's readings into observations (default: they are observations).
    seed : int
        The seed of the resets.
    steps : int
        Control periods of each rollout.
    deterministic : bool
        Check that the same seed gives the same rollout (not for hardware).
    noise : float
        The standard deviation of the observed positions, m, allowed for in the checks
        of motion (0 for an exact observation).
    """
    problems: list[str] = []
    see = perception.perceive if perception is not None else (lambda s: s)
    period = getattr(plant, "control_period", None)
    limits = getattr(plant, "limits", None)
    if not (isinstance(period, float | int) and period > 0):
        problems.append(f"control_period must be a positive number of seconds, got {period!r}")
        period = None
    if limits is None or not hasattr(limits, "bounds"):
        problems.append("limits must be a CommandLimits")
        limits = None
    for name in ("reset", "step", "truth", "close", "__enter__", "__exit__"):
        if not callable(getattr(plant, name, None)):
            problems.append(f"has no method {name}()")
    if problems:
        raise PlantCheckError(problems)

    rng = np.random.default_rng(12345)
    bounds = limits.bounds
    commands = [rng.uniform(-bounds, bounds) for _ in range(steps)]

    def rollout() -> list[Observation]:
        first = see(plant.reset(seed))
        out = [first]
        problems.extend(_observation_problems(first, "reset()"))
        for u in commands:
            out.append(see(plant.step(Command(u))))
        return out

    run1 = rollout()
    for k, obs in enumerate(run1[1:], start=1):
        problems.extend(_observation_problems(obs, f"step {k}"))
    if problems:
        raise PlantCheckError(problems)
    # Each step advances the time stamp by the period; a plant with latency may repeat
    # its first stamps (stale observations) but never goes back.
    dts = np.diff([o.t for o in run1])
    fresh = ~np.isclose(dts, 0.0, atol=1e-12)
    late = int(np.argmax(fresh)) if fresh.any() else len(dts)
    if fresh[late:].size == 0 or not np.allclose(dts[late:], period, rtol=1e-6, atol=1e-9):
        problems.append(
            f"each step must advance the time stamp by control_period {period} s, "
            f"got steps of {sorted(set(np.round(dts, 6).tolist()))} s"
        )
    if deterministic:
        run2 = rollout()
        diverged = [k for k, (a, b) in enumerate(zip(run1, run2, strict=True)) if not _same(a, b)]
        if diverged:
            problems.append(
                f"the same seed {seed} gave a different rollout from period {diverged[0]} on"
            )

    # Limits: a command of three times the limits moves no robot faster than them.
    start = see(plant.reset(seed))
    after = see(plant.step(Command(3.0 * bounds)))
    moved = np.linalg.norm(after.chi - start.chi, axis=1)
    turned = np.abs(np.angle(np.exp(1j * (after.robots[:, 2] - start.robots[:, 2]))))
    v_lim, w_lim = limits.v_max * period, limits.w_max * period
    slack = 1e-4 + 6.0 * np.sqrt(2.0) * noise  # a difference of two noisy positions
    if np.any(moved > 1.05 * v_lim + slack):
        problems.append(
            f"a command of 3x the limits moved a robot {moved.max():.4f} m in one period, "
            f"over v_max * period = {v_lim:.4f} m: commands are not clipped"
        )
    if np.any(turned > 1.05 * w_lim + 1e-3):
        problems.append(
            f"a command of 3x the limits turned a robot {turned.max():.4f} rad in one period, "
            f"over w_max * period = {w_lim:.4f} rad: commands are not clipped"
        )
    stopped = [see(plant.step(Command.stop())) for _ in range(6)]
    drift = float(np.linalg.norm(stopped[-1].chi - stopped[-2].chi, axis=1).max())
    if drift > 0.05 * v_lim + slack:
        problems.append(f"robots still moved {drift:.4f} m in the sixth period of a stop")

    truth = plant.truth()
    if truth is not None:
        if not isinstance(truth, GroundTruth):
            problems.append(f"truth() must give a GroundTruth or None, got {type(truth).__name__}")
        elif set(truth.clearance) != set(PAIRS) or set(truth.contacts) != set(PAIRS):
            problems.append(f"truth() must give clearance and contacts for each of {PAIRS}")

    if scenario is not None:
        problems.extend(_scene_problems(run1[0], scenario))
    if problems:
        raise PlantCheckError(problems)


def _scene_problems(obs: Observation, sc: Scenario) -> list[str]:
    out = []
    if obs.arena != sc.arena.rect:
        out.append(f"arena {obs.arena} differs from the scenario's {sc.arena.rect}")
    if obs.receptacle != sc.receptacle.rect:
        out.append(f"receptacle {obs.receptacle} differs from the scenario's {sc.receptacle.rect}")
    if len(obs.markers) != sc.tube.markers:
        out.append(f"{len(obs.markers)} markers observed, the scenario has m = {sc.tube.markers}")
    pieces = [p for ob in sc.obstacles for p in obstacle_pieces(ob)]
    if len(pieces) != len(obs.obstacles) or not all(
        any(np.allclose(a, b, atol=1e-6) for b in obs.obstacles) for a in pieces
    ):
        out.append(
            f"the observed obstacles ({len(obs.obstacles)} pieces) are not the scenario's "
            f"({len(pieces)} pieces)"
        )
    jitter_xy = sc.simulation.start_jitter[0]
    start = np.array([p[:2] for p in sc.robots.initial])
    # The robots settle for a moment after the reset; allow the jitter and 1 cm.
    if np.any(np.linalg.norm(obs.chi - start, axis=1) > np.sqrt(2) * jitter_xy + 0.01):
        out.append("the robots do not start at the scenario's initial poses")
    if len(obs.objects) != len(sc.objects):
        out.append(f"{len(obs.objects)} objects observed, the scenario has {len(sc.objects)}")
    return out
