"""A run in Foxglove's schemas: the records of a run log as messages on channels, the
same for an MCAP file (:mod:`tubeherd.viz.mcap_export`) and the live view
(:mod:`tubeherd.viz.live`).

Every scene entity is in the ``arena`` frame (metres, z up, REP-103); message times are
the run's simulated time from 0. The channels (:data:`TOPICS`):

==================  =========================  ==========================================
topic               schema                     what
==================  =========================  ==========================================
``/scene``          foxglove.SceneUpdate       floor, walls, receptacle, obstacles (once)
``/robots``         foxglove.SceneUpdate       the robots, heading arrows (every step)
``/tube``           foxglove.SceneUpdate       the tube (the simulator's shape when the
                                               log has it, else through the markers) and
                                               the markers q_j (every step)
``/object``         foxglove.SceneUpdate       the objects (the simulator's pose when
                                               logged), the observed outline and the
                                               enclosing circle p_t, r_t (every step)
``/plan``           foxglove.SceneUpdate       the MPC's predicted robot paths (each solve)
``/tf``             foxglove.FrameTransforms   arena -> robot1, robot2 (every step)
``/metrics``        JSON (with a JSON Schema)  the summary's figures as time series
``/events``         foxglove.Log               the start, each stage change, the outcome
``/camera/image``   foxglove.CompressedImage   camera frames, where the log names them
==================  =========================  ==========================================

A step record names a camera frame by a ``frame`` key: the path of a JPEG or PNG file,
relative to the log's folder (the camera's perception writes them).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformsChannel,
    LogChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CompressedImage,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from matplotlib.colors import to_rgba

from tubeherd.model.geometry import triangulate
from tubeherd.scenario.checks import object_polygon
from tubeherd.viz.plots import Palette

__all__ = ["FRAME", "TOPICS", "RunPublisher"]

#: The frame every entity is in.
FRAME = "arena"

#: Topic -> schema name.
TOPICS = {
    "/scene": "foxglove.SceneUpdate",
    "/robots": "foxglove.SceneUpdate",
    "/tube": "foxglove.SceneUpdate",
    "/object": "foxglove.SceneUpdate",
    "/plan": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/metrics": "tubeherd.Metrics",
    "/events": "foxglove.Log",
    "/camera/image": "foxglove.CompressedImage",
}

_NUM = {"type": ["number", "null"]}
#: The JSON Schema of ``/metrics`` (what Foxglove's Plot panel offers).
METRICS_SCHEMA = {
    "title": "tubeherd.Metrics",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulated time, s"},
        "stage": {"type": "string"},
        "distance_m": {**_NUM, "description": "||p_v - p_t|| (enveloping), ||p_t - T_z||"},
        "theta_rad": {**_NUM, "description": "relative orientation (5)"},
        "p_t": {"type": "object", "properties": {"x": _NUM, "y": _NUM}},
        "r_t": _NUM,
        "robot_distance_m": _NUM,
        "command": {
            "type": "object",
            "properties": {k: _NUM for k in ("v1", "w1", "v2", "w2")},
        },
        "clearance_m": {"type": "object", "additionalProperties": _NUM},
        "contacts": {"type": "object", "additionalProperties": {"type": "boolean"}},
        "tube_length_m": _NUM,
        "prediction_error": {
            "type": "object",
            "properties": {"tube_sum_m": _NUM, "object_x_m": _NUM, "object_y_m": _NUM},
        },
        "solver": {
            "type": "object",
            "properties": {
                "solved": {"type": "boolean"},
                "success": {"type": ["boolean", "null"]},
                "iterations": _NUM,
                "solve_ms": _NUM,
                "objective": _NUM,
                "fallback": {"type": "string"},
            },
        },
    },
}

_PAL = Palette()
_ROBOT_H, _WALL_H, _OBSTACLE_H = 0.05, 0.05, 0.05


def _color(spec: str, alpha: float | None = None) -> Color:
    r, g, b, a = to_rgba(spec)
    return Color(r=r, g=g, b=b, a=a if alpha is None else alpha)


def _yaw(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_yaw(yaw))


def _time(t: float) -> Timestamp:
    sec = math.floor(t)
    return Timestamp(sec=int(sec), nsec=min(int(round((t - sec) * 1e9)), 999_999_999))


def _points(xy: Any, z: float) -> list[Point3]:
    rows = xy.tolist() if isinstance(xy, np.ndarray) else xy
    return [Point3(x=x, y=y, z=z) for x, y in rows if x is not None]


def _line(xy: Any, z: float, color: Color, width: float, loop: bool = False) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop if loop else LinePrimitiveLineType.LineStrip,
        pose=_pose(0.0, 0.0),
        thickness=width,
        points=_points(xy, z),
        color=color,
    )


def _prism(poly: np.ndarray, height: float) -> list[Point3]:
    """The triangles of a polygon (any simple one) extruded from z = 0 to ``height``."""
    poly = np.asarray(poly, dtype=float)
    rows = poly.tolist()
    top = [Point3(x=rows[i][0], y=rows[i][1], z=height) for tri in triangulate(poly) for i in tri]
    sides = []
    for a, b in zip(rows, rows[1:] + rows[:1], strict=True):
        lo_a, lo_b, hi_a, hi_b = (*a, 0.0), (*b, 0.0), (*a, height), (*b, height)
        for x, y, z in (lo_a, lo_b, hi_b, lo_a, hi_b, hi_a):
            sides.append(Point3(x=x, y=y, z=z))
    return top + sides


#: 32 points on the unit circle, for the enclosing circle.
_RING = np.exp(2j * np.pi * np.arange(32) / 32).view(float).reshape(32, 2)


def _entity(t: float, id: str, **primitives: Any) -> SceneEntity:
    return SceneEntity(timestamp=_time(t), frame_id=FRAME, id=id, **primitives)


class RunPublisher:
    """Publishes a run's records (header, steps, end) on the channels of ``context``.

    Call it with each record in order (it is an observer of
    :func:`tubeherd.run_mission`). ``counts`` tallies the messages per topic.

    Parameters
    ----------
    context : foxglove.Context
        Where the channels are made (an MCAP writer's or a server's).
    base_dir : Path, optional
        The log's folder, against which a step's ``frame`` path is read.
    """

    def __init__(self, context: foxglove.Context, base_dir: Path | None = None) -> None:
        self.base_dir = base_dir
        self.counts = dict.fromkeys(TOPICS, 0)
        self.missing_frames = 0
        self._scene = {
            t: SceneUpdateChannel(t, context=context)
            for t in ("/scene", "/robots", "/tube", "/object", "/plan")
        }
        self._tf = FrameTransformsChannel("/tf", context=context)
        self._metrics = foxglove.Channel("/metrics", schema=METRICS_SCHEMA, context=context)
        self._events = LogChannel("/events", context=context)
        self._camera = CompressedImageChannel("/camera/image", context=context)
        self._static: SceneUpdate | None = None
        self._resend = False
        self._stage: str | None = None
        self._t = 0.0

    # -------------------------------------------------------------- records

    def __call__(self, record: dict[str, Any]) -> None:
        kind = record.get("type")
        if kind == "header":
            self.header(record)
        elif kind == "step":
            self.step(record)
        elif kind == "end":
            self.end(record)

    def resend_static(self) -> None:
        """Publish the static scene again with the next step (a viewer just subscribed)."""
        self._resend = True

    def _log(self, topic: str, channel: Any, msg: Any, t: float) -> None:
        channel.log(msg, log_time=int(round(t * 1e9)))
        self.counts[topic] += 1

    def header(self, h: dict[str, Any]) -> None:
        """The static scene, and what the steps need of the scenario."""
        sc = h["scenario"]
        self._robot_r = float(h["robot_radius"])
        self._tube_w = float(sc.get("tube", {}).get("outer_diameter", 0.006))
        self._objects = [  # each object's prism in its own frame, placed by its pose
            _prism(object_polygon_local(o), float(o.get("height", 0.03))) for o in sc["objects"]
        ]
        self._static = self._static_scene(h)
        self._resend = False
        self._log("/scene", self._scene["/scene"], self._static, 0.0)
        self._event(
            0.0,
            LogLevel.Info,
            f"{sc['name']}: seed {h.get('seed')}, stages {' -> '.join(h.get('stages', []))}",
        )

    def _static_scene(self, h: dict[str, Any]) -> SceneUpdate:
        a, rz = h["arena"], h["receptacle"]
        w, hgt = a["xmax"] - a["xmin"], a["ymax"] - a["ymin"]
        th = float(h["scenario"].get("arena", {}).get("wall_thickness", 0.02))
        walls = [
            (a["xmin"] + w / 2, a["ymin"] - th / 2, w + 2 * th, th),
            (a["xmin"] + w / 2, a["ymax"] + th / 2, w + 2 * th, th),
            (a["xmin"] - th / 2, a["ymin"] + hgt / 2, th, hgt),
            (a["xmax"] + th / 2, a["ymin"] + hgt / 2, th, hgt),
        ]
        wall_c = _color(_PAL.walls)
        entities = [
            _entity(
                0.0,
                "floor",
                cubes=[
                    CubePrimitive(
                        pose=_pose(a["xmin"] + w / 2, a["ymin"] + hgt / 2, -0.001),
                        size=Vector3(x=w, y=hgt, z=0.002),
                        color=_color("#dcdcdc"),
                    )
                ],
            ),
            _entity(
                0.0,
                "walls",
                cubes=[
                    CubePrimitive(
                        pose=_pose(x, y, _WALL_H / 2),
                        size=Vector3(x=sx, y=sy, z=_WALL_H),
                        color=wall_c,
                    )
                    for x, y, sx, sy in walls
                ],
            ),
            _entity(
                0.0,
                "receptacle",
                cubes=[
                    CubePrimitive(
                        pose=_pose(
                            (rz["xmin"] + rz["xmax"]) / 2, (rz["ymin"] + rz["ymax"]) / 2, 0.0005
                        ),
                        size=Vector3(x=rz["xmax"] - rz["xmin"], y=rz["ymax"] - rz["ymin"], z=0.001),
                        color=_color(_PAL.receptacle, 0.35),
                    )
                ],
                lines=[
                    _line(
                        [
                            (rz["xmin"], rz["ymin"]),
                            (rz["xmax"], rz["ymin"]),
                            (rz["xmax"], rz["ymax"]),
                            (rz["xmin"], rz["ymax"]),
                        ],
                        0.002,
                        _color(_PAL.receptacle),
                        0.004,
                        loop=True,
                    )
                ],
            ),
        ]
        obstacle_c = _color(_PAL.obstacle)
        for i, piece in enumerate(h["obstacles"]):
            prism = TriangleListPrimitive(
                pose=_pose(0.0, 0.0),
                points=_prism(np.asarray(piece), _OBSTACLE_H),
                color=obstacle_c,
            )
            entities.append(_entity(0.0, f"obstacle_{i}", triangles=[prism]))
        return SceneUpdate(entities=entities)

    def step(self, s: dict[str, Any]) -> None:
        """One control period: the moving scene, the frames, the figures."""
        t = float(s["t"])
        self._t = t
        if self._resend and self._static is not None:
            self._resend = False
            self._log("/scene", self._scene["/scene"], self._static, t)
        robots = s["robots"]
        truth = s.get("truth") or {}
        r = self._robot_r
        robot_entities = []
        transforms = []
        for i, (x, y, yaw) in enumerate(robots, start=1):
            color = _color(_PAL.robot1 if i == 1 else _PAL.robot2)
            robot_entities.append(
                _entity(
                    t,
                    f"robot{i}",
                    cylinders=[
                        CylinderPrimitive(
                            pose=_pose(x, y, _ROBOT_H / 2, yaw),
                            size=Vector3(x=2 * r, y=2 * r, z=_ROBOT_H),
                            bottom_scale=1.0,
                            top_scale=1.0,
                            color=color,
                        )
                    ],
                    arrows=[
                        ArrowPrimitive(
                            pose=_pose(x, y, _ROBOT_H + 0.005, yaw),
                            shaft_length=0.9 * r,
                            shaft_diameter=0.2 * r,
                            head_length=0.5 * r,
                            head_diameter=0.45 * r,
                            color=_color("#ffffff"),
                        )
                    ],
                )
            )
            transforms.append(
                FrameTransform(
                    timestamp=_time(t),
                    parent_frame_id=FRAME,
                    child_frame_id=f"robot{i}",
                    translation=Vector3(x=x, y=y, z=0.0),
                    rotation=_yaw(yaw),
                )
            )
        self._log("/robots", self._scene["/robots"], SceneUpdate(entities=robot_entities), t)
        self._log("/tf", self._tf, FrameTransforms(transforms=transforms), t)

        markers = [m for m in s["markers"] if m[0] is not None]
        tube = truth.get("tube_nodes") or [robots[0][:2], *markers, robots[1][:2]]
        marker_c = _color(_PAL.marker)
        tube_entity = _entity(
            t,
            "tube",
            lines=[_line(tube, 0.003, _color(_PAL.tube), self._tube_w)],
            spheres=[
                SpherePrimitive(
                    pose=_pose(m[0], m[1], 0.006),
                    size=Vector3(x=0.012, y=0.012, z=0.012),
                    color=marker_c,
                )
                for m in markers
            ],
        )
        self._log("/tube", self._scene["/tube"], SceneUpdate(entities=[tube_entity]), t)

        obj_entities = []
        poses = truth.get("object_poses")
        obj_c, edge_c = _color(_PAL.obj), _color(_PAL.mec)
        for k, outline in enumerate(s["objects"]):
            prims: dict[str, Any] = {"lines": [_line(outline, 0.0015, edge_c, 0.003, loop=True)]}
            if poses is not None and k < len(self._objects):
                x, y, yaw = poses[k]
                prism = TriangleListPrimitive(
                    pose=_pose(x, y, 0.0, yaw), points=self._objects[k], color=obj_c
                )
                prims["triangles"] = [prism]
            obj_entities.append(_entity(t, f"object_{k}", **prims))
        if s.get("p_t") is not None and s.get("r_t") is not None:
            ring = np.asarray(s["p_t"], dtype=float) + float(s["r_t"]) * _RING
            obj_entities.append(
                _entity(
                    t,
                    "object_circle",
                    lines=[_line(ring, 0.002, _color(_PAL.mec, 0.8), 0.002, loop=True)],
                )
            )
        self._log("/object", self._scene["/object"], SceneUpdate(entities=obj_entities), t)

        plan = (s.get("solver") or {}).get("plan_robots")
        if plan is not None:
            paths = np.asarray(plan, dtype=float)  # (N + 1, 2, 2)
            lines = [
                _line(
                    paths[:, i], 0.004, _color(_PAL.robot1 if i == 0 else _PAL.robot2, 0.8), 0.004
                )
                for i in range(paths.shape[1])
            ]
            self._log(
                "/plan",
                self._scene["/plan"],
                SceneUpdate(entities=[_entity(t, "plan", lines=lines)]),
                t,
            )

        self._log("/metrics", self._metrics, metrics(s), t)
        frame = s.get("frame")
        if frame:
            self._frame(t, frame)
        if self._stage is not None and s["stage"] != self._stage:
            self._event(t, LogLevel.Info, f"stage {self._stage} -> {s['stage']}")
        self._stage = s["stage"]

    def _frame(self, t: float, frame: str) -> None:
        path = Path(frame)
        if not path.is_absolute() and self.base_dir is not None:
            path = self.base_dir / path
        try:
            data = path.read_bytes()
        except OSError:
            self.missing_frames += 1
            return
        fmt = "png" if path.suffix.lower() == ".png" else "jpeg"
        self._log(
            "/camera/image",
            self._camera,
            CompressedImage(timestamp=_time(t), frame_id="camera", data=data, format=fmt),
            t,
        )

    def _event(self, t: float, level: LogLevel, text: str) -> None:
        self._log(
            "/events",
            self._events,
            Log(timestamp=_time(t), level=level, message=text, name="tubeherd"),
            t,
        )

    def end(self, e: dict[str, Any]) -> None:
        """The outcome, as an event."""
        s = e.get("summary", {})
        ok = s.get("success", False)
        self._event(
            self._t,
            LogLevel.Info if ok else LogLevel.Warning,
            f"{s.get('outcome', '?')}: {s.get('reason', '')}",
        )


def object_polygon_local(obj: dict[str, Any]) -> np.ndarray:
    """An object's outline (a scenario's ``objects`` entry) in its own frame."""
    from tubeherd.scenario.schema import ObjectSpec

    spec = ObjectSpec.model_validate({**obj, "pose": (0.0, 0.0, 0.0)})
    return object_polygon(spec)


def metrics(s: dict[str, Any]) -> dict[str, Any]:
    """The ``/metrics`` message of a step record (:data:`METRICS_SCHEMA`)."""
    solver = s.get("solver") or {}
    u = s.get("command")
    pe = s.get("prediction_error") or {}
    obj = pe.get("object_xy_m") or (None, None)
    truth = s.get("truth") or {}
    robots = s["robots"]
    p_t = s.get("p_t") or (None, None)
    return {
        "t": s["t"],
        "stage": s["stage"],
        "distance_m": s.get("distance"),
        "theta_rad": s.get("theta"),
        "p_t": {"x": p_t[0], "y": p_t[1]},
        "r_t": s.get("r_t"),
        "robot_distance_m": math.dist(robots[0][:2], robots[1][:2]),
        "command": dict(zip(("v1", "w1", "v2", "w2"), u or (None,) * 4, strict=True)),
        "clearance_m": truth.get("clearance", {}),
        "contacts": truth.get("contacts", {}),
        "tube_length_m": truth.get("tube_length"),
        "prediction_error": {
            "tube_sum_m": pe.get("tube_sum_m"),
            "object_x_m": obj[0],
            "object_y_m": obj[1],
        },
        "solver": {
            "solved": bool(solver.get("solved", False)),
            "success": solver.get("success"),
            "iterations": solver.get("iterations"),
            "solve_ms": None
            if solver.get("solve_time_s") is None
            else 1e3 * solver["solve_time_s"],
            "objective": solver.get("objective"),
            "fallback": solver.get("fallback", ""),
        },
    }
