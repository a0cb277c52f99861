"""Faults and limits as plant wrappers, in the manner of Gymnasium's wrappers.

Each wrapper is a :class:`~tubeherd.core.Plant` around another plant and changes one
thing: what the camera gives (:class:`ObservationNoise`, :class:`MarkerDropout`,
:class:`Latency`) or what reaches the robots (:class:`CommandClip`,
:class:`ActuationLag`). A wrapper that draws random numbers seeds its generator from
the ``seed`` of :meth:`reset` (and its own name), so the same seed gives the same
rollout. ``truth()`` passes through unchanged.

:func:`tubeherd.plants.make_plant` stacks them as a scenario's ``simulation`` section
asks.
"""

from __future__ import annotations

import zlib
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from tubeherd.core import Command, CommandLimits, GroundTruth, Observation, Plant

__all__ = [
    "ActuationLag",
    "CommandClip",
    "Latency",
    "MarkerDropout",
    "ObservationNoise",
    "ObservationWrapper",
    "PlantWrapper",
]


class PlantWrapper:
    """A plant around ``plant``; every call passes through unless a subclass changes it."""

    def __init__(self, plant: Plant[Any]) -> None:
        self.plant = plant
        self.control_period: float = plant.control_period
        self.limits: CommandLimits = plant.limits

    @property
    def unwrapped(self) -> Plant[Any]:
        """The innermost plant."""
        p = self.plant
        return p.unwrapped if isinstance(p, PlantWrapper) else p

    def reset(self, seed: int | None = 0) -> Any:
        return self.plant.reset(seed)

    def step(self, command: Command | np.ndarray) -> Any:
        return self.plant.step(command)

    def truth(self) -> GroundTruth | None:
        return self.plant.truth()

    def close(self) -> None:
        self.plant.close()

    def report(self) -> dict[str, Any]:
        """The inner plant's own figures for the summary (none by default)."""
        inner = getattr(self.plant, "report", None)
        return inner() if callable(inner) else {}

    def __enter__(self) -> PlantWrapper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.plant!r})"

    def _rng(self, seed: int | None) -> np.random.Generator:
        """A generator of this wrapper for ``seed``, independent of other wrappers'."""
        tag = zlib.crc32(type(self).__name__.encode())
        return np.random.default_rng([0 if seed is None else int(seed), tag])


class ObservationWrapper(PlantWrapper):
    """Changes each observation the plant gives through :meth:`observation`."""

    def reset(self, seed: int | None = 0) -> Observation:
        self.on_reset(seed)
        return self.observation(self.plant.reset(seed))

    def step(self, command: Command | np.ndarray) -> Observation:
        return self.observation(self.plant.step(command))

    def on_reset(self, seed: int | None) -> None:
        """Called before the inner plant's reset (draw generators, clear buffers)."""

    def observation(self, obs: Observation) -> Observation:
        raise NotImplementedError


class ObservationNoise(ObservationWrapper):
    """Gaussian camera noise of ``std`` m on every position: robots, markers and the
    object's outline points, independent per point and period; ``heading_std`` rad on
    the robots' headings."""

    def __init__(self, plant: Plant[Any], std: float, heading_std: float = 0.0) -> None:
        super().__init__(plant)
        if not (std >= 0 and heading_std >= 0):
            raise ValueError(f"noise std must be non-negative, got {std}, {heading_std}")
        self.std, self.heading_std = float(std), float(heading_std)

    def on_reset(self, seed: int | None) -> None:
        self.rng = self._rng(seed)

    def observation(self, obs: Observation) -> Observation:
        g, s = self.rng, self.std
        robots = obs.robots.copy()
        robots[:, :2] += g.normal(0, s, (2, 2))
        if self.heading_std:
            robots[:, 2] += g.normal(0, self.heading_std, 2)
        return replace(
            obs,
            robots=robots,
            markers=obs.markers + g.normal(0, s, obs.markers.shape),
            objects=tuple(o + g.normal(0, s, o.shape) for o in obs.objects),
        )


class MarkerDropout(ObservationWrapper):
    """Each marker is lost (a NaN row) with probability ``p`` in each period, as when the
    object or a robot hides it from the camera."""

    def __init__(self, plant: Plant[Any], p: float) -> None:
        super().__init__(plant)
        if not 0 <= p <= 1:
            raise ValueError(f"dropout probability must lie in [0, 1], got {p}")
        self.p = float(p)

    def on_reset(self, seed: int | None) -> None:
        self.rng = self._rng(seed)

    def observation(self, obs: Observation) -> Observation:
        lost = self.rng.random(len(obs.markers)) < self.p
        if not lost.any():
            return obs
        markers = obs.markers.copy()
        markers[lost] = np.nan
        return replace(obs, markers=markers)


class Latency(ObservationWrapper):
    """The observation of ``periods`` control periods ago (the reset's one until there
    is an older one), its stamp and ``age`` saying so: a camera and detector that lag."""

    def __init__(self, plant: Plant[Any], periods: int) -> None:
        super().__init__(plant)
        if periods < 0:
            raise ValueError(f"latency must be a non-negative number of periods, got {periods}")
        self.periods = int(periods)

    def on_reset(self, seed: int | None) -> None:
        self._queue: deque[Observation] = deque(maxlen=self.periods + 1)
        self._now = 0.0

    def observation(self, obs: Observation) -> Observation:
        self._queue.append(obs)
        self._now = obs.t
        old = self._queue[0]
        age = self._now - old.t
        return replace(old, age={"frame": age, "robots": age, "markers": age, "objects": age})


class CommandClip(PlantWrapper):
    """Commands held within ``limits``: the input box and, when the limits give them, the
    accelerations (a change of at most a_max and alpha_max times the period)."""

    def __init__(self, plant: Plant[Any], limits: CommandLimits | None = None) -> None:
        super().__init__(plant)
        self.limits = limits or plant.limits
        self._last = np.zeros(4)

    def reset(self, seed: int | None = 0) -> Any:
        self._last = np.zeros(4)
        return self.plant.reset(seed)

    def step(self, command: Command | np.ndarray) -> Any:
        u = np.asarray(Command(np.asarray(command, dtype=float)).clipped(self.limits))
        lim, dt = self.limits, self.control_period
        if lim.a_max is not None or lim.alpha_max is not None:
            big = np.inf
            rate = np.array(
                [lim.a_max or big, lim.alpha_max or big, lim.a_max or big, lim.alpha_max or big]
            )
            u = np.clip(u, self._last - rate * dt, self._last + rate * dt)
        self._last = u
        return self.plant.step(u)


class ActuationLag(PlantWrapper):
    """Robots that follow their commands with a first-order lag of time constant ``tau`` s:
    each period applies u_k = a u_{k-1} + (1 - a) command_k with a = exp(-period / tau)."""

    def __init__(self, plant: Plant[Any], tau: float) -> None:
        super().__init__(plant)
        if not tau >= 0:
            raise ValueError(f"lag time constant must be non-negative, got {tau}")
        self.tau = float(tau)
        self._u = np.zeros(4)

    def reset(self, seed: int | None = 0) -> Any:
        self._u = np.zeros(4)
        return self.plant.reset(seed)

    def step(self, command: Command | np.ndarray) -> Any:
        u = np.asarray(command, dtype=float).reshape(4)
        if not np.all(np.isfinite(u)):
            u = np.zeros(4)
        a = np.exp(-self.control_period / self.tau) if self.tau > 0 else 0.0
        self._u = a * self._u + (1 - a) * u
        return self.plant.step(self._u)
