"""The transport's loop distance: the robots' largest distance at which the size limit
(4) still holds for the object, with the tube an arc; further apart the loop is too flat
to hold it."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.control.stages.transport import TransportController
from tubeherd.model.kinematics import (
    arc_tube_markers,
    max_object_radius,
    max_robot_distance,
    size_limit_margin,
)
from tubeherd.scenario import parse_scenario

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


def test_the_controller_uses_the_scenarios_tube_and_the_tightened_range(base):
    sc = parse_scenario(base)
    c = TransportController(sc)
    lo, hi = c.problem.controller.robot_distance  # tightened
    for r_t in (0.02, 0.046):
        want = max_robot_distance(
            np.ceil(r_t * 1000) / 1000, sc.tube.length, sc.tube.markers, sc.robots.radius, lo, hi
        )
        assert c.loop_distance(r_t) == pytest.approx(want, abs=1e-12)
    assert c.loop_distance(0.02) == pytest.approx(hi)
    assert c.loop_distance(0.046) < hi - 0.02
