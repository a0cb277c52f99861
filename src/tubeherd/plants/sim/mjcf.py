"""MJCF of a scenario, generated in code (no XML file per scenario).

The model (MuJoCo 4.0; the settings below were measured on this project's machines):

* Robots: bodies on world-aligned slide-x, slide-y and yaw-hinge joints, held
  above the floor, with three force-limited velocity actuators on a site at the
  centre: forward speed v, yaw rate w (eq. 1), and a stiff lateral actuator that
  holds the sideways speed at zero (the wheels' no-slip constraint). Against a
  wall the traction force saturates and the robot stalls.
* Tube: a 1-D ``flexcomp`` elastic rod (discrete elastic rod bending, edge
  equalities for inextensibility) with planar (``dof="2d"``) nodes, defined
  straight from robot 1 along chi_2 - chi_1 so that its rest shape is straight;
  ``World.reset`` bends it into the starting arc. Each end is tied to its robot
  by a ``connect`` equality at the robot's centre: a point constraint, so the
  tube end rotates freely (the paper's ring) and a robot's heading does not bend
  it. The tube's floor friction is modelled as viscous damping of the nodes.
* Objects: free bodies on the floor, one mesh prism per convex piece of the
  outline; sliding friction is Coulomb (elliptic cones).
* Walls and obstacles: static boxes.

Contact bits: 1 tube, 2 robots, 4 walls and obstacles, 8 objects, 16 floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tubeherd.model.geometry import convex_decomposition, polygon_area
from tubeherd.scenario.checks import object_polygon, obstacle_pieces
from tubeherd.scenario.schema import Scenario

TUBE, ROBOT, STATIC, OBJECT, FLOOR = 1, 2, 4, 8, 16
ROBOT_Z = 0.03  # height of the robots' centre, m
ROBOT_HALF_HEIGHT = 0.02
TUBE_Z = 0.01  # height of the tube's axis above the floor, m
WALL_HEIGHT = 0.06
DRIVE_MASS = 0.8  # reflected inertia of the wheels and gearboxes on each slide joint, kg
DRIVE_INERTIA = 2e-3  # and on the yaw joint, kg m^2


@dataclass
class ModelLayout:
    """Names and straight rest geometry that ``World`` needs to map MuJoCo state."""

    xml: str
    n_nodes: int
    tube_origin: np.ndarray  # chi_1 at build time, where node 0 lies
    tube_direction: np.ndarray  # unit vector of the straight rest tube
    robot2_rest: np.ndarray  # position of robot 2's body at qpos0
    object_pieces: list[list[np.ndarray]] = field(default_factory=list)  # in the object frame
    obstacle_pieces: list[np.ndarray] = field(default_factory=list)  # world frame, convex


def _f(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _yaw_quat(theta: float) -> str:
    return _f(math.cos(theta / 2), 0, 0, math.sin(theta / 2))


def build(sc: Scenario) -> ModelLayout:
    """The MJCF of scenario ``sc`` and the layout that goes with it."""
    rb, tube, sim = sc.robots, sc.tube, sc.simulation
    arena = sc.arena
    chi1 = np.array(rb.initial[0][:2])
    chi2 = np.array(rb.initial[1][:2])
    e = (chi2 - chi1) / np.linalg.norm(chi2 - chi1)
    n = tube.segments
    seg = tube.length / n
    rest = chi1 + np.outer(np.arange(n + 1) * seg, e)
    robot2_rest = rest[-1]

    assets: list[str] = []
    bodies: list[str] = []
    statics: list[str] = []

    # Floor and walls; inner faces of the walls on the arena's edges.
    W, H, t = arena.width, arena.height, arena.wall_thickness
    statics.append(
        f'<geom name="floor" type="plane" pos="{_f(W / 2, H / 2, 0)}" size="{_f(W, H, 0.1)}" '
        f'contype="{FLOOR}" conaffinity="0" friction="{sim.floor_friction} 0.005 0.0001" '
        f'rgba="0.92 0.92 0.9 1"/>'
    )
    walls = {
        "wall_south": (W / 2, -t / 2, W / 2 + t, t / 2),
        "wall_north": (W / 2, H + t / 2, W / 2 + t, t / 2),
        "wall_west": (-t / 2, H / 2, t / 2, H / 2 + t),
        "wall_east": (W + t / 2, H / 2, t / 2, H / 2 + t),
    }
    for name, (x, y, hx, hy) in walls.items():
        statics.append(
            f'<geom name="{name}" type="box" pos="{_f(x, y, WALL_HEIGHT / 2)}" '
            f'size="{_f(hx, hy, WALL_HEIGHT / 2)}" contype="{STATIC}" conaffinity="0" '
            f'rgba="0.3 0.3 0.3 1"/>'
        )

    # Obstacles: each convex piece a static box.
    pieces_world: list[np.ndarray] = []
    for k, ob in enumerate(sc.obstacles):
        for p_i, piece in enumerate(obstacle_pieces(ob)):
            pieces_world.append(piece)
            c = piece.mean(axis=0)
            ex = piece[1] - piece[0]
            ey = piece[3] - piece[0]
            ang = math.atan2(ex[1], ex[0])
            statics.append(
                f'<geom name="obstacle_{k}_{p_i}" type="box" pos="{_f(c[0], c[1], WALL_HEIGHT / 2)}" '
                f'quat="{_yaw_quat(ang)}" size="{_f(np.linalg.norm(ex) / 2, np.linalg.norm(ey) / 2, WALL_HEIGHT / 2)}" '
                f'contype="{STATIC}" conaffinity="0" rgba="0.5 0.5 0.5 1"/>'
            )

    # Robots, heading 0 at qpos0 (World.reset sets the yaw joints). Robot 2's body rests
    # at the straight tube's far end at qpos0.
    for i, pos in enumerate((chi1, robot2_rest)):
        name = f"robot{i + 1}"
        bodies.append(
            f'<body name="{name}" pos="{_f(pos[0], pos[1], ROBOT_Z)}">'
            f'<joint name="{name}_x" type="slide" axis="1 0 0" armature="{DRIVE_MASS}"/>'
            f'<joint name="{name}_y" type="slide" axis="0 1 0" armature="{DRIVE_MASS}"/>'
            f'<joint name="{name}_yaw" type="hinge" axis="0 0 1" armature="{DRIVE_INERTIA}"/>'
            f'<geom name="{name}" type="cylinder" size="{_f(rb.radius, ROBOT_HALF_HEIGHT)}" '
            f'mass="{rb.mass}" contype="{ROBOT}" conaffinity="{ROBOT | STATIC | OBJECT}" '
            f'rgba="{"0.1 0.45 0.8 1" if i == 0 else "0.1 0.6 0.3 1"}"/>'
            f'<site name="{name}"/>'
            f"</body>"
        )

    # Objects: mesh prisms, one per convex piece, with a density that gives the mass.
    object_pieces_local: list[list[np.ndarray]] = []
    for k, obj in enumerate(sc.objects):
        local = object_polygon(obj.model_copy(update={"pose": (0.0, 0.0, 0.0)}))
        parts = convex_decomposition(local)
        object_pieces_local.append(parts)
        area = abs(polygon_area(local))
        density = obj.mass / (area * obj.height)
        x, y, th = obj.pose
        geoms = []
        for p_i, part in enumerate(parts):
            hz = obj.height / 2
            verts = np.vstack(
                [np.c_[part, -hz * np.ones(len(part))], np.c_[part, hz * np.ones(len(part))]]
            )
            mesh = f"object_{k}_{p_i}"
            assets.append(f'<mesh name="{mesh}" vertex="{_f(*verts.ravel())}"/>')
            geoms.append(
                f'<geom name="{mesh}" type="mesh" mesh="{mesh}" density="{density:.6g}" '
                f'friction="{obj.friction} 0.005 0.0001" contype="{OBJECT}" '
                f'conaffinity="{TUBE | ROBOT | STATIC | OBJECT | FLOOR}" rgba="0.95 0.55 0.1 1"/>'
            )
        bodies.append(
            f'<body name="object_{k}" pos="{_f(x, y, obj.height / 2 + 1e-4)}" quat="{_yaw_quat(th)}">'
            f'<freejoint name="object_{k}"/>{"".join(geoms)}</body>'
        )

    # The tube: straight rest shape from robot 1 towards robot 2.
    points = _f(*np.c_[rest, TUBE_Z * np.ones(n + 1)].ravel())
    elements = " ".join(f"{i} {i + 1}" for i in range(n))
    radius = tube.outer_diameter / 2
    tube_xml = (
        f'<flexcomp name="tube" type="direct" dim="1" dof="2d" point="{points}" '
        f'element="{elements}" radius="{radius:.6g}" mass="{tube.mass}" rgba="0.85 0.85 0.95 1">'
        f'<contact contype="{TUBE}" conaffinity="{STATIC | OBJECT}" selfcollide="none" '
        f'friction="{tube.friction} 0.005 0.0001" solref="0.004 1"/>'
        f'<edge equality="true" solref="0.001 1" solimp="0.99 0.999 0.001"/>'
        f'<elasticity young="{tube.young_modulus:.6g}" poisson="0.3" damping="{tube.damping}"/>'
        f"</flexcomp>"
    )

    # Actuators at each robot's site: forward speed, lateral no-slip, yaw rate. The
    # forward and yaw gains keep kv dt / inertia <= 0.5 with the drives' reflected
    # inertia, so they stay stable when their force limit clips them (the implicit
    # treatment of the damping does not survive the clipping: a stiffer yaw gain made a
    # robot spin at 0.85 rad/s when asked for 0.15). The lateral one never clips.
    m_eff = rb.mass + DRIVE_MASS
    i_eff = 0.5 * rb.mass * rb.radius**2 + DRIVE_INERTIA
    dt = sim.timestep
    acts = []
    for i in (1, 2):
        s = f"robot{i}"
        f_max = rb.max_force
        acts.append(
            f'<velocity name="{s}_v" site="{s}" gear="1 0 0 0 0 0" kv="{0.5 * m_eff / dt:.6g}" '
            f'ctrlrange="{_f(-rb.v_max, rb.v_max)}" '
            f'forcelimited="true" forcerange="{_f(-f_max, f_max)}"/>'
            f'<velocity name="{s}_lateral" site="{s}" gear="0 1 0 0 0 0" kv="{rb.mass * 5e4:.6g}" '
            f'forcelimited="true" forcerange="{_f(-25 * f_max, 25 * f_max)}"/>'
            f'<velocity name="{s}_w" site="{s}" gear="0 0 0 0 0 1" kv="{0.5 * i_eff / dt:.6g}" '
            f'ctrlrange="{_f(-rb.w_max, rb.w_max)}" '
            f'forcelimited="true" forcerange="{_f(-f_max * rb.radius, f_max * rb.radius)}"/>'
        )

    xml = f"""<mujoco model="{_escape(sc.name)}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{sim.timestep}" integrator="discrete" solver="Newton" cone="elliptic"
          iterations="50" tolerance="1e-10"/>
  <size memory="20M"/>
  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <equality solref="0.001 1" solimp="0.99 0.999 0.001"/>
  </default>
  <asset>{"".join(assets)}</asset>
  <worldbody>
    {"".join(statics)}
    {"".join(bodies)}
    {tube_xml}
  </worldbody>
  <equality>
    <connect name="ring1" body1="robot1" body2="tube_0" anchor="{_f(0, 0, TUBE_Z - ROBOT_Z)}"/>
    <connect name="ring2" body1="robot2" body2="tube_{n}" anchor="{_f(0, 0, TUBE_Z - ROBOT_Z)}"/>
  </equality>
  <actuator>{"".join(acts)}</actuator>
</mujoco>"""
    return ModelLayout(
        xml=xml,
        n_nodes=n + 1,
        tube_origin=chi1,
        tube_direction=e,
        robot2_rest=robot2_rest,
        object_pieces=object_pieces_local,
        obstacle_pieces=pieces_world,
    )


def node_damping(sc: Scenario) -> float:
    """Viscous damping of each tube node's slide joints (N s/m) standing for the tube's
    friction on the floor: mu m_node g per 1 cm/s of sliding."""
    node_mass = sc.tube.mass / (sc.tube.segments + 1)
    return sc.tube.friction * node_mass * 9.81 / 0.01


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
