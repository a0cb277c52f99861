"""Plants: what takes a command for one control period and says what its sensor gives.

The MuJoCo world (:mod:`.sim`) is one; the wrappers of :mod:`.wrappers` add faults and
limits around any plant; :func:`check_plant` checks that a plant keeps the protocol.
:data:`PLANTS` maps a name to a factory ``factory(scenario) -> Plant``; :func:`make_plant`
builds a scenario's plant with the wrappers its ``simulation`` section asks for.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tubeherd.core import Plant
from tubeherd.plants.check import PlantCheckError, check_plant
from tubeherd.plants.wrappers import (
    ActuationLag,
    CommandClip,
    Latency,
    MarkerDropout,
    ObservationNoise,
    ObservationWrapper,
    PlantWrapper,
)
from tubeherd.scenario.schema import Scenario

__all__ = [
    "PLANTS",
    "ActuationLag",
    "CommandClip",
    "Latency",
    "MarkerDropout",
    "ObservationNoise",
    "ObservationWrapper",
    "PlantCheckError",
    "PlantWrapper",
    "check_plant",
    "make_plant",
    "register_plant",
    "with_faults",
]


def _sim(scenario: Scenario) -> Plant[Any]:
    from tubeherd.plants.sim import World

    return World(scenario)


#: Plant factories by name.
PLANTS: dict[str, Callable[[Scenario], Plant[Any]]] = {"sim": _sim}


def register_plant(name: str, factory: Callable[[Scenario], Plant[Any]]) -> None:
    """Add a plant factory under ``name``."""
    PLANTS[name] = factory


def with_faults(plant: Plant[Any], scenario: Scenario) -> Plant[Any]:
    """``plant`` wrapped as the scenario's ``simulation`` section asks: actuation lag,
    then camera noise, marker dropout and latency (innermost first)."""
    sim = scenario.simulation
    if sim.actuation_lag > 0:
        plant = ActuationLag(plant, sim.actuation_lag)
    if sim.observation_noise > 0:
        plant = ObservationNoise(plant, sim.observation_noise)
    if sim.marker_dropout > 0:
        plant = MarkerDropout(plant, sim.marker_dropout)
    if sim.latency > 0:
        plant = Latency(plant, sim.latency)
    return plant


def make_plant(scenario: Scenario, kind: str = "sim") -> Plant[Any]:
    """The scenario's plant of kind ``kind`` with its fault wrappers."""
    try:
        factory = PLANTS[kind]
    except KeyError:
        raise ValueError(f"unknown plant {kind!r} (registered: {', '.join(PLANTS)})") from None
    return with_faults(factory(scenario), scenario)
