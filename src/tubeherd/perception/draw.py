"""Detections drawn on a frame: for ``tubeherd track``'s GIF and the README's picture."""

from __future__ import annotations

import numpy as np

from tubeherd.core import Observation
from tubeherd.perception.camera import CameraModel
from tubeherd.perception.detect import Detection
from tubeherd.perception.opencv import require_cv2

__all__ = ["draw_detection"]

_GREEN, _CYAN, _YELLOW, _MAGENTA = (60, 220, 60), (230, 200, 20), (0, 230, 255), (230, 60, 230)


def draw_detection(
    image: np.ndarray, det: Detection, obs: Observation | None, camera: CameraModel
) -> np.ndarray:
    """A copy of the BGR ``image`` with the tags (outline and id), the robots' poses (an
    arrow along the heading), the beads in their places (numbered 1..m; a hidden place
    that the tracker bridges is a hollow circle), the objects' contours and the status."""
    cv2 = require_cv2()
    out = image.copy()
    scale = max(1, round(out.shape[1] / 1280))
    for tag_id, c in det.tags.items():
        pts = np.round(c).astype(np.int32)
        cv2.polylines(out, [pts], True, _GREEN, scale, cv2.LINE_AA)
        cv2.putText(
            out,
            str(tag_id),
            tuple(int(v) for v in pts[0] - [0, 4]),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4 * scale,
            _GREEN,
            scale,
            cv2.LINE_AA,
        )
    robots = det.robots if obs is None else obs.robots
    for i, (x, y, th) in enumerate(robots):
        if not np.isfinite(x):
            continue
        z = 0.05
        a, b = camera.project(
            np.array([[x, y, z], [x + 0.06 * np.cos(th), y + 0.06 * np.sin(th), z]])
        )
        cv2.arrowedLine(
            out,
            tuple(np.round(a).astype(int)),
            tuple(np.round(b).astype(int)),
            _YELLOW,
            2 * scale,
            cv2.LINE_AA,
            tipLength=0.3,
        )
        cv2.putText(
            out,
            f"R{i + 1}",
            tuple(np.round(a + [8, -8]).astype(int)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5 * scale,
            _YELLOW,
            scale,
            cv2.LINE_AA,
        )
    for c in det.contours:
        cv2.polylines(out, [np.round(c).astype(np.int32)], True, _MAGENTA, scale, cv2.LINE_AA)
    markers = det.markers if obs is None else obs.markers
    seen = np.all(np.isfinite(det.markers), axis=1)
    for j, q in enumerate(markers):
        if not np.all(np.isfinite(q)):
            continue
        ((u, v),) = camera.project(np.array([[q[0], q[1], 0.01]]))
        p = (int(round(u)), int(round(v)))
        cv2.circle(out, p, 9 * scale, _CYAN, scale, cv2.LINE_AA)
        if seen[j]:
            cv2.circle(out, p, 2 * scale, _CYAN, -1, cv2.LINE_AA)
        cv2.putText(
            out,
            str(j + 1),
            (p[0] + 10 * scale, p[1] + 4 * scale),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45 * scale,
            _CYAN,
            scale,
            cv2.LINE_AA,
        )
    _text(out, f"t = {det.t:.2f} s  {det.status}", (10 * scale, 24 * scale), 0.6 * scale, scale)
    return out


def _text(out: np.ndarray, text: str, org: tuple[int, int], size: float, scale: int) -> None:
    """White text with a black halo, readable on any background."""
    cv2 = require_cv2()
    for colour, width in (((0, 0, 0), 3 * scale), ((255, 255, 255), scale)):
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, size, colour, width, cv2.LINE_AA)
