"""The closed loop: supervisor, controllers in the MuJoCo world, run log, summary, replay."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from tubeherd.cli import main
from tubeherd.control import TransportController
from tubeherd.core import Observation, Rect
from tubeherd.runner import DONE, LOG_NAME, SUMMARY_NAME, Supervisor, read_log, run_mission
from tubeherd.scenario import load_scenario, parse_scenario
from tubeherd.viz.report import make_figures

from .conftest import SCENARIOS

ARENA = Rect(0.0, 0.0, 1.4, 0.8)
RECEPTACLE = Rect(0.025, 0.525, 0.275, 0.775)


def _obs(p_t, t=0.0) -> Observation:
    """Robots at (0.6, 0.4) and (0.8, 0.4) facing -y, the tube bulging up (+y) to
    (0.7, 0.5); a small square object at p_t."""
    sq = np.array([[-0.02, -0.02], [0.02, -0.02], [0.02, 0.02], [-0.02, 0.02]]) + p_t
    return Observation(
        t=t,
        robots=np.array([[0.6, 0.4, -math.pi / 2], [0.8, 0.4, -math.pi / 2]]),
        markers=np.array([[0.63, 0.47], [0.70, 0.50], [0.77, 0.47]]),
        objects=(sq,),
        obstacles=(),
        receptacle=RECEPTACLE,
        arena=ARENA,
    )


class _Stage:
    """A stage of a table for the supervisor's tests: done or regressing on cue."""

    outcome = "finished"

    def __init__(self, name: str):
        self.name, self.finish, self.back = name, False, None

    def done(self, obs):
        return "cue" if self.finish else None

    def regress(self, obs):
        return self.back


def test_supervisor_walks_the_stage_table_and_goes_back_when_told():
    a, b, c = _Stage("a"), _Stage("b"), _Stage("c")
    stages = {"a": a, "b": b, "c": c}
    sup = Supervisor(["a", "b", "c"])
    obs = _obs(np.array([0.7, 0.45]))
    assert sup.update(obs, stages) == "a"
    a.finish = True
    assert sup.update(_obs(obs.robots[0, :2], 1.0), stages) == "b"
    b.back = ("a", "lost it")
    assert sup.update(obs, stages) == "a"  # back to a stage earlier in the table
    b.back = None
    assert sup.update(obs, stages) == "b"
    b.finish = c.finish = True
    assert sup.update(obs, stages) == "c"
    assert sup.update(obs, stages) == DONE
    assert [(t.source, t.target, t.reason) for t in sup.transitions] == [
        ("a", "b", "cue"),
        ("b", "a", "lost it"),
        ("a", "b", "cue"),
        ("b", "c", "cue"),
        ("c", DONE, "cue"),
    ]
    assert sup.transitions[0].t == 1.0


def test_supervisor_refuses_a_way_forward_disguised_as_a_way_back():
    a, b = _Stage("a"), _Stage("b")
    a.back = ("b", "skip")
    with pytest.raises(ValueError, match="not an earlier stage"):
        Supervisor(["a", "b"]).update(_obs(np.zeros(2)), {"a": a, "b": b})
    with pytest.raises(ValueError, match="distinct"):
        Supervisor(["a", "a"])


@pytest.fixture(scope="module")
def transport():
    return TransportController(load_scenario(SCENARIOS / "paper" / "fig8b.yaml"))


def test_transport_is_done_when_p_t_is_in_the_receptacle(transport):
    inside_loop = np.array([0.7, 0.45])
    assert transport.done(_obs(inside_loop)) is None
    assert transport.done(_obs(RECEPTACLE.center, 9.0)) == "p_t inside the receptacle"


def test_transport_goes_back_to_enveloping_when_the_object_escapes(transport):
    transport.reset()
    patience = transport.settings.escape_patience
    assert patience == 3
    escaped = np.array([0.7, 0.2])  # 0.2 m beyond the robots' line, outside the loop
    assert transport.regress(_obs(escaped)) is None
    assert transport.regress(_obs(escaped)) is None
    assert transport.regress(_obs(np.array([0.7, 0.45]))) is None  # back in: count resets
    for _ in range(patience - 1):
        assert transport.regress(_obs(escaped)) is None
    assert transport.regress(_obs(escaped, 5.0)) == ("envelop", "the object left the tube's loop")
    assert transport.regress(_obs(escaped)) is None  # the count starts again


def test_transport_can_wait_for_the_whole_object():
    sc = load_scenario(SCENARIOS / "demo.yaml")
    assert sc.simulation.delivered_when == "object_inside"
    ctrl = TransportController(sc)
    # p_t 1 cm inside the receptacle's right edge, the 4 cm square half out.
    edge = np.array([RECEPTACLE.xmax - 0.01, RECEPTACLE.center[1]])
    assert ctrl.done(_obs(edge)) is None
    assert ctrl.done(_obs(edge - [0.02, 0.0])) == "the whole object inside the receptacle"


@pytest.fixture(scope="module")
def fig8b_mission(tmp_path_factory):
    """The whole fig8b mission: a few seconds of wall time."""
    out = tmp_path_factory.mktemp("fig8b")
    sc = load_scenario(SCENARIOS / "paper" / "fig8b.yaml")
    result = run_mission(sc, seed=0, out_dir=out, scenario_path="fig8b.yaml")
    return sc, out, result.summary


