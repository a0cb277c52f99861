"""The benchmark: generated scenes (determinism, validity, ranges), Wilson intervals,
sweeps that resume after a kill with no run lost or repeated, the same outcomes on the
process pool and on Ray, and bad input refused before anything runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tubeherd.cli import main
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.planning import ClearanceMap
from tubeherd.scenario import obstacle_pieces, parse_scenario
from tubeherd.sweep import CLASSES, Suite, generate, load_suite, wilson
from tubeherd.sweep.taxonomy import classify


def _suite(**kw) -> Suite:
    base = {
        "schema_version": 1,
        "name": "t",
        "seed": 3,
        "classes": {"easy": 6, "medium": 6, "hard": 6},
    }
    return Suite.model_validate({**base, **kw})


@pytest.fixture(scope="module")
def generation():
    return generate(_suite())


def test_the_same_suite_and_seed_give_the_same_scenes(generation):
    again = generate(_suite())
    assert [s.data for s in again.scenes] == [s.data for s in generation.scenes]
    other = generate(_suite(seed=4))
    assert [s.data for s in other.scenes] != [s.data for s in generation.scenes]
    # a scene does not depend on how many others its suite asks for
    fewer = generate(_suite(classes={"hard": 2}))
    assert fewer.scenes[1].data == next(s.data for s in generation.scenes if s.name == "t_hard_001")


def test_every_scene_validates_and_keeps_its_class_ranges(generation):
    assert [s.difficulty for s in generation.scenes].count("hard") == 6
    for s in generation.scenes:
        sc = parse_scenario(s.data, s.name)
        cr = CLASSES[s.difficulty]
        W, H = sc.arena.width, sc.arena.height
        assert (
            cr.arena_width[0] <= W <= cr.arena_width[1]
            and cr.arena_height[0] <= H <= cr.arena_height[1]
        )
        lo, hi = cr.obstacles
        n_obs = len(sc.obstacles)
        assert lo <= n_obs <= max(hi, 2 if cr.narrow else hi)
        obj = sc.objects[0]
        assert cr.object_mass[0] <= obj.mass <= cr.object_mass[1]
        assert cr.object_friction[0] <= obj.friction <= cr.object_friction[1]
        _, r_t = minimum_enclosing_circle(np.asarray(obj.vertices))
        assert cr.object_radius[0] - 1e-3 <= r_t <= cr.object_radius[1] + 1e-3
        d = np.linalg.norm(np.subtract(*[p[:2] for p in sc.robots.initial]))
        assert cr.robot_distance[0] - 1e-3 <= d <= cr.robot_distance[1] + 1e-3
        x, y = obj.pose[:2]
        gap = min(x, W - x, y, H - y) - r_t
        assert gap >= 0.04 - 1e-3
        # a route for the footprint exists (the generator's own check, redone here)
        cmap = ClearanceMap(sc.arena.rect, [p for ob in sc.obstacles for p in obstacle_pieces(ob)])
        start = np.mean([p[:2] for p in sc.robots.initial], axis=0)
        assert cmap.connected(start, np.asarray([x, y]), 0.10, within=0.25)
    hard = [parse_scenario(s.data) for s in generation.scenes if s.difficulty == "hard"]
    gaps = [min(o.pose[0], o.pose[1]) for sc in hard for o in sc.objects]
    assert min(n for n in (len(sc.obstacles) for sc in hard)) >= 2 and gaps


def test_rejections_are_counted_by_reason(generation):
    summary = generation.summary()
    assert set(summary) == {"easy", "medium", "hard"}
    for row in summary.values():
        assert row["rejected"] == sum(row["rejected_by_reason"].values())
    assert sum(r["rejected"] for r in summary.values()) > 0


def test_the_route_check_refuses_a_wall_across_the_arena():
    from tubeherd.core import Rect

    wall = Rect(0.68, 0.0, 0.72, 0.8).corners()
    cmap = ClearanceMap(Rect(0, 0, 1.4, 0.8), [wall])
    assert not cmap.connected(np.array([0.3, 0.4]), np.array([1.1, 0.4]), 0.1)
    gap = [Rect(0.68, 0.0, 0.72, 0.5).corners()]  # a 0.3 m gap at the top: 0.1 passes
    cmap = ClearanceMap(Rect(0, 0, 1.4, 0.8), gap)
    assert cmap.connected(np.array([0.3, 0.4]), np.array([1.1, 0.4]), 0.1)
    assert not cmap.connected(np.array([0.3, 0.4]), np.array([1.1, 0.4]), 0.16)
    r = cmap.route(np.array([0.3, 0.4]), np.array([1.1, 0.4]), 0.1)
    assert r is not None and r.min_clearance >= 0.1
    assert r.length > np.hypot(0.4, 0.25) * 2  # it goes up through the gap
    assert r.length < 1.2


@pytest.mark.parametrize(
    "k, n, lo, hi",
    # Wilson 95 % intervals: standard values (e.g. Newcombe 1998, Table I; Brown, Cai
    # and DasGupta 2001) to 4 decimals.
    [
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (20, 20, 0.8389, 1.0),
        (1, 29, 0.0061, 0.1718),
    ],
)
def test_wilson_intervals_against_known_values(k, n, lo, hi):
    a, b = wilson(k, n)
    assert a == pytest.approx(lo, abs=1e-4) and b == pytest.approx(hi, abs=1e-4)


def test_taxonomy_names_the_cause():
    base = {"success": False, "outcome": "timeout", "reason": "", "transitions": []}
    assert classify({**base, "success": True}) == "delivered"
    assert (
        classify(
            {
                **base,
                "outcome": "collision",
                "reason": "contact robot_obstacle, tube_wall at t = 3.00 s",
            }
        )
        == "collision:robot_obstacle"
    )
    flat = [
        {"t": 0.15 * k, "stage": "transport", "distance": 0.4 + 0.001 * np.sin(k)}
        for k in range(400)
    ]
    assert classify(base, flat) == "deadlock:transport"
    moving = [
        {"t": 0.15 * k, "stage": "transport", "distance": 1.0 - 0.002 * k} for k in range(400)
    ]
    assert classify(base, moving) == "timeout:transport"
    stops = [{**s, "solver": {"fallback": "stop"}} for s in moving]
    assert classify(base, stops) == "solver_stop:transport"
    lost = {**base, "transitions": [{"reason": "the object left the tube's loop"}]}
    assert classify(lost, [{**s, "stage": "envelop"} for s in moving]) == "object_lost"


SMALL = {
    "schema_version": 1,
    "name": "tiny",
    "seed": 0,
    "classes": {"easy": 2},
    "time_limit": 4.0,
}


def _write_suite(tmp_path: Path, **kw) -> Path:
    p = tmp_path / "tiny.yaml"
    p.write_text(yaml.safe_dump({**SMALL, **kw}))
    return p


def test_bad_input_is_refused_before_any_run(tmp_path, capsys):
    suite = _write_suite(tmp_path)
    out = tmp_path / "out"
    assert main(["sweep", str(suite), "--variant", "v:controller.nosuch=1", "--out", str(out)]) == 2
    assert "controller.nosuch" in capsys.readouterr().err and not out.exists()
    assert (
        main(["sweep", str(suite), "--variant", "v:controller.horizon=1", "--out", str(out)]) == 2
    )
    assert "controller.horizon" in capsys.readouterr().err and not out.exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\nname: x\nclasses: {easy: -1}\n")
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    assert "classes.easy" in capsys.readouterr().err
    bad.write_text("schema_version: 1\nname: x\nclassez: {easy: 1}\n")
    assert main(["generate", str(bad), "--out", str(out)]) == 2
    assert "classez: unknown key" in capsys.readouterr().err
    assert main(["sweep", str(suite), "--variant", "nosuchprofile", "--out", str(out)]) == 2
    assert "fault profile" in capsys.readouterr().err


def _lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines() if x.strip()]


def test_a_killed_sweep_resumes_with_no_run_lost_or_repeated(tmp_path):
    suite = _write_suite(tmp_path, classes={"easy": 3}, time_limit=6.0)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "tubeherd.cli",
        "sweep",
        str(suite),
        "--seeds",
        "2",
        "--jobs",
        "2",
        "--out",
        str(out),
        "--quiet",
    ]
    p = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:  # kill -9 as soon as a first run has finished
        if (out / "results.jsonl").exists() and _lines(out):
            break
        time.sleep(0.2)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    first = _lines(out)
    assert 1 <= len(first) < 6
    subprocess.run(cmd, check=True, timeout=600)
    lines = _lines(out)
    ids = [x["run_id"] for x in lines]
    assert len(ids) == len(set(ids)) == 6  # every run once
    assert {x["run_id"] for x in first} <= set(ids)
    for x in lines:
        run = out / "runs" / x["scene"] / x["variant"] / f"seed{x['seed']}"
        assert (run / "summary.json").exists() and not Path(str(run) + ".partial").exists()
    report = json.loads((out / "results.json").read_text())["summary"]
    assert report["runs"] == 6


def test_a_run_whose_worker_dies_is_recorded_crashed_and_the_sweep_goes_on(tmp_path):
    from tubeherd.sweep import plan_sweep, run_sweep

    suite = _write_suite(tmp_path, classes={"easy": 2}, time_limit=3.0)
    plan = plan_sweep(
        suite, tmp_path / "out", ["die:controller.horizon=30"], 1, "tests.test_sweep:dying_stages"
    )
    lines = run_sweep(plan, jobs=2)
    assert len(lines) == 2 and {x["cause"] for x in lines} == {"crashed"}
    assert all("worker died (signal 9)" in x["reason"] for x in lines)


def dying_stages(scenario):
    """A stage table factory that kills its own worker (a segfault stands in for it)."""
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_run_that_raises_is_recorded_with_its_traceback(tmp_path):
    from tubeherd.sweep import plan_sweep, run_sweep

    suite = _write_suite(tmp_path, classes={"easy": 1}, time_limit=3.0)
    plan = plan_sweep(suite, tmp_path / "out", (), 1, "tests.test_sweep:raising_stages")
    (line,) = run_sweep(plan, jobs=1)
    assert line["outcome"] == "crashed" and "ZeroDivisionError" in line["reason"]
    err = Path(plan.specs[0].out) / "error.txt"
    assert "Traceback" in err.read_text() and "raising_stages" in err.read_text()


def raising_stages(scenario):
    return 1 / 0


@pytest.mark.slow
def test_ray_and_the_process_pool_give_the_same_outcomes(tmp_path):
    pytest.importorskip("ray")
    from tubeherd.sweep import plan_sweep, run_sweep

    suite = _write_suite(tmp_path, classes={"easy": 2, "medium": 1}, time_limit=5.0)
    a = run_sweep(plan_sweep(suite, tmp_path / "local", (), 1), jobs=2, backend="local")
    b = run_sweep(plan_sweep(suite, tmp_path / "ray", (), 1), jobs=2, backend="ray")
    key = lambda x: (x["run_id"], x["outcome"], x["cause"], x["times"]["total_s"])  # noqa: E731
    assert sorted(map(key, a)) == sorted(map(key, b)) and len(a) == 3


def test_an_unreachable_ray_address_is_named(tmp_path, capsys):
    pytest.importorskip("ray")
    suite = _write_suite(tmp_path, classes={"easy": 1}, time_limit=2.0)
    code = main(
        [
            "sweep",
            str(suite),
            "--backend",
            "ray",
            "--address",
            "127.0.0.1:1",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 2 and "127.0.0.1:1" in capsys.readouterr().err


def test_shipped_suites_load():
    smoke, standard, paper = (load_suite(n) for n in ("smoke", "standard", "paper"))
    assert sum(smoke.classes.values()) == 10
    assert sum(standard.classes.values()) >= 200 and set(standard.classes) == {
        "easy",
        "medium",
        "hard",
    }
    assert len(paper.scenarios) == 10
