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


def test_an_escape_the_object_was_not_drawn_toward_is_not_chosen_again(transport):
    """A transport escape (drawing the object toward room) that ends at its time limit
    without the object drawn deadlock_progress toward its point marks the point failed:
    the next escape point lies more than FAILED_REACH from it; one that got the object
    drawn that far is not marked; with every point within reach failed there is none."""
    g = transport.guidance
    p_t = np.array([0.7, 0.06])  # at the bottom wall: room to turn lies ~0.15 m up
    for moved, failed in ((0.0, True), (0.02, True), (0.04, False)):
        transport.reset()
        room = transport._room(_obs(p_t), p_t)
        assert room is not None and 0.1 < np.linalg.norm(room - p_t) <= g.escape_reach + 0.01
        transport._escape = (g.escape_time, room, p_t.copy())
        now = p_t + moved * (room - p_t) / np.linalg.norm(room - p_t)
        target, note = transport._target(_obs(now, g.escape_time + 0.15), now)
        assert (len(transport._failed) == 1) is failed, moved
        assert note.startswith("the object was not drawn out to the room") is failed
        if failed:
            # the next escape (the route still turns back) goes elsewhere
            assert transport._escape is not None
            assert np.linalg.norm(target - room) > transport.FAILED_REACH
    transport.reset()
    xs = np.arange(0.0, 1.41, 0.1)
    every = [np.array([x, y]) for x in xs for y in np.arange(0.0, 0.81, 0.1)]
    transport._failed = list(every)
    assert transport._room(_obs(p_t), p_t) is None
    # then no draw toward room at all: a dead-lock after deadlock_time only replans
    notes = []
    for k in range(int(g.deadlock_time / 0.15) + 2):
        _, note = transport._target(_obs(p_t, 0.15 * k), p_t)
        notes.append(note)
        assert transport._escape is None
    assert "dead-lock: a new route" in notes
    assert not any("sharp turn" in n or "nearest room" in n for n in notes)
    transport.reset()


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


#: The paper's controller: no route guidance, no restarts, the paper's completion test,
#: no shield, the paper's transport hull.
PAPER = (
    "controller.guidance.enabled=false",
    "controller.restart=false",
    "controller.envelop.done_in_loop=false",
    "controller.shield.margin=0",
    "controller.transport.bight=false",
)


@pytest.mark.parametrize(
    ("overrides", "envelop_s", "transport_s", "tube_p95", "object_p50"),
    [
        # the paper's controller, as before route guidance (the reference of that time)
        (PAPER, 3.45, 4.35, 0.020, 0.006),
        # tubeherd's (guidance on): the same times, a route that bends the transport
        ((), 3.45, 4.35, 0.020, 0.0077),
    ],
    ids=["paper", "default"],
)
def test_fig8b_regression(fig8b_mission, overrides, envelop_s, transport_s, tube_p95, object_p50):
    # Stored references (fatrop, seed 0; deterministic: fatrop has no time limit). One
    # control period either way is allowed for the stage times and 25 % for the
    # prediction errors; a change of the controller, the estimator or the physics that
    # moves them further must be looked at (and the reference updated).
    if overrides:
        s = run_mission(load_scenario(SCENARIOS / "paper" / "fig8b.yaml", overrides)).summary
    else:
        _, _, s = fig8b_mission
    assert s["times"]["envelop_s"] == pytest.approx(envelop_s, abs=0.151)
    assert s["times"]["transport_s"] == pytest.approx(transport_s, abs=0.151)
    pe = s["prediction_error"]
    assert pe["tube_sum_m_p95"] == pytest.approx(tube_p95, rel=0.25)
    assert pe["object_m_p50"] == pytest.approx(object_p50, rel=0.25)


