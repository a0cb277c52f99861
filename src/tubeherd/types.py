"""The data that crosses module boundaries: what a camera sees and what the
robots are told. World frame, SI units (metres, radians), REP-103 axes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle [xmin, xmax] x [ymin, ymax]."""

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
        t: time stamp, s.
        robots: (2, 3) ``[x, y, theta]`` of robot 1 and robot 2 (p_i of eq. 1).
        markers: (m, 2) tube feature points q_j ordered from robot 1 to robot 2;
            m is odd and the middle row is q_M. A row is NaN when occluded.
        objects: one (K, 2) array of boundary points per object. The controller
            treats them as one cluster enclosed by a single circle (the paper's
            remark on multiple objects), so one object is the usual case.
        obstacles: one (K_i, 2) point set per convex obstacle piece.
        receptacle: the target zone R_z.
        arena: the walled rectangle the system moves in.
    """

    t: float
    robots: np.ndarray
    markers: np.ndarray
    objects: tuple[np.ndarray, ...]
    obstacles: tuple[np.ndarray, ...]
    receptacle: Rect
    arena: Rect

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


def command(v1: float, w1: float, v2: float, w2: float) -> np.ndarray:
    """A command ``[v1, w1, v2, w2]`` (m/s, rad/s), the u of eq. (8)."""
    return np.array([v1, w1, v2, w2], dtype=float)
