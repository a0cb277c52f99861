"""Tracking over time, and the :class:`~tubeherd.core.Perception` of camera frames.

Each robot and each bead place q_j has a constant-velocity Kalman filter (position and
velocity per axis; the robots' heading too, its innovation wrapped to (-pi, pi]). A
detection is gated: farther than ``tracking.gate`` (or ``heading_gate``) from its
track's prediction it is rejected, unless the track is lost. A track without a
detection is predicted for ``bridge_time`` (robots, and the objects' outlines, moved with
their centre's track) or ``marker_bridge_time`` (beads); after that a robot or object is
held where it was last seen and a bead becomes a NaN row. The
observation says how old each part is (``age``: seconds since its last detection, inf
before the first); the controller stops the robots when theirs passes
``controller.stale_limit``.

:class:`CameraPerception` is detector plus tracker: a :class:`Frame` in, an
:class:`~tubeherd.core.Observation` stamped with the frame's capture time out. A lost
frame (no image) is a prediction whose ages grow, never an error.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tubeherd.core import Observation, Rect
from tubeherd.errors import InputError
from tubeherd.perception.camera import CameraModel, Frame
from tubeherd.perception.detect import Detection, Detector, order_beads

__all__ = ["CameraPerception", "Track", "Tracker", "camera_sensor"]


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Track:
    """A constant-velocity Kalman filter of ``dim`` coordinates (the same 2 x 2 covariance
    of position and velocity for each, as their noises are equal); ``angular`` marks the
    coordinates that are angles.

    Attributes:
        q: standard deviation of the acceleration (process noise), per coordinate.
        r: standard deviation of a measurement, per coordinate.
    """

    q: np.ndarray
    r: np.ndarray
    angular: np.ndarray
    x: np.ndarray | None = None
    v: np.ndarray | None = None
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    t: float = -math.inf
    seen: float = -math.inf

    @property
    def alive(self) -> bool:
        return self.x is not None

    def age(self, t: float) -> float:
        return t - self.seen

    def predict(self, t: float, coast: bool = True) -> np.ndarray | None:
        """Advance to time ``t`` (a held track, ``coast=False``, does not move)."""
        if self.x is None:
            return None
        dt = max(t - self.t, 0.0)
        if dt > 0:
            if coast:
                self.x = self.x + self.v * dt
                self.x[self.angular] = _wrap(self.x[self.angular])
            F = np.array([[1.0, dt], [0.0, 1.0]])
            G = np.array([dt * dt / 2, dt])
            Q = np.outer(G, G)[None] * (self.q**2)[:, None, None]
            self.P = F @ self.P @ F.T + Q
            self.t = t
        return self.x.copy()

    def innovation(self, z: np.ndarray) -> np.ndarray:
        d = np.asarray(z, dtype=float) - self.x
        d[self.angular] = _wrap(d[self.angular])
        return d

    def update(self, z: np.ndarray, t: float) -> None:
        """Correct with the measurement ``z`` at time ``t`` (start the track if new)."""
        z = np.asarray(z, dtype=float)
        if self.x is None:
            self.x, self.v = z.copy(), np.zeros_like(z)
            P0 = np.array([[1.0, 0.0], [0.0, 0.0]])
            self.P = P0[None] * (self.r**2)[:, None, None] + np.array([[0, 0], [0, 1.0]])[None]
            self.t = self.seen = t
            return
        self.predict(t)
        d = self.innovation(z)
        S = self.P[:, 0, 0] + self.r**2
        K = self.P[:, :, 0] / S[:, None]  # (dim, 2)
        self.x = self.x + K[:, 0] * d
        self.x[self.angular] = _wrap(self.x[self.angular])
        self.v = self.v + K[:, 1] * d
        I_KH = np.eye(2)[None] - K[:, :, None] * np.array([1.0, 0.0])[None, None, :]
        self.P = I_KH @ self.P
        self.seen = t

    def stop(self) -> None:
        """Hold the track where it is (no more coasting)."""
        if self.v is not None:
            self.v = np.zeros_like(self.v)


class Tracker:
    """Robots' and beads' tracks over frames (see the module's docstring).

    Parameters
    ----------
    settings : Tracking
        Gates, bridging times and noises.
    m : int
        Number of bead places.
    tube_length : float
        L, m (for ordering the beads).
    """

    def __init__(self, settings: Any, m: int, tube_length: float) -> None:
        self.s, self.m, self.length = settings, m, tube_length
        self.reset()

    def reset(self) -> None:
        s = self.s
        self.robots = [
            Track(
                np.array([s.acceleration, s.acceleration, s.angular_acceleration]),
                np.array([s.position_noise, s.position_noise, s.heading_noise]),
                np.array([False, False, True]),
            )
            for _ in range(2)
        ]
        self.beads = [
            Track(np.full(2, s.acceleration), np.full(2, s.position_noise), np.zeros(2, bool))
            for _ in range(self.m)
        ]

    def predicted_robots(self, t: float) -> np.ndarray:
        """(2, 3) where the robots are expected at ``t`` (NaN rows: never seen)."""
        out = np.full((2, 3), np.nan)
        for i, tr in enumerate(self.robots):
            if tr.alive:
                dt = max(t - tr.t, 0.0)
                coast = tr.age(t) <= self.s.bridge_time
                out[i] = tr.x + (tr.v * dt if coast else 0.0)
        return out

    def update(self, det: Detection) -> tuple[np.ndarray, np.ndarray, dict[str, float], np.ndarray]:
        """Fold one detection in: robots (2, 3), markers (m, 2), ages, and the (m, 2)
        markers of this frame alone (ordered with the tracked robots)."""
        s, t = self.s, det.t
        robots = np.full((2, 3), np.nan)
        age: dict[str, float] = {}
        for i, tr in enumerate(self.robots):
            z = det.robots[i]
            coast = tr.alive and tr.age(t) <= s.bridge_time
            pred = tr.predict(t, coast=coast)
            if not coast:
                tr.stop()
            if np.all(np.isfinite(z)):
                accept = pred is None or not coast
                if not accept:
                    d = tr.innovation(z)
                    accept = math.hypot(d[0], d[1]) <= s.gate and abs(d[2]) <= s.heading_gate
                if accept:
                    tr.update(z, t)
            if tr.alive:
                robots[i] = tr.x
            age[f"robot_{i + 1}"] = tr.age(t)
        chi = robots[:, :2]
        predicted = np.full((self.m, 2), np.nan)
        for j, tr in enumerate(self.beads):
            if tr.alive and tr.age(t) <= s.marker_bridge_time:
                predicted[j] = tr.predict(t)
        frame_markers = order_beads(det.beads, chi, self.m, self.length, predicted, s.gate)
        markers = np.full((self.m, 2), np.nan)
        for j, tr in enumerate(self.beads):
            if np.all(np.isfinite(frame_markers[j])):
                tr.update(frame_markers[j], t)
            if tr.alive and tr.age(t) <= s.marker_bridge_time:
                markers[j] = tr.x
            age[f"marker_{j + 1}"] = tr.age(t)
        age["robots"] = max(age["robot_1"], age["robot_2"])
        age["markers"] = max(age[f"marker_{j + 1}"] for j in range(self.m))
        return robots, markers, age, frame_markers


class CameraPerception:
    """Frames in, observations out: the :class:`Detector` and the :class:`Tracker`.

    Parameters
    ----------
    detector : Detector
        The detector of the calibrated camera.
    tracking : Tracking
        The tracker's settings.
    obstacles : tuple of (K, 2) arrays
        The static obstacles' convex pieces (from the scenario).
    receptacle, arena : Rect
        The target zone and the arena.
    robots_prior : (2, 3), optional
        Where the robots are expected before their tags are first seen (their age is
        inf until then, so the controller keeps them still).
    objects_prior : tuple of (K, 2), optional
        The objects' outlines until they are first seen (age inf).
    """

    name = "camera"

    def __init__(
        self,
        detector: Detector,
        tracking: Any,
        obstacles: tuple[np.ndarray, ...],
        receptacle: Rect,
        arena: Rect,
        robots_prior: np.ndarray | None = None,
        objects_prior: tuple[np.ndarray, ...] = (),
    ) -> None:
        self.detector = detector
        self.tracking = tracking
        self.obstacles, self.receptacle, self.arena = tuple(obstacles), receptacle, arena
        self.robots_prior = None if robots_prior is None else np.asarray(robots_prior, float)
        self.objects_prior = tuple(objects_prior)
        self.tracker = Tracker(tracking, detector.m, detector.tube_length)
        self.reset()

    @classmethod
    def from_scenario(
        cls, scenario: Any, camera: CameraModel | None = None, priors: bool = True
    ) -> CameraPerception:
        """The perception of a scenario's camera (``camera``: its calibration; default the
        camera the scenario describes). ``priors``: the scenario's start poses stand for
        the robots and objects until they are first seen (footage of another scene: no)."""
        from tubeherd.scenario.checks import object_polygon, obstacle_pieces

        cs = scenario.camera
        cam = camera or CameraModel.from_settings(cs)
        det = Detector(
            cam,
            cs,
            scenario.tube.markers,
            scenario.tube.length,
            max(o.height for o in scenario.objects),
            scenario.arena.rect,
        )
        pieces = tuple(
            np.asarray(p, float) for ob in scenario.obstacles for p in obstacle_pieces(ob)
        )
        return cls(
            det,
            cs.tracking,
            pieces,
            scenario.receptacle.rect,
            scenario.arena.rect,
            np.array(scenario.robots.initial, dtype=float) if priors else None,
            tuple(object_polygon(o) for o in scenario.objects) if priors else (),
        )

    def reset(self) -> None:
        self.tracker.reset()
        self._frames = 0
        self._objects: tuple[np.ndarray, ...] = self.objects_prior
        self._objects_seen = -math.inf
        s = self.tracking
        self._object_track = Track(
            np.full(2, s.acceleration), np.full(2, s.position_noise), np.zeros(2, bool)
        )
        self._object_centre: np.ndarray | None = None
        self.last: Detection | None = None
        self.counts = dict.fromkeys(
            ("frames", "lost_frames", "robot_1", "robot_2", "object", "beads_seen", "beads_hidden"),
            0,
        )
        self.times: list[float] = []
        #: per frame with an image: whether the whole frame was searched (else only
        #: near the tracks)
        self.searched: list[bool] = []

    def perceive(self, sensed: Frame) -> Observation:
        """The observation of one frame, stamped with its capture time."""
        if not isinstance(sensed, Frame):
            raise TypeError(f"CameraPerception takes a Frame, got {type(sensed).__name__}")
        t0 = time.perf_counter()
        t = float(sensed.t)
        det = self._detect(sensed)
        robots, markers, age, frame_markers = self.tracker.update(det)
        self._objects = self._track_objects(det, t)
        age["objects"] = t - self._objects_seen
        if self.robots_prior is not None:
            unseen = ~np.isfinite(robots[:, 0])
            robots[unseen] = self.robots_prior[unseen]
        self.last = det
        self._count(det, frame_markers)
        self.times.append(time.perf_counter() - t0)
        return Observation(
            t=t,
            robots=robots,
            markers=markers,
            objects=self._objects,
            obstacles=self.obstacles,
            receptacle=self.receptacle,
            arena=self.arena,
            age=age,
        )

    def _track_objects(self, det: Detection, t: float) -> tuple[np.ndarray, ...]:
        """The objects' outlines: as detected, or the last ones moved with the constant-
        velocity track of their centre for ``bridge_time``, then held."""
        tr = self._object_track
        s = self.tracking
        if det.objects:
            centre = np.vstack(det.objects).mean(axis=0)
            if tr.alive and np.linalg.norm(tr.innovation(centre)) > 2 * s.gate:
                tr.x = None  # a jump (another blob, or the object first seen): start again
            tr.update(centre, t)
            self._objects_seen = t
            self._object_centre = centre
            return det.objects
        if not tr.alive or self._object_centre is None:
            return self._objects
        coast = tr.age(t) <= s.bridge_time
        pred = tr.predict(t, coast=coast)
        if not coast:
            tr.stop()
        shift = pred - self._object_centre
        self._object_centre = pred
        return tuple(o + shift for o in self._objects)

    def _detect(self, frame: Frame) -> Detection:
        s = self.tracking
        det = self.detector
        self._frames += 1
        if frame.image is None:
            return det.detect(None, frame.t)
        pred = self.tracker.predicted_robots(frame.t)
        fresh = all(tr.alive and tr.age(frame.t) <= s.bridge_time for tr in self.tracker.robots)
        search = not fresh or self._frames % s.search_every == 1 or s.search_every == 1
        rois = None if search else [det.robot_roi(p[:2]) for p in pred]
        region = None
        if rois is not None and frame.t - self._objects_seen <= s.bridge_time:
            region = self._region(pred)
        found = det.detect(frame.image, frame.t, rois, region)
        if rois is not None and (not np.all(np.isfinite(found.robots)) or not found.objects):
            found = det.detect(frame.image, frame.t, None)  # lost near the prediction: everywhere
            rois = None
        self.searched.append(rois is None)
        return found

    def _region(self, robots: np.ndarray) -> tuple[int, int, int, int]:
        """The image box that holds the tube (within L/2 of a robot, plus a margin) and the
        objects as last seen (plus a margin): where the tracker looks for colour."""
        det = self.detector
        reach = det.tube_length / 2 + 0.04
        pts = [
            [x + a, y + b, 0.0]
            for x, y in robots[:, :2]
            for a in (-reach, reach)
            for b in (-reach, reach)
        ]
        o = np.vstack(self._objects)
        lo, hi = o.min(axis=0) - 0.05, o.max(axis=0) + 0.05
        pts += [
            [x, y, z]
            for x in (lo[0], hi[0])
            for y in (lo[1], hi[1])
            for z in (0.0, det.object_height)
        ]
        uv = det.camera.project(np.array(pts))
        W, H = det.camera.size
        x0, y0 = np.clip(np.floor(uv.min(axis=0)).astype(int), 0, [W, H])
        x1, y1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 1, 0, [W, H])
        return int(x0), int(y0), int(x1), int(y1)

    def _count(self, det: Detection, frame_markers: np.ndarray) -> None:
        c = self.counts
        c["frames"] += 1
        if det.status == "no frame":
            c["lost_frames"] += 1
            return
        for i in range(2):
            c[f"robot_{i + 1}"] += int(np.isfinite(det.robots[i, 0]))
        c["object"] += int(bool(det.objects))
        seen = int(np.all(np.isfinite(frame_markers), axis=1).sum())
        c["beads_seen"] += seen
        c["beads_hidden"] += len(frame_markers) - seen

    def summary(self) -> dict[str, Any]:
        """Detection rates and times over the frames since the reset."""
        c = self.counts
        n = max(c["frames"] - c["lost_frames"], 1)
        beads = max(c["beads_seen"] + c["beads_hidden"], 1)
        ms = 1e3 * np.asarray(self.times) if self.times else np.zeros(1)
        return {
            "frames": c["frames"],
            "lost_frames": c["lost_frames"],
            "robot_detection_rate": [c["robot_1"] / n, c["robot_2"] / n],
            "object_detection_rate": c["object"] / n,
            "bead_detection_rate": c["beads_seen"] / beads,
            "perceive_ms_median": float(np.median(ms)),
            "perceive_ms_p95": float(np.percentile(ms, 95)),
        }


def camera_sensor(scenario: Any, calibration: CameraModel | None = None) -> tuple[Any, Any]:
    """The plant and perception of ``--perception camera``: the scenario's world seen by
    its rendered camera (:class:`~tubeherd.perception.render.CameraPlant`), and the
    detector and tracker of that camera (``calibration``: default the camera's own model,
    which ``tubeherd calibrate`` recovers within the tested error)."""
    from tubeherd.perception.render import CameraPlant
    from tubeherd.plants import ActuationLag
    from tubeherd.plants.sim import World

    sim = scenario.simulation
    faults = [k for k in ("observation_noise", "marker_dropout", "latency") if getattr(sim, k) > 0]
    if faults:
        raise InputError(
            f"simulation.{faults[0]} is a fault of the ideal observation; the camera has its "
            "own (camera.effects: noise, blur, glare, frame_dropout)"
        )
    world: Any = World(scenario)
    try:
        plant: Any = world if sim.actuation_lag <= 0 else ActuationLag(world, sim.actuation_lag)
        plant = CameraPlant(plant, scenario.camera)
        perception = CameraPerception.from_scenario(scenario, calibration or plant.camera)
    except BaseException:
        world.close()
        raise
    return plant, perception
