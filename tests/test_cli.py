"""Command-line contracts: show, the benchmarks' JSON keys (no timing asserted)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from tubeherd.cli import main

from .conftest import SCENARIOS


def test_show_draws_the_scene(tmp_path, capsys):
    out = tmp_path / "scene.png"
    assert main(["show", str(SCENARIOS / "paper" / "fig9a.yaml"), "--out", str(out)]) == 0
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[0] > 200 and img.shape[1] > 300
    # The receptacle's blue is in the picture.
    blue = (img[..., 2] > 180) & (img[..., 0] < 190) & (img[..., 1] < 215)
    assert blue.mean() > 0.01


def test_show_rejects_an_output_that_is_not_a_png(tmp_path, capsys):
    assert main(["show", str(SCENARIOS / "demo.yaml"), "--out", str(tmp_path / "x.jpg")]) == 2
    assert "--out" in capsys.readouterr().err


def test_bench_world_json_is_one_consistent_object(capsys):
    assert main(["bench", "world", "--json", "--runs", "2", "--seconds", "0.6"]) == 0
    result = json.loads(capsys.readouterr().out)  # the whole stdout is one JSON object
    assert result["scenario"] == "demo" and result["runs"] == 2
    assert result["simulated_s_per_run"] == pytest.approx(0.6)
    rtf, bare = result["real_time_factor"], result["real_time_factor_bare_mujoco"]
    assert result["overhead_fraction"] == pytest.approx(1 - rtf / bare)
    assert result["real_time_factor_min"] <= rtf


def test_bench_rejects_bad_counts(capsys):
    assert main(["bench", "world", "--runs", "0"]) == 2
    assert "--runs 0" in capsys.readouterr().err
