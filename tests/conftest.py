"""Shared fixtures: scenario mappings built in code, so each test states what it changes."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

BASE: dict[str, Any] = {
    "schema_version": 1,
    "name": "test",
    "robots": {"initial": [[0.80, 0.20, 1.5708], [0.60, 0.20, 1.5708]]},
    "objects": [
        {
            "name": "square",
            "vertices": [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]],
            "pose": [0.70, 0.45, 0.0],
            "mass": 0.1,
            "friction": 0.3,
        }
    ],
    "obstacles": [],
    "receptacle": {"center": [0.15, 0.65], "size": [0.25, 0.25]},
    "simulation": {"start_jitter": [0.0, 0.0]},
}


@pytest.fixture
def base() -> dict[str, Any]:
    """A valid scenario mapping (no start jitter) to modify."""
    return copy.deepcopy(BASE)
