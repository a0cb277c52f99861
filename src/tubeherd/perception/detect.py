"""Detection: one frame in, what it shows out, mapped to the floor in metres.

* Robots from their ArUco tags (:class:`cv2.aruco.ArucoDetector`), each corner then
  refined as the intersection of two edges fitted to sub-pixel edge points
  (:func:`refine_corners`: robust to blur, noise and compression, where OpenCV's corner
  refinement drifts by a pixel); the corners are mapped to the plane of the tags'
  height, the position is their mean and the heading the direction of the tag's
  columns (:mod:`.rig`).
* Beads by colour: a hue/saturation/value threshold, connected components, a blob is a
  bead when its area is at least ``bead_min_fill`` of a whole bead's; its centroid is
  mapped to the plane of the beads' centres. :func:`order_beads` then gives them their
  places q_1..q_m along the tube (a bead not seen is a NaN row, never a wrong order).
* Objects by colour and contour: each contour point is mapped to the plane of the
  objects' top where its outward normal points away from the camera's nadir (there the
  silhouette is the top face's edge) and to the floor where it points towards it (the
  bottom edge of a side face the camera sees), so the outline is the footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tubeherd.perception.camera import CameraModel
from tubeherd.perception.opencv import require_cv2
from tubeherd.perception.rig import aruco_dictionary

__all__ = ["Detection", "Detector", "order_beads", "refine_corners"]


@dataclass(frozen=True)
class Detection:
    """What one frame shows, in the arena frame (m, rad).

    Attributes:
        t: the frame's capture time, s.
        robots: (2, 3) ``[x, y, theta]`` of robot 1 and 2; a NaN row where its tag is not seen.
        beads: (n, 2) every bead found, in no order.
        markers: (m, 2) the beads in their places q_1..q_m (:func:`order_beads` with the
            robots of this frame); NaN rows for places with no bead.
        objects: one (K, 2) outline per object blob found.
        tags: the ids of every tag found, with its (4, 2) image corners.
        bead_pixels: (n, 2) image positions of ``beads``, px.
        contours: the objects' image contours, px.
        status: ``"ok"``, or what is missing (``"no frame"``, ``"robot 2 not found"``).
    """

    t: float
    robots: np.ndarray
    beads: np.ndarray
    markers: np.ndarray
    objects: tuple[np.ndarray, ...]
    tags: dict[int, np.ndarray] = field(default_factory=dict)
    bead_pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    contours: tuple[np.ndarray, ...] = ()
    status: str = "ok"


def order_beads(
    beads: np.ndarray,
    chi: np.ndarray,
    m: int,
    length: float,
    predicted: np.ndarray | None = None,
    gate: float = math.inf,
    slack: float = 0.01,
) -> np.ndarray:
    """The beads in their places q_1..q_m along the tube from robot 1 to robot 2.

    Bead j sits at arc length s_j = L j / (m + 1) from robot 1, so any two points of the
    chain chi_1, q_1, ..., q_m, chi_2 are no farther apart than the arc between them
    (plus ``slack`` for the detection error). Every assignment of beads to places that
    keeps this (and, where a place has a prediction, lies within ``gate`` of it) is a
    candidate; those that place the most beads win, the prediction's squared distance
    breaks ties. A place on which the winners disagree (within a margin of the cost)
    stays NaN: an unseen or ambiguous bead is never put in a wrong place.

    Parameters
    ----------
    beads : (n, 2)
        Detected bead positions, any order.
    chi : (2, 2)
        Robot positions (a NaN row drops that robot's constraints).
    m : int
        Number of places.
    length : float
        Tube length L, m.
    predicted : (m, 2), optional
        The tracker's prediction of each place (NaN rows: none).
    gate : float
        Largest distance of a bead from its place's prediction, m.
    slack : float
        Tolerance of the chain constraints, m.

    Returns
    -------
    (m, 2) array, NaN rows for places without a bead.
    """
    beads = np.asarray(beads, dtype=float).reshape(-1, 2)
    out = np.full((m, 2), np.nan)
    n = len(beads)
    if n == 0:
        return out
    s = length * np.arange(m + 2) / (m + 1)  # arc positions of chi_1, q_1..q_m, chi_2
    pts = np.vstack([chi[0], beads, chi[1]])  # index 0: chi_1, 1..n: beads, n + 1: chi_2
    D = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    pred = None if predicted is None else np.asarray(predicted, dtype=float)
    cost = np.zeros((m, n))
    allowed = np.ones((m, n), dtype=bool)
    if pred is not None:
        for j in range(m):
            if np.all(np.isfinite(pred[j])):
                d = np.linalg.norm(beads - pred[j], axis=1)
                cost[j] = d**2
                allowed[j] = d <= gate
    finite = np.isfinite(D)
    best: list[tuple[float, tuple[int, ...]]] = []
    best_count = 0

    def ok(a: int, sa: float, b: int, sb: float) -> bool:
        return not finite[a, b] or D[a, b] <= abs(sb - sa) + slack

    def search(j: int, assign: list[int], used: set[int], c: float) -> None:
        nonlocal best_count
        count = sum(1 for a in assign if a >= 0)
        if count + (m - j) < best_count:
            return  # cannot reach the best count any more
        if j == m:
            if count > best_count:
                best_count = count
                best.clear()
            if count == best_count:
                best.append((c, tuple(assign)))
            return
        # place j (1-based j + 1) gets bead b or none
        last = next((k for k in range(j - 1, -1, -1) if assign[k] >= 0), -1)
        for b in range(n):
            if b in used or not allowed[j, b]:
                continue
            node = b + 1
            prev_node, prev_s = (0, s[0]) if last < 0 else (assign[last] + 1, s[last + 1])
            if not ok(prev_node, prev_s, node, s[j + 1]):
                continue
            if not ok(node, s[j + 1], n + 1, s[m + 1]) or not ok(0, s[0], node, s[j + 1]):
                continue
            assign.append(b)
            used.add(b)
            search(j + 1, assign, used, c + cost[j, b])
            used.discard(b)
            assign.pop()
        assign.append(-1)
        search(j + 1, assign, used, c)
        assign.pop()

    if n > 2 * m + 2:  # keep the beads nearest the robots' midpoint
        mid = np.nanmean(chi, axis=0) if np.any(np.isfinite(chi)) else beads.mean(axis=0)
        keep = np.argsort(np.linalg.norm(beads - mid, axis=1))[: 2 * m + 2]
        sub = order_beads(beads[keep], chi, m, length, predicted, gate, slack)
        return sub
    search(0, [], set(), 0.0)
    if not best or best_count == 0:
        return out
    best.sort(key=lambda x: x[0])
    c0, a0 = best[0]
    margin = (0.25 * min(gate, length / (m + 1))) ** 2
    rivals = [a for c, a in best[1:] if c - c0 <= margin]
    for j in range(m):
        b = a0[j]
        if b >= 0 and all(a[j] == b for a in rivals):
            out[j] = beads[b]
    return out


def refine_corners(
    image: np.ndarray, corners: np.ndarray, cells: int, K: np.ndarray, dist: np.ndarray
) -> np.ndarray:
    """A square tag's (4, 2) image corners refined: along each of its four edges, the edge
    is located to sub-pixel at every pixel of its middle 70 % as the centroid of the
    intensity gradient across it (above a quarter of its peak), the points are
    undistorted, a line is fitted to each edge (total least squares), and the corners are
    the intersections of adjacent lines, distorted back. The search across an edge
    reaches 0.7 of a cell, so the tag's inner pattern stays out of it. ``image``: grey or
    BGR."""
    cv2 = require_cv2()
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    d = np.roll(c, -1, axis=0) - c  # edge j from corner j to corner j + 1
    length = np.linalg.norm(d, axis=1)
    half = max(1.5, 0.7 * float(length.mean()) / cells)
    ks = np.arange(-half, half + 1e-9, 0.5)
    pad = int(math.ceil(half)) + 2
    H, W = image.shape[:2]
    x0, y0 = np.maximum(np.floor(c.min(axis=0)).astype(int) - pad, 0)
    x1, y1 = np.minimum(np.ceil(c.max(axis=0)).astype(int) + pad + 1, [W, H])
    patch = image[y0:y1, x0:x1]
    if patch.ndim == 3:
        patch = cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY)
    n_s = max(4, int(0.7 * length.min()))
    t = np.linspace(0.15, 0.85, n_s)
    nrm = np.c_[-d[:, 1], d[:, 0]] / length[:, None]  # (4, 2)
    base = c[:, None, :] + t[None, :, None] * d[:, None, :]  # (4, n_s, 2)
    pts = base[:, :, None, :] + ks[None, None, :, None] * nrm[:, None, None, :]
    pts = pts.reshape(4 * n_s, len(ks), 2) - [x0, y0]
    prof = cv2.remap(
        patch.astype(np.float32),
        pts[..., 0].astype(np.float32),
        pts[..., 1].astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    g = np.abs(np.diff(prof, axis=1))
    g = np.clip(g - 0.25 * g.max(axis=1, keepdims=True), 0, None)
    mid = 0.5 * (ks[1:] + ks[:-1])
    k = ((g * mid).sum(axis=1) / np.maximum(g.sum(axis=1), 1e-9)).reshape(4, n_s)
    edge = base + k[:, :, None] * nrm[:, None, :]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
    xy = cv2.undistortPoints(edge.reshape(-1, 1, 2), K, dist, None, None, None, crit)
    xy = xy.reshape(4, n_s, 2)
    mu = xy.mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(xy - mu)
    n = vt[:, 1, :]  # each edge's normal
    lines = np.c_[n, -np.einsum("ij,ij->i", n, mu[:, 0])]  # n . x + c = 0
    p = np.cross(np.roll(lines, 1, axis=0), lines)  # corner j: edges j - 1 and j
    xy1 = np.c_[p[:, :2] / p[:, 2:], np.ones(4)]
    uv, _ = cv2.projectPoints(xy1, np.zeros(3), np.zeros(3), K, dist)
    return uv.reshape(4, 2)


class Detector:
    """Finds the robots, beads and objects of one frame.

    Parameters
    ----------
    camera : CameraModel
        The calibrated camera (its image size must be the frames').
    settings : CameraSettings
        The rig's tags and colours and the detector's thresholds.
    m : int
        Number of beads (feature points).
    tube_length : float
        L, m (for ordering the beads).
    object_height : float
        Height of the objects' top face, m.
    arena : Rect, optional
        The walled arena: a whole-frame search looks only at its image (default: the
        whole image).
    """

    def __init__(
        self,
        camera: CameraModel,
        settings: Any,
        m: int = 3,
        tube_length: float = 0.30,
        object_height: float = 0.03,
        arena: Any = None,
    ) -> None:
        cv2 = self.cv2 = require_cv2()
        self.camera, self.settings = camera, settings
        self.m, self.tube_length, self.object_height = m, tube_length, object_height
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 3
        params.cornerRefinementMinAccuracy = 0.01
        params.cornerRefinementMaxIterations = 50
        dictionary = aruco_dictionary(settings.dictionary)
        self.aruco = cv2.aruco.ArucoDetector(dictionary, params)
        self._cells = dictionary.markerSize + 2
        mpp = camera.metres_per_pixel(settings.bead_height)
        self.bead_area = math.pi * (settings.bead_diameter / 2 / mpp) ** 2  # px
        self.object_area = settings.object_min_area / camera.metres_per_pixel(object_height) ** 2
        C = camera.center
        self.nadir = camera.project(np.array([[C[0], C[1], 0.0]]))[0]
        W, H = camera.size
        self.search_box = (0, 0, W, H)
        if arena is not None:  # everything sought lies inside the walls
            pts = [
                [x, y, z]
                for x in (arena.xmin, arena.xmax)
                for y in (arena.ymin, arena.ymax)
                for z in (0.0, settings.robot_tag_height)
            ]
            uv = camera.project(np.array(pts))
            x0, y0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 8, 0, [W, H])
            x1, y1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 8, 0, [W, H])
            self.search_box = (int(x0), int(y0), int(x1), int(y1))
        lo, hi = settings.bead_hue
        v = settings.min_value
        sat = settings.min_saturation
        if lo <= hi:
            self._bead_ranges = [((lo, sat, v), (hi, 255, 255))]
        else:
            self._bead_ranges = [((lo, sat, v), (180, 255, 255)), ((0, sat, v), (hi, 255, 255))]
        olo, ohi = settings.object_hue
        self._object_range = ((olo, sat, v), (ohi, 255, 255))

    # ------------------------------------------------------------------- parts

    def tags(
        self,
        image: np.ndarray,
        rois: list[tuple[int, int, int, int]] | None = None,
        box: tuple[int, int, int, int] | None = None,
    ):
        """Tag id -> (4, 2) image corners, found in ``rois`` (``(x0, y0, x1, y1)`` boxes)
        or in the ``box`` (default the whole image; grey or BGR): a box wider than
        1000 px is searched at half size and each tag found is then located again at
        full size."""
        cv2 = self.cv2
        found: dict[int, np.ndarray] = {}
        H, W = image.shape[:2]
        if rois is None:
            bx0, by0, bx1, by1 = box or (0, 0, W, H)
            if bx1 - bx0 <= 1000:
                rois = [(bx0, by0, bx1, by1)]
            else:
                bx0, by0 = 2 * (bx0 // 2), 2 * (by0 // 2)
                half = cv2.pyrDown(image[by0:by1, bx0:bx1])
                if half.ndim == 3:
                    half = cv2.cvtColor(half, cv2.COLOR_BGR2GRAY)
                corners, ids, _ = self.aruco.detectMarkers(half)
                rois = []
                for c in corners if ids is not None else ():
                    uv = c.reshape(4, 2) * 2 + 0.5 + [bx0, by0]
                    pad = 0.5 * float(np.ptp(uv, axis=0).max())
                    x0, y0 = np.maximum(np.floor(uv.min(axis=0) - pad), 0).astype(int)
                    x1, y1 = np.minimum(np.ceil(uv.max(axis=0) + pad), [W, H]).astype(int)
                    rois.append((int(x0), int(y0), int(x1), int(y1)))
        for x0, y0, x1, y1 in rois:
            crop = image[y0:y1, x0:x1]
            if crop.ndim == 3:
                crop = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)
            corners, ids, _ = self.aruco.detectMarkers(crop)
            if ids is None:
                continue
            for c, i in zip(corners, ids.ravel(), strict=True):
                found[int(i)] = c.reshape(4, 2) + np.array([x0, y0], dtype=np.float32)
        return found

    def robot_pose(self, corners: np.ndarray) -> np.ndarray:
        """``[x, y, theta]`` of the robot whose tag has these (refined) image corners: the
        corners' mean on the tags' plane, and the mean direction of the tag's columns
        (its two edges along them, and its two across them turned by 90 degrees)."""
        P = self.camera.to_plane(corners, self.settings.robot_tag_height)
        f = (P[1] - P[0]) + (P[2] - P[3])
        r = (P[3] - P[0]) + (P[2] - P[1])  # along the rows: the robot's right
        f = f + np.array([-r[1], r[0]])
        c = P.mean(axis=0)
        return np.array([c[0], c[1], math.atan2(f[1], f[0])])

    def robot_roi(self, xy: np.ndarray) -> tuple[int, int, int, int]:
        """The image box around the robot at ``xy`` searched by the tracker."""
        h = self.settings.tracking.search_window / 2
        z = self.settings.robot_tag_height
        pts = np.array([[xy[0] + a, xy[1] + b, z] for a in (-h, h) for b in (-h, h)])
        uv = self.camera.project(pts)
        W, H = self.camera.size
        x0, y0 = np.clip(np.floor(uv.min(axis=0)).astype(int), 0, [W, H])
        x1, y1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 1, 0, [W, H])
        return int(x0), int(y0), int(x1), int(y1)

    def _mask(self, bgr: np.ndarray, ranges: list[tuple[Any, Any]]) -> np.ndarray:
        cv2 = self.cv2
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = None
        for lo, hi in ranges:
            part = cv2.inRange(hsv, lo, hi)
            mask = part if mask is None else cv2.bitwise_or(mask, part)
        return mask

    def colour_masks(self, bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The beads' and the objects' binary masks of an image."""
        cv2 = self.cv2
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        bead = None
        for lo, hi in self._bead_ranges:
            part = cv2.inRange(hsv, lo, hi)
            bead = part if bead is None else cv2.bitwise_or(bead, part)
        return bead, cv2.inRange(hsv, *self._object_range)

    def _blobs(
        self, mask: np.ndarray, scale: int, shape: tuple[int, ...], offset: tuple[int, int] = (0, 0)
    ):
        """Full-size boxes ``(x0, y0, x1, y1)`` around the blobs of a mask of 1/scale size
        whose corner is at ``offset`` in the full image; specks of a pixel or two (sensor
        noise) are skipped."""
        cv2 = self.cv2
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        H, W = shape[:2]
        ox, oy = offset
        out = []
        for c in contours:
            x, y, w, h = cv2.boundingRect(c)
            if w * h < 3:
                continue
            pad = 2
            out.append(
                (
                    max(ox + x * scale - pad, 0),
                    max(oy + y * scale - pad, 0),
                    min(ox + (x + w) * scale + pad, W),
                    min(oy + (y + h) * scale + pad, H),
                )
            )
        return out

    def beads(self, bgr: np.ndarray, boxes: list[tuple[int, int, int, int]]):
        """Bead centres on the floor (n, 2) and in the image (n, 2), from the full-size
        pixels of each candidate box."""
        cv2 = self.cv2
        px = []
        lo_area, hi_area = self.settings.bead_min_fill * self.bead_area, 2.0 * self.bead_area
        for x0, y0, x1, y1 in boxes:
            if (x1 - x0) * (y1 - y0) > 16 * self.bead_area:
                continue  # far too big for one bead
            mk = self._mask(bgr[y0:y1, x0:x1], self._bead_ranges)
            mo = cv2.moments(mk, binaryImage=True)
            if lo_area <= mo["m00"] <= hi_area:
                px.append((x0 + mo["m10"] / mo["m00"], y0 + mo["m01"] / mo["m00"]))
        if not px:
            return np.zeros((0, 2)), np.zeros((0, 2))
        px_a = np.array(px)
        return self.camera.to_plane(px_a, self.settings.bead_height), px_a

    def objects(self, bgr: np.ndarray, boxes: list[tuple[int, int, int, int]]):
        """Each object's footprint outline on the floor and its image contour, from the
        full-size pixels of each candidate box."""
        cv2 = self.cv2
        outlines, kept = [], []
        for x0, y0, x1, y1 in boxes:
            if (x1 - x0) * (y1 - y0) < self.object_area:
                continue
            mk = self._mask(bgr[y0:y1, x0:x1], [self._object_range])
            contours, _ = cv2.findContours(mk, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            for c in contours:
                if cv2.contourArea(c) < self.object_area:
                    continue
                p = c.reshape(-1, 2).astype(float) + [x0, y0]
                outlines.append(self._footprint(p))
                kept.append(p)
        return outlines, kept

    def _footprint(self, p: np.ndarray) -> np.ndarray:
        """The floor outline of an image contour: top plane where the silhouette's outward
        normal points away from the nadir, the floor where it points towards it."""
        k = 3
        tangent = np.roll(p, -k, axis=0) - np.roll(p, k, axis=0)
        x, y = p[:, 0], p[:, 1]
        area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
        normal = np.c_[tangent[:, 1], -tangent[:, 0]] * (1.0 if area2 > 0 else -1.0)
        away = np.einsum("ij,ij->i", normal, p - self.nadir) > 0
        z = np.where(away, self.object_height, 0.0)
        world = self.camera.to_plane(p, z)
        step = max(1, len(world) // 200)
        return world[::step]

    # ------------------------------------------------------------------ a frame

    def detect(
        self,
        bgr: np.ndarray | None,
        t: float = 0.0,
        rois: list[tuple[int, int, int, int]] | None = None,
        region: tuple[int, int, int, int] | None = None,
    ) -> Detection:
        """Everything one frame shows. ``rois``: look for the robots' tags only there;
        ``region``: look for beads and objects only in this box ``(x0, y0, x1, y1)``."""
        m = self.m
        nan_robots = np.full((2, 3), np.nan)
        none = np.zeros((0, 2))
        if bgr is None:
            return Detection(t, nan_robots, none, np.full((m, 2), np.nan), (), status="no frame")
        H, W = bgr.shape[:2]
        if (W, H) != self.camera.size:
            status = f"frame is {W}x{H}, the calibration {self.camera.width}x{self.camera.height}"
            return Detection(t, nan_robots, none, np.full((m, 2), np.nan), (), status=status)
        cv2 = self.cv2
        tags = self.tags(bgr, rois, self.search_box)
        robots = nan_robots.copy()
        for i, tag_id in enumerate(self.settings.robot_tags):
            if tag_id in tags:
                tags[tag_id] = refine_corners(
                    bgr, tags[tag_id], self._cells, self.camera.K, self.camera.dist
                )
                robots[i] = self.robot_pose(tags[tag_id])
        # colour blobs found at half size (in the region), then measured at full size
        x0, y0, x1, y1 = region or self.search_box
        x0, y0 = 2 * (x0 // 2), 2 * (y0 // 2)
        x1, y1 = min(W, x1), min(H, y1)
        w2, h2 = (x1 - x0) // 2, (y1 - y0) // 2
        beads, bead_px, outlines, contours = none, none, [], []
        if w2 > 0 and h2 > 0:
            small = cv2.resize(
                bgr[y0 : y0 + 2 * h2, x0 : x0 + 2 * w2], (w2, h2), interpolation=cv2.INTER_AREA
            )
            bead_mask, obj_mask = self.colour_masks(small)
            offset = (x0, y0)
            beads, bead_px = self.beads(bgr, self._blobs(bead_mask, 2, bgr.shape, offset))
            outlines, contours = self.objects(bgr, self._blobs(obj_mask, 2, bgr.shape, offset))
        markers = order_beads(beads, robots[:, :2], m, self.tube_length)
        missing = [f"robot {i + 1}" for i in range(2) if not np.isfinite(robots[i, 0])]
        if not outlines:
            missing.append("the object")
        status = "ok" if not missing else f"{' and '.join(missing)} not found"
        return Detection(
            t, robots, beads, markers, tuple(outlines), tags, bead_px, tuple(contours), status
        )
