"""Plants: the protocol checker, the fault wrappers, and a plant written here (a
kinematic model of the robots and an arc-shaped tube) run through the whole loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tubeherd.core import Command, CommandLimits, Observation, Rect
from tubeherd.model.kinematics import arc_tube_markers, unicycle_step
from tubeherd.plants import (
    ActuationLag,
    CommandClip,
    Latency,
    MarkerDropout,
    ObservationNoise,
    PlantCheckError,
    PlantWrapper,
    check_plant,
    make_plant,
)
from tubeherd.plants.sim import World
from tubeherd.runner import run_mission
from tubeherd.scenario import load_scenario, obstacle_pieces

from .conftest import SCENARIOS


class KinematicPlant:
    """Two unicycles (1) with the tube as an inextensible circular arc between them, the
    object and obstacles static: a plant with no physics engine and no ground truth."""

    def __init__(self, scenario, clip: bool = True, period: float | None = None):
        self.sc = scenario
        self.control_period = period or scenario.simulation.control_period
        self.limits = scenario.robots.limits
        self.clip = clip
        self.obstacles = tuple(p for ob in scenario.obstacles for p in obstacle_pieces(ob))

    def reset(self, seed=0):
        rng = np.random.default_rng(seed)
        self.t = 0.0
        self.poses = np.array(self.sc.robots.initial, dtype=float)
        self.poses[:, :2] += rng.uniform(-0.002, 0.002, (2, 2))
        return self._observe()

    def step(self, command):
        u = np.asarray(command, dtype=float)
        if self.clip:
            u = np.asarray(Command(u).clipped(self.limits))
        self.poses = unicycle_step(self.poses, u, self.control_period)
        self.t += self.control_period
        return self._observe()

    def _observe(self):
        chi = self.poses[:, :2]
        length = max(self.sc.tube.length, np.linalg.norm(chi[0] - chi[1]))
        q = arc_tube_markers(chi[0], chi[1], length, self.sc.tube.markers)
        obj = self.sc.objects[0]
        verts = np.asarray(obj.vertices) + np.asarray(obj.pose[:2])
        return Observation(
            t=self.t,
            robots=self.poses.copy(),
            markers=q,
            objects=(verts,),
            obstacles=self.obstacles,
            receptacle=self.sc.receptacle.rect,
            arena=self.sc.arena.rect,
        )

    def truth(self):
        return None

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@pytest.fixture(scope="module")
def demo():
    return load_scenario(SCENARIOS / "demo.yaml")


# --------------------------------------------------------------------- check_plant


def test_the_mujoco_world_keeps_the_protocol(demo):
    with World(demo) as world:
        check_plant(world, demo)


def test_the_plant_written_here_keeps_the_protocol(demo):
    check_plant(KinematicPlant(demo), demo)


def test_check_plant_finds_a_plant_that_does_not_clip_commands(demo):
    with pytest.raises(PlantCheckError, match="not clipped"):
        check_plant(KinematicPlant(demo, clip=False))


def test_check_plant_finds_a_wrong_clock_and_a_wrong_scene(demo):
    class Late(KinematicPlant):
        def step(self, command):
            obs = super().step(command)
            self.t += 0.01  # each step takes longer than the period it claims
            return obs

    with pytest.raises(PlantCheckError, match="advance the time stamp"):
        check_plant(Late(demo))
    other = demo.model_copy(
        update={"receptacle": demo.receptacle.model_copy(update={"center": (1.0, 0.5)})}
    )
    with pytest.raises(PlantCheckError, match="receptacle"):
        check_plant(KinematicPlant(demo), other)


def test_check_plant_finds_a_plant_that_ignores_the_seed(demo):
    class Unseeded(KinematicPlant):
        def reset(self, seed=0):
            return super().reset(None)  # fresh entropy every time

    with pytest.raises(PlantCheckError, match="same seed"):
        check_plant(Unseeded(demo))


def test_a_wrapper_that_breaks_the_observation_is_caught(demo):
    class Shapeless(PlantWrapper):
        def step(self, command):
            obs = self.plant.step(command)
            return Observation(**{**obs.__dict__, "markers": obs.markers[:2]})

    with pytest.raises(PlantCheckError, match="m odd"):
        check_plant(Shapeless(KinematicPlant(demo)))


# ------------------------------------------------------------------------ wrappers


def _rollout(plant, commands, seed=0):
    out = [plant.reset(seed)]
    out += [plant.step(u) for u in commands]
    return out


def test_observation_noise_has_its_std_independent_per_coordinate_and_is_seeded(demo):
    plant = ObservationNoise(KinematicPlant(demo), std=0.01)
    still = [np.zeros(4)] * 400
    truth = _rollout(KinematicPlant(demo), still)
    noisy = _rollout(plant, still)
    errs = np.array([n.robots[:, :2] - t.robots[:, :2] for n, t in zip(noisy, truth, strict=True)])
    # std of 401 samples of N(0, 0.01): within 10 % at 4.5 sigma of its estimator
    np.testing.assert_allclose(errs.std(axis=0), 0.01, rtol=0.1)
    assert abs(np.corrcoef(errs[:, 0, 0], errs[:, 1, 0])[0, 1]) < 0.2
    headings = np.array(
        [n.robots[:, 2] - t.robots[:, 2] for n, t in zip(noisy, truth, strict=True)]
    )
    assert np.all(headings == 0)
    m_err = np.array([n.markers - t.markers for n, t in zip(noisy, truth, strict=True)])
    np.testing.assert_allclose(m_err.std(axis=0), 0.01, rtol=0.1)
    again = _rollout(plant, still)
    assert all(np.array_equal(a.markers, b.markers) for a, b in zip(noisy, again, strict=True))
    other = _rollout(plant, still, seed=1)
    assert not np.array_equal(noisy[5].markers, other[5].markers)


def test_marker_dropout_hides_markers_at_its_rate(demo):
    plant = MarkerDropout(KinematicPlant(demo), p=0.3)
    obs = _rollout(plant, [np.zeros(4)] * 999)
    lost = np.array([np.isnan(o.markers[:, 0]) for o in obs])
    # 3000 Bernoulli(0.3) draws: std of the rate 0.0084; 4 sigma
    assert lost.mean() == pytest.approx(0.3, abs=0.034)
    assert np.array_equal(np.isnan(obs[3].markers[:, 1]), lost[3])  # whole rows


def test_latency_gives_the_observation_of_k_periods_ago(demo):
    cmds = [np.array([0.1, 0.2, 0.1, -0.1])] * 6
    now = _rollout(KinematicPlant(demo), cmds)
    late = _rollout(Latency(KinematicPlant(demo), periods=2), cmds)
    for k in range(len(now)):
        np.testing.assert_array_equal(late[k].robots, now[max(k - 2, 0)].robots)
        assert late[k].t == now[max(k - 2, 0)].t
    assert late[5].age["robots"] == pytest.approx(2 * demo.simulation.control_period)


def test_command_clip_holds_the_box_and_the_accelerations(demo):
    seen = []

    class Spy(KinematicPlant):
        def step(self, command):
            seen.append(np.asarray(command, dtype=float))
            return super().step(command)

    limits = CommandLimits(v_max=0.15, w_max=0.4, a_max=0.2, alpha_max=1.0)
    plant = CommandClip(Spy(demo), limits)
    _rollout(plant, [np.array([1.0, -3.0, 0.05, np.nan])] * 5)
    dt = demo.simulation.control_period
    u = np.array(seen)
    assert np.all(np.abs(u[:, [0, 2]]) <= 0.15) and np.all(np.abs(u[:, [1, 3]]) <= 0.4)
    # a NaN anywhere is a stop, and from rest each period changes v by at most a_max dt
    np.testing.assert_allclose(u[:, 0], 0.0)
    plant = CommandClip(Spy(demo), limits)
    seen.clear()
    _rollout(plant, [np.array([1.0, -3.0, 0.05, 0.0])] * 5)
    u = np.array(seen)
    np.testing.assert_allclose(u[:, 0], np.minimum(0.2 * dt * np.arange(1, 6), 0.15))
    np.testing.assert_allclose(u[:, 1], np.maximum(-1.0 * dt * np.arange(1, 6), -0.4))


def test_actuation_lag_is_a_first_order_step_response(demo):
    seen = []

    class Spy(KinematicPlant):
        def step(self, command):
            seen.append(np.asarray(command, dtype=float).copy())
            return super().step(command)

    tau, dt = 0.3, demo.simulation.control_period
    _rollout(ActuationLag(Spy(demo), tau), [np.array([0.1, 0.0, 0.1, 0.0])] * 8)
    k = np.arange(1, 9)
    np.testing.assert_allclose(np.array(seen)[:, 0], 0.1 * (1 - np.exp(-k * dt / tau)), rtol=1e-12)


def test_make_plant_stacks_the_scenario_faults(demo):
    sc = demo.model_copy(
        update={
            "simulation": demo.simulation.model_copy(
                update={"observation_noise": 0.002, "marker_dropout": 0.1, "latency": 1}
            )
        }
    )
    plant = make_plant(sc)
    kinds = []
    p = plant
    while isinstance(p, PlantWrapper):
        kinds.append(type(p).__name__)
        p = p.plant
    assert kinds == ["Latency", "MarkerDropout", "ObservationNoise"] and isinstance(p, World)
    check_plant(plant, sc, noise=0.002)
    plant.close()


# ------------------------------------------------------------- a new plant in the loop


def test_a_plant_written_here_runs_a_mission_without_ground_truth(demo, tmp_path):
    sc = demo.model_copy(
        update={"simulation": demo.simulation.model_copy(update={"time_limit": 6.0})}
    )
    plant = KinematicPlant(sc)
    result = run_mission(sc, plant=plant, out_dir=tmp_path, until="envelop")
    s = result.summary
    assert s["ground_truth"] is False and "no ground truth" in s["note"]
    assert s["clearance"] == {"min_obstacle_m": None, "min_wall_m": None}
    assert s["envelop"]["object_contact"] is None
    # The controller drove the kinematic robots toward the object: p_v came closer to p_t.
    first = np.linalg.norm(
        np.asarray(plant.sc.robots.initial)[:, :2].mean(0) - sc.objects[0].pose[:2]
    )
    assert s["envelop"]["final_distance_m"] < first - 0.05
    assert s["solver"]["n_solves"] > 0
    assert math.isfinite(s["times"]["envelop_s"])


def test_run_mission_leaves_a_plant_passed_in_open(demo):
    closed = []

    class Tracked(KinematicPlant):
        def close(self):
            closed.append(True)

    sc = demo.model_copy(
        update={"simulation": demo.simulation.model_copy(update={"time_limit": 0.3})}
    )
    run_mission(sc, plant=Tracked(sc), until="envelop")
    assert closed == []


def test_rect_shrunk():
    assert Rect(0, 0, 1, 2).shrunk(0.1) == Rect(0.1, 0.1, 0.9, 1.9)
