"""The tube's markers in the transport's hull conv_t of (24), carried rigidly in the
robots' frame: the loop's sides, which bulge outside {chi_1, p_t, chi_2, b}."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance.maxmargin import Hyperplane, obstacle_term
from tubeherd.control.mpc.controller import inner_arena, tightened
from tubeherd.control.stages.transport import TransportProblem, tube_frame, tube_points
from tubeherd.scenario import load_scenario

DATA = Path(__file__).parent / "data"


def _rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_the_markers_ride_rigidly_with_the_robots():
    """In the frame of the observation the points are the markers themselves; moved with
    the robots by a rotation and a translation, they move by the same (1e-12), in NumPy
    and in CasADi."""
    chi1, chi2 = np.array([0.5, 0.3]), np.array([0.3, 0.32])
    q = np.array([[0.48, 0.22], [0.4, 0.17], [0.31, 0.23]])
    tube = tube_frame(chi1, chi2, q)
    # along e = chi_1 - chi_2 (normalised) and n = R_r e: the middle marker 0.14 m
    # behind the chord, on the side away from the open side
    assert tube[3] < -0.13
    np.testing.assert_allclose(np.vstack(tube_points(chi1, chi2, tube)), q, atol=1e-12)
    sym = [ca.SX.sym(n, 2) for n in ("chi1", "chi2")]
    t = ca.SX.sym("t", 6)
    f = ca.Function("tube", [*sym, t], [ca.horzcat(*tube_points(*sym, t))])
    for a, shift in ((0.7, [0.1, -0.2]), (-2.5, [0.0, 0.4])):
        R = _rot(a)
        c1, c2 = R @ chi1 + shift, R @ chi2 + shift
        want = q @ R.T + shift
        np.testing.assert_allclose(np.vstack(tube_points(c1, c2, tube)), want, atol=1e-12)
        np.testing.assert_allclose(np.asarray(f(c1, c2, tube)).T, want, atol=1e-12)


@pytest.mark.parametrize("markers", [0, 3])
def test_the_obstacle_term_covers_the_tubes_sides(markers):
    """A converged transport plan with a box beside the loop's side: F_o is (24) with
    the bump (20) over stages 1..N of {chi_1, p_t, chi_2, b} and, with the markers,
    the three carried markers, recomputed from the plan in NumPy (1e-9); only the side
    marker, 4 cm from the box, brings it into the term."""
    sc = load_scenario(DATA / "standard_medium_074.yaml")
    c = tightened(sc.controller)
    P = TransportProblem(
        c, sc.robots, inner_arena(sc), dt=sc.simulation.control_period, markers=markers
    )
    robots = np.array([[0.80, 0.30, 0.0], [0.80, 0.50, 0.0]])
    q = np.array([[0.72, 0.29], [0.64, 0.40], [0.72, 0.51]])  # the loop round p_t, behind
    p_t, r_t = np.array([0.70, 0.40]), 0.04
    box = np.array([[0.60, 0.55], [0.70, 0.55], [0.70, 0.62], [0.60, 0.62]])
    J_t = np.array([[0.5, 0, 0.5, 0], [0, 0.5, 0, 0.5]])
    tube = tube_frame(robots[0, :2], robots[1, :2], q)
    points = P.hull(robots[0, :2], robots[1, :2], p_t, r_t, tube if markers else None)
    assert len(points) == 4 + markers
    fb = P.avoidance.feedback(np.vstack(points), [box])
    res = P.solve(robots, p_t, J_t, np.array([1.2, 0.4]), r_t, fb, tube=tube if markers else None)
    assert res.success
    planes = [Hyperplane(w, b, 0.0) for w, b in fb]

    def F_o(n_points: int) -> float:
        return sum(
            obstacle_term(
                np.vstack(
                    P.hull(
                        res.robots[k, 0, :2],
                        res.robots[k, 1, :2],
                        res.p_t[k],
                        r_t,
                        tube if markers else None,
                    )
                )[:n_points],
                planes,
                c.transport.safe_margin,
            )
            for k in range(1, P.N + 1)
        )

    assert res.costs["F_o"] == pytest.approx(F_o(len(points)), rel=1e-9)
    # the box is beyond d_min of the four points all along the plan, within it of the
    # side marker (1.52 when written)
    assert F_o(4) < 1e-3
    if markers:
        assert res.costs["F_o"] > 0.5
