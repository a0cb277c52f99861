"""The enveloping (7) and transport (22) MPC problems, solved with fatrop, IPOPT and the
condensed Gauss-Newton SQP (interpreted here; its compiled form in test_solver_speed_features)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance.maxmargin import d_hyperplane
from tubeherd.control import EnvelopingProblem, MPCResult, TransportProblem
from tubeherd.control.mpc import terms
from tubeherd.core import Rect
from tubeherd.scenario import ControllerSettings, Robots

M_MARKERS = 3
TOL = 1e-6
ARENA = Rect(0.0, 0.0, 1.4, 0.8)
# Iterations, not the machine, bound the solves here; solved to 1e-6, not the default
# 1e-4, since the solvers are compared within 1e-3 of each other's inputs.
CTRL = ControllerSettings(max_cpu_time=60.0, tolerance=1e-6)
ROBOTS = Robots(initial=((0.5, 0.25, np.pi / 2), (0.3, 0.25, np.pi / 2)))


def blend_prior(m: int) -> tuple[np.ndarray, np.ndarray]:
    """s_j = j / (m + 1) and the blend Jacobian q_j = (1 - s_j) chi_1 + s_j chi_2."""
    s = np.arange(1, m + 1) / (m + 1)
    J = np.zeros((2 * m, 4))
    for j in range(m):
        J[2 * j : 2 * j + 2, 0:2] = (1 - s[j]) * np.eye(2)
        J[2 * j : 2 * j + 2, 2:4] = s[j] * np.eye(2)
    return s, J


def paper_start(m: int = M_MARKERS):
    """Robots 0.2 m apart facing +y, the tube bulging to -y (open side +y),
    the object about 0.4 m from p^v."""
    robots = np.array([[0.5, 0.25, np.pi / 2], [0.3, 0.25, np.pi / 2]])
    chi = robots[:, :2]
    s, J = blend_prior(m)
    q = (1 - s)[:, None] * chi[0] + s[:, None] * chi[1]
    q = q + np.array([0.0, -0.09]) * np.sin(np.pi * s)[:, None]
    p_t, r_t = np.array([0.55, 0.6]), 0.04
    return robots, q, J, p_t, r_t


def steer_weight(robots, q, J, p_t, m=M_MARKERS) -> float:
    chi = robots[:, :2]
    gd = terms.grad_F_d(chi, q, p_t, CTRL.envelop.K_d, J, m)
    gt = terms.grad_F_theta(chi, q[(m - 1) // 2], p_t, J, m)
    return terms.alpha_theta(CTRL.envelop.alpha_d, gd, gt)


SOLVERS = ("fatrop", "ipopt", "sqp")


@pytest.fixture(scope="module")
def env_problems():
    return {
        s: EnvelopingProblem(CTRL, ROBOTS, ARENA, M_MARKERS, n_obstacles=2, solver=s, jit=False)
        for s in SOLVERS
    }


@pytest.fixture(scope="module")
def env_solutions(env_problems):
    robots, q, J, p_t, r_t = paper_start()
    a_theta = steer_weight(robots, q, J, p_t)
    return {
        s: P.solve(robots, q, J, p_t, r_t, alpha_theta=a_theta, steer_active=True)
        for s, P in env_problems.items()
    }


def rollout(x0_robots, inputs, dt):
    """The midpoint-rule unicycle, independently of the problem's code."""
    poses = [np.asarray(x0_robots, dtype=float).copy()]
    for u in inputs:
        p = poses[-1].copy()
        for i in range(2):
            v, w = u[2 * i], u[2 * i + 1]
            th = p[i, 2]
            mid = th + w * dt / 2
            p[i] = p[i] + [v * dt * np.cos(mid), v * dt * np.sin(mid), w * dt]
        poses.append(p)
    return np.array(poses)


def check_common_constraints(res: MPCResult, problem):
    v_max, w_max, r_e = ROBOTS.v_max, ROBOTS.w_max, ROBOTS.radius
    assert np.all(np.abs(res.inputs[:, [0, 2]]) <= v_max + TOL)  # (7b)
    assert np.all(np.abs(res.inputs[:, [1, 3]]) <= w_max + TOL)
    chi = res.robots[1:, :, :2]  # (7c) for the predicted steps
    assert np.all(chi[..., 0] >= ARENA.xmin + r_e - TOL)
    assert np.all(chi[..., 0] <= ARENA.xmax - r_e + TOL)
    assert np.all(chi[..., 1] >= ARENA.ymin + r_e - TOL)
    assert np.all(chi[..., 1] <= ARENA.ymax - r_e + TOL)
    d = np.linalg.norm(chi[:, 0] - chi[:, 1], axis=1)  # (7e)
    lo, hi = CTRL.robot_distance
    assert np.all(d >= lo - TOL) and np.all(d <= hi + TOL)
    # the states follow the dynamics (1) from the measured start
    np.testing.assert_allclose(res.robots, rollout(res.robots[0], res.inputs, problem.dt), atol=TOL)


