"""What every stage of the closed loop shares: the data that crosses module boundaries
and the protocols of the loop's parts.

    Plant --(sensor)--> Perception --> Observation --> StageController --> Command --> Plant

World frame, SI units (metres, radians, seconds), REP-103 axes (x forward, y left, yaw
counter-clockwise). A :class:`Plant` is anything that takes a command for one control
period and says what its sensor gives (the MuJoCo world, a robot link with a camera, a
wrapper adding faults); a :class:`Perception` turns that into an :class:`Observation`;
a :class:`StageController` turns an observation into a :class:`Command`. Only the
runner reads a plant's :meth:`Plant.truth`; controllers see observations alone.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np

__all__ = [
    "PAIRS",
    "Command",
    "CommandLimits",
    "GroundTruth",
    "IdealPerception",
    "Observation",
    "Perception",
    "Plant",
    "PlantFault",
    "Rect",
    "Stage",
    "StageController",
]


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle [xmin, xmax] x [ymin, ymax], m."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    @property
    def center(self) -> np.ndarray:
        return np.array([(self.xmin + self.xmax) / 2, (self.ymin + self.ymax) / 2])

    @property
    def size(self) -> np.ndarray:
        return np.array([self.xmax - self.xmin, self.ymax - self.ymin])

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where the point(s) ``p`` (..., 2) lie inside, ``margin`` in from each side."""
        p = np.asarray(p, dtype=float)
        return (
            (p[..., 0] >= self.xmin + margin)
            & (p[..., 0] <= self.xmax - margin)
            & (p[..., 1] >= self.ymin + margin)
            & (p[..., 1] <= self.ymax - margin)
        )

    def shrunk(self, margin: float) -> Rect:
        """The rectangle ``margin`` in from every side."""
        return Rect(self.xmin + margin, self.ymin + margin, self.xmax - margin, self.ymax - margin)

    def corners(self) -> np.ndarray:
        """The four corners, counter-clockwise from (xmin, ymin), shape (4, 2)."""
        return np.array(
            [
                [self.xmin, self.ymin],
                [self.xmax, self.ymin],
                [self.xmax, self.ymax],
                [self.xmin, self.ymax],
            ]
        )


@dataclass(frozen=True)
class Observation:
    """What a top-view camera gives the controller at time ``t``.

    Attributes:
        t: time stamp, s (the capture time of the frame it came from).
        robots: (2, 3) ``[x, y, theta]`` of robot 1 and robot 2 (p_i of eq. 1).
        markers: (m, 2) tube feature points q_j ordered from robot 1 to robot 2;
            m is odd and the middle row is q_M. A row is NaN when occluded.
        objects: one (K, 2) array of boundary points per object. The controller
            treats them as one cluster enclosed by a single circle (the paper's
            remark on multiple objects), so one object is the usual case.
        obstacles: one (K_i, 2) point set per convex obstacle piece.
        receptacle: the target zone R_z.
        arena: the walled rectangle the system moves in.
        age: how old each part is when the controller gets it, s, by name
            (``"robots"``, ``"markers"``, ``"objects"``, and per robot and marker where
            a tracker gives them); ``"frame"`` is how old the frame itself is (the
            present is ``t + age["frame"]``), so a part with an age above it was not
            measured in this frame but predicted. Empty for an observation that is all
            of the present time ``t``.
    """

    t: float
    robots: np.ndarray
    markers: np.ndarray
    objects: tuple[np.ndarray, ...]
    obstacles: tuple[np.ndarray, ...]
    receptacle: Rect
    arena: Rect
    age: Mapping[str, float] = field(default_factory=dict)

    @property
    def chi(self) -> np.ndarray:
        """(2, 2) robot positions chi_1, chi_2."""
        return self.robots[:, :2]

    @property
    def psi(self) -> np.ndarray:
        """(4,) psi = [x1, y1, x2, y2] of eq. (2)."""
        return self.robots[:, :2].reshape(4)

    @property
    def object_outline(self) -> np.ndarray:
        """All objects' boundary points stacked, (K, 2)."""
        return np.vstack(self.objects)


@dataclass(frozen=True)
class CommandLimits:
    """The input box (7b)/(22b) of each robot, and optional acceleration limits.

    Attributes:
        v_max: |v| limit, m/s.
        w_max: |w| limit, rad/s.
        a_max: |dv/dt| limit, m/s^2 (None: unlimited).
        alpha_max: |dw/dt| limit, rad/s^2 (None: unlimited).
    """

    v_max: float
    w_max: float
    a_max: float | None = None
    alpha_max: float | None = None

    @property
    def bounds(self) -> np.ndarray:
        """``[v_max, w_max, v_max, w_max]``."""
        return np.array([self.v_max, self.w_max] * 2)


@dataclass(frozen=True)
class Command:
    """The velocities ``[v1, w1, v2, w2]`` (m/s, rad/s) for one control period: u of eq. (8).

    ``np.asarray(command)`` gives the (4,) array; a non-finite value anywhere makes
    :meth:`clipped` a stop.
    """

    u: np.ndarray

    def __post_init__(self) -> None:
        u = np.array(self.u, dtype=float).reshape(4)
        u.flags.writeable = False
        object.__setattr__(self, "u", u)

    @classmethod
    def of(cls, v1: float, w1: float, v2: float, w2: float) -> Command:
        return cls(np.array([v1, w1, v2, w2], dtype=float))

    @classmethod
    def stop(cls) -> Command:
        """Both robots at rest: the safe command."""
        return cls(np.zeros(4))

    @property
    def v1(self) -> float:
        return float(self.u[0])

    @property
    def w1(self) -> float:
        return float(self.u[1])

    @property
    def v2(self) -> float:
        return float(self.u[2])

    @property
    def w2(self) -> float:
        return float(self.u[3])

    @property
    def is_stop(self) -> bool:
        return not np.any(self.u)

    def clipped(self, limits: CommandLimits) -> Command:
        """Within the input box of ``limits``; a non-finite command becomes a stop."""
        if not np.all(np.isfinite(self.u)):
            return Command.stop()
        b = limits.bounds
        return Command(np.clip(self.u, -b, b))

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        return self.u.astype(dtype or float, copy=True)


