"""The stages of a mission, one module each (its MPC problem and its controller), and
the stage table the supervisor walks.

:data:`STAGES` maps a stage's name to a factory ``factory(scenario) ->
StageController``; :func:`default_stages` gives the paper's table, enveloping then
transport. A third stage is one module and one :func:`register_stage` line, or a
controller passed to :func:`tubeherd.run_mission` in its ``stages``.
"""

from __future__ import annotations

from collections.abc import Callable

from tubeherd.control.mpc.controller import CommandHistory, Labels, MPCController
from tubeherd.control.stages.envelop import EnvelopingController, EnvelopingProblem
from tubeherd.control.stages.transport import (
    TransportController,
    TransportProblem,
    object_in_loop,
)
from tubeherd.core import Stage, StageController
from tubeherd.scenario.schema import Scenario

__all__ = [
    "STAGES",
    "EnvelopingController",
    "EnvelopingProblem",
    "TransportController",
    "TransportProblem",
    "default_stages",
    "object_in_loop",
    "register_stage",
]

#: Stage factories by name, in the paper's order.
STAGES: dict[str, Callable[[Scenario], StageController]] = {
    Stage.ENVELOP: EnvelopingController,
    Stage.TRANSPORT: TransportController,
}


def register_stage(name: str, factory: Callable[[Scenario], StageController]) -> None:
    """Add a stage factory under ``name``."""
    STAGES[name] = factory


def default_stages(scenario: Scenario, until: str | None = None) -> list[StageController]:
    """The paper's stage table for ``scenario``: enveloping, then transport; with
    ``until``, the table up to and including that stage. The MPC stages share one
    :class:`~tubeherd.control.mpc.controller.Labels` (which robot is robot 1) and one
    :class:`~tubeherd.control.mpc.controller.CommandHistory` (what was sent)."""
    names = [Stage.ENVELOP, Stage.TRANSPORT]
    if until is not None:
        if until not in names:
            raise ValueError(f"until must be one of {[str(n) for n in names]}, got {until!r}")
        names = names[: names.index(until) + 1]
    stages = [STAGES[n](scenario) for n in names]
    labels, history = Labels(), CommandHistory()
    for c in stages:
        if isinstance(c, MPCController):
            c.labels, c.history = labels, history
    return stages
