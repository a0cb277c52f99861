"""The transport's wall term: on the object's circle only, the bump (20) of its clearance;
the robots' rims are left to (22c). A transport that starts with its open side facing a
wall then converges where the robots' term held every solve at the iteration limit."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance.maxmargin import bump
from tubeherd.control.mpc.controller import inner_arena, tightened
from tubeherd.control.stages.transport import TransportProblem
from tubeherd.scenario import load_scenario, obstacle_pieces

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def scene():
    sc = load_scenario(DATA / "standard_medium_074.yaml")
    return sc, json.loads((DATA / "facing_wall_transport.json").read_text())


def _problem(sc, cls=TransportProblem):
    return cls(
        tightened(sc.controller),
        sc.robots,
        inner_arena(sc),
        dt=sc.simulation.control_period,
    )


def test_the_wall_term_is_the_bump_of_the_objects_clearance_alone(scene):
    """F_w's residuals at a state: the four walls' bumps (20) of the object's clearance
    less r_t, with d_min = guidance.wall_margin; a robot at a wall adds nothing."""
    sc, _ = scene
    P = _problem(sc)
    a, m, r_t = P.arena, sc.controller.guidance.wall_margin, 0.03
    p_t = ca.SX.sym("p", 2)
    f = ca.Function("w", [p_t], [P._wall_residuals(p_t, r_t)])
    for point in ([a.xmin + r_t + 0.01, 0.4], [0.5, a.ymax - r_t - 0.03], [0.6, 0.4]):
        x, y = point
        d = np.array([x - a.xmin, a.xmax - x, y - a.ymin, a.ymax - y]) - r_t
        assert np.asarray(f(point)).ravel() ** 2 == pytest.approx(bump(d, m), abs=1e-12)
    # the term's inputs are the object's centre alone: no robot enters it
    x = ca.SX.sym("x", P.nx)
    z = ca.SX.sym("z", P.n_z) if P.n_z else None
    F_w = next(t for t in P.state_terms(x, z) if t.name == "F_w")
    assert ca.depends_on(F_w.residual, x[P.layout.rest])
    assert not ca.depends_on(F_w.residual, x[: P.layout.rest.start])


def test_a_transport_facing_a_wall_converges_without_the_robots_term(scene):
    """medium_074's first transport solve (recorded at e08acaa): the enveloping closed
    with the open side 0.1 m from the left wall. From a cold start the problem converges
    in 23 iterations (measured; asserted: under 50); with the robots' rims in the wall
    term as well it stops at the iteration limit (measured: 101), because that term
    pushes the robots from the wall, where (22f) would move the object back with them."""
    sc, st = scene
    obstacles = tuple(p for ob in sc.obstacles for p in obstacle_pieces(ob))
    robots, p_t, r_t = np.array(st["robots"]), np.array(st["p_t"]), st["r_t"]

    def solve(P):
        fb = P.avoidance.feedback(
            np.vstack(P.hull(robots[0, :2], robots[1, :2], p_t, r_t)), obstacles
        )
        return P.solve(robots, p_t, np.array(st["J_t"]), np.array(st["target"]), r_t, fb)

    res = solve(_problem(sc))
    assert res.success and res.iterations < 50

    class RimsToo(TransportProblem):
        def state_terms(self, x, z=None):
            L, r_e = self.layout, self.robots.radius
            discs = [(x[L.chi(1)], r_e), (x[L.chi(2)], r_e), (x[L.rest], self._r_t)]
            return [
                replace(t, residual=self.wall_residuals(discs)) if t.name == "F_w" else t
                for t in super().state_terms(x, z)
            ]

    old = solve(_problem(sc, RimsToo))
    assert not old.success and old.iterations >= sc.controller.max_iter
