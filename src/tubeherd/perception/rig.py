"""What the rig carries for the camera: an ArUco tag on top of each robot, a tag at each
corner of the arena (on the floor beyond the walls), red beads on the tube at its m
feature points, objects of their own colour, and the ChArUco board for calibration.

A robot's tag lies with its columns along the robot's heading: its first corner (OpenCV's
top-left) is at the robot's back left, its second at the front left. So the heading is
the direction of (c_1 - c_0) + (c_2 - c_3), and the position the mean of the corners.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tubeherd.perception.opencv import require_cv2

__all__ = [
    "BOARD",
    "BoardSpec",
    "aruco_dictionary",
    "corner_tag_centres",
    "tag_cells",
    "tag_corners",
]


def aruco_dictionary(name: str) -> Any:
    """OpenCV's predefined ArUco dictionary ``name`` (``"DICT_4X4_50"``)."""
    cv2 = require_cv2()
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def tag_cells(dictionary: str, tag_id: int) -> np.ndarray:
    """(n, n) bool, True where tag ``tag_id`` is black (its one-cell border included)."""
    cv2 = require_cv2()
    d = aruco_dictionary(dictionary)
    n = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, int(tag_id), n, borderBits=1)
    return img < 128


def tag_frame(x: float, y: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """The tag's column direction (the heading) and row direction (the robot's right)."""
    f = np.array([math.cos(theta), math.sin(theta)])
    return f, np.array([f[1], -f[0]])


def tag_corners(x: float, y: float, theta: float, size: float) -> np.ndarray:
    """(4, 2) corners, OpenCV's order (top-left, top-right, bottom-right, bottom-left), of a
    tag of side ``size`` centred at (x, y) with its columns along ``theta``."""
    f, r = tag_frame(x, y, theta)
    h = size / 2
    c = np.array([x, y])
    return np.array([c - h * f - h * r, c + h * f - h * r, c + h * f + h * r, c - h * f + h * r])


def corner_tag_centres(width: float, height: float, offset: float) -> np.ndarray:
    """(4, 2) centres of the corner tags, counter-clockwise from the corner at the origin."""
    o = offset
    return np.array([[-o, -o], [width + o, -o], [width + o, height + o], [-o, height + o]])


@dataclass(frozen=True)
class BoardSpec:
    """The ChArUco calibration board: ``squares`` chessboard squares of ``square`` m, with
    ArUco markers of ``marker`` m from ``first_id`` on (clear of the rig's tags)."""

    squares: tuple[int, int] = (7, 5)
    square: float = 0.04
    marker: float = 0.03
    first_id: int = 20

    def board(self, dictionary: str) -> Any:
        cv2 = require_cv2()
        n = (self.squares[0] * self.squares[1]) // 2
        ids = np.arange(self.first_id, self.first_id + n, dtype=np.int32)
        return cv2.aruco.CharucoBoard(
            self.squares, self.square, self.marker, aruco_dictionary(dictionary), ids
        )

    @property
    def corners(self) -> int:
        """Inner chessboard corners, count."""
        return (self.squares[0] - 1) * (self.squares[1] - 1)


#: The board ``tubeherd calibrate`` expects by default (print it at 100 %: 28 cm x 20 cm).
BOARD = BoardSpec()
