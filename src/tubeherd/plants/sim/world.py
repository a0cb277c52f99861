"""The MuJoCo world of a scenario, a :class:`~tubeherd.core.Plant`: ``reset(seed)``,
``step(command)``, ``observe()``, ``truth()``, ``close()``.

``step`` and ``observe()`` return exactly what an ideal top-view camera would give (an
:class:`~tubeherd.core.Observation`, exact); ``truth()`` returns what only the
simulator knows, for evaluation (contacts, clearances, penetration, tube length,
object poses). The controller must never read the latter. Camera noise, dropout,
latency and command limits other than the motors' are wrappers
(:mod:`tubeherd.plants.wrappers`), not part of the world.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping

import mujoco
import numpy as np

from tubeherd.core import PAIRS, Command, GroundTruth, Observation, PlantFault
from tubeherd.model.geometry import polyline_polygon_distance
from tubeherd.model.kinematics import arc_tube_markers
from tubeherd.plants.sim.mjcf import build, node_damping
from tubeherd.scenario.checks import object_polygon
from tubeherd.scenario.schema import Scenario

__all__ = ["PAIRS", "GroundTruth", "SimulationDiverged", "World"]


#: MuJoCo warnings that do not end a run while the state stays finite and they do not
#: come in INERTIA_STEPS control steps in a row (see ``World._check_divergence``).
_TOLERATED = frozenset({int(mujoco.mjtWarning.mjWARN_INERTIA)})
INERTIA_STEPS = 3


class SimulationDiverged(PlantFault):
    """MuJoCo reported instability (its warning counters rose or the state is not finite)."""

    outcome = "simulation_diverged"


class World:
    """The simulated arena of a scenario (MuJoCo 4.0).

    The robots' motors saturate at the scenario's v_max and w_max (their actuators'
    control range); a non-finite command is a stop.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.layout = build(scenario)
        self.model = mujoco.MjModel.from_xml_string(self.layout.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        sim = scenario.simulation
        self._substeps = round(sim.control_period / sim.timestep)
        self.control_period = sim.control_period
        self.limits = scenario.robots.limits
        self._robot_radius = scenario.robots.radius
        self._tube_radius = scenario.tube.outer_diameter / 2

        name2id = mujoco.mj_name2id
        self._robot_q = [
            [
                m.jnt_qposadr[name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"robot{i}_{a}")]
                for a in "x y yaw".split()
            ]
            for i in (1, 2)
        ]
        self._robot_v = [
            [
                m.jnt_dofadr[name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"robot{i}_{a}")]
                for a in "x y yaw".split()
            ]
            for i in (1, 2)
        ]
        self._robot_rest = np.array([self.layout.tube_origin, self.layout.robot2_rest])
        self._nodes = np.array(
            [name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"tube_{i}") for i in range(self.layout.n_nodes)]
        )
        self._node_q = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._nodes])
        self._node_v = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self._nodes])
        for dof in self._node_v:
            m.dof_damping[dof : dof + 2] = node_damping(scenario)
        self._node_rest = np.array([m.body_pos[b][:2] for b in self._nodes])
        self._objects = [
            name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"object_{k}")
            for k in range(len(scenario.objects))
        ]
        self._actuators = [
            name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"robot{i}_{a}")
            for i in (1, 2)
            for a in ("v", "w")
        ]

        # Geom categories for contact bookkeeping, from the names mjcf gives them.
        self._geom_code = np.zeros(m.ngeom + 1, dtype=int)  # last entry: no geom (-1)
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            kind = name.split("_")[0].rstrip("12")
            self._geom_code[g] = _CATS.index(kind) if kind in _CATS else 0
        self._robot_lateral_idx = [
            (v[0], v[1], q[2]) for v, q in zip(self._robot_v, self._robot_q, strict=True)
        ]

        # Observed geometry: obstacle corners (static) and object outline samples (local).
        self._obstacles = tuple(np.asarray(p, dtype=float) for p in self.layout.obstacle_pieces)
        self._outline_local = [
            _sample_outline(_object_local(o), sim.outline_spacing) for o in scenario.objects
        ]
        self._pieces_local = self.layout.object_pieces
        self._warnings = np.zeros(len(self.data.warning), dtype=int)
        self._tolerated: tuple[str, ...] = ()
        self._tolerated_run = 0
        self.reset(0)

    # ------------------------------------------------------------------ protocol

    def reset(self, seed: int | None = 0) -> Observation:
        """Put the robots, tube and objects at the scenario's start, perturbed by the
        start jitter drawn from ``seed``; the tube starts as a circular arc bulging to
        the left of robot 1 -> robot 2, then settles for a moment under zero command."""
        sc = self.scenario
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        rng = np.random.default_rng(seed)
        jitter_xy, jitter_th = sc.simulation.start_jitter
        poses = np.array(sc.robots.initial, dtype=float)
        poses[:, :2] += rng.uniform(-jitter_xy, jitter_xy, size=(2, 2))
        poses[:, 2] += rng.uniform(-jitter_th, jitter_th, size=2)
        for i in range(2):
            qx, qy, qyaw = self._robot_q[i]
            d.qpos[qx] = poses[i, 0] - self._robot_rest[i, 0]
            d.qpos[qy] = poses[i, 1] - self._robot_rest[i, 1]
            d.qpos[qyaw] = poses[i, 2]
        n = self.layout.n_nodes
        chi1, chi2 = poses[0, :2], poses[1, :2]
        nodes = np.vstack([chi1, arc_tube_markers(chi1, chi2, sc.tube.length, n - 2), chi2])
        for k, q in enumerate(self._node_q):
            d.qpos[q : q + 2] = nodes[k] - self._node_rest[k]
        mujoco.mj_forward(m, d)
        self._warnings = np.array(d.warning.number)
        self._reset_step_stats()
        for _ in range(round(sc.simulation.settle_time / m.opt.timestep)):
            self._physics_step()
        self._tolerated_run = 0
        self._check_divergence()
        self._tolerated, self._tolerated_run = (), 0  # the settling's are not a step's
        d.time = 0.0
        self._reset_step_stats()
        return self.observe()

    def step(self, command: Command | np.ndarray) -> Observation:
        """Apply ``[v1, w1, v2, w2]`` for one control period (the motors saturate at the
        robots' limits) and return the new observation."""
        u = np.asarray(command, dtype=float).reshape(4)
        if not np.all(np.isfinite(u)):
            u = np.zeros(4)  # a non-finite command is a stop
        self.data.ctrl[:] = 0.0
        self.data.ctrl[self._actuators] = u
        self._reset_step_stats()
        for _ in range(self._substeps):
            self._physics_step()
        self._check_divergence()
        return self.observe()

    def observe(self) -> Observation:
        """What an ideal top-view camera sees now."""
        sc = self.scenario
        robots = self.robot_poses()
        nodes = self.tube_nodes()
        markers = _resample_polyline(nodes, sc.tube.markers)
        objects = []
        for k, body in enumerate(self._objects):
            x, y, th = self._object_pose(body)
            objects.append(_transform(self._outline_local[k], x, y, th))
        return Observation(
            t=float(self.data.time),
            robots=robots,
            markers=markers,
            objects=tuple(objects),
            obstacles=self._obstacles,
            receptacle=sc.receptacle.rect,
            arena=sc.arena.rect,
        )

    def truth(self) -> GroundTruth:
        """Ground truth for evaluation (never for the controller). The clearances are
        computed on their first read, from the state of this call."""
        nodes = self.tube_nodes()
        robots = self.robot_poses()[:, :2]
        objects = [self._object_pieces_world(k) for k in range(len(self._objects))]
        obj_pieces = [p for pieces in objects for p in pieces]
        r_e, r_tube = self._robot_radius, self._tube_radius
        arena, obstacles = self.scenario.arena, self._obstacles

        def clear(
            line: np.ndarray, pieces: list[np.ndarray] | tuple[np.ndarray, ...], r: float
        ) -> float:
            if not len(pieces):
                return math.inf
            return max(min(polyline_polygon_distance(line, p) for p in pieces) - r, 0.0)

        def wall_clear(points: np.ndarray, radius: float) -> float:
            gaps = np.minimum.reduce(
                [
                    points[:, 0],
                    arena.width - points[:, 0],
                    points[:, 1],
                    arena.height - points[:, 1],
                ]
            )
            return max(float(gaps.min()) - radius, 0.0)

        def clearances() -> dict[str, float]:
            return {
                "tube_object": clear(nodes, obj_pieces, r_tube),
                "robot_object": min(clear(r[None], obj_pieces, r_e) for r in robots),
                "tube_obstacle": clear(nodes, obstacles, r_tube),
                "robot_obstacle": min(clear(r[None], obstacles, r_e) for r in robots),
                "tube_wall": wall_clear(nodes, r_tube),
                "robot_wall": wall_clear(robots, r_e),
            }

        clearance = _Clearances(clearances)
        return GroundTruth(
            t=float(self.data.time),
            object_poses=np.array([self._object_pose(b) for b in self._objects]),
            tube_nodes=nodes,
            tube_length=float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()),
            clearance=clearance,
            contacts=dict(self._contacts),
            penetration=self._penetration,
            robot_lateral_speed=self._lateral.copy(),
            warnings=self._tolerated,
        )

    def close(self) -> None:
        """Release the MuJoCo model and data."""
        self.data = None  # type: ignore[assignment]
        self.model = None  # type: ignore[assignment]

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------- state

    def robot_poses(self) -> np.ndarray:
        """(2, 3) ``[x, y, theta]`` of the robots, theta wrapped to (-pi, pi]."""
        q = self.data.qpos
        out = np.empty((2, 3))
        for i in range(2):
            qx, qy, qyaw = self._robot_q[i]
            out[i] = (
                self._robot_rest[i, 0] + q[qx],
                self._robot_rest[i, 1] + q[qy],
                math.atan2(math.sin(q[qyaw]), math.cos(q[qyaw])),
            )
        return out

    def tube_nodes(self) -> np.ndarray:
        """(n, 2) positions of the tube's simulation nodes, robot 1 to robot 2."""
        return self.data.xpos[self._nodes, :2].copy()

    def _object_pose(self, body: int) -> tuple[float, float, float]:
        x, y = self.data.xpos[body, :2]
        w, qx, qy, qz = self.data.xquat[body]
        return float(x), float(y), math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))

    def _object_pieces_world(self, k: int) -> list[np.ndarray]:
        x, y, th = self._object_pose(self._objects[k])
        return [_transform(p, x, y, th) for p in self._pieces_local[k]]

    # ----------------------------------------------------------------- stepping

    def _reset_step_stats(self) -> None:
        self._contacts = dict.fromkeys(PAIRS, False)
        self._penetration = 0.0
        self._lateral = np.zeros(2)

    def _physics_step(self) -> None:
        mujoco.mj_step(self.model, self.data)
        d = self.data
        if d.ncon:
            self._record_contacts()
        q, v, lateral = d.qpos, d.qvel, self._lateral
        for i, (vx, vy, qyaw) in enumerate(self._robot_lateral_idx):
            th = q[qyaw]
            lat = abs(math.cos(th) * v[vy] - math.sin(th) * v[vx])
            if lat > lateral[i]:
                lateral[i] = lat

    def _check_divergence(self) -> None:
        """Raise on a MuJoCo warning or a non-finite state. ``mjWARN_INERTIA`` alone is
        kept in ``_tolerated`` instead, unless it comes in ``INERTIA_STEPS`` control steps
        in a row: MuJoCo 4 also issues it when the flex's M + K solve stops a hair short
        of its tolerance (hard_033 with the bight: a relative residual of 3e-10, once,
        and the run went on to deliver); a truly singular inertia shows as a bad
        acceleration or state, or persists, and raises."""
        d = self.data
        counts = np.array(d.warning.number)
        new = np.flatnonzero(counts > self._warnings)
        self._warnings = counts
        self._tolerated = tuple(mujoco.mjtWarning(i).name for i in new if i in _TOLERATED)
        self._tolerated_run = self._tolerated_run + 1 if self._tolerated else 0
        bad = [int(i) for i in new if i not in _TOLERATED or self._tolerated_run >= INERTIA_STEPS]
        if bad or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            names = [mujoco.mjtWarning(i).name for i in new]
            raise SimulationDiverged(
                f"the simulation diverged by t = {d.time:.3f} s (MuJoCo warnings: "
                f"{', '.join(names) or 'non-finite state'}); try a smaller simulation.timestep"
            )

    def _record_contacts(self) -> None:
        """Flag the contact categories of PAIRS present now and track the deepest one."""
        c = self.data.contact
        side = self._geom_code[c.geom]  # geom -1 (a flex side) reads the last entry, 0
        side[c.flex >= 0] = _TUBE_CODE
        pair = _PAIR_CODE[side[:, 0], side[:, 1]]
        hit = pair >= 0
        if hit.any():
            dist = c.dist
            hit &= dist <= 0
            if hit.any():
                for k in set(pair[hit].tolist()):
                    self._contacts[PAIRS[k]] = True
                self._penetration = max(self._penetration, float(-dist[hit].min()))


