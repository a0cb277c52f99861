"""Cost terms of (7a)/(22a) against hand-computed values, and the weight rule (11)-(13)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tubeherd.control import costs


def f(x) -> float:
    return float(x)


# ------------------------------------------------------------------ simple terms


def test_F_u_and_F_d_hand_values():
    # (8): 1*1 + 0.1*4 + 1*9 + 0.1*16 = 12
    assert f(costs.F_u([1.0, 2.0, 3.0, 4.0], (1.0, 0.1, 1.0, 0.1))) == pytest.approx(12.0)
    # full matrix form, with an off-diagonal term: u^T Q u = 2*1*1*0.5 = 1 for u = [1, 1, 0, 0]
    Q = np.eye(4) * 0.0
    Q[0, 1] = Q[1, 0] = 0.5
    assert f(costs.F_u([1.0, 1.0, 0.0, 0.0], Q)) == pytest.approx(1.0)
    # (9)/(23): e = (1, 2), K = diag(1, 3): 1 + 12 = 13
    assert f(costs.F_d([1.5, 2.0], [0.5, 0.0], (1.0, 3.0))) == pytest.approx(13.0)


def test_p_v_and_r2():
    chi1, chi2 = np.array([0.0, 0.0]), np.array([0.2, 0.0])
    q = np.array([[0.05, 0.1], [0.1, 0.15], [0.15, 0.1]])
    pv = np.asarray(costs.p_v(chi1, chi2, q)).ravel()
    # (3): (0 + 0.2 + 0.05 + 0.1 + 0.15) / 5, (0.1 + 0.15 + 0.1) / 5
    np.testing.assert_allclose(pv, [0.1, 0.07])
    # the stacked form gives the same
    np.testing.assert_allclose(np.asarray(costs.p_v(chi1, chi2, q.reshape(-1))).ravel(), pv)
    # (10): R_r (chi1 - chi2) = R_r (-0.2, 0) = (0, -0.2)
    np.testing.assert_allclose(np.asarray(costs.r2(chi1, chi2)).ravel(), [0.0, -0.2])


def test_F_theta_open_side_and_behind():
    chi1, chi2 = [0.0, 0.0], [0.2, 0.0]
    q_M = [0.1, 0.1]  # the tube bulges to +y, r2 = (0, -0.2): the open side is -y
    assert f(costs.F_theta(chi1, chi2, q_M, [0.1, -0.3])) == pytest.approx(-1.0, abs=1e-9)
    assert f(costs.F_theta(chi1, chi2, q_M, [0.1, 0.4])) == pytest.approx(1.0, abs=1e-9)
    # object to the side: r1 = (0.3, -0.3) at 45 degrees from r2: -cos(45 deg)
    assert f(costs.F_theta(chi1, chi2, q_M, [0.4, -0.2])) == pytest.approx(-np.sqrt(0.5), abs=1e-9)
    # finite where r1 vanishes (the guard)
    assert np.isfinite(f(costs.F_theta(chi1, chi2, q_M, q_M)))


def test_F_t_point_inside_outside_and_C1():
    p_t, r0, k_t = np.array([0.3, 0.4]), 0.1, 2.0
    # just inside: rho = 0.09: 0.5 * 2 * (10 - 11.111...)^2 = (1/0.9)^2
    h = p_t + np.array([0.09, 0.0])
    assert f(costs.F_t_point(h, p_t, r0, k_t)) == pytest.approx((1 / 0.9) ** 2, rel=1e-7)
    assert f(costs.F_t_point(p_t + [0.0, 0.1001], p_t, r0, k_t)) == 0.0
    # C1 at rho = r0: the gradient tends to 0 from inside
    x = ca.SX.sym("x", 2)
    grad = ca.Function("g", [x], [ca.gradient(costs.F_t_point(x, p_t, r0, k_t), x)])
    g_in = np.asarray(grad(p_t + [r0 - 1e-9, 0.0])).ravel()
    assert np.linalg.norm(g_in) < 1e-4  # k_t * 1e-9 / r0^4 = 2e-5


def test_F_t_sum_uses_r_t_for_markers_and_r_t_plus_r_e_for_robots():
    p_t, r_t, r_e, k_t = np.array([0.0, 0.0]), 0.05, 0.04, 1.0
    chi1 = np.array([0.08, 0.0])  # inside r_t + r_e = 0.09, outside r_t
    chi2 = np.array([-0.2, 0.0])  # outside both
    q = np.array([[0.0, 0.04], [0.0, 0.06], [0.0, 0.3]])  # 1st inside r_t, 2nd inside 0.09 only
    expected = 0.5 * (1 / 0.09 - 1 / 0.08) ** 2 + 0.5 * (1 / 0.05 - 1 / 0.04) ** 2
    assert f(costs.F_t(chi1, chi2, q, p_t, r_t, r_e, k_t)) == pytest.approx(expected, rel=1e-7)


def test_d_hyperplane_and_F_h():
    # w = (10, 0), b = -1: H_- is 10 x - 1 = -1, i.e. x = 0, so d(h) = x
    w, b = np.array([10.0, 0.0]), -1.0
    assert f(costs.d_hyperplane([0.03, 5.0], w, b)) == pytest.approx(0.03)
    assert f(costs.d_hyperplane([-0.02, 0.0], w, b)) == pytest.approx(-0.02)
    d_min = 0.05
    assert f(costs.F_h(d_min / 2, d_min)) == pytest.approx(1.0)
    assert f(costs.F_h(0.0, d_min)) == pytest.approx(2.0)
    assert f(costs.F_h(-0.5 * d_min, d_min)) == pytest.approx(2.0)  # clamped, not 1
    assert f(costs.F_h(-d_min, d_min)) == pytest.approx(2.0)  # the raw formula gives 0 here
    assert f(costs.F_h(d_min * 1.01, d_min)) == 0.0
    assert f(costs.F_h(d_min / 4, d_min)) == pytest.approx(1.0 + np.cos(np.pi / 4))


def test_F_o_sums_points_and_hyperplanes_with_active_weights():
    d_min = 0.05
    points = [np.array([0.025, 0.0]), np.array([0.1, 0.0]), np.array([-0.01, 0.0])]
    hyp_on = (np.array([10.0, 0.0]), -1.0, 1.0)  # d = x: 1 + 0 + 2
    hyp_off = (np.array([0.0, 10.0]), -1.0, 0.0)  # would add 3 * 2, switched off
    hyp_y = (np.array([0.0, 10.0]), -1.0, 1.0)  # d = y = 0 for all: 3 * 2
    assert f(costs.F_o(points, [hyp_on, hyp_off], d_min)) == pytest.approx(3.0)
    assert f(costs.F_o(points, [hyp_on, hyp_y], d_min)) == pytest.approx(9.0)


def test_F_apf_hand_value_and_C1():
    rho0, eta = 0.05, 0.005
    h = [np.array([0.0, 0.0]), np.array([1.0, 1.0])]
    o = [[np.array([0.025, 0.0]), np.array([1.2, 1.0])]]  # rho = 0.025 and 0.2
    # 0.5 * 0.005 * (40 - 20)^2 = 1
    assert f(costs.F_apf(h, o, [1.0], eta, rho0)) == pytest.approx(1.0)
    assert f(costs.F_apf(h, o, [0.0], eta, rho0)) == 0.0
    x = ca.SX.sym("x", 2)
    val = costs.F_apf([x], [[np.zeros(2)]], [1.0], eta, rho0)
    grad = ca.Function("g", [x], [ca.gradient(val, x)])
    assert np.linalg.norm(np.asarray(grad([rho0 - 1e-8, 0.0]))) < 1e-3


# --------------------------------------------------------------- gradients (12)-(13)


def _configs(rng, m, n):
    for _ in range(n):
        chi = rng.uniform(0.2, 1.0, (2, 2))
        q = rng.uniform(0.2, 1.0, (m, 2))
        p_t = rng.uniform(0.0, 1.2, 2)
        J = rng.normal(0.0, 0.5, (2 * m, 4))
        yield chi, q, p_t, J


@pytest.mark.parametrize("m", [1, 3, 5])
def test_grad_F_theta_matches_automatic_differentiation(m):
    rng = np.random.default_rng(10 + m)
    M = (m - 1) // 2
    psi = ca.SX.sym("psi", 4)
    for chi, q, p_t, J in _configs(rng, m, 5):
        psi0 = chi.reshape(4)
        q_M = q[M] + ca.mtimes(ca.DM(J[2 * M : 2 * M + 2, :]), psi - psi0)  # eq. (2)
        F = costs.F_theta(psi[0:2], psi[2:4], q_M, p_t, eps=0.0)
        jac = np.asarray(ca.Function("j", [psi], [ca.jacobian(F, psi)])(psi0)).reshape(2, 2)
        np.testing.assert_allclose(costs.grad_F_theta(chi, q[M], p_t, J, m), jac, atol=1e-9)


@pytest.mark.parametrize("m", [1, 3, 5])
def test_grad_F_d_matches_automatic_differentiation(m):
    rng = np.random.default_rng(20 + m)
    psi = ca.SX.sym("psi", 4)
    K_d = np.array([[2.0, 0.3], [0.1, 1.0]])  # not symmetric: exercises K^T + K
    for chi, q, p_t, J in _configs(rng, m, 5):
        psi0 = chi.reshape(4)
        qs = ca.DM(q.reshape(-1)) + ca.mtimes(ca.DM(J), psi - psi0)
        F = costs.F_d(costs.p_v(psi[0:2], psi[2:4], qs), p_t, K_d)
        jac = np.asarray(ca.Function("j", [psi], [ca.jacobian(F, psi)])(psi0)).reshape(2, 2)
        np.testing.assert_allclose(costs.grad_F_d(chi, q, p_t, K_d, J, m), jac, atol=1e-9)


def test_grad_F_d_hand_value():
    # m = 1, J = 0: p_v = (chi1 + chi2 + q) / 3 = (1, 0); p_t = 0; K = I:
    # dF_d/dchi_i = 2 (p_v - p_t) / 3 = (2/3, 0)
    chi = np.array([[1.5, 0.0], [1.5, 0.0]])
    q = np.array([[0.0, 0.0]])
    g = costs.grad_F_d(chi, q, np.zeros(2), (1.0, 1.0), np.zeros((2, 4)), 1)
    np.testing.assert_allclose(g, [[2 / 3, 0.0], [2 / 3, 0.0]])


def test_alpha_theta_worked_case():
    grads_d = np.array([[3.0, 4.0], [0.0, 1.0]])  # norms 5 and 1
    grads_theta = np.array([[1.0, 0.0], [0.0, 2.0]])  # norms 1 and 2
    # (11): 10 / 2 * (5 / 1 + 1 / 2) = 27.5
    assert costs.alpha_theta(10.0, grads_d, grads_theta) == pytest.approx(27.5)
    # a vanishing F_theta gradient is left out instead of dividing by zero
    grads_theta0 = np.array([[0.0, 0.0], [0.0, 2.0]])
    assert costs.alpha_theta(10.0, grads_d, grads_theta0) == pytest.approx(2.5)
    assert costs.alpha_theta(10.0, grads_d, np.zeros((2, 2))) == 0.0
    assert costs.alpha_theta(10.0, grads_d, grads_theta, alpha_max=20.0) == 20.0


def test_symbolic_and_numpy_obstacle_terms_agree():
    """The costs the MPC optimises (casadi) and the feedback module's numpy references
    (avoidance.py) are one formula each: (19)-(21) and the APF baseline."""
    from tubeherd import avoidance

    rng = np.random.default_rng(7)
    for _ in range(20):
        system = rng.uniform(0.0, 0.3, size=(5, 2))
        obstacle = rng.uniform(0.0, 0.1, size=(4, 2)) + np.array([0.45, 0.1])
        plane = avoidance.max_margin_hyperplane(system, obstacle)
        d_min = 0.3
        points = list(system)
        f_sym = float(costs.F_o(points, [(plane.w, plane.b, 1.0)], d_min))
        assert f_sym == pytest.approx(avoidance.obstacle_term(system, [plane], d_min), rel=1e-9)
        for d in (-0.01, 0.0, 0.05, 0.15, 0.29, 0.31):
            assert float(costs.F_h(d, d_min)) == pytest.approx(avoidance.bump(d, d_min), abs=1e-12)
        closest = avoidance.closest_obstacle_points(system, [obstacle])
        rho0, eta = 0.4, 2 * 0.4**2
        f_apf = float(costs.F_apf(points, [list(closest[0])], [1.0], eta, rho0))
        assert f_apf == pytest.approx(avoidance.apf_potential(system, closest, rho0, eta), rel=1e-9)


# ------------------------------------------------- least-squares residuals of the terms


def _f(x) -> float:
    return float(ca.DM(x))


def _sq(rs) -> float:
    return sum(float(ca.sumsqr(ca.DM(r))) for r in rs)


def test_residuals_square_to_the_terms():
    """Each residual's square is its term (plus 1 for the steer term), on random points."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        chi1, chi2, q_M, p_t = (rng.uniform(0, 1, 2) for _ in range(4))
        q = rng.uniform(0, 1, 6)
        th = costs.F_theta(chi1, chi2, q_M, p_t)
        # equal up to the eps = 1e-12 that both add inside their norms
        assert _sq([costs.r_theta(chi1, chi2, q_M, p_t)]) == pytest.approx(_f(th) + 1, abs=1e-9)
        r_t, r_e, k_t = rng.uniform(0.02, 0.6), 0.04, rng.uniform(0.5, 2)
        F_t = _f(costs.F_t(chi1, chi2, q, p_t, r_t, r_e, k_t))
        assert _sq(costs.r_t(chi1, chi2, q, p_t, r_t, r_e, k_t)) == pytest.approx(F_t, rel=1e-12)
        w, b = rng.normal(size=2) * 10, rng.normal() * 5
        planes = [(w, b, 1.0), (-w, -b, 0.0)]
        pts = [chi1, chi2, q_M]
        F_o = _f(costs.F_o(pts, planes, 0.05))
        assert _sq(costs.r_o(pts, planes, 0.05)) == pytest.approx(F_o, rel=1e-12, abs=1e-15)
        eta, rho0 = rng.uniform(0.001, 0.01), rng.uniform(0.05, 0.5)
        apf = _f(costs.F_apf([chi1], [[q_M]], [1.0], eta, rho0))
        assert _sq([costs.r_apf(chi1, q_M, eta, rho0)]) == pytest.approx(apf, rel=1e-12)


@pytest.mark.parametrize("d", [-0.02, 0.0, 0.01, 0.025, 0.049, 0.05, 0.08])
def test_r_h_squares_to_F_h_in_every_region(d):
    assert _f(costs.r_h(d, 0.05)) ** 2 == pytest.approx(_f(costs.F_h(d, 0.05)), abs=1e-14)
