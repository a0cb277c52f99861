"""The tube's bight in the transport's hull conv_t of (24): the loop's far side, p_t +
(r_t + 5 mm) along the way from the robots' midpoint through p_t."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance.maxmargin import Hyperplane, obstacle_term
from tubeherd.control.mpc.controller import inner_arena, tightened
from tubeherd.control.stages.transport import BIGHT_GAP, TransportProblem, tube_bight
from tubeherd.scenario import load_scenario

DATA = Path(__file__).parent / "data"


def test_the_bight_is_the_loops_far_side():
    chi1, chi2, p_t, r_t = np.array([0.3, 0.2]), np.array([0.5, 0.2]), np.array([0.4, 0.3]), 0.04
    # the way from the midpoint (0.4, 0.2) through p_t is +y
    assert tube_bight(chi1, chi2, p_t, r_t) == pytest.approx([0.4, 0.3 + r_t + BIGHT_GAP], abs=1e-5)
    # the same expression in CasADi, at a slanted configuration
    rng = np.random.default_rng(3)
    sym = [ca.SX.sym(n, 2) for n in ("chi1", "chi2", "p_t")]
    f = ca.Function("bight", sym, [tube_bight(*sym, r_t)])
    for _ in range(5):
        a, b, p = rng.uniform(0, 1, (3, 2))
        if np.linalg.norm(p - 0.5 * (a + b)) < 0.05:
            continue
        h = tube_bight(a, b, p, r_t)
        assert np.asarray(f(a, b, p)).ravel() == pytest.approx(h, abs=1e-12)
        mid = 0.5 * (a + b)
        # r_t + gap beyond p_t, on the line from the midpoint through p_t (to the
        # regulariser's 1e-6 under the square root: 2e-4 at 5 cm from the midpoint)
        assert np.linalg.norm(h - p) == pytest.approx(r_t + BIGHT_GAP, rel=2e-4)
        (ax, ay), (bx, by) = p - mid, h - mid
        assert ax * by - ay * bx == pytest.approx(0.0, abs=1e-12)


def test_the_bight_stays_finite_with_the_object_at_the_robots_midpoint():
    """p_t on the robots' chord (the object out of the loop): the regulariser keeps the
    point finite, at p_t, where the way from the midpoint has no direction."""
    chi1, chi2, r_t = np.array([0.3, 0.2]), np.array([0.5, 0.2]), 0.04
    h = tube_bight(chi1, chi2, 0.5 * (chi1 + chi2), r_t)
    assert np.all(np.isfinite(h)) and h == pytest.approx([0.4, 0.2], abs=1e-12)


@pytest.mark.parametrize("bight", [False, True])
def test_the_obstacle_term_covers_the_bight(bight):
    """A converged transport plan past a box: the solver's F_o is (24) with the bump (20)
    summed over the stages 1..N of the points {chi_1, p_t, chi_2} and, with the bight,
    the bight too, recomputed from the plan in NumPy (1e-9)."""
    sc = load_scenario(DATA / "standard_medium_074.yaml")
    c = tightened(sc.controller)
    c = c.model_copy(update={"transport": c.transport.model_copy(update={"bight": bight})})
    P = TransportProblem(c, sc.robots, inner_arena(sc), dt=sc.simulation.control_period)
    box = np.array([[0.62, 0.47], [0.72, 0.47], [0.72, 0.55], [0.62, 0.55]])
    robots = np.array([[0.80, 0.30, 0.0], [0.80, 0.50, 0.0]])
    p_t, r_t = np.array([0.70, 0.40]), 0.04
    J_t = np.array([[0.5, 0, 0.5, 0], [0, 0.5, 0, 0.5]])
    points = P.hull(robots[0, :2], robots[1, :2], p_t, r_t)
    assert len(points) == (4 if bight else 3)
    fb = P.avoidance.feedback(np.vstack(points), [box])
    res = P.solve(robots, p_t, J_t, np.array([1.2, 0.4]), r_t, fb)
    assert res.success
    planes = [Hyperplane(w, b, 0.0) for w, b in fb]

    def F_o(n_points: int) -> float:
        return sum(
            obstacle_term(
                np.vstack(P.hull(res.robots[k, 0, :2], res.robots[k, 1, :2], res.p_t[k], r_t))[
                    :n_points
                ],
                planes,
                c.transport.safe_margin,
            )
            for k in range(1, P.N + 1)
        )

    assert res.costs["F_o"] == pytest.approx(F_o(len(points)), rel=1e-9)
    if bight:  # the bight, 3.5 cm nearer the box than p_t, adds to the term
        assert res.costs["F_o"] > 1.5 * F_o(3)
