"""The task terms of (7a)/(22a) as residuals, against the paper's formulas evaluated by
hand, the obstacle residuals of the avoidance methods against their numpy references,
and the weight rule (11)-(13)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tubeherd.avoidance.apf import apf_potential, closest_obstacle_points, r_apf
from tubeherd.avoidance.maxmargin import (
    bump,
    d_hyperplane,
    max_margin_hyperplane,
    obstacle_term,
    r_h,
)
from tubeherd.control.mpc import terms
from tubeherd.control.mpc.terms import value


def f(x) -> float:
    return float(ca.DM(x))


# ------------------------------------------------------------------ simple terms


def test_input_and_distance_terms_hand_values():
    # (8): 1*1 + 0.1*4 + 1*9 + 0.1*16 = 12
    assert value(terms.residual_input([1.0, 2.0, 3.0, 4.0], (1.0, 0.1, 1.0, 0.1))) == (
        pytest.approx(12.0)
    )
    # full matrix form, with an off-diagonal term: u^T Q u = 1 + 0.5 + 0.5 + 2 = 4 for u = [1, 1, 0, 0]
    Q = np.eye(4)
    Q[0, 1] = Q[1, 0] = 0.5
    Q[1, 1] = 2.0
    assert value(terms.residual_input([1.0, 1.0, 0.0, 0.0], Q)) == pytest.approx(4.0)
    # (9)/(23): e = (1, 2), K = diag(1, 3): 1 + 12 = 13
    assert value(terms.residual_distance([1.5, 2.0], [0.5, 0.0], (1.0, 3.0))) == pytest.approx(13.0)
    with pytest.raises(ValueError, match="diagonal of 2"):
        terms.residual_distance([0, 0], [0, 0], (1.0, 1.0, 1.0))


def test_p_v_and_r2():
    chi1, chi2 = np.array([0.0, 0.0]), np.array([0.2, 0.0])
    q = np.array([[0.05, 0.1], [0.1, 0.15], [0.15, 0.1]])
    pv = np.asarray(terms.p_v(chi1, chi2, q)).ravel()
    # (3): (0 + 0.2 + 0.05 + 0.1 + 0.15) / 5, (0.1 + 0.15 + 0.1) / 5
    np.testing.assert_allclose(pv, [0.1, 0.07])
    # the stacked form gives the same
    np.testing.assert_allclose(np.asarray(terms.p_v(chi1, chi2, q.reshape(-1))).ravel(), pv)
    # (10): R_r (chi1 - chi2) = R_r (-0.2, 0) = (0, -0.2)
    np.testing.assert_allclose(np.asarray(terms.r2(chi1, chi2)).ravel(), [0.0, -0.2])


def F_theta(chi1, chi2, q_M, p_t) -> float:
    """The steer term from its residual: ||r||^2 - 1."""
    return value(terms.residual_steer(chi1, chi2, q_M, p_t), offset=1.0)


def test_steer_term_is_minus_cos_theta():
    chi1, chi2 = [0.0, 0.0], [0.2, 0.0]
    q_M = [0.1, 0.1]  # the tube bulges to +y, r2 = (0, -0.2): the open side is -y
    assert F_theta(chi1, chi2, q_M, [0.1, -0.3]) == pytest.approx(-1.0, abs=1e-9)
    assert F_theta(chi1, chi2, q_M, [0.1, 0.4]) == pytest.approx(1.0, abs=1e-9)
    # object to the side: r1 = (0.3, -0.3) at 45 degrees from r2: -cos(45 deg)
    assert F_theta(chi1, chi2, q_M, [0.4, -0.2]) == pytest.approx(-np.sqrt(0.5), abs=1e-9)
    # finite where r1 vanishes (the guard)
    assert np.isfinite(F_theta(chi1, chi2, q_M, q_M))
    # on random points, against eq. (5) with r_2 of (10)
    rng = np.random.default_rng(3)
    for _ in range(50):
        c1, c2, qm, pt = (rng.uniform(0, 1, 2) for _ in range(4))
        r1, r2 = pt - qm, np.array([[0, -1], [1, 0]]) @ (c1 - c2)
        cos = r1 @ r2 / np.linalg.norm(r1) / np.linalg.norm(r2)
        assert F_theta(c1, c2, qm, pt) == pytest.approx(-cos, abs=1e-9)


def F_t_point(h, p_t, r0, k_t) -> float:
    return value(terms.residual_target_point(h, p_t, r0, k_t))


def test_target_point_term_inside_outside_and_C1():
    p_t, r0, k_t = np.array([0.3, 0.4]), 0.1, 2.0
    # just inside: rho = 0.09: 0.5 * 2 * (10 - 11.111...)^2 = (1/0.9)^2
    h = p_t + np.array([0.09, 0.0])
    assert F_t_point(h, p_t, r0, k_t) == pytest.approx((1 / 0.9) ** 2, rel=1e-7)
    assert F_t_point(p_t + [0.0, 0.1001], p_t, r0, k_t) == 0.0
    # C1 at rho = r0: the gradient of the square tends to 0 from inside
    x = ca.SX.sym("x", 2)
    sq = ca.sumsqr(terms.residual_target_point(x, p_t, r0, k_t))
    grad = ca.Function("g", [x], [ca.gradient(sq, x)])
    g_in = np.asarray(grad(p_t + [r0 - 1e-9, 0.0])).ravel()
    assert np.linalg.norm(g_in) < 1e-4  # k_t * 1e-9 / r0^4 = 2e-5


def test_target_term_uses_r_t_for_markers_and_r_t_plus_r_e_for_robots():
    p_t, radius, r_e, k_t = np.array([0.0, 0.0]), 0.05, 0.04, 1.0
    chi1 = np.array([0.08, 0.0])  # inside r_t + r_e = 0.09, outside r_t
    chi2 = np.array([-0.2, 0.0])  # outside both
    q = np.array([[0.0, 0.04], [0.0, 0.06], [0.0, 0.3]])  # 1st inside r_t, 2nd inside 0.09 only
    expected = 0.5 * (1 / 0.09 - 1 / 0.08) ** 2 + 0.5 * (1 / 0.05 - 1 / 0.04) ** 2
    r = terms.residual_target(chi1, chi2, q, p_t, radius, r_e, k_t)
    assert value(r) == pytest.approx(expected, rel=1e-7)


def paper_F_h(d, d_min) -> float:
    """Eq. (20), held at its maximum 2 for d <= 0."""
    return 2.0 if d <= 0 else (1 + np.cos(np.pi * d / d_min) if d < d_min else 0.0)


def test_d_hyperplane_and_bump():
    # w = (10, 0), b = -1: H_- is 10 x - 1 = -1, i.e. x = 0, so d(h) = x
    w, b = ca.DM([10.0, 0.0]), -1.0
    assert f(d_hyperplane(ca.DM([0.03, 5.0]), w, b)) == pytest.approx(0.03)
    assert f(d_hyperplane(ca.DM([-0.02, 0.0]), w, b)) == pytest.approx(-0.02)
    d_min = 0.05
    for d, expected in ((d_min / 2, 1.0), (0.0, 2.0), (-0.5 * d_min, 2.0), (-d_min, 2.0)):
        assert f(r_h(d, d_min)) ** 2 == pytest.approx(expected)  # held at 2, not the raw 0
    assert f(r_h(d_min * 1.01, d_min)) == pytest.approx(0.0, abs=1e-15)
    assert f(r_h(d_min / 4, d_min)) ** 2 == pytest.approx(1.0 + np.cos(np.pi / 4))


@pytest.mark.parametrize("d", [-0.02, 0.0, 0.01, 0.025, 0.049, 0.05, 0.08])
def test_r_h_squares_to_the_bump_in_every_region(d):
    assert f(r_h(d, 0.05)) ** 2 == pytest.approx(paper_F_h(d, 0.05), abs=1e-14)
    assert bump(d, 0.05) == pytest.approx(paper_F_h(d, 0.05), abs=1e-14)


def test_apf_residual_hand_value_and_C1():
    rho0, eta = 0.05, 0.005
    # rho = 0.025: 0.5 * 0.005 * (40 - 20)^2 = 1
    assert f(r_apf(ca.DM([0.0, 0.0]), ca.DM([0.025, 0.0]), eta, rho0)) ** 2 == pytest.approx(1.0)
    assert f(r_apf(ca.DM([1.0, 1.0]), ca.DM([1.2, 1.0]), eta, rho0)) == 0.0
    x = ca.SX.sym("x", 2)
    sq = ca.sumsqr(r_apf(x, ca.DM.zeros(2), eta, rho0))
    grad = ca.Function("g", [x], [ca.gradient(sq, x)])
    assert np.linalg.norm(np.asarray(grad([rho0 - 1e-8, 0.0]))) < 1e-3


def test_symbolic_and_numpy_obstacle_terms_agree():
    """The residuals the MPC optimises (casadi) and each method's numpy reference are one
    formula: (19)-(21) and the APF baseline."""
    from tubeherd.avoidance import APF, MaxMargin

    rng = np.random.default_rng(7)
    d_min = 0.3
    for _ in range(20):
        system = rng.uniform(0.0, 0.3, size=(5, 2))
        obstacle = rng.uniform(0.0, 0.1, size=(4, 2)) + np.array([0.45, 0.1])
        plane = max_margin_hyperplane(system, obstacle)
        points = [ca.DM(p) for p in system]
        mm = MaxMargin(slots=2, n_points=5, d_min=d_min, obstacle_range=1.0)
        params = _bind(mm, mm.values([(plane.w, plane.b)]))
        f_sym = sum(f(ca.substitute(r, *params)) ** 2 for r in mm.residuals(points))
        assert f_sym == pytest.approx(obstacle_term(system, [plane], d_min), rel=1e-9)
        apf = APF(slots=1, n_points=5, d_min=0.4, obstacle_range=1.0)
        closest = closest_obstacle_points(system, [obstacle])
        params = _bind(apf, apf.values([closest[0]]))
        f_apf = sum(f(ca.substitute(r, *params)) ** 2 for r in apf.residuals(points))
        assert f_apf == pytest.approx(apf_potential(system, closest, apf.rho0, apf.eta), rel=1e-9)


def _bind(method, values):
    """Declare the method's parameters and return (symbols, values) for ca.substitute."""
    syms = {}

    def param(name, n):
        syms[name] = ca.SX.sym(name, n)
        return syms[name]

    method.declare(param)
    names = list(syms)
    return ca.vertcat(*[syms[n] for n in names]), ca.vertcat(*[ca.DM(values[n]) for n in names])