def test_fig8b_is_enveloped_without_contact_and_delivered(fig8b_mission):
    sc, _, s = fig8b_mission
    assert s["success"] and s["outcome"] == "delivered"
    e = s["envelop"]
    assert e["final_distance_m"] <= sc.controller.envelop.done_distance
    assert e["final_theta_rad"] <= sc.controller.envelop.done_theta
    assert not e["object_contact"] and e["min_object_clearance_m"] > 0
    lo, hi = sc.controller.robot_distance
    assert lo - 0.005 <= s["robot_distance_m"]["min"] and s["robot_distance_m"]["max"] <= hi + 0.005
    assert s["transport"]["in_receptacle"]
    assert sc.receptacle.rect.contains(np.array(s["transport"]["object_final_xy"]))
    assert s["clearance"]["min_wall_m"] > 0


def test_fig8b_regression(fig8b_mission):
    # Stored reference (fatrop, seed 0): enveloping 3.45 s, transport 4.35 s; over the
    # tuning of this session they ranged 3.4-3.6 s and 4.2-4.7 s. A change of the
    # controller, the estimator or the physics that moves them further must be looked at.
    _, _, s = fig8b_mission
    assert s["times"]["envelop_s"] == pytest.approx(3.45, abs=0.6)
    assert s["times"]["transport_s"] == pytest.approx(4.35, abs=1.2)
    # Measured: tube error p95 0.020 m, object error p50 0.006 m; the bounds are 2x that.
    pe = s["prediction_error"]
    assert pe["tube_sum_m_p95"] < 0.04
    assert pe["object_m_p50"] < 0.012


def test_summary_has_every_key_of_the_design_note(fig8b_mission):
    _, out, s = fig8b_mission
    on_disk = json.loads((out / SUMMARY_NAME).read_text())
    assert on_disk["outcome"] == s["outcome"]
    for key in ("scenario", "avoidance", "seed", "success", "outcome"):
        assert key in on_disk
    expected = {
        "times": {"envelop_s", "transport_s", "total_s", "wall_s"},
        "envelop": {"final_distance_m", "final_theta_rad", "min_object_clearance_m"},
        "transport": {"object_final_xy", "in_receptacle"},
        "clearance": {"min_obstacle_m", "min_wall_m"},
        "solver": {"n_solves", "median_ms", "p95_ms", "max_ms", "failures", "fallbacks"},
        "prediction_error": {"tube_sum_m_p50", "tube_sum_m_p95", "object_m_p50", "object_m_p95"},
    }
    for group, keys in expected.items():
        assert keys <= set(on_disk[group]), group


def test_the_log_holds_every_step_and_the_stage_transitions(fig8b_mission):
    sc, out, s = fig8b_mission
    header, steps, end = read_log(out / LOG_NAME)
    assert header["scenario"]["name"] == "fig8b" and end["summary"]["outcome"] == "delivered"
    t = np.array([r["t"] for r in steps])
    assert np.allclose(np.diff(t), sc.simulation.control_period, atol=1e-9)
    stages = [r["stage"] for r in steps]
    assert stages[0] == "envelop" and stages[-1] == DONE and "transport" in stages
    solved = [r for r in steps if r.get("solver", {}).get("solved")]
    assert len(solved) == s["solver"]["n_solves"] - s["solver"]["retries"]
    for r in solved:
        if r["solver"]["fallback"] not in ("plan", "stop"):  # a result was accepted
            assert {"status", "iterations", "solve_time_s", "costs"} <= set(r["solver"])


def test_replay_reproduces_the_figures_from_the_log(fig8b_mission, tmp_path):
    _, out, _ = fig8b_mission
    first = make_figures(out / LOG_NAME, out)
    assert main(["replay", str(out / LOG_NAME), "--out", str(tmp_path)]) == 0
    for path in first:
        a, b = Image.open(path), Image.open(tmp_path / path.name)
        assert a.size == b.size
        if path.suffix == ".png":
            assert np.array_equal(np.asarray(a), np.asarray(b))
        else:
            assert a.n_frames == b.n_frames > 10


def test_a_killed_run_leaves_a_readable_log(fig8b_mission, tmp_path):
    _, out, _ = fig8b_mission
    lines = (out / LOG_NAME).read_text().splitlines()
    torn = lines[: len(lines) // 2] + [lines[len(lines) // 2][:40]]
    (tmp_path / LOG_NAME).write_text("\n".join(torn))
    header, steps, end = read_log(tmp_path / LOG_NAME)
    assert end is None and len(steps) == len(lines) // 2 - 1
    assert len(make_figures(tmp_path / LOG_NAME, tmp_path)) == 3


def test_solver_failures_never_crash_a_run(base):
    # One IPOPT iteration per solve cannot converge: every solve fails, and the robots
    # must still get commands (a plan's remainder, a retry, or a stop) for the whole run.
    base["controller"] = {"max_iter": 1, "solver": "ipopt"}
    base["simulation"]["time_limit"] = 3.0
    s = run_mission(parse_scenario(base), until="envelop").summary
    sol = s["solver"]
    assert s["outcome"] == "timeout"
    # Every first solve failed, and each failure was handled exactly once.
    assert sol["failures"] == sol["n_solves"] - sol["retries"] > 0
    assert sol["failures"] == (
        sol["suboptimal"] + sol["plan_fallbacks"] + sol["retries_ok"] + sol["safe_stops"]
    )


def test_run_exit_status(tmp_path, base, capsys):
    import yaml

    f = tmp_path / "s.yaml"
    base["simulation"]["time_limit"] = 0.6
    f.write_text(yaml.safe_dump(base))
    out = tmp_path / "run"
    assert main(["run", str(f), "--out", str(out), "--quiet", "--no-figures"]) == 1  # timeout
    assert json.loads((out / SUMMARY_NAME).read_text())["outcome"] == "timeout"
    bad = tmp_path / "bad"
    assert main(["run", str(f), "--out", str(bad), "--set", "controller.horizon=1"]) == 2
    assert not bad.exists()  # nothing half-written
    assert "controller.horizon" in capsys.readouterr().err
