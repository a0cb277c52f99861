"""The transport's wall term: on the object's circle only, the bump (20) of its clearance;
the robots' rims are left to (22c). A transport that starts with its open side facing a
wall then converges where the robots' term held every solve at the iteration limit. The
state bounds hold from where the system is (``from_here``)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance.maxmargin import bump
from tubeherd.control.mpc.controller import fill_markers, inner_arena, tightened
from tubeherd.control.stages.transport import TransportProblem, tube_frame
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


def test_the_state_bounds_are_widened_to_take_in_the_measured_state(scene):
    """from_here: a coordinate nearer a wall than its bound gets the bound x0 -+
    BOUND_SLACK at every stage 1..N; the others keep theirs, and stage 0 and the inputs
    are untouched."""
    sc, st = scene
    P = _problem(sc)
    lbx, ubx = P._lbx.copy(), P._ubx.copy()
    x0 = np.concatenate([np.ravel(st["robots"]), st["p_t"]])
    stride = P.nx + P.n_u
    lo_x = lbx[stride]  # robot 1's x bound at stage 1: xmin + r_e of the inner arena
    x0[0] = lo_x - 0.004  # 4 mm beyond it
    lo, hi = P.from_here(x0, lbx, ubx)
    for k in range(1, P.N + 1):
        assert lo[k * stride] == pytest.approx(x0[0] - P.BOUND_SLACK, abs=1e-15)
    changed = np.flatnonzero((lo != lbx) | (hi != ubx))
    np.testing.assert_array_equal(changed, np.arange(1, P.N + 1) * stride)
    # a state inside its bounds changes nothing: the very arrays come back
    x0[0] = lo_x + 0.004
    out = P.from_here(x0, lbx, ubx)
    assert out[0] is lbx and out[1] is ubx


def test_a_transport_in_a_corner_inside_the_wall_margin_is_feasible_from_here(monkeypatch):
    """hard_077 s1 at 40.05 s (7627e67): the object enveloped in a corner, both robots'
    rims 1.8-2.0 mm beyond the bound (22c) of the inner arena. Held there at every stage,
    the robots would have to leave in one period; IPOPT reports the problem infeasible
    (measured: Infeasible_Problem_Detected after 51 iterations), and the run's every
    fatrop solve failed until the time limit. With the bounds from where they are, it
    converges (measured: 62 iterations), and no predicted robot comes closer to the
    wall than it is, less BOUND_SLACK."""
    sc = load_scenario(DATA / "standard_hard_077.yaml")
    st = json.loads((DATA / "corner_stuck_transport.json").read_text())
    P = TransportProblem(
        tightened(sc.controller),
        sc.robots,
        inner_arena(sc),
        None,
        "ipopt",
        dt=sc.simulation.control_period,
        markers=sc.tube.markers,
    )
    robots, p_t, r_t = np.array(st["robots"]), np.array(st["p_t"]), st["r_t"]
    chi = robots[:, :2]
    tube = tube_frame(chi[0], chi[1], fill_markers(np.array(st["markers"]), chi, None))
    obstacles = tuple(p for ob in sc.obstacles for p in obstacle_pieces(ob))
    fb = P.avoidance.feedback(np.vstack(P.hull(chi[0], chi[1], p_t, r_t, tube)), obstacles)
    a, r_e = P.arena, sc.robots.radius

    def rims(xy):
        """Each robot's rim's least distance to the inner arena's walls (negative beyond)."""
        x, y = xy[..., 0], xy[..., 1]
        return np.minimum.reduce([x - a.xmin, a.xmax - x, y - a.ymin, a.ymax - y]) - r_e

    start = rims(chi)
    assert (start < -0.0015).all() and (start > -0.0025).all()

    def solve():
        return P.solve(robots, p_t, np.array(st["J_t"]), np.array(st["target"]), r_t, fb, tube=tube)

    res = solve()
    assert res.success
    assert (rims(res.robots[:, :, :2]).min(axis=0) >= start - P.BOUND_SLACK - 1e-6).all()
    monkeypatch.setattr(P, "from_here", lambda x, lo, hi: (lo, hi))  # held at the bounds
    old = solve()
    assert not old.success and "Infeasible" in old.status