def test_switched_off_slots_add_nothing_and_keep_finite_derivatives():
    from tubeherd.avoidance import MaxMargin

    mm = MaxMargin(slots=2, n_points=1, d_min=0.05, obstacle_range=1.0)
    syms, vals = _bind(mm, mm.values([]))
    h = ca.SX.sym("h", 2)
    sq = ca.sumsqr(ca.vertcat(*mm.residuals([h])))
    g = ca.Function("g", [h, syms], [sq, ca.gradient(sq, syms)])
    value_off, grad_p = g([0.0, 0.0], vals)
    assert float(value_off) == 0.0
    assert np.all(np.isfinite(np.asarray(grad_p)))  # no 0/0 in d/d(active)


# --------------------------------------------------------------- gradients (12)-(13)


def _configs(rng, m, n):
    for _ in range(n):
        chi = rng.uniform(0.2, 1.0, (2, 2))
        q = rng.uniform(0.2, 1.0, (m, 2))
        p_t = rng.uniform(0.0, 1.2, 2)
        J = rng.normal(0.0, 0.5, (2 * m, 4))
        yield chi, q, p_t, J


@pytest.mark.parametrize("facing", [False, True])
@pytest.mark.parametrize("m", [1, 3, 5])
def test_grad_F_theta_matches_automatic_differentiation(m, facing):
    """(12) against CasADi's; with r_1 a fixed direction u (an approach's), q_M and
    p_t drop out."""
    rng = np.random.default_rng(10 + m + 20 * facing)
    M = (m - 1) // 2
    psi = ca.SX.sym("psi", 4)
    for chi, q, p_t, J in _configs(rng, m, 5):
        u = rng.normal(size=2) if facing else None
        u = None if u is None else u / np.linalg.norm(u)
        psi0 = chi.reshape(4)
        q_M = q[M] + ca.mtimes(ca.DM(J[2 * M : 2 * M + 2, :]), psi - psi0)  # eq. (2)
        f = None if u is None else (1.0, u)
        F = ca.sumsqr(terms.residual_steer(psi[0:2], psi[2:4], q_M, p_t, eps=0.0, facing=f)) - 1
        jac = np.asarray(ca.Function("j", [psi], [ca.jacobian(F, psi)])(psi0)).reshape(2, 2)
        got = terms.grad_F_theta(chi, q[M], p_t, J, m, facing=u)
        np.testing.assert_allclose(got, jac, atol=1e-9)


