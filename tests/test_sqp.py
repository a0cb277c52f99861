"""The condensed SQP's derivatives against finite differences (tubeherd.control.sqp)."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.control import EnvelopingProblem, TransportProblem
from tubeherd.core import Rect
from tubeherd.scenario import ControllerSettings, Robots

ARENA = Rect(0.0, 0.0, 1.4, 0.8)
ROBOTS = Robots(initial=((0.5, 0.25, np.pi / 2), (0.3, 0.25, np.pi / 2)))
N = 5


def _setup(kind: str):
    """A short-horizon problem, its SQP, parameters and a random input sequence."""
    ctrl = ControllerSettings(horizon=N, control_steps=1)
    robots = np.array([[0.5, 0.25, 1.4], [0.3, 0.27, 1.7]])
    if kind == "envelop":
        P = EnvelopingProblem(ctrl, ROBOTS, ARENA, 3, n_obstacles=1, solver="sqp", jit=False)
        s = np.array([0.25, 0.5, 0.75])
        J = np.hstack([np.kron((1 - s)[:, None], np.eye(2)), np.kron(s[:, None], np.eye(2))])
        q = (1 - s)[:, None] * robots[0, :2] + s[:, None] * robots[1, :2] - [0.0, 0.05]
        values = dict(robots=robots, q=q, J=J, p_t=np.array([0.45, 0.62]), r_t=0.04)
        extra = dict(alpha_theta=3.0, steer_active=True, obstacles=[(np.array([-8.0, 1.0]), 5.0)])
    else:
        P = TransportProblem(ctrl, ROBOTS, ARENA, n_obstacles=1, solver="sqp", jit=False)
        J_t = 0.5 * np.hstack([np.eye(2), np.eye(2)])
        values = dict(robots=robots, p_t=np.array([0.4, 0.2]), J_t=J_t, T_z=np.array([0.15, 0.65]))
        extra = dict(r_t=0.04, obstacles=[(np.array([0.0, -10.0]), 5.0)])
    # capture the arguments the problem hands to its SQP
    seen = {}
    inner = P.backend.sqp.solve

    def spy(*args, **kwargs):
        seen["args"] = args
        return inner(*args, **kwargs)

    P.backend.sqp.solve = spy
    P.solve(**values, **extra)
    x0, _, p, lb, ub, _, _ = seen["args"]
    U = np.random.default_rng(3).uniform(-0.05, 0.05, N * 4)
    return P.backend.sqp, x0, p, lb, ub, U


def _derivatives(S, x0, p, U, mu):
    """Gradient of f + mu^T c and the exact reduced Hessian of it, at U."""
    X, _, _ = S._evaluate(x0, U, p)
    R = np.asarray(S._R(p))
    H_gn, g, A = S._qp(X, U, p, R, None, None)
    nz = S.nx + S.nu
    AB, _, gz, Jc = (a.copy() for a in S._lin(X[:N].reshape(-1), U, p))
    AB = AB.reshape(N, nz, S.nx).transpose(0, 2, 1)
    gz = gz.reshape(N, nz)
    Jc = Jc.reshape(N, nz, S.nc).transpose(0, 2, 1)
    H = S._exact_hessian(X, U, p, R, AB, gz, Jc, mu.reshape(N, S.nc))
    return g + A.T @ mu, H, H_gn


@pytest.mark.parametrize("kind", ["envelop", "transport"])
def test_gradient_and_exact_hessian_match_finite_differences(kind):
    S, x0, p, _, _, U = _setup(kind)
    mu = np.random.default_rng(5).uniform(-1.0, 1.0, N * S.nc)

    def lagrangian(V):
        _, f, c = S._evaluate(x0, V, p)
        return f + mu @ c

    g, H, H_gn = _derivatives(S, x0, p, U, mu)
    h = 1e-6
    g_fd = np.array(
        [(lagrangian(U + h * e) - lagrangian(U - h * e)) / (2 * h) for e in np.eye(U.size)]
    )
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-6 * np.abs(g).max())
    h = 1e-5
    H_fd = np.column_stack(
        [
            (_derivatives(S, x0, p, U + h * e, mu)[0] - _derivatives(S, x0, p, U - h * e, mu)[0])
            / (2 * h)
            for e in np.eye(U.size)
        ]
    )
    np.testing.assert_allclose(H, H_fd, atol=1e-5 * np.abs(H).max())
    np.testing.assert_allclose(H, H.T, atol=1e-9 * np.abs(H).max())
    # the Gauss-Newton Hessian differs (it drops the second-order terms) and is positive definite
    assert np.abs(H_gn - H).max() > 1e-6 * np.abs(H).max()
    assert np.linalg.eigvalsh(H_gn).min() > 0


@pytest.mark.parametrize("hessian", ["exact", "gauss-newton"])
def test_sqp_converges_to_a_kkt_point(hessian):
    """After convergence the QP from the solution takes (almost) no step: stationarity."""
    S, x0, p, lb, ub, U = _setup("envelop")
    S.hessian = hessian
    lo, hi = np.array([-0.15, -0.4] * 2), np.array([0.15, 0.4] * 2)
    out = S.solve(x0, U.reshape(N, 4), p, lb, ub, lo, hi, max_iter=100, tol=1e-8)
    assert out.success, out.status
    assert out.violation <= 1e-6
    again = S.solve(x0, out.U, p, lb, ub, lo, hi, max_iter=1)
    np.testing.assert_allclose(again.U, out.U, atol=1e-6)