class _Clearances(Mapping[str, float]):
    """The clearances of PAIRS, computed on the first read of a value (a run reads them
    every step; a Gymnasium episode, which needs only the contacts, never)."""

    def __init__(self, compute: Callable[[], dict[str, float]]) -> None:
        self._compute: Callable[[], dict[str, float]] | None = compute
        self._values: dict[str, float] = {}

    def _all(self) -> dict[str, float]:
        if self._compute is not None:
            self._values, self._compute = self._compute(), None
        return self._values

    def __getitem__(self, key: str) -> float:
        return self._all()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(PAIRS)

    def __len__(self) -> int:
        return len(PAIRS)

    def __repr__(self) -> str:
        return repr(self._all())


# Contact categories as small integers, and the PAIRS index of each ordered pair.
_CATS = ("none", "floor", "wall", "obstacle", "robot", "object", "tube")
_TUBE_CODE = _CATS.index("tube")
_PAIR_CODE = np.full((len(_CATS), len(_CATS)), -1, dtype=int)
for _k, _name in enumerate(PAIRS):
    _a, _b = _name.split("_")
    _PAIR_CODE[_CATS.index(_a), _CATS.index(_b)] = _k
    _PAIR_CODE[_CATS.index(_b), _CATS.index(_a)] = _k


def _object_local(obj) -> np.ndarray:  # noqa: ANN001 - ObjectSpec
    return object_polygon(obj.model_copy(update={"pose": (0.0, 0.0, 0.0)}))


def _transform(points: np.ndarray, x: float, y: float, th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return points @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _sample_outline(poly: np.ndarray, spacing: float) -> np.ndarray:
    """Points along a closed outline, every ``spacing`` or closer, vertices included."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
        out.append(a + np.outer(np.arange(n) / n, b - a))
    return np.vstack(out)


def _resample_polyline(nodes: np.ndarray, m: int) -> np.ndarray:
    """``m`` points evenly spaced by arc length at fractions j/(m+1), j = 1..m."""
    seg = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    targets = s[-1] * np.arange(1, m + 1) / (m + 1)
    return np.stack(
        [np.interp(targets, s, nodes[:, 0]), np.interp(targets, s, nodes[:, 1])], axis=1
    )