def test_a_fixed_facing_is_minus_cos_of_the_open_side_to_u_and_blind_to_translation():
    """F_theta with facing (1, u) = -cos of the angle between r_2 (10) and u, whatever
    q_M, p_t and a common shift of the robots; facing (0, u) is the paper's (5)."""
    u = np.array([np.cos(0.3), np.sin(0.3)])
    chi1, chi2 = np.array([0.1, 0.0]), np.array([-0.1, 0.0])  # r_2 = R_r (0.2, 0) = (0, 0.2)
    for shift in ([0.0, 0.0], [0.37, -0.21]):
        for q_M, p_t in (([0.0, -0.1], [0.5, 0.5]), ([0.2, 0.3], [-0.4, 0.1])):
            c1, c2 = chi1 + shift, chi2 + shift
            f = value(terms.residual_steer(c1, c2, q_M, p_t, facing=(1.0, u)), offset=1.0)
            assert f == pytest.approx(-np.sin(0.3), abs=1e-9)  # cos(pi/2 - 0.3)
            off = value(terms.residual_steer(c1, c2, q_M, p_t, facing=(0.0, u)), offset=1.0)
            assert off == pytest.approx(F_theta(c1, c2, q_M, p_t), abs=1e-12)


@pytest.mark.parametrize("m", [1, 3, 5])
def test_grad_F_d_matches_automatic_differentiation(m):
    rng = np.random.default_rng(20 + m)
    psi = ca.SX.sym("psi", 4)
    K_d = np.array([[2.0, 0.3], [0.1, 1.0]])  # not symmetric: exercises K^T + K
    for chi, q, p_t, J in _configs(rng, m, 5):
        psi0 = chi.reshape(4)
        qs = ca.DM(q.reshape(-1)) + ca.mtimes(ca.DM(J), psi - psi0)
        F = ca.sumsqr(terms.residual_distance(terms.p_v(psi[0:2], psi[2:4], qs), p_t, K_d))
        jac = np.asarray(ca.Function("j", [psi], [ca.jacobian(F, psi)])(psi0)).reshape(2, 2)
        np.testing.assert_allclose(terms.grad_F_d(chi, q, p_t, K_d, J, m), jac, atol=1e-9)


