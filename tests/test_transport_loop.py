"""The transport keeps the loop deep enough for the object: the robots' distance of
(22d) is bounded by where the size limit (4) still holds for r_t (an arc-shaped tube);
further apart the loop flattens and the object slips out of it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tubeherd.control.stages.transport import TransportController
from tubeherd.model.kinematics import (
    arc_tube_markers,
    max_object_radius,
    max_robot_distance,
    size_limit_margin,
)
from tubeherd.runner import LOG_NAME, run_mission
from tubeherd.scenario import load_scenario

DATA = Path(__file__).parent / "data"
L, M, R_E, D_LO, D_HI = 0.30, 3, 0.04, 0.13, 0.26


def _margin(d: float, r_t: float) -> float:
    chi = np.array([[0.0, 0.0], [d, 0.0]])
    return size_limit_margin(chi, arc_tube_markers(chi[0], chi[1], L, M), R_E, r_t)


@pytest.mark.parametrize("r_t", [0.035, 0.04, 0.046, 0.05])
def test_the_limit_is_where_the_size_limit_4_stops_holding(r_t):
    """(4) holds at the returned distance and fails 2 mm beyond it (the grid is 1 mm)."""
    d = max_robot_distance(r_t, L, M, R_E, D_LO, D_HI)
    assert D_LO <= d < D_HI
    assert _margin(d, r_t) > 0.0 > _margin(d + 0.002, r_t)


def test_the_limit_falls_with_the_object_and_is_d_max_for_small_ones():
    ds = [max_robot_distance(r, L, M, R_E, D_LO, D_HI) for r in (0.02, 0.03, 0.04, 0.05)]
    assert ds[0] == ds[1] == D_HI  # (4) holds over the whole range
    assert ds[1] > ds[2] > ds[3]
    # an object larger than (4) allows at any distance: the distance of the widest loop
    r_max, best = max_object_radius(L, M, R_E, D_LO, D_HI)
    assert max_robot_distance(r_max + 0.01, L, M, R_E, D_LO, D_HI) == pytest.approx(best, abs=1e-3)


def _transport(tmp_path: Path, monkeypatch, limited: bool) -> list[dict]:
    sc = load_scenario(DATA / "standard_easy_008.yaml")
    sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"time_limit": 20.0})})
    if not limited:
        nominal = sc.controller.robot_distance[1]
        monkeypatch.setattr(TransportController, "loop_d_max", lambda self, r_t: nominal)
    run_mission(sc, out_dir=tmp_path)
    steps = [json.loads(x) for x in (tmp_path / LOG_NAME).read_text().splitlines()]
    return [s for s in steps if s.get("type") == "step"]


def test_a_large_object_stays_in_the_loop_with_the_robots_kept_close(tmp_path, monkeypatch):
    """standard_easy_008's star (r_t 0.046 m, (4) holds up to 0.209 m): with (22d)
    bounded there the transport keeps it and delivers it by 20 s; with d_max alone the
    robots drift apart to the tube's length and the object leaves the loop."""
    steps = _transport(tmp_path / "limited", monkeypatch, True)
    tr = [s for s in steps if s["stage"] == "transport"]
    d = [np.linalg.norm(np.subtract(*np.array(s["robots"])[:, :2])) for s in tr]
    assert steps[-1]["stage"] == "done"
    assert all(s["stage"] != "envelop" for s in steps[steps.index(tr[0]) :])
    assert max(d[5:]) < 0.209 + 0.015  # the plan holds 0.209; the robots lag it

    steps = _transport(tmp_path / "nominal", monkeypatch, False)
    tr = [s for s in steps if s["stage"] == "transport"]
    back = [s for s in steps[steps.index(tr[0]) :] if s["stage"] == "envelop"]
    assert back, "the object stayed in the loop"
    d = [np.linalg.norm(np.subtract(*np.array(s["robots"])[:, :2])) for s in tr]
    assert max(d) > 0.25
