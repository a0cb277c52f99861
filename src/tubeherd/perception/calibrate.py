"""Calibration: the camera's intrinsics and distortion from views of the ChArUco board,
the floor's pose from the arena's corner tags, and the calibration YAML.

* Intrinsics: :class:`cv2.aruco.CharucoDetector` finds the board's chessboard corners in
  each view; :func:`cv2.calibrateCamera` fits K and the distortion [k1, k2, p1, p2] (k3
  fixed at 0: enough for lenses of up to about 70 degrees, and it keeps a few views from
  over-fitting the edges). The RMS reprojection error is written with it.
* Floor: the corner tags' 4 corners each (refined as the detector's robot tags are,
  :func:`~tubeherd.perception.detect.refine_corners`), at their known places on the floor (z = 0),
  give the world-to-camera pose by :func:`cv2.solvePnP`, refined by Levenberg-Marquardt.

Too few views with the board, or too few corner tags, is an
:class:`~tubeherd.errors.InputError` that says what was found and what is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.errors import InputError
from tubeherd.perception.camera import CameraModel
from tubeherd.perception.detect import refine_corners
from tubeherd.perception.opencv import require_cv2
from tubeherd.perception.rig import (
    BOARD,
    BoardSpec,
    aruco_dictionary,
    corner_tag_centres,
    tag_corners,
)

__all__ = [
    "FORMAT",
    "Calibration",
    "board_views",
    "calibrate_intrinsics",
    "floor_pose",
    "load_calibration",
]

#: The calibration file's format version.
FORMAT = 1
#: Fewest board views, and fewest chessboard corners in a view that counts.
MIN_VIEWS, MIN_CORNERS = 5, 8
#: Fewest corner tags for the floor's pose.
MIN_TAGS = 2


@dataclass(frozen=True)
class Calibration:
    """A calibrated camera and how well it fits.

    Attributes:
        camera: the camera model (image size, K, distortion, floor pose).
        rms_px: RMS reprojection error of the board's corners over the views, px.
        views: board views used, count.
        floor_rms_px: RMS reprojection error of the corner tags' corners, px.
        tags: ids of the corner tags used.
        rig: the rig's settings the calibration was made with (dictionary, tag ids and
            sizes, arena size).
    """

    camera: CameraModel
    rms_px: float
    views: int
    floor_rms_px: float
    tags: tuple[int, ...]
    rig: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        c = self.camera
        return {
            "tubeherd_calibration": FORMAT,
            "image_size": [c.width, c.height],
            "camera_matrix": np.round(c.K, 6).tolist(),
            "distortion": np.round(c.dist, 8).tolist(),
            "reprojection_error_px": round(float(self.rms_px), 4),
            "board_views": int(self.views),
            "floor": {
                "rvec": np.round(c.rvec, 8).tolist(),
                "tvec": np.round(c.t, 8).tolist(),
                "reprojection_error_px": round(float(self.floor_rms_px), 4),
                "tags": [int(i) for i in self.tags],
            },
            "rig": self.rig,
        }

    def write(self, path: str | Path) -> Path:
        import yaml

        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text("# tubeherd camera calibration\n" + text)
        tmp.replace(p)
        return p


def _rig(settings: Any, arena: tuple[float, float]) -> dict[str, Any]:
    return {
        "dictionary": settings.dictionary,
        "robot_tags": list(settings.robot_tags),
        "corner_tags": list(settings.corner_tags),
        "corner_tag_size": settings.corner_tag_size,
        "corner_tag_offset": settings.corner_tag_offset,
        "arena": [float(arena[0]), float(arena[1])],
    }


def load_calibration(path: str | Path) -> Calibration:
    """A calibration written by ``tubeherd calibrate``; InputError naming what is wrong."""
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such calibration file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise InputError(f"{path}: not a readable calibration file ({type(e).__name__})") from None
    if not isinstance(data, dict) or data.get("tubeherd_calibration") != FORMAT:
        raise InputError(f"{path}: not a tubeherd calibration (format {FORMAT}) file")
    try:
        W, H = (int(v) for v in data["image_size"])
        K = np.array(data["camera_matrix"], dtype=float).reshape(3, 3)
        dist = np.array(data["distortion"], dtype=float).reshape(5)
        floor = data["floor"]
        rvec = np.array(floor["rvec"], dtype=float).reshape(3)
        t = np.array(floor["tvec"], dtype=float).reshape(3)
        rig = dict(data.get("rig") or {})
        rms = float(data["reprojection_error_px"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{path}: calibration field missing or malformed ({e})") from None
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(dist)) and W > 0 and H > 0):
        raise InputError(f"{path}: calibration values must be finite and the size positive")
    cv2 = require_cv2()
    R, _ = cv2.Rodrigues(rvec.reshape(3, 1))
    return Calibration(
        CameraModel(W, H, K, dist, R, t),
        rms,
        int(data.get("board_views", 0)),
        float(floor.get("reprojection_error_px", math.nan)),
        tuple(int(i) for i in floor.get("tags", ())),
        rig,
    )


def _gray(image: np.ndarray) -> np.ndarray:
    cv2 = require_cv2()
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def calibrate_intrinsics(
    images: Sequence[np.ndarray],
    dictionary: str = "DICT_4X4_50",
    board: BoardSpec = BOARD,
    names: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """K (3, 3), distortion (5,), RMS reprojection error (px) and the number of views used,
    from images of the ChArUco board (all of one size)."""
    cv2 = require_cv2()
    if not images:
        raise InputError("no board images given")
    names = list(names or [f"image {i + 1}" for i in range(len(images))])
    sizes = {im.shape[:2] for im in images}
    if len(sizes) > 1:
        raise InputError(f"the board images differ in size: {sorted(sizes)}")
    H, W = images[0].shape[:2]
    b = board.board(dictionary)
    detector = cv2.aruco.CharucoDetector(b)
    objs, imgs = [], []
    for im in images:
        corners, ids, _, _ = detector.detectBoard(_gray(im))
        if ids is None or len(ids) < MIN_CORNERS:
            continue
        obj, img = b.matchImagePoints(corners, ids)
        objs.append(obj.reshape(-1, 1, 3).astype(np.float32))
        imgs.append(img.reshape(-1, 1, 2).astype(np.float32))
    if len(objs) < MIN_VIEWS:
        raise InputError(
            f"the ChArUco board ({board.squares[0]}x{board.squares[1]} squares, "
            f"{dictionary}) was found with at least {MIN_CORNERS} corners in {len(objs)} of "
            f"{len(images)} images; at least {MIN_VIEWS} are needed"
        )
    flags = cv2.CALIB_FIX_K3
    rms, K, dist, _, _ = cv2.calibrateCamera(objs, imgs, (W, H), None, None, flags=flags)
    return K, np.asarray(dist, dtype=float).reshape(-1)[:5], float(rms), len(objs)


def floor_pose(
    image: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray,
    settings: Any,
    arena: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray, float, tuple[int, ...]]:
    """World-to-camera rotation (3, 3), translation (3,), RMS reprojection error (px) and
    the tag ids used, from an image of the arena's corner tags."""
    cv2 = require_cv2()
    dictionary = aruco_dictionary(settings.dictionary)
    det = cv2.aruco.ArucoDetector(dictionary)
    gray = _gray(image)
    corners, ids, _ = det.detectMarkers(gray)
    cells = dictionary.markerSize + 2
    found = (
        {}
        if ids is None
        else {
            int(i): refine_corners(gray, c.reshape(4, 2), cells, K, dist)
            for c, i in zip(corners, ids.ravel(), strict=True)
        }
    )
    centres = corner_tag_centres(arena[0], arena[1], settings.corner_tag_offset)
    obj, img, used = [], [], []
    for tag_id, (x, y) in zip(settings.corner_tags, centres, strict=True):
        if tag_id in found:
            obj.append(np.c_[tag_corners(x, y, 0.0, settings.corner_tag_size), np.zeros(4)])
            img.append(found[tag_id])
            used.append(tag_id)
    if len(used) < MIN_TAGS:
        raise InputError(
            f"found {len(used)} of the arena's corner tags {list(settings.corner_tags)} "
            f"({settings.dictionary}); at least {MIN_TAGS} are needed for the floor's pose"
        )
    P = np.vstack(obj).astype(np.float64)
    p = np.vstack(img).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(P, p, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise InputError("the floor's pose could not be solved from the corner tags")
    rvec, tvec = cv2.solvePnPRefineLM(P, p, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(P, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - p) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.reshape(3), rms, tuple(used)


def calibrate(
    board_images: Sequence[np.ndarray],
    floor_image: np.ndarray,
    settings: Any,
    arena: tuple[float, float],
    board: BoardSpec = BOARD,
) -> Calibration:
    """The whole calibration: intrinsics from the board views, then the floor's pose."""
    K, dist, rms, n = calibrate_intrinsics(board_images, settings.dictionary, board)
    H, W = board_images[0].shape[:2]
    if floor_image.shape[:2] != (H, W):
        raise InputError(
            f"the floor image is {floor_image.shape[1]}x{floor_image.shape[0]}, the board "
            f"images {W}x{H}: one camera at one resolution"
        )
    R, t, floor_rms, tags = floor_pose(floor_image, K, dist, settings, arena)
    return Calibration(
        CameraModel(W, H, K, dist, R, t), rms, n, floor_rms, tags, _rig(settings, arena)
    )


def board_views(
    camera: CameraModel,
    n: int,
    seed: int = 0,
    dictionary: str = "DICT_4X4_50",
    board: BoardSpec = BOARD,
    max_tilt: float = 0.8,
) -> list[np.ndarray]:
    """``n`` views of the board through ``camera`` at random poses (0.5-1.1 m away,
    tilted up to ``max_tilt`` rad, its centre anywhere in the middle 80 % of the image):
    what a user photographs for ``tubeherd calibrate``, for tests and the benchmark."""
    from tubeherd.perception.render import render_board_view

    cv2 = require_cv2()
    rng = np.random.default_rng(seed)
    bw, bh = board.squares[0] * board.square, board.squares[1] * board.square
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    views = []
    for _ in range(n):
        axis = rng.normal(size=2)
        axis = np.r_[axis / np.linalg.norm(axis), 0.0]
        R_tilt, _ = cv2.Rodrigues((axis * rng.uniform(0.2, max_tilt)).reshape(3, 1))
        R_spin, _ = cv2.Rodrigues(np.array([[0.0], [0.0], [rng.uniform(-math.pi, math.pi)]]))
        R = R_tilt @ R_spin
        depth = rng.uniform(0.5, 1.1)
        x = rng.uniform(-0.4, 0.4) * camera.width / fx
        y = rng.uniform(-0.4, 0.4) * camera.height / fy
        centre = depth * np.array([x, y, 1.0])
        t = centre - R @ np.array([bw / 2, bh / 2, 0.0])
        views.append(render_board_view(camera, board, dictionary, cv2.Rodrigues(R)[0], t))
    return views
