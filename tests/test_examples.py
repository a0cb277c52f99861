"""Every example in examples/ runs headless from another folder and does what it says."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: What each example must print (its claim, with the numbers it reports).
EXPECT = {
    "run_mission.py": r"demo: delivered in [\d.]+ s simulated",
    "scenario_in_python.py": r"enveloped after [\d.]+ s: \|\|p_v - p_t\|\| 0\.0[0-2]\d m",
    "own_controller.py": r"fig8b with a proportional transport: delivered",
    "custom_avoidance.py": r"with the 'discs' term: enveloped in [\d.]+ s, closest approach to the cubes 0\.0[1-9]",
    "gym_mpc_vs_random.py": r"MPC: delivered after [\d.]+ s, return 1\d\d\.\d\nrandom: (collision|timeout) after [\d.]+ s, return -\d+\.\d",
}


def test_every_example_is_listed():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(EXPECT)


@pytest.mark.parametrize("name", sorted(EXPECT))
def test_example_runs(name, tmp_path):
    p = subprocess.run(
        [sys.executable, str(EXAMPLES / name), str(tmp_path / "out")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin", "HOME": str(Path.home())},
    )
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert re.search(EXPECT[name], p.stdout), p.stdout
