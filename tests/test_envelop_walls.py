"""The enveloping's wall term (guidance on): on while p_v is more than WALLS_NEAR from
p_t, off nearer (the object may lie at a wall). A stored standard scene whose tube the
enveloping dragged along the top wall, at the markers' bounds (7d), into contact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tubeherd.control.stages import envelop
from tubeherd.runner import LOG_NAME, run_mission
from tubeherd.scenario import load_scenario

DATA = Path(__file__).parent / "data"


def _mission(tmp_path: Path, near: float, monkeypatch) -> tuple[dict, list[dict]]:
    monkeypatch.setattr(envelop, "WALLS_NEAR", near)
    sc = load_scenario(DATA / "standard_hard_071.yaml")
    sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"time_limit": 9.0})})
    summary = run_mission(sc, out_dir=tmp_path).summary
    steps = [json.loads(x) for x in (tmp_path / LOG_NAME).read_text().splitlines()]
    return summary, [s for s in steps if s.get("type") == "step"]


def test_the_tube_keeps_off_the_wall_on_the_way_to_an_object_at_another_wall(tmp_path, monkeypatch):
    """standard_hard_071: no approach point has room (the object lies 9 cm from the
    right wall), so the paper's MPC envelops from the start, along the top wall. With
    the wall term on until 0.15 m from p_t, the simulated tube's nodes keep more than
    a centimetre from the top wall over the first 9 s; with the term off in the whole
    enveloping (the old rule) the tube touches the wall at 6.3 s."""
    summary, steps = _mission(tmp_path / "on", envelop.WALLS_NEAR, monkeypatch)
    assert envelop.WALLS_NEAR == 0.15
    assert summary["outcome"] == "timeout", summary["reason"]
    top = 0.9292
    nodes = np.array([s["truth"]["tube_nodes"] for s in steps])
    assert top - nodes[..., 1].max() > 0.01
    assert max(s["distance"] for s in steps if s.get("distance") is not None) > 0.3

    summary, _ = _mission(tmp_path / "off", np.inf, monkeypatch)
    assert summary["outcome"] == "collision"
    assert summary["reason"].startswith("contact tube_wall")
