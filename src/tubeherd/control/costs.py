"""The cost terms of the enveloping (7a) and transport (22a) problems, each written once.

Every term is written with CasADi operations, so the same function builds the
symbolic MPC problem (``casadi.SX`` arguments) and evaluates numbers (floats,
numpy arrays or ``casadi.DM``; the result is then a ``casadi.DM``, convert it
with ``float``). Points are 2-vectors; the markers ``q`` are the stacked
vector ``[x_1^f, y_1^f, ..., x_m^f, y_m^f]`` of eq. (2) (a (m, 2) numpy array
is accepted too and is stacked row by row).

Terms that the paper writes as piecewise functions are written with
``casadi.if_else`` and are C1 (continuous with a continuous gradient), which
the interior-point solvers need.

The numeric functions at the end (:func:`grad_F_theta`, :func:`grad_F_d`,
:func:`alpha_theta`) are the weight rule (11)-(13) that the caller evaluates
from feedback before each solve.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

__all__ = [
    "R_r",
    "F_u",
    "F_d",
    "p_v",
    "r2",
    "F_theta",
    "F_t_point",
    "F_t",
    "d_hyperplane",
    "F_h",
    "F_o",
    "F_apf",
    "r_theta",
    "r_t_point",
    "r_h",
    "r_apf",
    "r_t",
    "r_o",
    "grad_F_theta",
    "grad_F_d",
    "alpha_theta",
]

#: The rotation by +90 degrees of eq. (10). A fixed matrix of the method, not a tuning value.
R_r = np.array([[0.0, -1.0], [1.0, 0.0]])


def _vec(x):
    """A CasADi column (symbolic kept as is, numbers as DM)."""
    if isinstance(x, ca.SX | ca.MX | ca.DM):
        return x
    a = np.asarray(x, dtype=float)
    return ca.DM(a.reshape(-1))


def _mat(M, n: int) -> np.ndarray:
    """A numeric (n, n) weight matrix from its diagonal (n,) or the full matrix."""
    a = np.asarray(M, dtype=float)
    if a.ndim == 1:
        if a.shape != (n,):
            raise ValueError(f"expected a diagonal of {n} weights, got shape {a.shape}")
        return np.diag(a)
    if a.shape != (n, n):
        raise ValueError(f"expected a ({n}, {n}) weight matrix, got shape {a.shape}")
    return a


def _norm(x, eps: float):
    """||x|| guarded as sqrt(x^T x + eps), smooth at x = 0."""
    return ca.sqrt(ca.dot(x, x) + eps)


def _points(q):
    """The 2-vectors of a stacked marker vector (or a (m, 2) array)."""
    if not isinstance(q, ca.SX | ca.MX | ca.DM):
        q = np.asarray(q, dtype=float).reshape(-1)
    q = _vec(q)
    n = q.numel()
    if n % 2:
        raise ValueError(f"a stacked point vector needs an even length, got {n}")
    return [q[2 * j : 2 * j + 2] for j in range(n // 2)]


# ------------------------------------------------------------------ eqs. (8), (9), (23)


def F_u(u, Q_u):
    """Control input term F_u = u^T Q_u u, eq. (8) (and the transport term of 22a).

    Parameters
    ----------
    u : (4,) array or casadi column
        ``[v1, w1, v2, w2]``.
    Q_u : (4,) diagonal or (4, 4) matrix
        Positive definite weight.
    """
    u = _vec(u)
    return ca.mtimes([u.T, _mat(Q_u, 4), u])


def F_d(p, target, K_d):
    """Distance error (p - target)^T K_d (p - target).

    Eq. (9) with ``p = p^v`` and ``target = p_t`` (enveloping), eq. (23) with
    ``p = p_t`` and ``target = T_z`` (transport).

    Parameters
    ----------
    p, target : (2,) array or casadi column
    K_d : (2,) diagonal or (2, 2) matrix
    """
    e = _vec(p) - _vec(target)
    return ca.mtimes([e.T, _mat(K_d, 2), e])


def p_v(chi1, chi2, q):
    """Virtual geometric centre p^v = (chi_1 + chi_2 + sum_j q_j) / (m + 2), eq. (3)."""
    pts = _points(q)
    s = _vec(chi1) + _vec(chi2)
    for qj in pts:
        s = s + qj
    return s / (len(pts) + 2)


def r2(chi1, chi2):
    """Direction of the system r_2 = R_r (chi_1 - chi_2), eq. (10).

    It points from the tube to its open side when the tube bulges to the left
    of the direction chi_1 -> chi_2.
    """
    return ca.mtimes(R_r, _vec(chi1) - _vec(chi2))


# ------------------------------------------------------------------------ steer term


def F_theta(chi1, chi2, q_M, p_t, eps: float = 1e-12):
    """Steer term F_theta = -cos(theta), section III-A c) with eq. (5).

    ``theta`` is the angle between r_1 = p_t - q_M and r_2 of eq. (10), so
    F_theta = -r_1.r_2 / (||r_1|| ||r_2||): -1 with the object straight on the
    open side, +1 straight behind the tube.

    Parameters
    ----------
    chi1, chi2 : (2,)
        Robot positions.
    q_M : (2,)
        Middle marker q_{(m+1)/2}.
    p_t : (2,)
        Object centre.
    eps : float
        Added inside the square roots of the norms, so that the term stays
        finite where a vector vanishes.
    """
    r_1 = _vec(p_t) - _vec(q_M)
    r_2 = r2(chi1, chi2)
    return -ca.dot(r_1, r_2) / (_norm(r_1, eps) * _norm(r_2, eps))


# ----------------------------------------------------------- target collision (14)-(15)


def F_t_point(h, p_t, r0, k_t, eps: float = 1e-12):
    """Repulsion of one point from the object, F_t^d of eq. (15).

    0.5 k_t (1/r0 - 1/||h - p_t||)^2 where ||h - p_t|| < r0, else 0; the value
    and the gradient both vanish at ||h - p_t|| = r0, so the term is C1.
    """
    rho = _norm(_vec(h) - _vec(p_t), eps)
    return ca.if_else(rho < r0, 0.5 * k_t * (1.0 / r0 - 1.0 / rho) ** 2, 0.0)


def F_t(chi1, chi2, q, p_t, r_t, r_e, k_t, eps: float = 1e-12):
    """Target collision penalty, eq. (14).

    The sum of eq. (15) over the robots (r_0 = r_t + r_e) and the markers
    (r_0 = r_t).
    """
    total = F_t_point(chi1, p_t, r_t + r_e, k_t, eps) + F_t_point(chi2, p_t, r_t + r_e, k_t, eps)
    for qj in _points(q):
        total = total + F_t_point(qj, p_t, r_t, k_t, eps)
    return total


# ----------------------------------------------------------- obstacle avoidance (19)-(24)


def d_hyperplane(h, w, b):
    """Distance of ``h`` from the hyperplane H_- : w^T p + b = -1, eq. (21).

    d(h) = (w^T h + b + 1) / ||w||, positive on the system's side of (16).
    """
    w = _vec(w)
    return (ca.dot(w, _vec(h)) + b + 1.0) / ca.sqrt(ca.dot(w, w))


def F_h(d, d_min):
    """Bump repulsion of eq. (20): 1 + cos(pi d / d_min) for d < d_min, else 0.

    The printed formula falls again for d < 0 (it is 0 at d = -d_min), which
    would reward crossing the hyperplane; here it is held at its maximum 2 for
    d <= 0. Value and slope are continuous at d = 0 and d = d_min (C1).
    """
    bump = 1.0 + ca.cos(np.pi * d / d_min)
    return ca.if_else(d <= 0, 2.0, ca.if_else(d < d_min, bump, 0.0))


def F_o(points: Sequence, hyperplanes: Sequence, d_min):
    """Max-margin obstacle term, eqs. (19) and (24).

    Parameters
    ----------
    points : sequence of (2,)
        The system points h_i: ``[chi_1, q_1, ..., q_m, chi_2]`` for (19),
        ``[chi_1, p_t, chi_2]`` for (24).
    hyperplanes : sequence of (w, b, active)
        One max-margin hyperplane (16)-(18) per obstacle, ``w`` (2,), ``b``
        scalar and ``active`` a 0/1 weight (0 for an unused slot).
    d_min : float
        Safe margin of eq. (20).
    """
    total = 0.0
    for w, b, active in hyperplanes:
        s = 0.0
        for h in points:
            s = s + F_h(d_hyperplane(h, w, b), d_min)
        total = total + active * s
    return total


def F_apf(points: Sequence, closest: Sequence, active: Sequence, eta, rho0, eps: float = 1e-12):
    """Artificial-potential-field baseline of section IV-B 3) (Khatib's repulsion, [27]).

    sum over obstacles and points of 0.5 eta (1/rho - 1/rho0)^2 where
    rho < rho0, else 0; rho = ||h - o*|| with o* the closest obstacle point to
    h measured from feedback (fixed over the horizon). C1 at rho = rho0.

    Parameters
    ----------
    points : sequence of (2,)
        System points h_i, as in :func:`F_o`.
    closest : sequence (one per obstacle) of sequences (one per point) of (2,)
        ``closest[k][i]`` is the point of obstacle k closest to ``points[i]``.
    active : sequence of 0/1
        One weight per obstacle (0 for an unused slot).
    eta, rho0 : float
        Gain and range of the repulsion.
    """
    total = 0.0
    for o_k, a_k in zip(closest, active, strict=True):
        s = 0.0
        for h, o in zip(points, o_k, strict=True):
            rho = _norm(_vec(h) - _vec(o), eps)
            s = s + ca.if_else(rho < rho0, 0.5 * eta * (1.0 / rho - 1.0 / rho0) ** 2, 0.0)
        total = total + a_k * s
    return total


# ------------------------------------------------------------ least-squares residuals
#
# Every term of (7a) and (22a) is, up to a constant, a squared residual; the
# Gauss-Newton SQP (tubeherd.control.sqp) minimises the sum of squares. Each
# residual r below satisfies r^T r = term + constant (tested):


def r_theta(chi1, chi2, q_M, p_t, eps: float = 1e-12):
    """Residual of the steer term: ||r||^2 = 1 - cos(theta) = F_theta + 1.

    r = (z_1 - z_2) / sqrt(2) with z_1, z_2 the unit vectors of r_1 = p_t - q_M
    and r_2 of eq. (10), since ||z_1 - z_2||^2 = 2 - 2 z_1.z_2.
    """
    r_1 = _vec(p_t) - _vec(q_M)
    r_2 = r2(chi1, chi2)
    return (r_1 / _norm(r_1, eps) - r_2 / _norm(r_2, eps)) / np.sqrt(2.0)


def r_t_point(h, p_t, r0, k_t, eps: float = 1e-12):
    """Residual of eq. (15): r^2 = F_t^d, r = sqrt(k_t / 2) (1/r0 - 1/||h - p_t||) inside r0."""
    rho = _norm(_vec(h) - _vec(p_t), eps)
    return ca.if_else(rho < r0, np.sqrt(0.5 * k_t) * (1.0 / r0 - 1.0 / rho), 0.0)


def r_h(d, d_min):
    """Residual of eq. (20): r^2 = F_h, since 1 + cos(pi d / d_min) = 2 cos^2(pi d / (2 d_min)).

    sqrt(2) for d <= 0 (the held maximum of :func:`F_h`), 0 for d >= d_min.
    """
    bump = np.sqrt(2.0) * ca.cos(np.pi * d / (2.0 * d_min))
    return ca.if_else(d <= 0, np.sqrt(2.0), ca.if_else(d < d_min, bump, 0.0))


def r_apf(h, o, eta, rho0, eps: float = 1e-12):
    """Residual of the APF baseline: r^2 = 0.5 eta (1/rho - 1/rho0)^2 inside rho0 (:func:`F_apf`)."""
    rho = _norm(_vec(h) - _vec(o), eps)
    return ca.if_else(rho < rho0, np.sqrt(0.5 * eta) * (1.0 / rho - 1.0 / rho0), 0.0)


def r_t(chi1, chi2, q, p_t, r_t, r_e, k_t, eps: float = 1e-12) -> list:
    """Residuals of eq. (14), one per robot and marker: their squares sum to :func:`F_t`."""
    return [
        r_t_point(chi1, p_t, r_t + r_e, k_t, eps),
        r_t_point(chi2, p_t, r_t + r_e, k_t, eps),
        *(r_t_point(qj, p_t, r_t, k_t, eps) for qj in _points(q)),
    ]


def r_o(points: Sequence, hyperplanes: Sequence, d_min) -> list:
    """Residuals of eqs. (19) and (24), one per point and hyperplane: squares sum to :func:`F_o`.

    ``active`` (0 or 1) scales each hyperplane's residuals as sqrt(active).
    """
    return [
        ca.sqrt(active) * r_h(d_hyperplane(h, w, b), d_min)
        for w, b, active in hyperplanes
        for h in points
    ]


# ------------------------------------------------------------- weight rule (11)-(13)


def _J_block(J: np.ndarray, j: int, i: int) -> np.ndarray:
    """J_i^j: rows of marker j (0-based), columns of robot i (0-based)."""
    return J[2 * j : 2 * j + 2, 2 * i : 2 * i + 2]


def grad_F_theta(
    chi: np.ndarray, q_M: np.ndarray, p_t: np.ndarray, J: np.ndarray, m: int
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

    Returns
    -------
    (2, 2) array
        Row i is dF_theta/dchi_{i+1}.
    """
    chi = np.asarray(chi, dtype=float).reshape(2, 2)
    J = np.asarray(J, dtype=float).reshape(2 * m, 4)
    r_1 = np.asarray(p_t, dtype=float) - np.asarray(q_M, dtype=float)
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
    K = _mat(K_d, 2)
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