# --------------------------------------------------------------------- enveloping


@pytest.mark.parametrize("solver", SOLVERS)
def test_enveloping_solution_satisfies_constraints_and_approaches(
    solver, env_problems, env_solutions
):
    res = env_solutions[solver]
    robots, q, J, p_t, r_t = paper_start()
    assert res.success, res.status
    assert res.inputs.shape == (CTRL.horizon, 4)
    assert res.robots.shape == (CTRL.horizon + 1, 2, 3)
    assert res.markers.shape == (CTRL.horizon + 1, M_MARKERS, 2)
    np.testing.assert_allclose(res.robots[0], robots, atol=TOL)
    check_common_constraints(res, env_problems[solver])
    mk = res.markers[1:]  # (7d)
    assert np.all((mk[..., 0] >= ARENA.xmin - TOL) & (mk[..., 0] <= ARENA.xmax + TOL))
    assert np.all((mk[..., 1] >= ARENA.ymin - TOL) & (mk[..., 1] <= ARENA.ymax + TOL))
    # markers follow eq. (2): q[k] = q[0] + J (psi[k] - psi[0]) with J fixed
    psi = res.robots[:, :, :2].reshape(-1, 4)
    pred = q.reshape(-1) + (psi - psi[0]) @ J.T
    np.testing.assert_allclose(res.markers.reshape(len(psi), -1), pred, atol=TOL)
    assert res.constraint_violation < TOL

    def fd(k):
        pv = terms.p_v(res.robots[k, 0, :2], res.robots[k, 1, :2], res.markers[k])
        return terms.value(terms.residual_distance(pv, p_t, CTRL.envelop.K_d))

    assert fd(CTRL.horizon) < 0.5 * fd(0)
    # the steer term turned the open side toward the object
    M = (M_MARKERS - 1) // 2
    F_theta_end = terms.value(
        terms.residual_steer(res.robots[-1, 0, :2], res.robots[-1, 1, :2], res.markers[-1, M], p_t),
        offset=1.0,
    )
    assert F_theta_end < -0.95
    # the reported terms add up to the objective
    weighted = sum(v for k, v in res.costs.items() if k.startswith("weighted_"))
    assert weighted == pytest.approx(res.objective, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("solver", ["fatrop", "sqp"])
def test_solvers_reach_ipopts_objective(solver, env_solutions):
    f, f_ip = env_solutions[solver].objective, env_solutions["ipopt"].objective
    assert f == pytest.approx(f_ip, rel=1e-3)
    np.testing.assert_allclose(
        env_solutions[solver].inputs, env_solutions["ipopt"].inputs, atol=1e-3
    )


def test_real_time_iteration_at_the_optimum_stays_there(env_solutions):
    """One SQP step from the converged plan (not shifted) changes it by less than the
    SQP's tolerance; from no plan at all, or a poor one, the RTI mode iterates to
    convergence."""
    P = EnvelopingProblem(CTRL, ROBOTS, ARENA, M_MARKERS, n_obstacles=2, solver="rti", jit=False)
    robots, q, J, p_t, r_t = paper_start()
    a_theta = steer_weight(robots, q, J, p_t)
    args = (robots, q, J, p_t, r_t)
    cold = P.solve(*args, alpha_theta=a_theta, steer_active=True)
    assert cold.success and cold.iterations > 1
    assert cold.objective == pytest.approx(env_solutions["ipopt"].objective, rel=1e-3)
    step = P.solve(*args, alpha_theta=a_theta, steer_active=True, warm=cold, shift=0)
    assert step.iterations == 1
    span = np.array([ROBOTS.v_max, ROBOTS.w_max] * 2) * 2
    assert np.max(np.abs(step.inputs - cold.inputs) / span) < 1e-3
    # a warm start far from the optimum (a plan of zeros): one step would move the
    # inputs by more than 10 % of their range, so it iterates on, to the optimum
    import dataclasses

    idle = dataclasses.replace(cold, inputs=np.zeros_like(cold.inputs))
    far = P.solve(*args, alpha_theta=a_theta, steer_active=True, warm=idle, shift=0)
    assert far.iterations > 1 and far.success
    assert far.objective == pytest.approx(cold.objective, rel=1e-3)


def test_weights_are_parameters(env_problems):
    robots, q, J, p_t, r_t = paper_start()
    P = env_problems["fatrop"]
    res = P.solve(robots, q, J, p_t, r_t, weights={"alpha_d": 0.0})
    # without attraction or steering nothing moves
    assert res.success, res.status
    np.testing.assert_allclose(res.inputs, 0.0, atol=1e-5)
    assert res.costs["weighted_F_d"] == 0.0
    with pytest.raises(ValueError, match="alpha_theta"):
        P.solve(robots, q, J, p_t, r_t, weights={"alpha_theta": 1.0})


def test_obstacle_hyperplane_keeps_the_system_on_its_side(env_problems, env_solutions):
    robots, q, J, p_t, r_t = paper_start()
    # H_- is the line x = 0.58 (obstacle at x >= 0.58), w = (-25, 0): margin 2/|w| = 0.08,
    # the nearest system point (robot 1 at x = 0.5) lies on H_+.
    x_h = 0.58
    w = np.array([-25.0, 0.0])
    b = -1.0 - w[0] * x_h

    def d_all(res):
        pts = np.concatenate([res.robots[:, :, :2], res.markers], axis=1).reshape(-1, 2)
        return np.array([float(d_hyperplane(ca.DM(h), ca.DM(w), b)) for h in pts])

    free = env_solutions["fatrop"]
    assert d_all(free).min() < 0  # without the obstacle term the system would cross H_-
    a_theta = steer_weight(robots, q, J, p_t)
    for P in env_problems.values():
        res = P.solve(
            robots, q, J, p_t, r_t, obstacles=[(w, b)], alpha_theta=a_theta, steer_active=True
        )
        assert res.success, res.status
        assert d_all(res).min() >= 0.0
        assert res.costs["F_o"] > 0.0


def test_warm_start_takes_no_more_iterations(env_problems, env_solutions):
    robots, q, J, p_t, r_t = paper_start()
    a_theta = steer_weight(robots, q, J, p_t)
    for s, P in env_problems.items():
        prev = env_solutions[s]
        n_s = CTRL.control_steps
        start = (prev.robots[n_s], prev.markers[n_s])
        cold = P.solve(*start, J, p_t, r_t, alpha_theta=a_theta, steer_active=True)
        warm = P.solve(*start, J, p_t, r_t, alpha_theta=a_theta, steer_active=True, warm=prev)
        assert cold.success and warm.success
        assert warm.iterations <= cold.iterations
        assert warm.objective == pytest.approx(cold.objective, rel=1e-4)


def test_warm_start_guess_is_the_shifted_solution(env_problems, env_solutions):
    P, prev = env_problems["ipopt"], env_solutions["ipopt"]
    x_init = prev.states[4]
    w0 = P.guess(x_init, prev, 4)
    states, inputs = P.split(w0)
    np.testing.assert_allclose(states[:-4], prev.states[4:])
    np.testing.assert_allclose(states[-4:], np.repeat(prev.states[-1:], 4, axis=0))
    np.testing.assert_allclose(inputs[:-4], prev.inputs[4:])
    np.testing.assert_allclose(inputs[-4:], 0.0)


@pytest.mark.parametrize("solver", ["fatrop", "sqp"])
def test_apf_baseline_pushes_the_plan_away_from_the_obstacle(solver):
    """A box 8 cm ahead of robot 1: with the APF term the plan keeps about its range
    rho_0 = 5 cm from it (measured 4.89 cm); with the term's weight zeroed it drives
    through it. The term, not the rest of the problem, keeps the clearance."""
    from tubeherd.model.geometry import polygon_distance

    P = EnvelopingProblem(
        CTRL.model_copy(update={"avoidance": "apf"}),
        ROBOTS,
        ARENA,
        M_MARKERS,
        n_obstacles=1,
        solver=solver,
        jit=False,
    )
    robots, q, J, p_t, r_t = paper_start()
    box = Rect(0.46, 0.33, 0.54, 0.38).corners()
    feedback = P.avoidance.feedback(np.vstack([robots[0, :2], q, robots[1, :2]]), [box])
    assert len(feedback) == 1
    a_theta = steer_weight(robots, q, J, p_t)

    def clearance(weights):
        res = P.solve(
            robots,
            q,
            J,
            p_t,
            r_t,
            feedback,
            alpha_theta=a_theta,
            steer_active=True,
            weights=weights,
        )
        assert res.success, res.status
        check_common_constraints(res, P)
        pts = np.concatenate([res.robots[:, :, :2].reshape(-1, 2), res.markers.reshape(-1, 2)])
        return min(polygon_distance(p[None], box) for p in pts), res.costs["F_o"]

    with_term, F_o = clearance(None)
    without, F_o_off = clearance({"alpha_o": 0.0})
    assert with_term > 0.045 and without < 0.005, (with_term, without)
    assert with_term - without > 0.04
    assert F_o > 0  # the plan ends within rho_0 of a closest point: the term is active


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_start_returns_failure(solver):
    ctrl = CTRL.model_copy(update={"max_iter": 30})
    P = EnvelopingProblem(ctrl, ROBOTS, ARENA, M_MARKERS, n_obstacles=0, solver=solver, jit=False)
    robots, q, J, p_t, r_t = paper_start()
    robots = robots.copy()
    robots[0, 1] = -0.1  # 0.1 m outside the floor: (7c) cannot be met at k = 1
    res = P.solve(robots, q, J, p_t, r_t)
    assert not res.success
    assert isinstance(res.status, str) and res.status
    assert res.constraint_violation > 1e-3
    # nonsense numbers do not raise either
    bad = P.solve(robots, q, J, np.array([np.nan, 0.0]), r_t)
    assert not bad.success


def test_real_time_iteration_never_reports_an_infeasible_step_as_success():
    """Warm-started where (7c) cannot hold at k = 1 (robot 1 5 cm outside the floor,
    which one 0.15 s step at v_max cannot make up), the RTI mode iterates on and
    reports the failure, so the controller's fallback chain runs."""
    P = EnvelopingProblem(CTRL, ROBOTS, ARENA, M_MARKERS, n_obstacles=0, solver="rti", jit=False)
    robots, q, J, p_t, r_t = paper_start()
    robots = robots.copy()
    robots[0, 1] = ROBOTS.radius + 0.01
    cold = P.solve(robots, q, J, p_t, r_t)
    assert cold.success and cold.constraint_violation < 1e-6
    robots[0, 1] = ROBOTS.radius - 0.05
    warm = P.solve(robots, q, J, p_t, r_t, warm=cold, shift=0)
    assert not warm.success
    assert warm.constraint_violation > 1e-4


# ----------------------------------------------------------------------- transport


@pytest.fixture(scope="module")
def transport_solutions():
    robots = np.array([[0.8, 0.4, np.pi / 2], [0.6, 0.4, np.pi / 2]])
    p_t = np.array([0.7, 0.34])
    J_t = 0.5 * np.hstack([np.eye(2), np.eye(2)])
    T_z = np.array([0.15, 0.65])
    out = {}
    for s in SOLVERS:
        P = TransportProblem(CTRL, ROBOTS, ARENA, n_obstacles=1, solver=s, jit=False)
        out[s] = (P, P.solve(robots, p_t, J_t, T_z, 0.04))
    return out, (robots, p_t, J_t, T_z)


@pytest.mark.parametrize("solver", SOLVERS)
def test_transport_pulling_constraint_and_bounds(solver, transport_solutions):
    sols, (robots, p_t, J_t, T_z) = transport_solutions
    P, res = sols[solver]
    assert res.success, res.status
    assert res.markers is None and res.p_t.shape == (CTRL.horizon + 1, 2)
    check_common_constraints(res, P)
    # (25)-(26) with atan2, evaluated on the solved trajectory
    chi = res.robots[:, :, :2]
    phi = np.arctan2(chi[:-1, 0, 1] - chi[:-1, 1, 1], chi[:-1, 0, 0] - chi[:-1, 1, 0])
    dp = np.diff(res.p_t, axis=0)
    y_b = -np.sin(phi) * dp[:, 0] + np.cos(phi) * dp[:, 1]
    assert np.all(y_b >= -TOL)
    # (6): p_t[k] = p_t[0] + J_t (psi[k] - psi[0])
    psi = chi.reshape(-1, 4)
    np.testing.assert_allclose(res.p_t, p_t + (psi - psi[0]) @ J_t.T, atol=TOL)
    # (22e): the object centre r_t inside the arena
    assert np.all(res.p_t[1:] >= [ARENA.xmin + 0.04 - TOL, ARENA.ymin + 0.04 - TOL])
    assert np.all(res.p_t[1:] <= [ARENA.xmax - 0.04 + TOL, ARENA.ymax - 0.04 + TOL])
    # (23) decreases toward T_z
    assert np.linalg.norm(res.p_t[-1] - T_z) < 0.7 * np.linalg.norm(p_t - T_z)


@pytest.mark.parametrize("solver", ["fatrop", "sqp"])
def test_transport_solvers_agree(solver, transport_solutions):
    sols, _ = transport_solutions
    assert sols[solver][1].objective == pytest.approx(sols["ipopt"][1].objective, rel=1e-3)


def test_transport_obstacle_on_the_way(transport_solutions):
    sols, (robots, p_t, J_t, T_z) = transport_solutions
    # H_- is the line y = 0.66 above the system (obstacle at y >= 0.66); margin 0.2
    w = np.array([0.0, -10.0])
    b = -1.0 + 10.0 * 0.66
    for P, free in sols.values():
        res = P.solve(robots, p_t, J_t, T_z, 0.04, obstacles=[(w, b)])
        assert res.success, res.status
        pts = np.concatenate([res.robots[:, :, :2], res.p_t[:, None, :]], axis=1).reshape(-1, 2)
        d = np.array([float(d_hyperplane(ca.DM(h), ca.DM(w), b)) for h in pts])
        assert d.min() >= 0.0
        assert free.robots[:, :, 1].max() > 0.66  # the free solution would have crossed it


def test_separating_hyperplanes_separate_the_hulls_at_every_stage():
    """--avoidance separating: in a converged plan with a box 8 cm ahead of robot 1, every
    stage's hyperplane (a_k, b_k) has the box's corners on its far side (a^T o + b <= 0)
    and ||a_k|| <= 1, so a_k^T h + b_k is at most h's distance to the box; the plan's
    points lie on the near side (a^T h + b >= 0) and at least that far from the box.
    (This cold start takes fatrop 94 iterations; the limit is raised to 300.)"""
    from tubeherd.model.geometry import polygon_distance

    P = EnvelopingProblem(
        CTRL.model_copy(update={"avoidance": "separating", "max_iter": 300}),
        ROBOTS,
        ARENA,
        M_MARKERS,
        n_obstacles=1,
        solver="fatrop",
        jit=False,
    )
    robots, q, J, p_t, r_t = paper_start()
    box = Rect(0.46, 0.33, 0.54, 0.38).corners()
    feedback = P.avoidance.feedback(np.vstack([robots[0, :2], q, robots[1, :2]]), [box])
    res = P.solve(robots, q, J, p_t, r_t, feedback, alpha_theta=steer_weight(robots, q, J, p_t))
    assert res.success, res.status
    check_common_constraints(res, P)
    assert res.variables.shape == (CTRL.horizon, 3)
    for k, (a0, a1, b) in enumerate(res.variables):
        a = np.array([a0, a1])
        assert np.linalg.norm(a) <= 1 + 1e-6
        assert (box @ a + b).max() <= 1e-6
        pts = np.vstack([res.robots[k, 0, :2], res.markers[k], res.robots[k, 1, :2]])
        bound = pts @ a + b
        if k >= 1:
            assert bound.min() >= -1e-6
        dist = np.array([polygon_distance(p[None], box) for p in pts])
        assert np.all(dist >= bound - 1e-6)


def test_the_loop_distance_draws_the_transport_plan_together(transport_solutions):
    """F_r with r_hi below the robots' distance (0.25 m; the default r_hi is d_max) ends
    the plan at r_hi (within 5 mm), which is F_r's upper end at the last stage; with the
    default the robots stay about as far apart, within d_max of (22d)."""
    sols, (_, p_t, J_t, T_z) = transport_solutions
    robots = np.array([[0.825, 0.4, np.pi / 2], [0.575, 0.4, np.pi / 2]])
    P = sols["fatrop"][0]
    plans = [
        P.solve(robots, p_t, J_t, T_z, 0.04),
        P.solve(robots, p_t, J_t, T_z, 0.04, r_hi=0.20),
    ]
    apart = [np.linalg.norm(np.subtract(*res.robots[-1, :, :2])) for res in plans]
    # the first stage is not held to r_hi: no step closes 5 cm
    assert np.linalg.norm(np.subtract(*plans[1].robots[1, :, :2])) > 0.24
    d_hi = CTRL.robot_distance[1]
    assert apart[0] == pytest.approx(0.25, abs=0.01) and apart[0] <= d_hi + TOL
    assert apart[1] == pytest.approx(0.20, abs=0.005)