def test_grad_F_d_hand_value():
    # m = 1, J = 0: p_v = (chi1 + chi2 + q) / 3 = (1, 0); p_t = 0; K = I:
    # dF_d/dchi_i = 2 (p_v - p_t) / 3 = (2/3, 0)
    chi = np.array([[1.5, 0.0], [1.5, 0.0]])
    q = np.array([[0.0, 0.0]])
    g = terms.grad_F_d(chi, q, np.zeros(2), (1.0, 1.0), np.zeros((2, 4)), 1)
    np.testing.assert_allclose(g, [[2 / 3, 0.0], [2 / 3, 0.0]])


def test_alpha_theta_worked_case():
    grads_d = np.array([[3.0, 4.0], [0.0, 1.0]])  # norms 5 and 1
    grads_theta = np.array([[1.0, 0.0], [0.0, 2.0]])  # norms 1 and 2
    # (11): 10 / 2 * (5 / 1 + 1 / 2) = 27.5
    assert terms.alpha_theta(10.0, grads_d, grads_theta) == pytest.approx(27.5)
    # a vanishing F_theta gradient is left out instead of dividing by zero
    grads_theta0 = np.array([[0.0, 0.0], [0.0, 2.0]])
    assert terms.alpha_theta(10.0, grads_d, grads_theta0) == pytest.approx(2.5)
    assert terms.alpha_theta(10.0, grads_d, np.zeros((2, 2))) == 0.0
    assert terms.alpha_theta(10.0, grads_d, grads_theta, alpha_max=20.0) == 20.0
