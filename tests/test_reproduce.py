"""tubeherd reproduce's scoring and report, on results crafted per run: Table I counts
(an enveloping that touched the obstacle is not a pass), Table II statistics of every
solver call, the report's tables and the paper's numbers beside ours."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tubeherd.reproduce import PAPER, TABLE1, jobs_for, render, summarise


def _summary(outcome="enveloped", min_obstacle=0.02, envelop_s=5.0):
    return {
        "outcome": outcome,
        "success": outcome in ("enveloped", "delivered"),
        "reason": "r",
        "times": {"envelop_s": envelop_s, "transport_s": 4.0, "wall_s": 1.0},
        "envelop": {
            "final_distance_m": 0.01,
            "final_theta_rad": 0.1,
            "min_object_clearance_m": 0.01,
        },
        "clearance": {"min_obstacle_m": min_obstacle, "min_wall_m": 0.1},
        "robot_distance_m": {"min": 0.13, "max": 0.26},
        "solver": {"median_ms": 20.0, "max_ms": 50.0, "failures": 0},
        "prediction_error": {
            "tube_sum_m_p50": 0.01,
            "tube_sum_m_p95": 0.03,
            "object_m_p50": 0.004,
            "object_m_p95": 0.01,
        },
    }


@pytest.fixture
def results(tmp_path):
    out = {}
    for job in jobs_for(tmp_path, 3):
        layout, *rest = job.key.split("/")
        s = _summary()
        times = [0.01, 0.02, 0.03]
        if layout == "table1" and rest[:2] == ["2x4", "maxmargin"] and rest[2] == "2":
            s = _summary("collision", 0.0)  # hit the cubes
        if layout == "table1" and rest[1] == "apf":
            s = _summary("enveloped", 0.0 if rest[2] != "0" else 0.01)  # touched, but enveloped
            times = [0.1, 0.5]
        if layout == "table1" and rest[:2] == ["1x2", "maxmargin"]:
            s = _summary("timeout", 0.03)  # a dead-lock in front of the cubes
        if layout == "figure" and rest[0] == "fig9c":
            s = _summary("timeout")
        out[job.key] = {
            "key": job.key,
            "summary": s,
            "envelop_solve_times_s": times,
            "out": job.out,
        }
    return out


def test_table1_counts_enveloped_runs_that_never_touched(results):
    d = summarise(results, 3)
    assert d["table1"]["2x4"] == {"runs": 3, "maxmargin": 2, "apf": 1}
    assert d["table1"]["1x4"] == {"runs": 3, "maxmargin": 3, "apf": 1}
    assert d["table1"]["1x2"] == {"runs": 3, "maxmargin": 0, "apf": 1}
    assert d["table1_centred"]["2x4"] == {"runs": 3, "maxmargin": 3, "apf": 3, "separating": 3}


def test_table2_is_every_solve_of_the_table1_enveloping(results):
    d = summarise(results, 3)
    mm = d["table2"]["maxmargin"]
    # 9 runs of [0.01, 0.02, 0.03]: every call counted, none dropped
    assert mm["n"] == 27 and mm["mean_s"] == pytest.approx(0.02) and mm["max_s"] == 0.03
    apf = d["table2"]["apf"]
    assert apf["n"] == 18 and apf["mean_s"] == pytest.approx(0.3) and apf["min_s"] == 0.1


def test_the_report_sets_the_papers_numbers_beside_ours(results, tmp_path):
    d = summarise(results, 3)
    text = render(d, tmp_path)
    assert "| 2x4 cubes | 2/3 | 1/3 | 3/3 | 0/3 |" in text
    assert "| 1x2 cubes | 0/3 | 1/3 | 3/3 | 0/3 |" in text
    assert f"| {PAPER['table2']['maxmargin']['mean_s']} |" in text
    assert "| Fig. 8-9 missions delivered | 7/7 | 6/7 |" in text
    assert "every solver call" in text.lower() or "Every solver call" in text
    assert (tmp_path / "scaling.png").is_file()
    # results.json holds every number of the report: the tables round-trip as JSON
    again = json.loads(json.dumps(d))
    assert again["table1"] == d["table1"] and again["paper"]["table1"]["2x4"]["runs"] == 3


def test_every_paper_number_is_in_one_table():
    src = (Path(__file__).resolve().parents[1] / "src/tubeherd/reproduce.py").read_text()
    render_src = src[src.index("def render(") :]
    for typed in ("3/3", "0/3", "7/7", "1.128", "0.06 m", "0.03 m"):
        assert typed not in render_src, typed
    assert set(PAPER["table1"]) == set(TABLE1)
    assert np.isclose(PAPER["tube_error_bound_m"], 0.06)