def test_the_summary_agrees_with_the_log(fig8b_mission):
    """Every figure of summary.json recomputed from the run log, which is written
    independently step by step."""
    _, out, s = fig8b_mission
    on_disk = json.loads((out / SUMMARY_NAME).read_text())
    assert on_disk == json.loads(json.dumps(on_disk)) and on_disk["outcome"] == s["outcome"]
    header, steps, end = read_log(out / LOG_NAME)
    assert end["summary"]["times"]["total_s"] == on_disk["times"]["total_s"] == steps[-1]["t"]
    period = header["scenario"]["simulation"]["control_period"]
    stages = [r["stage"] for r in steps]
    assert on_disk["times"]["envelop_s"] == pytest.approx(period * stages.count("envelop"))
    assert on_disk["times"]["transport_s"] == pytest.approx(period * stages.count("transport"))
    first_transport = steps[stages.index("transport")]["t"]
    assert on_disk["times"]["envelop_done_s"] == pytest.approx(first_transport)
    attempts = [a for r in steps for a in r.get("solver", {}).get("attempts", [])]
    sol = on_disk["solver"]
    assert sol["n_solves"] == len(attempts)
    ms = [1e3 * a["solve_time"] for a in attempts]
    assert sol["median_ms"] == pytest.approx(np.median(ms)) and sol["max_ms"] == pytest.approx(
        max(ms)
    )
    assert sol["failures"] == sum(
        not r["solver"]["attempts"][0]["success"]
        for r in steps
        if r.get("solver", {}).get("attempts")
    )
    truth = [r["truth"]["clearance"] for r in steps]
    wall = min(min(c["tube_wall"], c["robot_wall"]) for c in truth)
    assert on_disk["clearance"]["min_wall_m"] == pytest.approx(wall)
    env = [r["truth"]["clearance"] for r in steps if r["stage"] == "envelop"]
    obj = min(min(c["tube_object"], c["robot_object"]) for c in env)
    assert on_disk["envelop"]["min_object_clearance_m"] == pytest.approx(obj)
    d = [np.linalg.norm(np.subtract(*np.asarray(r["robots"])[:, :2])) for r in steps]
    assert on_disk["robot_distance_m"] == pytest.approx({"min": min(d), "max": max(d)})
    last = np.asarray(steps[-1]["objects"][0])
    rz = Rect(**header["receptacle"])
    assert on_disk["transport"]["in_receptacle"] is True
    assert on_disk["transport"]["whole_object_in_receptacle"] == bool(rz.contains(last).all())
    # the design note's keys are there
    for group, keys in {
        "times": {"envelop_s", "transport_s", "total_s", "wall_s"},
        "envelop": {"final_distance_m", "final_theta_rad", "min_object_clearance_m"},
        "transport": {"object_final_xy", "in_receptacle"},
        "clearance": {"min_obstacle_m", "min_wall_m"},
        "solver": {"n_solves", "median_ms", "p95_ms", "max_ms", "failures", "fallbacks"},
        "prediction_error": {"tube_sum_m_p50", "tube_sum_m_p95", "object_m_p50", "object_m_p95"},
    }.items():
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


def test_replay_draws_the_figures_from_the_log_alone(fig8b_mission, tmp_path):
    """replay in another folder gives the run's own figures; and they follow the log: a
    log whose robots are moved gives a different snapshot."""
    _, out, _ = fig8b_mission
    assert (
        main(
            [
                "run",
                str(SCENARIOS / "paper" / "fig8b.yaml"),
                "--out",
                str(tmp_path / "run"),
                "--quiet",
            ]
        )
        == 0
    )
    assert main(["replay", str(tmp_path / "run"), "--out", str(tmp_path / "again")]) == 0
    for name in ("snapshots.png", "timeseries.png"):
        a = np.asarray(Image.open(tmp_path / "run" / name))
        b = np.asarray(Image.open(tmp_path / "again" / name))
        assert np.array_equal(a, b), name
    gif_a, gif_b = (
        Image.open(tmp_path / "run" / "run.gif"),
        Image.open(tmp_path / "again" / "run.gif"),
    )
    assert gif_a.n_frames == gif_b.n_frames > 10
    lines = (tmp_path / "run" / LOG_NAME).read_text().splitlines()
    moved = []
    for line in lines:
        r = json.loads(line)
        if r.get("type") == "step":
            r["robots"] = [[x + 0.2, y, th] for x, y, th in r["robots"]]
        moved.append(json.dumps(r))
    (tmp_path / "moved").mkdir()
    (tmp_path / "moved" / LOG_NAME).write_text("\n".join(moved) + "\n")
    assert main(["replay", str(tmp_path / "moved")]) == 0
    a = np.asarray(Image.open(tmp_path / "run" / "snapshots.png"))
    c = np.asarray(Image.open(tmp_path / "moved" / "snapshots.png"))
    assert a.shape == c.shape and np.mean(np.any(a != c, axis=-1)) > 0.002


def test_replay_refuses_a_malformed_log_with_exit_2(fig8b_mission, tmp_path, capsys):
    _, out, _ = fig8b_mission
    lines = (out / LOG_NAME).read_text().splitlines()
    r = json.loads(lines[3])
    r["robots"] = None
    (tmp_path / LOG_NAME).write_text("\n".join(lines[:3] + [json.dumps(r)] + lines[4:]) + "\n")
    assert main(["replay", str(tmp_path / LOG_NAME)]) == 2
    err = capsys.readouterr().err
    assert "line 4: robots must be 2 rows" in err and "Traceback" not in err
    (tmp_path / "bin.jsonl").write_bytes(b"\xff\xfe" + bytes(range(256)))
    assert main(["replay", str(tmp_path / "bin.jsonl")]) == 2
    assert "not UTF-8" in capsys.readouterr().err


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
