"""The camera model: a pinhole with OpenCV's lens distortion (radial k1, k2, k3 and
tangential p1, p2), mounted above the arena.

World frame: the arena's (x, y on the floor from the corner at the origin, z up).
Camera frame: OpenCV's (x right in the image, y down, z along the optical axis). A
world point X maps to the camera as X_c = R X + t and to the image as
u = K distort(X_c / z_c). Image points are mapped back to the floor plane at a known
height z by intersecting their ray with it (:meth:`CameraModel.to_plane`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tubeherd.perception.opencv import require_cv2

__all__ = ["CameraModel", "Frame", "rotation_from_tilt"]

#: Camera axes in the world when looking straight down with the image's x along the
#: world's x (columns: camera x, y, z).
_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def rotation_from_tilt(tilt: Any) -> np.ndarray:
    """World-to-camera rotation R of a camera tilted by the rotation vector ``tilt`` (in
    its own axes) from looking straight down."""
    cv2 = require_cv2()
    R_tilt, _ = cv2.Rodrigues(np.asarray(tilt, dtype=float).reshape(3, 1))
    return (_DOWN @ R_tilt).T


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera: image size, intrinsics K, distortion and the floor's pose.

    Attributes:
        width, height: image size, px.
        K: (3, 3) intrinsic matrix (fx, fy, cx, cy in px; pixel centres at integers).
        dist: (5,) ``[k1, k2, p1, p2, k3]``.
        R: (3, 3) world-to-camera rotation.
        t: (3,) world-to-camera translation, m.
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    _rvec: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cv2 = require_cv2()
        for name, shape in (("K", (3, 3)), ("dist", (5,)), ("R", (3, 3)), ("t", (3,))):
            a = np.array(getattr(self, name), dtype=float).reshape(shape)
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        object.__setattr__(self, "_rvec", cv2.Rodrigues(self.R)[0].reshape(3))

    @classmethod
    def from_settings(cls, cam: Any, resolution: tuple[int, int] | None = None) -> CameraModel:
        """The camera of a scenario's ``camera`` section (optionally at another resolution:
        the same lens and mount, so the same field of view)."""
        W, H = resolution or cam.resolution
        f = (W / 2) / math.tan(cam.fov / 2)
        ox, oy = cam.principal_offset
        K = np.array([[f, 0, (W - 1) / 2 + ox * W], [0, f, (H - 1) / 2 + oy * H], [0, 0, 1]])
        R = rotation_from_tilt(cam.tilt)
        C = np.asarray(cam.position, dtype=float)
        return cls(W, H, K, np.asarray(cam.distortion, dtype=float), R, -R @ C)

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    @property
    def center(self) -> np.ndarray:
        """The optical centre in the world, m."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        """The rotation as a Rodrigues vector (OpenCV's rvec)."""
        return self._rvec

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) to distorted image points (N, 2), px."""
        cv2 = require_cv2()
        X = np.asarray(points, dtype=float).reshape(-1, 3)
        if not len(X):
            return np.zeros((0, 2))
        uv, _ = cv2.projectPoints(X, self._rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit-free directions (N, 3) in the world of the rays through image points."""
        cv2 = require_cv2()
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if not len(p):
            return np.zeros((0, 3))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
        xy = cv2.undistortPoints(p, self.K, self.dist, None, None, None, crit).reshape(-1, 2)
        d_c = np.c_[xy, np.ones(len(xy))]
        return d_c @ self.R  # (R^T d_c)^T

    def to_plane(self, uv: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
        """Image points (N, 2) to the points (N, 2) where their rays meet the horizontal
        plane at height ``z`` (a number or one per point), m."""
        d = self.rays(uv)
        C = self.center
        s = (np.asarray(z, dtype=float) - C[2]) / d[:, 2]
        return C[:2] + s[:, None] * d[:, :2]

    def metres_per_pixel(self, z: float = 0.0) -> float:
        """The floor's scale at the image centre at height ``z``, m/px."""
        return float((self.center[2] - z) / self.K[0, 0])

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera read out at another resolution of the same aspect."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width, height, K, self.dist, self.R, self.t)


@dataclass(frozen=True)
class Frame:
    """One camera frame: the image and when it was captured.

    Attributes:
        t: capture time, s (the observation made from it carries this stamp).
        image: (H, W, 3) BGR uint8 (OpenCV's order), or None for a lost frame.
        index: the frame's number since the camera started, count.
    """

    t: float
    image: np.ndarray | None
    index: int = 0
