"""The nudge out of a standstill (tubeherd.control.stages.nudge): a straight move of the
whole system toward the carrot, planned clear of walls, obstacles and the object, and
driven by the draw's unicycle law."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.control.stages import nudge
from tubeherd.control.stages.nudge import Nudger, plan_nudge
from tubeherd.core import Rect
from tubeherd.planning.grid import clearance

ARENA = Rect(0.0, 0.0, 1.4, 0.8)
R_E = 0.04
#: the robots stand across a 0.22 m gap between two boxes, each rim 1 cm from one; the
#: tube bulges to +x
CHI = np.array([[0.70, 0.45], [0.70, 0.31]])
MARKERS = np.array([[0.76, 0.42], [0.78, 0.38], [0.76, 0.34]])
ABOVE = np.array([[0.60, 0.50], [0.80, 0.50], [0.80, 0.60], [0.60, 0.60]])
BELOW = np.array([[0.60, 0.16], [0.80, 0.16], [0.80, 0.26], [0.60, 0.26]])


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def way_clearances(plan, pieces):
    """The least rim clearance and the least tube clearance along the plan's way,
    sampled every 2 mm (finer than the planner's 5 mm)."""
    s = np.linspace(0.0, plan.length, int(plan.length / 0.002) + 1)[:, None, None]
    rims = clearance((CHI[None] + s * plan.u).reshape(-1, 2), ARENA, pieces).min() - R_E
    loop = np.vstack([CHI[0], MARKERS, CHI[1]])
    k = np.linspace(0.0, 1.0, 41)[:, None]
    tube = np.vstack([a + k * (b - a) for a, b in zip(loop[:-1], loop[1:], strict=True)])
    tubes = clearance((tube[None] + s * plan.u).reshape(-1, 2), ARENA, pieces).min()
    return rims, tubes


def test_the_nudge_leaves_the_gap_toward_the_carrot():
    goal = np.array([0.30, 0.38])
    plan = plan_nudge(CHI, MARKERS, goal, ARENA, [ABOVE, BELOW], R_E)
    assert plan is not None
    way = (goal - CHI.mean(axis=0)) / np.linalg.norm(goal - CHI.mean(axis=0))
    # straight out of the gap, the whole length: the way is -x, and -x keeps both rims
    # the 1 cm they have
    assert plan.u == pytest.approx([-1.0, 0.0], abs=1e-12)
    assert plan.length == max(nudge.LENGTHS)
    assert plan.u @ way >= nudge.LEAST_PROGRESS
    assert plan.end == pytest.approx(CHI + plan.length * plan.u, abs=1e-12)
    rims, tubes = way_clearances(plan, [ABOVE, BELOW])
    assert rims >= nudge.ROOM - 1e-3 and rims == pytest.approx(0.01, abs=1e-3)
    assert tubes >= nudge.TUBE_ROOM - 1e-3


def test_a_shorter_nudge_where_the_long_one_has_no_room():
    """A box 0.10 m to the left of the robots' rims: the 0.12 m move would bring them
    within 4 mm of it, 0.08 m leaves them 2 cm (the 0.05 m one more)."""
    left = box(0.44, 0.28, 0.54, 0.48)
    goal = np.array([0.30, 0.38])
    plan = plan_nudge(CHI, MARKERS, goal, ARENA, [ABOVE, BELOW, left], R_E)
    assert plan is not None
    rims, tubes = way_clearances(plan, [ABOVE, BELOW, left])
    assert rims >= nudge.ROOM - 1e-3 and tubes >= nudge.TUBE_ROOM - 1e-3
    # straight on (-x) only 0.08 m fits; a slanted 0.12 m move makes less progress
    assert plan.u == pytest.approx([-1.0, 0.0], abs=1e-12)
    assert plan.length == pytest.approx(0.08)


def test_no_nudge_where_every_way_toward_the_carrot_is_blocked():
    """A wall of a box 1 cm beyond the robots' rims on the carrot's side, across the
    gap: every direction within arccos(0.3) of the way meets it within 5 cm."""
    left = box(0.60, 0.10, 0.65, 0.70)
    plan = plan_nudge(CHI, MARKERS, np.array([0.30, 0.38]), ARENA, [ABOVE, BELOW, left], R_E)
    assert plan is None
    # the other way is free: with the carrot behind, it moves
    assert plan_nudge(CHI, MARKERS, np.array([1.2, 0.38]), ARENA, [ABOVE, BELOW, left], R_E)


def test_the_tube_keeps_its_room(monkeypatch):
    """A post 2 cm beyond the tube's middle marker, in the tube's way but not the
    robots': no nudge toward the carrot beyond it, though the robots' rims alone would
    allow one."""
    post = box(0.80, 0.36, 0.83, 0.40)
    goal = np.array([1.2, 0.38])
    assert plan_nudge(CHI, MARKERS, goal, ARENA, [ABOVE, BELOW, post], R_E) is None
    free = plan_nudge(CHI, MARKERS, goal, ARENA, [ABOVE, BELOW], R_E)
    assert free is not None and free.u == pytest.approx([1.0, 0.0], abs=1e-12)
    monkeypatch.setattr(nudge, "TUBE_ROOM", 0.0)
    robots_only = plan_nudge(CHI, MARKERS, goal, ARENA, [ABOVE, BELOW, post], R_E)
    assert robots_only is not None
    rims, _ = way_clearances(robots_only, [ABOVE, BELOW, post])
    assert rims >= nudge.ROOM - 1e-3


def unicycle(poses: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """(1) integrated exactly for constant inputs over dt."""
    out = poses.copy()
    for i in range(2):
        v, w = u[2 * i], u[2 * i + 1]
        x, y, th = poses[i]
        if abs(w) < 1e-9:
            out[i] = [x + v * dt * np.cos(th), y + v * dt * np.sin(th), th]
        else:
            out[i] = [
                x + v / w * (np.sin(th + w * dt) - np.sin(th)),
                y - v / w * (np.cos(th + w * dt) - np.cos(th)),
                th + w * dt,
            ]
    return out


def test_the_nudger_brings_both_robots_to_their_ends():
    plan = plan_nudge(CHI, MARKERS, np.array([0.30, 0.38]), ARENA, [ABOVE, BELOW], R_E)
    poses = np.array([[*CHI[0], np.pi / 2], [*CHI[1], 0.3]])  # one across, one slanted
    driver, t, dt = Nudger(plan, 0.0, 0.075, 0.4), 0.0, 0.15
    while not driver.done:
        poses = unicycle(poses, driver.command(t, poses), dt)
        t += dt
        assert t < plan.length / 0.075 + 10.0 + dt
    assert not driver.held
    assert np.linalg.norm(poses[:, :2] - plan.end, axis=1).max() < 0.005
    # turned on the spot first (either way), then straight: the speed bound holds
    assert t >= plan.length / 0.075


def test_the_nudger_stops_when_held():
    """Robots that do not move under its commands (held by an obstacle or the tube):
    done at 4 s (still for the last 2 of them), marked held, with a stop."""
    plan = plan_nudge(CHI, MARKERS, np.array([0.30, 0.38]), ARENA, [ABOVE, BELOW], R_E)
    poses = np.array([[*CHI[0], np.pi], [*CHI[1], np.pi]])
    driver, t = Nudger(plan, 10.0, 0.075, 0.4), 10.0
    while not driver.done:
        u = driver.command(t, poses)
        t += 0.15
    assert driver.held and np.all(u == 0.0)
    assert 14.0 <= t <= 14.0 + 0.3
