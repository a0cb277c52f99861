"""The scenario schema: one pydantic v2 model, SI units, unknown keys rejected.

A scenario describes the arena, the two robots, the tube, the objects, the obstacles,
the receptacle, and the simulation and controller settings. Every field has a
description with its unit; ``tubeherd schema`` prints the JSON Schema built from them
and the README's scenario reference is generated from it. The controller defaults are
the paper's (section IV-A) where the paper gives them, else measured in closed loop.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from tubeherd.core import CommandLimits, Rect

SCHEMA_VERSION = 1

#: Coordinates and angles: finite, within 10 km (or 10^4 rad) of the origin.
Finite = Annotated[float, Field(allow_inf_nan=False, ge=-1e4, le=1e4)]
#: Sizes, weights and physical constants: finite, at most 1e12 in their unit.
PositiveFloat = Annotated[float, Field(gt=0, le=1e12, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, le=1e12, allow_inf_nan=False)]
Point = tuple[Finite, Finite]
Pose = tuple[Finite, Finite, Finite]
Weights4 = tuple[PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat]
Weights2 = tuple[PositiveFloat, PositiveFloat]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _registered(kind: str, value: str, names: list[str]) -> str:
    if value not in names:
        raise ValueError(f"unknown {kind} {value!r} (choose from {', '.join(names)})")
    return value


# --------------------------------------------------------------------------- world


class Arena(_Model):
    """The walled rectangle the system moves in, lower-left corner at the origin."""

    width: PositiveFloat = Field(1.40, description="inner width along x, m")
    height: PositiveFloat = Field(0.80, description="inner height along y, m")
    wall_thickness: PositiveFloat = Field(0.02, description="thickness of the walls, m")

    @property
    def rect(self) -> Rect:
        return Rect(0.0, 0.0, self.width, self.height)


class Robots(_Model):
    """The two unicycle robots (eq. 1); r_e of (4) and (15) is ``radius``."""

    radius: PositiveFloat = Field(0.04, description="robot radius r_e, m (Mona: 0.04)")
    v_max: PositiveFloat = Field(0.15, description="|v| limit of (7b), m/s")
    w_max: PositiveFloat = Field(0.4, description="|w| limit of (7b), rad/s")
    mass: PositiveFloat = Field(0.2, description="robot mass, kg")
    max_force: PositiveFloat = Field(2.0, description="traction force limit, N")
    initial: tuple[Pose, Pose] = Field(
        description="start poses [x, y, theta] of robot 1 and robot 2, m and rad; robot 1 is "
        "on the right of the pair as seen from its open side"
    )

    @property
    def limits(self) -> CommandLimits:
        return CommandLimits(self.v_max, self.w_max)


class Tube(_Model):
    """The flexible tube between the robots; it bulges to the left of robot 1 -> robot 2
    at the start, so that r_2 of eq. (10) points to its open side."""

    length: PositiveFloat = Field(0.30, description="tube length, m")
    outer_diameter: PositiveFloat = Field(0.006, description="outer diameter, m")
    inner_diameter: NonNegFloat = Field(0.004, description="inner diameter, m")
    young_modulus: PositiveFloat = Field(2.0e7, description="Young's modulus, Pa")
    mass: PositiveFloat = Field(0.006, description="tube mass, kg")
    damping: NonNegFloat = Field(0.02, description="Rayleigh damping of the rod, s")
    friction: NonNegFloat = Field(0.2, description="Coulomb friction coefficient on the floor, 1")
    segments: Annotated[int, Field(ge=4, le=60)] = Field(
        12, description="rod elements of the simulation, count (2.5 cm each at 0.30 m)"
    )
    markers: Annotated[int, Field(ge=1, le=31)] = Field(
        3, description="feature points m of eq. (2), count (odd)"
    )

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
    """A rigid object that slides on the floor."""

    name: str = Field("object", description="a name for logs and figures")
    vertices: list[Point] = Field(
        min_length=3,
        max_length=500,
        description="outline in the object's own frame, m (either orientation, convex or "
        "not, not self-intersecting)",
    )
    pose: Pose = Field((0.0, 0.0, 0.0), description="[x, y, theta] of its frame, m and rad")
    mass: PositiveFloat = Field(0.1, description="mass, kg")
    friction: NonNegFloat = Field(0.3, description="Coulomb friction coefficient, 1")
    height: PositiveFloat = Field(0.03, description="prism height, m")


class BoxObstacle(_Model):
    """A static box at any angle."""

    type: Literal["box"] = Field(description="obstacle kind")
    center: Point = Field(description="centre [x, y], m")
    size: tuple[PositiveFloat, PositiveFloat] = Field(description="[length, width], m")
    angle: Finite = Field(0.0, description="rotation about the centre, rad")


class CubesObstacle(_Model):
    """A rectangle of ``nx`` x ``ny`` cubes (the paper's Table I)."""

    type: Literal["cubes"] = Field(description="obstacle kind")
    center: Point = Field(description="centre [x, y], m")
    nx: Annotated[int, Field(ge=1, le=100)] = Field(description="cubes along x, count")
    ny: Annotated[int, Field(ge=1, le=100)] = Field(description="cubes along y, count")
    side: PositiveFloat = Field(0.03, description="cube side, m")
    angle: Finite = Field(0.0, description="rotation about the centre, rad")


class PolylineObstacle(_Model):
    """A thick wall along a polyline, such as the paper's snake-shaped wall."""

    type: Literal["polyline"] = Field(description="obstacle kind")
    points: list[Point] = Field(
        min_length=2, max_length=200, description="the wall's centre line, m"
    )
    thickness: PositiveFloat = Field(0.02, description="wall thickness, m")


Obstacle = Annotated[BoxObstacle | CubesObstacle | PolylineObstacle, Field(discriminator="type")]


class Receptacle(_Model):
    """The target zone R_z."""

    center: Point = Field(description="centre T_z [x, y], m")
    size: tuple[PositiveFloat, PositiveFloat] = Field(description="[width, height], m")

    @property
    def rect(self) -> Rect:
        (cx, cy), (sx, sy) = self.center, self.size
        return Rect(cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)


class Simulation(_Model):
    """The physics simulation and the task's end conditions."""

    timestep: Annotated[float, Field(gt=0, le=0.02)] = Field(
        0.005, description="physics time step, s"
    )
    control_period: PositiveFloat = Field(
        0.15, description="control period, s (the MPC time step T_s of section IV-A)"
    )
    time_limit: PositiveFloat = Field(300.0, description="simulated time limit of a run, s")
    settle_time: NonNegFloat = Field(
        0.3, description="zero command after a reset, so the bent tube finds its rest, s"
    )
    outline_spacing: PositiveFloat = Field(
        0.01, description="spacing of the observed object outline points, m"
    )
    floor_friction: NonNegFloat = Field(0.01, description="floor friction of the robots, 1")
    start_jitter: tuple[NonNegFloat, NonNegFloat] = Field(
        (0.005, 0.02),
        description="uniform perturbation of the robots' start poses by seed, [m, rad]",
    )
    observation_noise: NonNegFloat = Field(
        0.0, description="standard deviation of the camera's position noise, m"
    )
    marker_dropout: Annotated[float, Field(ge=0, le=1)] = Field(
        0.0, description="probability that a marker is hidden in a period, 1"
    )
    latency: Annotated[int, Field(ge=0, le=100)] = Field(
        0, description="the camera's observations arrive this many control periods late, count"
    )
    actuation_lag: NonNegFloat = Field(
        0.0, description="time constant of a first-order lag of the robots behind their commands, s"
    )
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


# -------------------------------------------------------------------------- camera

ArucoDictionary = Literal[
    "DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_6X6_50", "DICT_6X6_100"
]
Hue = Annotated[int, Field(ge=0, le=180)]
Byte = Annotated[int, Field(ge=0, le=255)]
TagId = Annotated[int, Field(ge=0, le=999)]


class ImageEffects(_Model):
    """What a real camera adds to the rendered image: lighting, blur, noise, compression."""

    brightness: Annotated[float, Field(gt=0, le=4)] = Field(
        1.0, description="gain on every pixel, 1 (0.6: a dim room)"
    )
    light_gradient: Annotated[float, Field(ge=0, le=1)] = Field(
        0.0,
        description="brightness falls linearly by this share from one side of the image to the other, 1",
    )
    glare: Annotated[float, Field(ge=0, le=4)] = Field(
        0.0,
        description="peak of a glare spot added to the image (1: full white) at a random place "
        "each frame, 1",
    )
    glare_radius: PositiveFloat = Field(
        0.06, description="standard deviation of the glare spot on the floor, m"
    )
    blur: Annotated[float, Field(ge=0, le=10)] = Field(
        0.0, description="standard deviation of a Gaussian blur (defocus, motion), px"
    )
    noise: Annotated[float, Field(ge=0, le=100)] = Field(
        0.0, description="standard deviation of the sensor's Gaussian noise, grey levels of 255, 1"
    )
    jpeg_quality: Annotated[int, Field(ge=0, le=100)] = Field(
        0, description="JPEG compression quality (0: none, raw frames), 1"
    )
    frame_dropout: Annotated[float, Field(ge=0, le=1)] = Field(
        0.0, description="probability that a frame is lost (the perception sees none), 1"
    )


class Tracking(_Model):
    """The tracker between the detector and the controller: gating and a constant-velocity
    filter that bridges a lost tag or bead for a while."""

    gate: PositiveFloat = Field(
        0.05, description="a detection farther than this from its track's prediction is rejected, m"
    )
    heading_gate: PositiveFloat = Field(
        0.6,
        description="a robot tag whose heading is farther than this from the prediction is rejected, rad",
    )
    bridge_time: NonNegFloat = Field(
        0.45,
        description="a lost robot tag is predicted at constant velocity for this long, then "
        "held (its age keeps growing), s",
    )
    marker_bridge_time: NonNegFloat = Field(
        0.3, description="a hidden bead is predicted for this long, then a NaN row, s"
    )
    acceleration: PositiveFloat = Field(
        1.0,
        description="process noise of the filter: standard deviation of the acceleration, m/s^2",
    )
    angular_acceleration: PositiveFloat = Field(
        4.0, description="process noise of the robots' heading: angular acceleration, rad/s^2"
    )
    position_noise: PositiveFloat = Field(
        0.0007, description="standard deviation of a detected position, m"
    )
    heading_noise: PositiveFloat = Field(
        0.008, description="standard deviation of a detected heading, rad"
    )
    search_every: Annotated[int, Field(ge=1, le=1000)] = Field(
        30,
        description="between whole-frame tag searches the robots' tags are sought only near "
        "their predictions, frames, count",
    )
    search_window: PositiveFloat = Field(
        0.12, description="side of the square searched around a predicted robot, m"
    )


class CameraSettings(_Model):
    """The top-view camera: its model and mounting (for rendering in simulation), the tags
    and colours of the rig, the detector's thresholds and the tracker."""

    resolution: tuple[
        Annotated[int, Field(ge=160, le=7680)], Annotated[int, Field(ge=120, le=4320)]
    ] = Field((1280, 720), description="image width and height, px")
    fov: Annotated[float, Field(gt=0.1, lt=3.0)] = Field(
        1.10, description="horizontal field of view of the pinhole, rad"
    )
    principal_offset: tuple[
        Annotated[float, Field(ge=-0.2, le=0.2)], Annotated[float, Field(ge=-0.2, le=0.2)]
    ] = Field(
        (0.004, -0.006),
        description="the principal point's offset from the image centre as a share of the "
        "width and of the height, 1",
    )
    distortion: tuple[Finite, Finite, Finite, Finite, Finite] = Field(
        (-0.08, 0.03, 0.0004, -0.0003, 0.0),
        description="lens distortion [k1, k2, p1, p2, k3] of OpenCV's model, 1",
    )
    position: tuple[Finite, Finite, Annotated[float, Field(gt=0.2, le=20)]] = Field(
        (0.70, 0.40, 1.65), description="the camera's optical centre in the arena frame, m"
    )
    tilt: tuple[Finite, Finite, Finite] = Field(
        (0.012, -0.018, 0.01),
        description="rotation vector of the camera from looking straight down with the "
        "image's x along the arena's x, rad",
    )
    dictionary: ArucoDictionary = Field(
        "DICT_4X4_50", description="the ArUco dictionary of every tag and of the ChArUco board"
    )
    robot_tags: tuple[TagId, TagId] = Field(
        (1, 2), description="ArUco ids on top of robot 1 and robot 2, 1"
    )
    robot_tag_size: PositiveFloat = Field(
        0.048, description="side of a robot tag's black square, m"
    )
    robot_tag_height: PositiveFloat = Field(
        0.052, description="height of the robot tags above the floor, m"
    )
    corner_tags: tuple[TagId, TagId, TagId, TagId] = Field(
        (10, 11, 12, 13),
        description="ids of the arena's corner tags, counter-clockwise from the corner at "
        "the origin, 1",
    )
    corner_tag_size: PositiveFloat = Field(0.06, description="side of a corner tag, m")
    corner_tag_offset: PositiveFloat = Field(
        0.10,
        description="each corner tag's centre lies this far outside its arena corner along x "
        "and along y (on the floor beyond the walls, far enough that the walls hide none of it), m",
    )
    bead_diameter: PositiveFloat = Field(0.012, description="diameter of the red beads, m")
    bead_height: NonNegFloat = Field(
        0.01, description="height of the beads' centres above the floor (the tube's axis), m"
    )
    bead_hue: tuple[Hue, Hue] = Field(
        (170, 6),
        description="hue range of the beads in OpenCV's units (0-180; it wraps through 0 when "
        "the first is larger), 1",
    )
    object_hue: tuple[Hue, Hue] = Field(
        (9, 24), description="hue range of the objects in OpenCV's units, 1"
    )
    min_saturation: Byte = Field(
        110, description="a bead or object pixel is at least this saturated (0-255), 1"
    )
    min_value: Byte = Field(40, description="and at least this bright (0-255), 1")
    bead_min_fill: Annotated[float, Field(gt=0, le=1)] = Field(
        0.45,
        description="a red blob is a bead when its area is at least this share of a whole "
        "bead's image (less: too much of it hidden to locate it), 1",
    )
    object_min_area: PositiveFloat = Field(
        4e-4, description="smaller blobs of the objects' colour are ignored, m^2"
    )
    effects: ImageEffects = ImageEffects()
    tracking: Tracking = Tracking()

    @model_validator(mode="after")
    def _distinct_tags(self) -> CameraSettings:
        ids = [*self.robot_tags, *self.corner_tags]
        if len(set(ids)) != len(ids):
            raise ValueError(f"robot_tags and corner_tags must be distinct ids, got {ids}")
        return self


# ---------------------------------------------------------------------- controller


class EnvelopingSettings(_Model):
    """Weights and thresholds of Problem 1, eqs. (7)-(21)."""

    alpha_u: NonNegFloat = Field(1.0, description="weight alpha_u of the input term (8), 1")
    alpha_d: NonNegFloat = Field(10.0, description="weight alpha_d of the distance term (9), 1")
    alpha_t: NonNegFloat = Field(
        1.0,
        description="weight alpha_t of (14), 1; with 100 the penalty's curvature at r_0 "
        "(alpha_t k_t / r_0^4) made half the recorded solves hit the iteration limit and "
        "fig8c stall in contact",
    )
    alpha_o: NonNegFloat = Field(100.0, description="weight alpha_o of the obstacle term (19), 1")
    alpha_w: NonNegFloat = Field(
        100.0,
        description="weight of the wall term while approaching (guidance on): the robots and "
        "the feature points keep controller.guidance.wall_margin from the walls by the bump "
        "(20) on each wall; off while enveloping, where the object may lie at a wall, 1",
    )
    Q_u: Weights4 = Field(
        (1.0, 0.1, 1.0, 0.1), description="diagonal of Q_u in (8), [s^2/m^2, s^2, ...]"
    )
    K_d: Weights2 = Field((1.0, 1.0), description="diagonal of K_d in (9), 1/m^2")
    k_t: PositiveFloat = Field(1.0, description="repulsive gain k_t of (15), m^2")
    object_margin: NonNegFloat = Field(
        0.01, description="added to r_0 of (15): the soft constraint keeps this clearance, m"
    )
    d_a: PositiveFloat = Field(
        0.35, description="steer term active below this ||p_v - p_t||, m (section IV-A)"
    )
    safe_margin: PositiveFloat = Field(0.05, description="d_min of eq. (20), m")
    done_distance: PositiveFloat = Field(
        0.02, description="enveloping complete when ||p_v - p_t|| is within this, m"
    )
    done_theta: PositiveFloat = Field(0.2, description="and theta of (5) within this, rad")
    done_in_loop: bool = Field(
        True,
        description="the enveloping is also complete when p_t lies inside the loop "
        "{chi_1, q_1..q_m, chi_2} at least 0.15 r_t behind its open side, theta is within done_theta and the robots have "
        "settled (an equilibrium of (9) and (15) can keep ||p_v - p_t|| above done_distance "
        "for large objects); false: the paper's test alone",
    )
    settle_time: PositiveFloat = Field(
        1.0, description="settled: the robots moved less than settle_motion in this long, s"
    )
    settle_motion: PositiveFloat = Field(
        0.01, description="settled: the most either robot moved in settle_time, m"
    )


class TransportSettings(_Model):
    """Weights and thresholds of Problem 2, eqs. (22)-(26)."""

    alpha_u: NonNegFloat = Field(1.0, description="weight of the input term (8) in (22a), 1")
    alpha_d: NonNegFloat = Field(10.0, description="weight of the distance term (23), 1")
    alpha_o: NonNegFloat = Field(100.0, description="weight of the obstacle term (24), 1")
    alpha_w: NonNegFloat = Field(
        100.0,
        description="weight of the wall term: the bump (20) of the object's clearance from "
        "each wall (the robots' rims are kept off the walls by (22c)), 1",
    )
    Q_u: Weights4 = Field(
        (1.0, 0.1, 1.0, 0.1), description="diagonal of Q_u in (8), [s^2/m^2, s^2, ...]"
    )
    K_d: Weights2 = Field((1.0, 1.0), description="diagonal of K_d in (23), 1/m^2")
    safe_margin: PositiveFloat = Field(
        0.10, description="d_min of eq. (24), m; larger than in (20)"
    )
    bight: bool = Field(
        True,
        description="conv_t of (24) also holds the tube's bight, the loop's far side "
        "p_t + (r_t + 5 mm) along the way from the robots' midpoint through p_t, so that "
        "the tube and the object's far half keep d_min from the obstacles too; false: the "
        "paper's triangle {chi_1, p_t, chi_2}",
    )
    tube_points: bool = Field(
        True,
        description="conv_t of (24) also holds the tube's markers, carried rigidly in the "
        "robots' frame (midpoint, chi_1 - chi_2) as they were observed at the solve, so "
        "that the loop's sides keep d_min from the obstacles too; false: without them",
    )
    escape_patience: Annotated[int, Field(ge=1)] = Field(
        3,
        description="control periods in a row with the object outside the tube's loop "
        "before the mission goes back to enveloping, count",
    )


class GuidanceSettings(_Model):
    """Route guidance, approach poses and dead-lock escape (tubeherd's addition to the
    paper's local MPC; ``enabled: false`` gives the paper's straight-to-goal behaviour)."""

    enabled: bool = Field(True, description="guide both stages along global routes, on or off")
    resolution: Annotated[float, Field(gt=0.005, le=0.1)] = Field(
        0.02, description="cell size of the clearance map of the routes, m"
    )
    footprint_envelop: PositiveFloat = Field(
        0.12, description="radius of the system's footprint on its way to the object, m"
    )
    footprint_transport: PositiveFloat = Field(
        0.13, description="radius of the transport system's footprint, m"
    )
    lookahead: PositiveFloat = Field(
        0.35, description="the carrot's distance ahead along the route, m"
    )
    approach_distance: PositiveFloat = Field(
        0.2,
        description="the approach point lies this far beyond the object's circle, on the side "
        "the open side will come from, m",
    )
    approach_margin: NonNegFloat = Field(
        0.05, description="the object margin of (15) while approaching, m"
    )
    approach_tolerance: PositiveFloat = Field(
        0.06, description="the enveloping starts within this of the approach point, m"
    )
    approach_theta: PositiveFloat = Field(0.5, description="and with theta of (5) below this, rad")
    directions: Annotated[int, Field(ge=4, le=72)] = Field(
        16, description="approach directions tried, count"
    )
    turn_cost: NonNegFloat = Field(
        0.15, description="cost of turning the open side to an approach direction, m/rad"
    )
    transport_cost: NonNegFloat = Field(
        0.3,
        description="cost of an approach direction away from the way to the receptacle, m/rad",
    )
    replan_period: PositiveFloat = Field(3.0, description="routes are replanned this often, s")
    off_route: PositiveFloat = Field(
        0.15, description="and whenever the system is this far from its route, m"
    )
    deadlock_time: PositiveFloat = Field(
        15.0, description="a dead-lock: no progress along the route for this long, s"
    )
    deadlock_progress: PositiveFloat = Field(
        0.03, description="progress less than this in deadlock_time is none, m"
    )
    wall_margin: NonNegFloat = Field(
        0.05,
        description="the clearance the wall term keeps from the walls (a bump as (20) on each "
        "wall): of the robots and the feature points while approaching, of the object in "
        "transport, m; off within goal_radius of the receptacle's centre",
    )
    passage_ahead: NonNegFloat = Field(
        0.6,
        description="the transport lowers the margin d_min of (24) to what the route's "
        "narrowest passage within this far ahead leaves the system at its least width "
        "(never below r_e + 1 cm); 0: never, m",
    )
    goal_radius: PositiveFloat = Field(
        0.35, description="the walls stop repelling within this of the receptacle's centre, m"
    )
    escape_time: PositiveFloat = Field(
        6.0,
        description="after a dead-lock in transport, the object is first drawn this long toward "
        "the point of most room within escape_reach (none within 0.15 m of a point it was not "
        "drawn toward before), s",
    )
    escape_reach: PositiveFloat = Field(0.4, description="see escape_time, m")
    draw_reach: NonNegFloat = Field(
        0.09,
        description="an object within this of a wall or obstacle is drawn off it when no "
        "approach has room for it, or when the enveloping closed on it with the open side to "
        "the wall: the robots close on it beyond its point nearest the wall and back away "
        "(0: never), m",
    )
    draw_distance: PositiveFloat = Field(0.2, description="how far the object is drawn, m")
    draw_speed: PositiveFloat = Field(
        0.04, description="the robots' speed while drawing, and the pusher's while pushing, m/s"
    )
    push_after: Annotated[int, Field(ge=0, le=1000)] = Field(
        3,
        description="after this many dead-locks of the enveloping in one entry into the "
        "stage, an object in a pocket between a wall and an obstacle is pushed along the "
        "wall out of it (0: never), count",
    )


class EstimatorSettings(_Model):
    """The online estimators of J (2) and J_t (6)."""

    kind: Literal["lsq", "broyden"] = Field(
        "lsq", description="sliding-window least squares, or Broyden's rank-one update"
    )
    window: Annotated[int, Field(ge=2, le=1000)] = Field(
        10, description="samples in the least-squares window, count"
    )
    ridge: NonNegFloat = Field(
        1e-4,
        description="weight of the prior in the fit, m^2 (10 mm of motion). 1e-6 predicts one "
        "step 3x better open loop but plans worse in closed loop (fig9b: enveloping 2.4 s vs "
        "8.9 s, and a contact)",
    )


class ShieldSettings(_Model):
    """The shield on the robots' commands (module tubeherd.control.shield): no robot drives its rim into an obstacle, and one within the margin of a wall or an obstacle that stands or closes in backs off it."""

    margin: NonNegFloat = Field(
        0.002,
        description="a robot whose command would bring its rim closer than this to an "
        "obstacle (over the period and the way to stop after it), and closer than it is, "
        "has its speed cut; one within it of an obstacle or a wall that stands or closes "
        "in backs off at 2 cm/s; 0: no shield, m",
    )
    deceleration: PositiveFloat = Field(
        2.0,
        description="the robots' deceleration taken for their way to stop (the "
        "simulation's: 2.16), m/s^2",
    )


class ControllerSettings(_Model):
    """MPC settings; the defaults are the paper's (section IV-A) where it gives them."""

    horizon: Annotated[int, Field(ge=2, le=200)] = Field(
        30, description="prediction horizon N, steps"
    )
    control_steps: Annotated[int, Field(ge=1)] = Field(
        4, description="N_s: inputs applied per solve, steps"
    )
    robot_distance: tuple[PositiveFloat, PositiveFloat] = Field(
        (0.12, 0.27), description="[d_min, d_max] of (7e)/(22d), m"
    )
    solver: str = Field(
        "fatrop",
        description="MPC solver back end: fatrop (interior point, the default), ipopt (the "
        "paper's), sqp (tubeherd's condensed SQP) or rti (its real-time iteration)",
        json_schema_extra=lambda s: s.update(enum=_backend_names()),
    )
    avoidance: str = Field(
        "maxmargin",
        description="obstacle avoidance method: maxmargin (16)-(21) or apf (Khatib's "
        "repulsion, the paper's baseline), or one registered by a plug-in",
        json_schema_extra=lambda s: s.update(enum=_avoidance_names()),
    )
    obstacle_range: PositiveFloat = Field(0.3, description="obstacles nearer than this are used, m")
    obstacle_slots: Annotated[int, Field(ge=0, le=16)] = Field(
        4, description="obstacles the MPC considers at once (the nearest), count"
    )
    distance_margin: NonNegFloat = Field(
        0.01, description="(7e)/(22d) tightened by this on both sides in the MPC, m"
    )
    wall_margin: NonNegFloat = Field(
        0.015, description="robots, markers and object kept this far inside the walls, m"
    )
    tolerance: PositiveFloat = Field(
        1e-4,
        description="convergence tolerance of fatrop and IPOPT, 1 (at 1e-6 the 120 recorded "
        "problems' costs differ by a median 4e-5 relative, and 8 of them stop at the "
        "iteration limit against 1 at 1e-4)",
    )
    sqp_tolerance: PositiveFloat = Field(
        1e-4,
        description="the SQP converges when no input moves by more than this share of its range, 1",
    )
    rti_step: PositiveFloat = Field(
        0.1,
        description="the real-time iteration keeps its one step when it moves no input by "
        "more than this share of its range, 1",
    )
    restart: bool = Field(
        True,
        description="solve again from a plan that turns each robot toward the goal and "
        "drives, when that plan costs less than the solver's answer (a gradient method "
        "started from standing still stays there: at v = 0 the cost has no gradient in w); "
        "false: the paper's single solve",
    )
    max_iter: Annotated[int, Field(ge=1)] = Field(100, description="solver iteration limit, count")
    max_cpu_time: PositiveFloat = Field(0.5, description="solver time limit (IPOPT, SQP), s")
    stale_limit: PositiveFloat = Field(
        0.5,
        description="the robots are stopped while their observed poses are older than this "
        "(a camera that lost their tags), s",
    )
    latency_compensation: bool = Field(
        True,
        description="a late observation (age['frame'] > 0: a camera that lags) is brought "
        "forward to the present before it is used: the robots by (1) under the commands sent "
        "since the frame, the markers and the object by the estimated Jacobian",
    )
    shield: ShieldSettings = ShieldSettings()
    envelop: EnvelopingSettings = EnvelopingSettings()
    transport: TransportSettings = TransportSettings()
    estimator: EstimatorSettings = EstimatorSettings()
    guidance: GuidanceSettings = GuidanceSettings()

    @field_validator("solver")
    @classmethod
    def _solver(cls, v: str) -> str:
        return _registered("solver", v, _backend_names())

    @field_validator("avoidance")
    @classmethod
    def _avoidance(cls, v: str) -> str:
        return _registered("avoidance method", v, _avoidance_names())

    @model_validator(mode="after")
    def _ranges(self) -> ControllerSettings:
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


def _backend_names() -> list[str]:
    from tubeherd.control.mpc.backends import BACKENDS

    return sorted(BACKENDS)


def _avoidance_names() -> list[str]:
    from tubeherd.avoidance import AVOIDANCE

    return sorted(AVOIDANCE)


class Scenario(_Model):
    """A whole mission: world, simulation and controller."""

    schema_version: Literal[1] = Field(description="version of this schema")
    name: str = Field(description="the scenario's name: runs are written under it")
    description: str = Field("", description="one line on what the scenario tests")
    arena: Arena = Arena()
    robots: Robots
    tube: Tube = Tube()
    objects: list[ObjectSpec] = Field(min_length=1, max_length=20, description="the objects")
    obstacles: list[Obstacle] = Field([], max_length=100, description="static obstacles")
    receptacle: Receptacle
    simulation: Simulation = Simulation()
    camera: CameraSettings = CameraSettings()
    controller: ControllerSettings = ControllerSettings()


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a scenario file (for editors and ``tubeherd schema``)."""
    schema = Scenario.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "tubeherd scenario"
    return schema
