"""A camera that lags: the estimator learns from late frames, and a late frame is
brought forward to the present with the commands sent since (the unicycle model (1))
and the estimated Jacobian (2)."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.control.mpc.controller import CommandHistory
from tubeherd.control.stages import default_stages
from tubeherd.model.kinematics import arc_tube_markers
from tubeherd.plants import Latency
from tubeherd.scenario import load_scenario

from .conftest import SCENARIOS
from .test_plants import KinematicPlant


@pytest.fixture(scope="module")
def demo():
    return load_scenario(SCENARIOS / "demo.yaml")


def test_the_history_integrates_each_command_over_its_share_of_the_window():
    """Robot 1 drives straight at 0.1 m/s from t = 0 and at 0.2 m/s from t = 0.15;
    robot 2 turns on the spot at 1 rad/s, then stands. Over [0.1, 0.25): 0.05 s of the
    first command and 0.1 s of the second, exactly."""
    h = CommandHistory()
    h.add(0.0, np.array([0.1, 0.0, 0.0, 1.0]))
    h.add(0.15, np.array([0.2, 0.0, 0.0, 0.0]))
    start = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, np.pi / 2]])
    p = h.robots_at(start, 0.1, 0.25)
    assert p[0] == pytest.approx([0.1 * 0.05 + 0.2 * 0.1, 0.0, 0.0], abs=1e-12)
    assert p[1] == pytest.approx([1.0, 1.0, np.pi / 2 + 1.0 * 0.05], abs=1e-12)
    # before the first command the robots stand
    assert h.robots_at(start, -0.5, 0.0) == pytest.approx(start, abs=0)


def test_the_history_keeps_only_its_last_seconds():
    h = CommandHistory(keep=1.0)
    for k in range(30):
        h.add(0.15 * k, np.full(4, float(k)))
    assert h.sent[0][0] >= 0.15 * 29 - 1.0 and h.sent[-1][1][0] == 29.0


def _run_late(scenario, periods: int, steps: int):
    """The enveloping controller on the kinematic plant seen through ``periods`` of
    latency: per period the true poses and markers at the present, the late frame's,
    and what the controller computed its command from."""
    inner = KinematicPlant(scenario)
    plant = Latency(inner, periods)
    ctrl = default_stages(scenario, until="envelop")[0]
    obs = plant.reset(0)
    rows = []
    for _ in range(steps):
        u = ctrl.step(obs)
        chi = inner.poses[:, :2]
        length = max(scenario.tube.length, np.linalg.norm(chi[0] - chi[1]))
        q_true = arc_tube_markers(chi[0], chi[1], length, scenario.tube.markers)
        rows.append((inner.poses.copy(), q_true, obs, ctrl.seen))
        obs = plant.step(u)
    return ctrl, rows


@pytest.mark.parametrize("periods", [1, 2])
def test_a_late_frame_is_brought_forward_to_the_true_poses(demo, periods):
    """On a plant that is the model (1), the robots brought forward over the frame's age
    are the true present poses to rounding, where the late frame is millimetres off."""
    ctrl, rows = _run_late(demo, periods, 40)
    moving = rows[periods + 2 :]
    late = max(np.abs(obs.robots - true).max() for true, _, obs, _ in moving)
    ahead = max(np.abs(seen.robots - true).max() for true, _, _, seen in moving)
    assert late > 2e-3
    assert ahead < 1e-9
    for _, _, obs, seen in moving:
        assert seen.t == pytest.approx(obs.t + obs.age["frame"], abs=1e-12)
        assert "frame" not in seen.age


def test_the_markers_are_brought_forward_by_the_learnt_jacobian(demo):
    """The markers of a late frame moved by J (psi_now - psi_frame): within a quarter of
    the late frame's error from the true present markers, once the estimator has learnt
    (it learns from late frames: before, a frame with age > 0 taught it nothing)."""
    ctrl, rows = _run_late(demo, 1, 40)
    assert ctrl.estimator.excitation > 0
    later = rows[10:]
    late = np.mean([np.abs(obs.markers - q).max() for _, q, obs, _ in later])
    ahead = np.mean([np.abs(seen.markers - q).max() for _, q, _, seen in later])
    assert late > 2e-3 and ahead < late / 4


def test_the_compensation_can_be_switched_off(demo):
    sc = demo.model_copy(
        update={"controller": demo.controller.model_copy(update={"latency_compensation": False})}
    )
    _, rows = _run_late(sc, 1, 12)
    for _, _, obs, seen in rows:
        assert seen is obs


def test_in_mujoco_one_period_late_is_brought_within_a_millimetre(demo):
    """The MuJoCo world seen one period late (its present observation is the wrapper's
    newest): the late robots are 8 mm off on average (the demo's approach at v_max), the
    robots brought forward 0.1 mm (measured; motor dynamics and contact are not in (1)),
    the markers 8 mm and 0.7 mm. Asserted: a tenth of the late error for the robots, a
    quarter for the markers."""
    from tubeherd.plants.sim import World

    plant = Latency(World(demo), 1)
    ctrl = default_stages(demo, until="envelop")[0]
    obs = plant.reset(0)
    err = []
    try:
        for k in range(40):
            u = ctrl.step(obs)
            now = plant._queue[-1]
            if k > 3:
                err.append(
                    [
                        np.linalg.norm(x.robots[:, :2] - now.robots[:, :2], axis=1).max()
                        for x in (obs, ctrl.seen)
                    ]
                    + [
                        np.nanmax(np.linalg.norm(x.markers - now.markers, axis=1))
                        for x in (obs, ctrl.seen)
                    ]
                )
            obs = plant.step(u)
    finally:
        plant.close()
    late, ahead, late_q, ahead_q = np.mean(err, axis=0)
    assert late > 3e-3 and ahead < late / 10
    assert late_q > 3e-3 and ahead_q < late_q / 4
