"""The task terms of the enveloping (7a) and transport (22a) objectives, each written
once, as a least-squares residual.

Every term is ``weight * (||r||^2 - offset)`` for a residual vector r (a
:class:`Term`): the interior-point NLP minimises the weighted sums of squares and the
condensed SQP (:mod:`tubeherd.control.mpc.sqp`) linearises the same residuals for its
Gauss-Newton Hessian. The offset is a constant (1 for the steer term, 0 elsewhere), so
it changes no solution; it only makes the reported value the paper's. The residuals of
the obstacle terms (19)-(24) live with their methods in :mod:`tubeherd.avoidance`.

Residuals are written with CasADi operations, so the same function builds the
symbolic problem (``casadi.SX`` arguments) and evaluates numbers (numpy arrays or
``casadi.DM``; the result is then a ``casadi.DM``). Points are 2-vectors; the markers
``q`` are the stacked vector ``[x_1^f, y_1^f, ..., x_m^f, y_m^f]`` of eq. (2) (a (m, 2)
numpy array is accepted too and is stacked row by row). Terms that the paper writes
piecewise are written with ``casadi.if_else`` and their squares are C1, which the
interior-point solvers need.

The numeric functions at the end (:func:`grad_F_theta`, :func:`grad_F_d`,
:func:`alpha_theta`) are the weight rule (11)-(13) that the caller evaluates from
feedback before each solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "R_r",
    "Term",
    "alpha_theta",
    "grad_F_d",
    "grad_F_theta",
    "p_v",
    "r2",
    "residual_distance",
    "residual_input",
    "residual_steer",
    "residual_target",
    "residual_target_point",
    "value",
    "weight_root",
]

#: The rotation by +90 degrees of eq. (10). A fixed matrix of the method, not a tuning value.
R_r = np.array([[0.0, -1.0], [1.0, 0.0]])


@dataclass(frozen=True)
class Term:
    """One term of an MPC objective at one stage: ``weight * (||residual||^2 - offset)``.

    Attributes:
        name: the paper's name of the term (``"F_d"``).
        weight: its weight (a CasADi expression of the problem's parameters).
        residual: the residual vector (CasADi column).
        offset: the constant with ``||residual||^2 = term + offset``.
    """

    name: str
    weight: Any
    residual: Any
    offset: float = 0.0


def value(residual: Any, offset: float = 0.0) -> float:
    """The numeric value ``||residual||^2 - offset`` of a term."""
    return float(ca.sumsqr(_vec(residual))) - offset


def _vec(x: Any) -> Any:
    """A CasADi column (symbolic kept as is, numbers as DM)."""
    if isinstance(x, ca.SX | ca.MX | ca.DM):
        return x
    return ca.DM(np.asarray(x, dtype=float).reshape(-1))


def weight_root(M: Any, n: int) -> np.ndarray:
    """L with L^T L = (M + M^T) / 2, for a positive definite weight given as its
    diagonal (n,) or as the (n, n) matrix, so that x^T M x = ||L x||^2."""
    a = np.asarray(M, dtype=float)
    if a.ndim == 1:
        if a.shape != (n,):
            raise ValueError(f"expected a diagonal of {n} weights, got shape {a.shape}")
        a = np.diag(a)
    elif a.shape != (n, n):
        raise ValueError(f"expected a ({n}, {n}) weight matrix, got shape {a.shape}")
    return np.linalg.cholesky((a + a.T) / 2).T


def _norm(x: Any, eps: float) -> Any:
    """||x|| guarded as sqrt(x^T x + eps), smooth at x = 0."""
    return ca.sqrt(ca.dot(x, x) + eps)


def _points(q: Any) -> list[Any]:
    """The 2-vectors of a stacked marker vector (or a (m, 2) array)."""
    if not isinstance(q, ca.SX | ca.MX | ca.DM):
        q = np.asarray(q, dtype=float).reshape(-1)
    q = _vec(q)
    n = q.numel()
    if n % 2:
        raise ValueError(f"a stacked point vector needs an even length, got {n}")
    return [q[2 * j : 2 * j + 2] for j in range(n // 2)]


# ------------------------------------------------------------------ eqs. (8), (9), (23)


def residual_input(u: Any, Q_u: Any) -> Any:
    """Residual of the input term (8): L u with L^T L = Q_u, so ||r||^2 = u^T Q_u u.

    Parameters
    ----------
    u : (4,)
        ``[v1, w1, v2, w2]``.
    Q_u : (4,) diagonal or (4, 4) matrix
        Positive definite weight.
    """
    return ca.mtimes(weight_root(Q_u, 4), _vec(u))


def residual_distance(p: Any, target: Any, K_d: Any) -> Any:
    """Residual of the distance error: L (p - target), ||r||^2 = (p - target)^T K_d (p - target).

    Eq. (9) with ``p = p^v`` and ``target = p_t`` (enveloping), eq. (23) with
    ``p = p_t`` and ``target = T_z`` (transport).
    """
    return ca.mtimes(weight_root(K_d, 2), _vec(p) - _vec(target))


def p_v(chi1: Any, chi2: Any, q: Any) -> Any:
    """Virtual geometric centre p^v = (chi_1 + chi_2 + sum_j q_j) / (m + 2), eq. (3)."""
    pts = _points(q)
    s = _vec(chi1) + _vec(chi2)
    for qj in pts:
        s = s + qj
    return s / (len(pts) + 2)


def r2(chi1: Any, chi2: Any) -> Any:
    """Direction of the system r_2 = R_r (chi_1 - chi_2), eq. (10).

    It points from the tube to its open side when the tube bulges to the left of the
    direction chi_1 -> chi_2.
    """
    return ca.mtimes(R_r, _vec(chi1) - _vec(chi2))


# ------------------------------------------------------------------------ steer term


def residual_steer(
    chi1: Any, chi2: Any, q_M: Any, p_t: Any, eps: float = 1e-12, facing: Any = None
) -> Any:
    """Residual of the steer term F_theta = -cos(theta) (section III-A c, eq. 5): offset 1.

    r = (z_1 - z_2) / sqrt(2) with z_1, z_2 the unit vectors of r_1 = p_t - q_M and r_2
    of eq. (10), since ||z_1 - z_2||^2 = 2 - 2 z_1.z_2: ||r||^2 = 1 - cos(theta), which
    is F_theta + 1 (-1 with the object straight on the open side, +1 behind the tube).
    ``eps`` guards the norms where a vector vanishes. ``facing``, a pair (on, u): where
    ``on`` is 1, r_1 is the fixed direction u (an approach's), which the system's
    translation does not turn.
    """
    r_1 = _vec(p_t) - _vec(q_M)
    if facing is not None:
        on, u = facing
        r_1 = (1 - on) * r_1 + on * _vec(u)
    r_2 = r2(chi1, chi2)
    return (r_1 / _norm(r_1, eps) - r_2 / _norm(r_2, eps)) / np.sqrt(2.0)


# ----------------------------------------------------------- target collision (14)-(15)


def residual_target_point(h: Any, p_t: Any, r0: Any, k_t: float, eps: float = 1e-12) -> Any:
    """Residual of eq. (15): sqrt(k_t / 2) (1/r0 - 1/||h - p_t||) inside r0, else 0.

    Written as sqrt(k_t / 2) min(0, 1/r0 - 1/rho): its square, 0.5 k_t (1/r0 - 1/rho)^2
    inside, and the square's gradient both vanish at rho = r0, so the term is C1.
    """
    rho = _norm(_vec(h) - _vec(p_t), eps)
    return np.sqrt(0.5 * k_t) * ca.fmin(0.0, 1.0 / r0 - 1.0 / rho)


def residual_target(
    chi1: Any, chi2: Any, q: Any, p_t: Any, radius: Any, r_e: float, k_t: float
) -> Any:
    """Residuals of eq. (14), one per robot (r_0 = r_t + r_e) and marker (r_0 = r_t),
    stacked; ``radius`` is r_t of the object's minimum enclosing circle."""
    rows = [
        residual_target_point(chi1, p_t, radius + r_e, k_t),
        residual_target_point(chi2, p_t, radius + r_e, k_t),
        *(residual_target_point(qj, p_t, radius, k_t) for qj in _points(q)),
    ]
    return ca.vertcat(*rows)


# ------------------------------------------------------------- weight rule (11)-(13)


def _J_block(J: np.ndarray, j: int, i: int) -> np.ndarray:
    """J_i^j: rows of marker j (0-based), columns of robot i (0-based)."""
    return J[2 * j : 2 * j + 2, 2 * i : 2 * i + 2]


def grad_F_theta(
    chi: np.ndarray,
    q_M: np.ndarray,
    p_t: np.ndarray,
    J: np.ndarray,
    m: int,
    facing: np.ndarray | None = None,
) -> np.ndarray:
    """Gradient of F_theta with respect to chi_1 and chi_2, eq. (12).

    dF_theta/dchi_i = z_2^T (I - z_1 z_1^T)/||r_1|| J_i^M
                      + (-1)^i z_1^T (I - z_2 z_2^T)/||r_2|| R_r,

    with z_1 = r_1/||r_1||, z_2 = r_2/||r_2||, r_1 = p_t - q_M, r_2 from (10)
    and J_i^M the block of J at the middle two rows and the columns of robot
    i. The marker q_M moves with the robots by eq. (2), dr_1/dchi_i = -J_i^M,
    and dr_2/dchi_i = (-1)^(i+1) R_r; the printed signs agree with automatic
    differentiation of :func:`F_theta` (checked in the tests).

    Parameters
    ----------
    chi : (2, 2)
        Robot positions, one per row.
    q_M : (2,)
        Middle marker.
    p_t : (2,)
        Object centre.
    J : (2m, 4)
        Jacobian of eq. (2).
    m : int
        Number of markers (odd).
    facing : (2,), optional
        A fixed r_1 (:func:`residual_steer`'s ``facing``): the first term is then 0.

    Returns
    -------
    (2, 2) array
        Row i is dF_theta/dchi_{i+1}.
    """
    chi = np.asarray(chi, dtype=float).reshape(2, 2)
    J = np.asarray(J, dtype=float).reshape(2 * m, 4)
    if facing is None:
        r_1 = np.asarray(p_t, dtype=float) - np.asarray(q_M, dtype=float)
    else:
        r_1, J = np.asarray(facing, dtype=float).reshape(2), np.zeros_like(J)
    r_2 = R_r @ (chi[0] - chi[1])
    n1, n2 = np.linalg.norm(r_1), np.linalg.norm(r_2)
    z1, z2 = r_1 / n1, r_2 / n2
    eye = np.eye(2)
    M = (m - 1) // 2  # 0-based index of q_M
    out = np.empty((2, 2))
    for i in range(2):
        sign = -1.0 if i == 0 else 1.0  # (-1)^i with i = 1, 2
        out[i] = z2 @ (eye - np.outer(z1, z1)) / n1 @ _J_block(J, M, i) + sign * (
            z1 @ (eye - np.outer(z2, z2)) / n2 @ R_r
        )
    return out


def grad_F_d(
    chi: np.ndarray, q: np.ndarray, p_t: np.ndarray, K_d, J: np.ndarray, m: int
) -> np.ndarray:
    """Gradient of F_d with respect to chi_1 and chi_2, eq. (13).

    dF_d/dchi_i = (p^v - p_t)^T (K_d^T + K_d) (I + sum_j J_i^j) / (m + 2).

    Parameters
    ----------
    chi : (2, 2)
        Robot positions.
    q : (m, 2)
        Markers.
    p_t : (2,)
        Object centre.
    K_d : (2,) diagonal or (2, 2)
        Weight of eq. (9).
    J : (2m, 4)
        Jacobian of eq. (2).
    m : int
        Number of markers.

    Returns
    -------
    (2, 2) array
        Row i is dF_d/dchi_{i+1}.
    """
    chi = np.asarray(chi, dtype=float).reshape(2, 2)
    q = np.asarray(q, dtype=float).reshape(m, 2)
    J = np.asarray(J, dtype=float).reshape(2 * m, 4)
    K = _diag_or_matrix(K_d, 2)
    pv = (chi.sum(axis=0) + q.sum(axis=0)) / (m + 2)
    e = (pv - np.asarray(p_t, dtype=float)) @ (K.T + K)
    out = np.empty((2, 2))
    for i in range(2):
        dpv = (np.eye(2) + sum(_J_block(J, j, i) for j in range(m))) / (m + 2)
        out[i] = e @ dpv
    return out


def alpha_theta(
    alpha_d: float,
    grads_d: np.ndarray,
    grads_theta: np.ndarray,
    eps: float = 1e-9,
    alpha_max: float | None = None,
) -> float:
    """Weight of the steer term, eq. (11).

    alpha_theta = alpha_d / 2 * sum_i ||dF_d/dchi_i|| / ||dF_theta/dchi_i||.

    Parameters
    ----------
    alpha_d : float
        Weight of the distance term.
    grads_d, grads_theta : (2, 2)
        Rows dF_d/dchi_i and dF_theta/dchi_i (:func:`grad_F_d`, :func:`grad_F_theta`).
    eps : float
        A robot whose F_theta gradient norm is at most ``eps`` (theta = 0 or
        pi, where F_theta is stationary) contributes nothing to the sum
        instead of an unbounded ratio; 0 when both do.
    alpha_max : float, optional
        Upper clip of the result (none by default, as in the paper).
    """
    gd = np.linalg.norm(np.asarray(grads_d, dtype=float).reshape(2, 2), axis=1)
    gt = np.linalg.norm(np.asarray(grads_theta, dtype=float).reshape(2, 2), axis=1)
    ratios = [a / b for a, b in zip(gd, gt, strict=True) if b > eps]
    value = 0.5 * alpha_d * float(sum(ratios))
    if alpha_max is not None:
        value = min(value, alpha_max)
    return value


def _diag_or_matrix(M: Any, n: int) -> np.ndarray:
    a = np.asarray(M, dtype=float)
    return np.diag(a) if a.ndim == 1 else a.reshape(n, n)
