"""Extending tubeherd from outside the package: a new avoidance method, a third stage and
a stage controller of one's own, each added here without editing the package (the plant
is in test_plants.py)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance import AVOIDANCE, AvoidanceMethod, register_avoidance
from tubeherd.cli import main
from tubeherd.control import EnvelopingProblem, default_stages
from tubeherd.core import Command, Rect
from tubeherd.runner import DONE, LOG_NAME, read_log, run_mission
from tubeherd.scenario import ControllerSettings, Robots, load_scenario

from .conftest import SCENARIOS


class KeepOut(AvoidanceMethod):
    """A toy method: each obstacle in range is a disc (its centroid, its circumradius),
    and every system point within d_min of the disc pays (1 - gap / d_min)^2."""

    name = "keepout"

    def declare(self, param):
        self._discs = [
            (param(f"c{k}", 2), param(f"R{k}", 1)[0], param(f"on{k}", 1)[0])
            for k in range(self.slots)
        ]

    def residuals(self, points):
        out = []
        for c, R, on in self._discs:
            for h in points:
                gap = ca.sqrt(ca.sumsqr(h - c) + 1e-12) - R
                out.append(on * ca.if_else(gap < self.d_min, 1 - gap / self.d_min, 0.0))
        return out

    def feedback(self, points, obstacles):
        out = []
        for i in self.in_range(points, obstacles)[: self.slots]:
            o = np.asarray(obstacles[i])
            c = o.mean(axis=0)
            out.append((c, float(np.linalg.norm(o - c, axis=1).max())))
        return out

    def values(self, feedback):
        self._check_count(feedback)
        v = {}
        for k in range(self.slots):
            c, R = feedback[k] if k < len(feedback) else (np.zeros(2), 0.0)
            v[f"c{k}"], v[f"R{k}"], v[f"on{k}"] = c, R, float(k < len(feedback))
        return v


@pytest.fixture
def keepout():
    register_avoidance(KeepOut)
    yield KeepOut
    AVOIDANCE.pop("keepout")


def test_a_registered_avoidance_method_is_a_scenario_and_command_line_choice(
    keepout, base, tmp_path
):
    import yaml

    f = tmp_path / "s.yaml"
    base["controller"] = {"avoidance": "keepout"}
    f.write_text(yaml.safe_dump(base))
    assert main(["validate", str(f), "--quiet"]) == 0
    base["controller"] = {"avoidance": "nosuch"}
    f.write_text(yaml.safe_dump(base))
    assert main(["validate", str(f), "--quiet"]) == 2


def test_a_registered_avoidance_method_steers_the_plan_clear(keepout):
    """The plan toward an object behind a box passes the box farther with the new term
    than without it (alpha_o = 0)."""
    ctrl = ControllerSettings(avoidance="keepout", obstacle_slots=1)
    robots_spec = Robots(initial=((0.8, 0.2, 1.57), (0.6, 0.2, 1.57)))
    P = EnvelopingProblem(ctrl, robots_spec, Rect(0.015, 0.015, 1.385, 0.785), 3, solver="ipopt")
    robots = np.array([[0.80, 0.20, 1.5708], [0.60, 0.20, 1.5708]])
    s = np.array([0.25, 0.5, 0.75])
    q = (1 - s)[:, None] * robots[0, :2] + s[:, None] * robots[1, :2] - [0.0, 0.07]
    J = np.hstack([np.kron((1 - s)[:, None], np.eye(2)), np.kron(s[:, None], np.eye(2))])
    box = Rect(0.78, 0.36, 0.86, 0.42).corners()  # in robot 1's way to the object
    points = np.vstack([robots[0, :2], q, robots[1, :2]])
    feedback = P.avoidance.feedback(points, [box])
    assert len(feedback) == 1
    c, R = feedback[0]

    def clearance(weights):
        res = P.solve(robots, q, J, np.array([0.70, 0.62]), 0.05, feedback, weights=weights)
        assert res.success, res.status
        pts = np.concatenate([res.robots[:, :, :2].reshape(-1, 2), res.markers.reshape(-1, 2)])
        return float(np.min(np.linalg.norm(pts - c, axis=1)) - R)

    with_term = clearance(None)
    without = clearance({"alpha_o": 0.0})
    assert with_term > without + 0.02, (with_term, without)


class Retreat:
    """A third stage: after delivery both robots back away for ``periods`` periods."""

    name = "retreat"
    outcome = "retreated"

    def __init__(self, periods: int = 8):
        self.periods, self.n, self.last, self.stats = periods, 0, None, None

    def reset(self):
        self.n = 0

    def step(self, obs):
        self.n += 1
        return Command.of(-0.1, 0.0, -0.1, 0.0)

    def done(self, obs):
        return f"backed away for {self.periods} periods" if self.n >= self.periods else None

    def regress(self, obs):
        return None

    def summary(self):
        return {"periods": self.n}


def test_a_third_stage_runs_after_transport(tmp_path):
    sc = load_scenario(SCENARIOS / "paper" / "fig8b.yaml")
    stages = [*default_stages(sc), Retreat(8)]
    s = run_mission(sc, stages=stages, out_dir=tmp_path).summary
    assert s["success"] and s["outcome"] == "retreated"
    assert [(t["source"], t["target"]) for t in s["transitions"]] == [
        ("envelop", "transport"),
        ("transport", "retreat"),
        ("retreat", DONE),
    ]
    assert s["times"]["retreat_s"] == pytest.approx(8 * sc.simulation.control_period)
    assert s["retreat"] == {"periods": 8}
    _, steps, _ = read_log(tmp_path / LOG_NAME)
    back = [r for r in steps if r["stage"] == "retreat"]
    assert len(back) == 8 and steps[-1]["stage"] == DONE
    r0, r1 = np.asarray(back[0]["robots"]), np.asarray(steps[-1]["robots"])
    heading = np.array([np.cos(r0[:, 2]), np.sin(r0[:, 2])]).T
    backed = -np.sum((r1[:, :2] - r0[:, :2]) * heading, axis=1)
    # 0.1 m/s backwards for 1.2 s, less the drives' start-up and the tube's pull
    assert np.all(backed > 0.08), backed
