"""Scenario files: one pydantic v2 schema, SI units, unknown keys rejected.

A scenario describes the arena, the two robots, the tube, the objects, the
obstacles, the receptacle, and the simulation and controller settings. The
controller defaults are the paper's (section IV-A). ``load_scenario`` reads a
YAML file with ``yaml.safe_load``, validates the schema and then the geometry
(:func:`check_geometry`), and raises :class:`ScenarioError` listing every
problem, each naming the key, the value and the rule.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from tubeherd.types import Rect

SCHEMA_VERSION = 1

Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Point = tuple[Finite, Finite]
Pose = tuple[Finite, Finite, Finite]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ScenarioError(ValueError):
    """A scenario that cannot be run; ``problems`` holds one message per problem."""

    def __init__(self, problems: Sequence[str], source: str = "scenario"):
        self.problems = list(problems)
        self.source = source
        super().__init__("\n".join(f"{source}: {p}" for p in self.problems))


# --------------------------------------------------------------------------- world


class Arena(_Model):
    """The walled rectangle, lower-left corner at the origin."""

    width: PositiveFloat = 1.40
    height: PositiveFloat = 0.80
    wall_thickness: PositiveFloat = 0.02

    @property
    def rect(self) -> Rect:
        return Rect(0.0, 0.0, self.width, self.height)


class Robots(_Model):
    """The two unicycle robots (eq. 1); r_e is ``radius``."""

    radius: PositiveFloat = 0.04
    v_max: PositiveFloat = 0.15
    w_max: PositiveFloat = 0.4
    mass: PositiveFloat = 0.2
    max_force: PositiveFloat = Field(2.0, description="traction force limit, N")
    initial: tuple[Pose, Pose] = Field(description="[x, y, theta] of robot 1 and robot 2")


class Tube(_Model):
    """The flexible tube between the robots; it bulges to the left of robot 1 -> robot 2
    at the start, so that r_2 of eq. (10) points to its open side."""

    length: PositiveFloat = 0.30
    outer_diameter: PositiveFloat = 0.006
    inner_diameter: NonNegFloat = 0.004
    young_modulus: PositiveFloat = 2.0e7
    mass: PositiveFloat = 0.006
    damping: NonNegFloat = Field(0.02, description="Rayleigh damping of the rod, s")
    friction: NonNegFloat = 0.2
    segments: Annotated[int, Field(ge=4, le=60)] = Field(
        12, description="rod elements (2.5 cm at the default length)"
    )
    markers: Annotated[int, Field(ge=1, le=31)] = Field(3, description="feature points m (odd)")

    @field_validator("markers")
    @classmethod
    def _odd(cls, m: int) -> int:
        if m % 2 == 0:
            raise ValueError(f"must be odd so that the middle marker q_M exists (got {m})")
        return m

    @model_validator(mode="after")
    def _diameters(self) -> Tube:
        if self.inner_diameter >= self.outer_diameter:
            raise ValueError(
                f"inner_diameter {self.inner_diameter} must be below outer_diameter "
                f"{self.outer_diameter}"
            )
        return self

    @property
    def bending_stiffness(self) -> float:
        """EI of the hollow circular section, N m^2."""
        d_o, d_i = self.outer_diameter, self.inner_diameter
        return self.young_modulus * math.pi * (d_o**4 - d_i**4) / 64.0


class ObjectSpec(_Model):
    """A rigid object that slides on the floor; ``vertices`` is its outline in its own
    frame (counter-clockwise or clockwise, convex or not, not self-intersecting)."""

    name: str = "object"
    vertices: list[Point] = Field(min_length=3)
    pose: Pose = (0.0, 0.0, 0.0)
    mass: PositiveFloat = 0.1
    friction: NonNegFloat = 0.3
    height: PositiveFloat = 0.03


class BoxObstacle(_Model):
    """A static box at any angle."""

    type: Literal["box"]
    center: Point
    size: tuple[PositiveFloat, PositiveFloat]
    angle: Finite = 0.0


class CubesObstacle(_Model):
    """A rectangle of ``nx`` x ``ny`` cubes of side ``side`` (the paper's Table I)."""

    type: Literal["cubes"]
    center: Point
    nx: Annotated[int, Field(ge=1)]
    ny: Annotated[int, Field(ge=1)]
    side: PositiveFloat = 0.03
    angle: Finite = 0.0


class PolylineObstacle(_Model):
    """A thick wall along a polyline, such as the paper's snake-shaped wall."""

    type: Literal["polyline"]
    points: list[Point] = Field(min_length=2)
    thickness: PositiveFloat = 0.02


Obstacle = Annotated[BoxObstacle | CubesObstacle | PolylineObstacle, Field(discriminator="type")]


class Receptacle(_Model):
    center: Point
    size: tuple[PositiveFloat, PositiveFloat]

    @property
    def rect(self) -> Rect:
        (cx, cy), (sx, sy) = self.center, self.size
        return Rect(cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)


class Simulation(_Model):
    timestep: Annotated[float, Field(gt=0, le=0.02)] = 0.005
    control_period: PositiveFloat = 0.15
    time_limit: PositiveFloat = 300.0
    outline_spacing: PositiveFloat = Field(
        0.01, description="spacing of observed outline points, m"
    )
    floor_friction: NonNegFloat = 0.01
    start_jitter: tuple[NonNegFloat, NonNegFloat] = Field(
        (0.005, 0.02),
        description="uniform perturbation of the robots' start poses (m, rad), by seed",
    )
    observation_noise: NonNegFloat = Field(0.0, description="std of the camera's position noise, m")
    delivered_when: Literal["center_inside", "object_inside"] = Field(
        "center_inside",
        description="delivered when p_t is inside the receptacle (the paper's criterion) or "
        "when the whole object is",
    )

    @model_validator(mode="after")
    def _period(self) -> Simulation:
        n = self.control_period / self.timestep
        if abs(n - round(n)) > 1e-6:
            raise ValueError(
                f"control_period {self.control_period} must be a whole number of timesteps "
                f"({self.timestep})"
            )
        return self


# ---------------------------------------------------------------------- controller


class EnvelopSettings(_Model):
    """Weights and thresholds of Problem 1, eqs. (7)-(21)."""

    alpha_u: NonNegFloat = 1.0
    alpha_d: NonNegFloat = 10.0
    alpha_t: NonNegFloat = Field(
        1.0,
        description="weight of (14); with 100 the penalty's curvature at r_0 (alpha_t k_t / "
        "r_0^4) made half the recorded solves hit the iteration limit and fig8c stall in "
        "contact",
    )
    alpha_o: NonNegFloat = 100.0
    Q_u: tuple[PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat] = (1.0, 0.1, 1.0, 0.1)
    K_d: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    k_t: PositiveFloat = 1.0
    object_margin: NonNegFloat = Field(
        0.01, description="added to r_0 of (15): the soft constraint keeps this clearance, m"
    )
    d_a: PositiveFloat = Field(0.35, description="steer term active below this ||p_v - p_t||, m")
    safe_margin: PositiveFloat = Field(0.05, description="d_min of eq. (20), m")
    done_distance: PositiveFloat = 0.02
    done_theta: PositiveFloat = 0.2


class TransportSettings(_Model):
    """Weights of Problem 2, eqs. (22)-(26)."""

    alpha_u: NonNegFloat = 1.0
    alpha_d: NonNegFloat = 10.0
    alpha_o: NonNegFloat = 100.0
    Q_u: tuple[PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat] = (1.0, 0.1, 1.0, 0.1)
    K_d: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    safe_margin: PositiveFloat = Field(
        0.10, description="d_min of eq. (24), m; larger than in (20)"
    )


class EstimatorSettings(_Model):
    kind: Literal["lsq", "broyden"] = "lsq"
    window: Annotated[int, Field(ge=2)] = 10
    ridge: NonNegFloat = Field(
        1e-4,
        description="weight of the prior in the fit, m^2 (10 mm of motion). 1e-6 predicts one "
        "step 3x better open loop but plans worse in closed loop (fig9b: enveloping 2.4 s vs "
        "8.9 s, and a contact)",
    )


#: The MPC solvers: the condensed Gauss-Newton SQP (tubeherd.control.sqp), its
#: real-time iteration (one SQP step per solve while the plan changes little), fatrop
#: and IPOPT.
Solver = Literal["sqp", "rti", "fatrop", "ipopt"]


class Controller(_Model):
    """MPC settings; the defaults are the paper's (section IV-A)."""

    horizon: Annotated[int, Field(ge=2, le=200)] = 30
    control_steps: Annotated[int, Field(ge=1)] = 4
    robot_distance: tuple[PositiveFloat, PositiveFloat] = (0.12, 0.27)
    solver: Solver = "fatrop"
    avoidance: Literal["maxmargin", "apf"] = "maxmargin"
    obstacle_range: PositiveFloat = Field(0.3, description="obstacles nearer than this are used, m")
    distance_margin: NonNegFloat = Field(
        0.01, description="(7e)/(22d) tightened by this on both sides in the MPC, m"
    )
    wall_margin: NonNegFloat = Field(
        0.015, description="robots, markers and object kept this far inside the walls, m"
    )
    max_iter: Annotated[int, Field(ge=1)] = 100
    max_cpu_time: PositiveFloat = 0.5
    envelop: EnvelopSettings = EnvelopSettings()
    transport: TransportSettings = TransportSettings()
    estimator: EstimatorSettings = EstimatorSettings()

    @model_validator(mode="after")
    def _ranges(self) -> Controller:
        lo, hi = self.robot_distance
        if lo >= hi:
            raise ValueError(
                f"robot_distance {list(self.robot_distance)}: minimum must be below maximum"
            )
        if lo + 2 * self.distance_margin >= hi:
            raise ValueError(
                f"distance_margin {self.distance_margin} leaves no robot distance: the MPC "
                f"would need {lo + self.distance_margin:.3f} <= d <= {hi - self.distance_margin:.3f}"
            )
        if self.control_steps > self.horizon:
            raise ValueError(
                f"control_steps {self.control_steps} must not exceed horizon {self.horizon}"
            )
        return self


class Scenario(_Model):
    """A whole mission: world, simulation and controller."""

    schema_version: Literal[1]
    name: str
    description: str = ""
    arena: Arena = Arena()
    robots: Robots
    tube: Tube = Tube()
    objects: list[ObjectSpec] = Field(min_length=1)
    obstacles: list[Obstacle] = []
    receptacle: Receptacle
    simulation: Simulation = Simulation()
    controller: Controller = Controller()


# ------------------------------------------------------------------------ geometry


def obstacle_pieces(ob: BoxObstacle | CubesObstacle | PolylineObstacle) -> list[np.ndarray]:
    """The convex pieces of an obstacle, each a (4, 2) rectangle, counter-clockwise."""
    if isinstance(ob, BoxObstacle):
        return [_rect_poly(ob.center, ob.size, ob.angle)]
    if isinstance(ob, CubesObstacle):
        return [_rect_poly(ob.center, (ob.nx * ob.side, ob.ny * ob.side), ob.angle)]
    pieces = []
    pts = np.asarray(ob.points, dtype=float)
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        seg = b - a
        length = float(np.hypot(*seg))
        if length == 0:
            continue
        # Extended by half the thickness at both ends so that corners close.
        pieces.append(
            _rect_poly(
                (a + b) / 2, (length + ob.thickness, ob.thickness), math.atan2(seg[1], seg[0])
            )
        )
    return pieces


def _rect_poly(center: Iterable[float], size: Iterable[float], angle: float) -> np.ndarray:
    (cx, cy), (sx, sy) = center, size
    c, s = math.cos(angle), math.sin(angle)
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def object_polygon(obj: ObjectSpec) -> np.ndarray:
    """The object's outline in the world frame, counter-clockwise, (K, 2)."""
    from tubeherd.geometry import polygon_area

    x, y, th = obj.pose
    verts = np.asarray(obj.vertices, dtype=float)
    if polygon_area(verts) < 0:
        verts = verts[::-1]
    c, s = math.cos(th), math.sin(th)
    return verts @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def check_geometry(sc: Scenario) -> list[str]:
    """Geometric checks that the schema cannot express; one message per problem."""
    from tubeherd.geometry import (
        convex_decomposition,
        minimum_enclosing_circle,
        polygon_area,
        polygon_distance,
        simple_polygon,
    )
    from tubeherd.system import arc_tube_markers, max_object_radius

    problems: list[str] = []
    arena = sc.arena.rect
    r_e = sc.robots.radius
    d_lo, d_hi = sc.controller.robot_distance

    # Robots.
    chi = np.array([p[:2] for p in sc.robots.initial])
    for i, c in enumerate(chi):
        if not arena.contains(c, margin=r_e):
            problems.append(
                f"robots.initial[{i}] = {list(sc.robots.initial[i])}: the robot (radius {r_e} m) "
                f"must lie inside the arena [0, {arena.xmax}] x [0, {arena.ymax}] m"
            )
    d = float(np.linalg.norm(chi[0] - chi[1]))
    if d < 2 * r_e:
        problems.append(
            f"robots.initial: the robots overlap (centre distance {d:.3f} m < {2 * r_e} m)"
        )
    if not d_lo <= d <= d_hi:
        problems.append(
            f"robots.initial: initial robot distance {d:.3f} m is outside "
            f"controller.robot_distance [{d_lo}, {d_hi}] m (eq. 7e)"
        )
    if d >= sc.tube.length:
        problems.append(
            f"tube.length = {sc.tube.length}: the tube must be longer than the initial robot "
            f"distance {d:.3f} m"
        )
    if d_hi >= sc.tube.length:
        problems.append(
            f"controller.robot_distance = {list(sc.controller.robot_distance)}: the maximum must be "
            f"below tube.length {sc.tube.length} m, or the robots would stretch the tube"
        )

    g = sc.controller.wall_margin
    if 2 * g >= min(arena.xmax, arena.ymax):
        problems.append(f"controller.wall_margin = {g}: leaves no room inside the arena")

    # Receptacle.
    rz = sc.receptacle.rect
    if not (arena.contains(rz.corners()).all()):
        problems.append(
            f"receptacle = center {list(sc.receptacle.center)}, size {list(sc.receptacle.size)}: "
            f"must lie inside the arena [0, {arena.xmax}] x [0, {arena.ymax}] m"
        )

    # Objects: simple outline, inside the arena, within the size limit (4).
    r_max, d_best = max_object_radius(
        sc.tube.length, sc.tube.markers, r_e, d_lo, min(d_hi, sc.tube.length)
    )
    polys: dict[str, list[np.ndarray]] = {}
    outlines = []
    for k, obj in enumerate(sc.objects):
        key = f"objects[{k}]"
        verts = np.asarray(obj.vertices, dtype=float)
        if not simple_polygon(verts) or abs(polygon_area(verts)) < 1e-8:
            problems.append(
                f"{key}.vertices: the outline must be a simple polygon of non-zero area"
            )
            continue
        poly = object_polygon(obj)
        outlines.append(poly)
        if not arena.contains(poly).all():
            problems.append(f"{key}.pose = {list(obj.pose)}: the object must lie inside the arena")
        polys[key] = convex_decomposition(poly)
    if outlines:
        _, r_t = minimum_enclosing_circle(np.vstack(outlines))
        if r_t >= r_max:
            problems.append(
                f"objects: minimum enclosing radius r_t = {r_t:.3f} m exceeds the size limit (4) "
                f"of {r_max:.3f} m for a {sc.tube.length} m tube with m = {sc.tube.markers} and "
                f"r_e = {r_e} m (best robot distance {d_best:.3f} m), by {r_t - r_max:.3f} m"
            )

    # Obstacles inside the arena.
    for k, ob in enumerate(sc.obstacles):
        pieces = obstacle_pieces(ob)
        if not all(arena.contains(p).all() for p in pieces):
            problems.append(f"obstacles[{k}] ({ob.type}): the obstacle must lie inside the arena")
        polys[f"obstacles[{k}]"] = pieces

    # Nothing overlaps at the start: robots, the tube (as the arc it starts in),
    # objects and obstacles.
    bodies: dict[str, list[np.ndarray]] = dict(polys)
    for i, c in enumerate(chi):
        bodies[f"robots.initial[{i}]"] = [_disc(c, r_e)]
    if sc.tube.length > d:
        q = arc_tube_markers(chi[0], chi[1], sc.tube.length, 41)
        line = np.vstack([chi[0], q, chi[1]])
        half = sc.tube.outer_diameter / 2
        bodies["tube"] = [
            _segment_poly(a, b, half) for a, b in zip(line[:-1], line[1:], strict=True)
        ]
        if not arena.contains(line, margin=half).all():
            problems.append(
                "robots.initial: the tube's starting arc, which bulges to the left of robot 1 "
                "-> robot 2, leaves the arena: move the robots away from the wall behind them"
            )
    names = list(bodies)
    for a_i, a in enumerate(names):
        for b in names[a_i + 1 :]:
            if {a, b} == {"robots.initial[0]", "robots.initial[1]"}:
                continue  # checked above
            if "tube" in (a, b) and ("robots" in a or "robots" in b):
                continue  # the tube is attached to the robots
            if a.startswith("obstacles") and b.startswith("obstacles"):
                continue  # static pieces may touch each other
            gap = min(polygon_distance(p, s) for p in bodies[a] for s in bodies[b])
            if gap <= 0:
                problems.append(f"{a} and {b} overlap at the start")
    return problems


def _disc(c: np.ndarray, r: float, n: int = 24) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return c + r * np.stack([np.cos(a), np.sin(a)], axis=1)


def _segment_poly(a: np.ndarray, b: np.ndarray, half: float) -> np.ndarray:
    t = b - a
    n = np.array([-t[1], t[0]]) / max(float(np.hypot(*t)), 1e-12) * half
    return np.array([a - n, b - n, b + n, a + n])


# ------------------------------------------------------------------------- loading


def _format_error(err: dict[str, Any]) -> str:
    key = ".".join(str(p) for p in err["loc"] if not (isinstance(p, str) and p in _UNION_TAGS))
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        return f"{key}: unknown key"
    if err["type"] == "missing":
        return f"{key}: required key is missing"
    value = err.get("input")
    shown = repr(value) if not isinstance(value, dict) else "{...}"
    return f"{key} = {shown}: {msg}"


_UNION_TAGS = {"box", "cubes", "polyline"}


def parse_scenario(data: Any, source: str = "scenario") -> Scenario:
    """Validate a scenario mapping (schema and geometry); raise ScenarioError."""
    if not isinstance(data, dict):
        raise ScenarioError(["the file must hold a mapping of keys"], source)
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ScenarioError(
            [f"schema_version = {version!r}: this tubeherd reads schema_version {SCHEMA_VERSION}"],
            source,
        )
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError([_format_error(err) for err in e.errors()], source) from None
    problems = check_geometry(sc)
    if problems:
        raise ScenarioError(problems, source)
    return sc


def read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ScenarioError([f"cannot read the file ({e.strerror})"], str(p)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ScenarioError([f"not valid YAML: {e}"], str(p)) from None
    return data


def apply_overrides(
    data: dict[str, Any], overrides: Sequence[str], source: str = "--set"
) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (value parsed as YAML) to a scenario mapping."""
    import copy

    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError([f"{item!r}: expected key=value"], source)
        key, raw = item.split("=", 1)
        if not key.strip():
            raise ScenarioError([f"{item!r}: the key before '=' is empty"], source)
        parts = key.strip().split(".")
        node: Any = out
        for part in parts[:-1]:
            if isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
            else:
                raise ScenarioError([f"{key}: no such key"], source)
        last = parts[-1]
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ScenarioError([f"{key} = {raw!r}: not valid YAML"], source) from None
        if isinstance(node, list) and last.isdigit() and int(last) < len(node):
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ScenarioError([f"{key}: no such key"], source)
    return out


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override and validate a scenario file; raise ScenarioError on any problem."""
    data = read_yaml(path)
    if overrides:
        if not isinstance(data, dict):
            raise ScenarioError(["the file must hold a mapping of keys"], str(path))
        data = apply_overrides(data, overrides)
    return parse_scenario(data, str(path))