# The ground-truth pair categories: (tube | robot) x (object | obstacle | wall).
PAIRS = (
    "tube_object",
    "robot_object",
    "tube_obstacle",
    "robot_obstacle",
    "tube_wall",
    "robot_wall",
)


@dataclass(frozen=True)
class GroundTruth:
    """What only a simulator knows, at time ``t`` (for evaluation, never for control).

    Attributes:
        clearance: per pair category of ``PAIRS``, the smallest surface-to-surface
            distance in the plane now (m; 0 when touching or overlapping; inf when
            there is nothing of that kind); a simulator may compute it on first read.
        contacts: per pair category, whether there was a contact of that kind at any
            physics step since the previous control step.
        penetration: the deepest contact penetration since the previous control step
            of the tube or a robot into an object, obstacle or wall (m, >= 0).
        robot_lateral_speed: the largest |sideways speed| of each robot over the
            previous control step (m/s).
        warnings: the simulator's warnings of the previous control step that did not
            end the run (names; MuJoCo's ``mjWARN_INERTIA`` with a finite state).
    """

    t: float
    object_poses: np.ndarray
    tube_nodes: np.ndarray
    tube_length: float
    clearance: Mapping[str, float]
    contacts: dict[str, bool]
    penetration: float
    robot_lateral_speed: np.ndarray
    warnings: tuple[str, ...] = ()


class Stage(StrEnum):
    """The paper's two stages; a stage table may hold others, named by plain strings."""

    ENVELOP = "envelop"
    TRANSPORT = "transport"


class PlantFault(RuntimeError):
    """A plant that can no longer go on (the simulation diverged, a robot went silent,
    the camera's view went stale, the operator interrupted): the runner ends the mission
    with ``outcome`` and the message as its reason, and writes the log and summary."""

    outcome = "plant_fault"

    def __init__(self, message: str, outcome: str | None = None) -> None:
        super().__init__(message)
        if outcome is not None:
            self.outcome = outcome


#: What a plant's sensor gives: an :class:`Observation` for the simulator's ideal
#: camera, a camera frame for a rendered or real camera.
S = TypeVar("S")
S_co = TypeVar("S_co", covariant=True)
S_contra = TypeVar("S_contra", contravariant=True)


@runtime_checkable
class Plant(Protocol[S_co]):
    """Something that takes a command for one control period (Gymnasium's ``Env`` in spirit).

    Attributes:
        control_period: the period one :meth:`step` covers, s.
        limits: the input box of the robots.
    """

    control_period: float
    limits: CommandLimits

    def reset(self, seed: int | None = 0) -> S_co:
        """Back to the start (the seed draws whatever the plant randomises); the first reading."""
        ...

    def step(self, command: Command | np.ndarray) -> S_co:
        """Apply ``command`` for one control period; the sensor's reading at its end."""
        ...

    def truth(self) -> GroundTruth | None:
        """Ground truth for evaluation; None where there is none (hardware)."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Plant[S_co]: ...

    def __exit__(self, *exc: object) -> None: ...


@runtime_checkable
class Perception(Protocol[S_contra]):
    """Turns what a plant's sensor gives into an :class:`Observation`."""

    def reset(self) -> None: ...

    def perceive(self, sensed: S_contra) -> Observation: ...


class IdealPerception:
    """The identity on an observation (the simulator's ideal camera)."""

    def reset(self) -> None:
        pass

    def perceive(self, sensed: Observation) -> Observation:
        if not isinstance(sensed, Observation):
            raise TypeError(
                f"IdealPerception takes an Observation, got {type(sensed).__name__}: "
                "give run_mission a perception for this plant's sensor"
            )
        return sensed


@runtime_checkable
class StageController(Protocol):
    """One stage of a mission: an observation in, a command out (do-mpc's ``make_step``).

    Attributes:
        name: the stage's name in the stage table.
        outcome: what completing it means, for the summary (``"enveloped"``).
        last: the record of the last :meth:`step` (any object with the fields of
            :class:`tubeherd.control.StepRecord` that it has, or None).
        stats: the solver statistics of the run (:class:`tubeherd.control.SolverStats`).
    """

    name: str
    outcome: str
    last: Any
    stats: Any

    def reset(self) -> None:
        """A new entry into the stage: forget plans and estimates (not the statistics)."""
        ...

    def step(self, obs: Observation) -> Command:
        """The command for the next control period."""
        ...

    def done(self, obs: Observation) -> str | None:
        """Why the stage is complete (a sentence), or None while it is not."""
        ...

    def regress(self, obs: Observation) -> tuple[str, str] | None:
        """``(stage, reason)`` when the mission must go back to an earlier stage, else None."""
        ...

    def summary(self) -> dict[str, Any]:
        """The stage's own figures for the run's summary (may be empty)."""
        ...
