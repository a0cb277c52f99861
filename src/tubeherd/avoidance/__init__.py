"""Obstacle avoidance methods, one module each, and their registry.

The registry :data:`AVOIDANCE` maps a method's name to its class; the scenario's
``controller.avoidance`` and the command line's ``--avoidance`` take their choices from
it. A new method is one module with an :class:`AvoidanceMethod` subclass and one line
below (or a :func:`register_avoidance` call from outside the package).
"""

from __future__ import annotations

from tubeherd.avoidance.apf import APF
from tubeherd.avoidance.base import AvoidanceMethod, avoidance_residuals, nearby_obstacles
from tubeherd.avoidance.maxmargin import Hyperplane, MaxMargin, max_margin_hyperplane
from tubeherd.avoidance.separating import Separating

__all__ = [
    "AVOIDANCE",
    "APF",
    "AvoidanceMethod",
    "avoidance_residuals",
    "Hyperplane",
    "MaxMargin",
    "Separating",
    "make_avoidance",
    "max_margin_hyperplane",
    "nearby_obstacles",
    "register_avoidance",
]

#: The avoidance methods by name.
AVOIDANCE: dict[str, type[AvoidanceMethod]] = {}


def register_avoidance(cls: type[AvoidanceMethod]) -> type[AvoidanceMethod]:
    """Add a method to the registry under ``cls.name`` (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, AvoidanceMethod)):
        raise TypeError(f"{cls!r} is not an AvoidanceMethod subclass")
    AVOIDANCE[cls.name] = cls
    return cls


def make_avoidance(name: str, **kwargs: object) -> AvoidanceMethod:
    """An instance of the registered method ``name`` (see :class:`AvoidanceMethod`)."""
    try:
        cls = AVOIDANCE[name]
    except KeyError:
        raise ValueError(
            f"unknown avoidance method {name!r} (registered: {', '.join(sorted(AVOIDANCE))})"
        ) from None
    return cls(**kwargs)


for _cls in (MaxMargin, APF, Separating):
    register_avoidance(_cls)
