"""Where an environment's scenes come from: one scenario, a list of them, or a generator
called at every reset.

A scene source is a callable ``source(rng) -> Scenario`` that draws the next episode's
scene from the environment's random generator, so a seeded reset gives the same scene.
:func:`scene_source` makes one from what ``gymnasium.make(..., scenario=...)`` is given;
:class:`ObjectPlacement` is a small generator of its own (the object moved and turned
within a region), until the benchmark's generated suites are wired in: any callable of
the same shape plugs in.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.errors import ScenarioError
from tubeherd.scenario import Scenario, load_scenario, parse_scenario

__all__ = ["ObjectPlacement", "SceneSource", "scene_source"]

#: ``source(rng) -> Scenario``: the scene of the next episode.
SceneSource = Callable[[np.random.Generator], Scenario]


def _scenario(item: str | Path | Scenario) -> Scenario:
    return item if isinstance(item, Scenario) else load_scenario(item)


class _Fixed:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario

    def __call__(self, rng: np.random.Generator) -> Scenario:
        return self.scenario


class _Choice:
    def __init__(self, scenarios: Sequence[Scenario]) -> None:
        self.scenarios = list(scenarios)

    def __call__(self, rng: np.random.Generator) -> Scenario:
        return self.scenarios[int(rng.integers(len(self.scenarios)))]


def scene_source(scenes: Any) -> SceneSource:
    """A scene source from a scenario, a file or shipped name, a list of those (one drawn
    per episode, uniformly) or a callable ``f(rng) -> Scenario`` (called per episode).

    Raises
    ------
    ScenarioError
        A file or name that does not load, or an empty list.
    """
    if isinstance(scenes, str | Path | Scenario):
        return _Fixed(_scenario(scenes))
    if callable(scenes):
        return scenes
    if isinstance(scenes, Sequence):
        if not scenes:
            raise ScenarioError(["the list of scenes is empty"], "scenario")
        return _Choice([_scenario(s) for s in scenes])
    raise ScenarioError(
        [f"expected a scenario, a file, a list or a callable, got {type(scenes).__name__}"],
        "scenario",
    )


@dataclass(frozen=True)
class ObjectPlacement:
    """Scenes of ``base`` with each object moved to a position drawn uniformly in
    ``region`` and turned by an angle drawn uniformly in [-pi, pi); draws that the
    scenario's checks refuse (overlaps, too near a robot) are drawn again.

    Attributes:
        base: the scenario to vary.
        region: ``(xmin, ymin, xmax, ymax)`` of the objects' positions, m.
        tries: draws before giving up with a ScenarioError.
    """

    base: Scenario
    region: tuple[float, float, float, float]
    tries: int = 100

    def __call__(self, rng: np.random.Generator) -> Scenario:
        data = self.base.model_dump(mode="json")
        xmin, ymin, xmax, ymax = self.region
        problems: list[str] = []
        for _ in range(self.tries):
            for obj in data["objects"]:
                obj["pose"] = [
                    float(rng.uniform(xmin, xmax)),
                    float(rng.uniform(ymin, ymax)),
                    float(rng.uniform(-np.pi, np.pi)),
                ]
            try:
                return parse_scenario(data, f"{self.base.name} (placed)")
            except ScenarioError as e:
                problems = e.problems
        raise ScenarioError(
            [f"no valid placement in {self.tries} draws; the last: {problems[0]}"],
            self.base.name,
        )
