"""The MuJoCo world: physical laws and the paper's mechanical assumptions, measured."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from tubeherd.model.geometry import polygon_area
from tubeherd.plants.sim import SimulationDiverged, World
from tubeherd.plants.sim.drive import drive_duration, scripted_command
from tubeherd.plants.sim.world import INERTIA_STEPS
from tubeherd.scenario import load_scenario, parse_scenario

from .conftest import SCENARIOS

G = 9.81


@pytest.fixture(scope="module")
def demo_run():
    """The demo scene under its scripted drive: the tube wraps the L-shaped object and
    drags it into the receptacle. Observations and ground truth at every control step."""
    sc = load_scenario(SCENARIOS / "demo.yaml")
    with World(sc) as world:
        obs = world.reset(0)
        observations, truths = [obs], [world.truth()]
        for _ in range(round(drive_duration() / sc.simulation.control_period)):
            obs = world.step(scripted_command(obs.t))
            observations.append(obs)
            truths.append(world.truth())
    return sc, observations, truths


def test_the_tube_drags_the_object_into_the_receptacle(demo_run):
    sc, observations, truths = demo_run
    start, end = truths[0].object_poses[0, :2], truths[-1].object_poses[0, :2]
    assert np.linalg.norm(end - start) > 0.6  # it was dragged across the arena
    assert sc.receptacle.rect.contains(end)
    assert any(t.contacts["tube_object"] for t in truths)  # by the tube


def test_tube_length_stays_within_one_percent_while_dragging(demo_run):
    sc, _, truths = demo_run
    lengths = np.array([t.tube_length for t in truths])
    assert np.all(np.abs(lengths - sc.tube.length) <= 0.01 * sc.tube.length)


def test_tube_never_penetrates_the_object_by_more_than_1mm(demo_run):
    _, _, truths = demo_run
    assert max(t.penetration for t in truths) < 1e-3
    # Geometrically too: no tube node lies more than 1 mm (plus the tube radius)
    # inside the object's outline.
    _, observations, _ = demo_run
    for obs, tr in zip(observations, truths, strict=True):
        outline = obs.objects[0]
        inside = _signed_depth(tr.tube_nodes, outline)
        assert inside.max() < 1e-3 + 0.003


def _signed_depth(points: np.ndarray, outline: np.ndarray) -> np.ndarray:
    """How far each point lies inside a simple polygon (0 outside)."""
    from matplotlib.path import Path

    inside = Path(outline).contains_points(points)
    a, b = outline, np.roll(outline, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip(np.einsum("nej,ej->ne", ap, ab) / np.einsum("ej,ej->e", ab, ab), 0, 1)
    dist = np.linalg.norm(ap - t[..., None] * ab[None], axis=-1).min(axis=1)
    return np.where(inside, dist, 0.0)


def test_robots_do_not_slide_sideways(demo_run):
    _, _, truths = demo_run
    assert max(t.robot_lateral_speed.max() for t in truths) < 1e-3


def test_markers_are_ordered_and_evenly_spaced_along_the_tube(demo_run):
    sc, observations, truths = demo_run
    for obs, tr in zip(observations[::10], truths[::10], strict=True):
        nodes = tr.tube_nodes
        seg = np.diff(nodes, axis=0)
        length = np.linalg.norm(seg, axis=1)
        s = np.r_[0, np.cumsum(length)]
        arc = []
        for q in obs.markers:  # the marker's foot on the node polyline and its arc length
            t = np.clip(np.einsum("ij,ij->i", q - nodes[:-1], seg) / length**2, 0, 1)
            feet = nodes[:-1] + t[:, None] * seg
            i = int(np.argmin(np.linalg.norm(feet - q, axis=1)))
            assert np.linalg.norm(feet[i] - q) < 1e-9  # on the tube
            arc.append(s[i] + t[i] * length[i])
        assert np.all(np.diff(arc) > 0)  # robot 1 -> robot 2
        expected = s[-1] * np.arange(1, sc.tube.markers + 1) / (sc.tube.markers + 1)
        np.testing.assert_allclose(arc, expected, atol=1e-9)


def _world(base, **changes):
    for path, value in changes.items():
        node = base
        keys = path.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    return World(parse_scenario(base))


def test_an_object_slides_its_coulomb_distance(base):
    # Launched alone at v0 it stops after v0^2 / (2 mu g).
    mu, v0 = 0.3, 0.3
    base["objects"][0].update(pose=[0.5, 0.6, 0.0], friction=mu)
    with _world(base) as world:
        m, d = world.model, world.data
        jnt = m.body_jntadr[world._objects[0]]
        dof = m.jnt_dofadr[jnt]
        x0 = d.qpos[m.jnt_qposadr[jnt]]
        d.qvel[dof] = v0
        for _ in range(40):
            world.step(np.zeros(4))
        x1 = d.qpos[m.jnt_qposadr[jnt]]
        assert abs(d.qvel[dof]) < 1e-3  # it has stopped
    expected = v0**2 / (2 * mu * G)
    assert abs((x1 - x0) - expected) <= 0.15 * expected


def test_a_robot_driven_into_a_wall_stalls_at_it(base):
    # Both robots face the west wall 0.2 m away (the tube bulges behind them) and
    # drive at full speed for 3 s.
    base["robots"]["initial"] = [[0.20, 0.40, math.pi], [0.20, 0.20, math.pi]]
    base["objects"][0]["pose"] = [1.0, 0.4, 0.0]
    with _world(base) as world:
        for _ in range(20):
            obs = world.step([0.15, 0.0, 0.15, 0.0])
        tr = world.truth()
        x_before = obs.robots[:, 0].copy()
        obs = world.step([0.15, 0.0, 0.15, 0.0])
    r_e = 0.04
    # Both stop with their rims at the wall (x = 0): no further progress, no passing.
    assert np.allclose(obs.robots[:, 0], r_e, atol=1e-3)
    assert np.allclose(obs.robots[:, 0], x_before, atol=1e-4)
    assert tr.contacts["robot_wall"] and tr.penetration < 1e-3


def test_turning_in_place_does_not_move_the_tube(base):
    # The rings rotate freely: a robot's heading does not bend the tube.
    with _world(base) as world:
        before = world.observe().markers
        for _ in range(20):  # 3 s at 0.4 rad/s: more than a radian each, opposite ways
            obs = world.step([0.0, 0.4, 0.0, -0.4])
    assert abs(obs.robots[0, 2] - (math.pi / 2 + 1.2)) < 0.05
    assert np.linalg.norm(obs.markers - before, axis=1).max() < 2e-3


def test_a_robot_follows_the_unicycle_model(base):
    # One robot on an arc of radius v / w; compare with eq. (1) integrated exactly.
    base["robots"]["initial"] = [[0.80, 0.20, 1.5708], [0.60, 0.20, 1.5708]]
    v, w, steps = 0.05, 0.2, 20
    with _world(base) as world:
        p0 = world.observe().robots.copy()
        for _ in range(steps):
            obs = world.step([v, w, v, w])
    t = steps * 0.15
    for i in range(2):
        x, y, th = p0[i]
        exact = np.array(
            [
                x + v / w * (math.sin(th + w * t) - math.sin(th)),
                y - v / w * (math.cos(th + w * t) - math.cos(th)),
            ]
        )
        # A few mm of lag from the actuators' spin-up over a 15 cm path.
        assert np.linalg.norm(obs.robots[i, :2] - exact) < 5e-3
        assert abs(obs.robots[i, 2] - (th + w * t)) < 0.02


def test_same_seed_same_rollout_other_seed_other_start():
    sc = load_scenario(SCENARIOS / "demo.yaml")

    def rollout(seed):
        with World(sc) as world:
            obs = world.reset(seed)
            out = [np.r_[obs.robots.ravel(), obs.markers.ravel(), obs.objects[0].ravel()]]
            for _ in range(30):
                obs = world.step(scripted_command(obs.t))
                out.append(np.r_[obs.robots.ravel(), obs.markers.ravel(), obs.objects[0].ravel()])
        return np.array(out)

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert np.array_equal(a, b)
    jitter = sc.simulation.start_jitter[0]
    assert 0 < np.abs(a[0, :2] - c[0, :2]).max() <= 2 * jitter + 1e-3


def test_observation_matches_the_scene(base):
    with _world(base) as world:
        obs = world.observe()
    assert obs.robots.shape == (2, 3) and obs.markers.shape == (3, 2)
    # The outline is the object's square, sampled every 1 cm or closer.
    outline = obs.objects[0]
    assert polygon_area(outline) == pytest.approx(0.06 * 0.06, rel=1e-6)
    assert np.linalg.norm(np.diff(outline, axis=0), axis=1).max() <= 0.01 + 1e-9
    # Before any motion the tube bulges behind the robots (to the left of 1 -> 2).
    chi1, chi2 = obs.robots[:, :2]
    left = np.array([-(chi2 - chi1)[1], (chi2 - chi1)[0]])
    assert np.all((obs.markers - (chi1 + chi2) / 2) @ left > 0)


def test_divergence_raises_a_clear_error(base, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working folder
    with _world(base) as world:
        world.data.qvel[:] = 1e12
        with pytest.raises(SimulationDiverged, match="diverged"):
            world.step(np.zeros(4))


def test_an_inertia_warning_alone_is_recorded_not_a_divergence(base, tmp_path, monkeypatch):
    """MuJoCo 4 raises mjWARN_INERTIA when the flex's M + K solve stops a hair short of its
    tolerance (hard_033: a relative residual of 3e-10, once, and the run went on to
    deliver). The warning is counted as MuJoCo counts it, in its warning statistics: one
    more INERTIA is kept in the truth's warnings; one more bad acceleration still ends
    the run, and so does an INERTIA in INERTIA_STEPS control steps in a row."""
    monkeypatch.chdir(tmp_path)
    inertia = int(mujoco.mjtWarning.mjWARN_INERTIA)
    with _world(base) as world:
        world.data.warning[inertia].number += 1
        world.step(np.zeros(4))
        assert world.truth().warnings == ("mjWARN_INERTIA",)
        world.step(np.zeros(4))
        assert world.truth().warnings == ()
        world.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number += 1
        with pytest.raises(SimulationDiverged, match="mjWARN_BADQACC"):
            world.step(np.zeros(4))
    # one that persists, INERTIA_STEPS control steps in a row, is a divergence
    with _world(base) as world:
        for k in range(INERTIA_STEPS):
            world.data.warning[inertia].number += 1
            if k < INERTIA_STEPS - 1:
                world.step(np.zeros(4))
                assert world.truth().warnings == ("mjWARN_INERTIA",)
        with pytest.raises(SimulationDiverged, match="mjWARN_INERTIA"):
            world.step(np.zeros(4))


def test_commands_are_clipped_to_the_robot_limits(base):
    with _world(base) as world:
        p0 = world.observe().robots.copy()
        obs = world.step([1.0, 0.0, 1.0, 0.0])  # 1 m/s asked; 0.15 m/s is the limit
    moved = np.linalg.norm(obs.robots[:, :2] - p0[:, :2], axis=1)
    assert np.all(moved <= 0.15 * 0.15 + 1e-3)
