"""The flexible mobile system's kinematics and shape quantities (Secs. II and III).

Robots: p_i = [x_i, y_i, theta_i] with unicycle kinematics (1); their positions chi_i
form psi = [x1, y1, x2, y2] of eq. (2). The tube is sampled by m feature points q_j,
ordered from robot 1 to robot 2, m odd with q_M = q_{(m+1)/2} in the middle.

Conventions: R_r = [[0, -1], [1, 0]] (eq. 10) makes r_2 = R_r (chi_1 - chi_2) point to
the tube's open side, so the tube bulges to the *left* of the direction chi_1 -> chi_2
(``side=+1`` in :func:`arc_tube_markers`) and the open side is on its right.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq, minimize_scalar

from tubeherd.model.geometry import to_frame

R_R = np.array([[0.0, -1.0], [1.0, 0.0]])
"""R_r of eq. (10): rotation by +90 degrees."""


def _robots_and_inputs(p: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p_arr = np.asarray(p, dtype=float)
    states, inputs = p_arr.reshape(-1, 3), np.asarray(u, dtype=float).reshape(-1, 2)
    if len(states) != len(inputs):
        raise ValueError(f"{len(states)} robot state(s) but {len(inputs)} input pair(s)")
    return p_arr, states, inputs


def unicycle_rhs(p: ArrayLike, u: ArrayLike) -> np.ndarray:
    """Unicycle kinematics, eq. (1): p_dot = [v cos(theta), v sin(theta), w].

    Parameters
    ----------
    p : array_like, shape (3,) or (2, 3)
        [x, y, theta] of one robot, or of robots 1 and 2.
    u : array_like, shape (2,) or (4,)
        [v, w], or [v1, w1, v2, w2] (m/s, rad/s).

    Returns
    -------
    np.ndarray
        p_dot, the shape of ``p``.
    """
    p_arr, states, inputs = _robots_and_inputs(p, u)
    v, w, theta = inputs[:, 0], inputs[:, 1], states[:, 2]
    return np.column_stack([v * np.cos(theta), v * np.sin(theta), w]).reshape(p_arr.shape)


def unicycle_step(p: ArrayLike, u: ArrayLike, dt: float) -> np.ndarray:
    """One discrete step of eq. (1) with inputs held for ``dt`` (the prediction model).

    The midpoint rule: x += v dt cos(theta + w dt / 2), y += v dt sin(theta + w dt / 2),
    theta += w dt. The heading is exact; the position moves the full arc length v dt
    along the exact arc's chord direction, so its error is |v| w^2 dt^3 / 24 + O(dt^5).
    theta is not wrapped. The MPC uses exactly this step.

    Parameters
    ----------
    p : array_like, shape (3,) or (2, 3)
        [x, y, theta] of one robot or of both.
    u : array_like, shape (2,) or (4,)
        [v, w] or [v1, w1, v2, w2].
    dt : float
        Step, s.

    Returns
    -------
    np.ndarray
        The state after ``dt``, the shape of ``p``.
    """
    p_arr, states, inputs = _robots_and_inputs(p, u)
    v, w = inputs[:, 0], inputs[:, 1]
    heading = states[:, 2] + w * dt / 2
    step = np.column_stack([v * dt * np.cos(heading), v * dt * np.sin(heading), w * dt])
    return (states + step).reshape(p_arr.shape)


def psi_from_robots(robots: ArrayLike) -> np.ndarray:
    """psi = [x1, y1, x2, y2] of eq. (2) from the (2, 3) robot states."""
    return np.asarray(robots, dtype=float)[:, :2].reshape(4).copy()


def virtual_center(chi: ArrayLike, q: ArrayLike) -> np.ndarray:
    """Virtual geometric centre p_v, eq. (3): the mean of chi_1, chi_2 and q_1..q_m.

    Parameters
    ----------
    chi : array_like, shape (2, 2)
        Robot positions chi_1, chi_2.
    q : array_like, shape (m, 2)
        Feature points (finite).

    Returns
    -------
    np.ndarray, shape (2,)
    """
    pts = np.vstack([np.asarray(chi, dtype=float), np.asarray(q, dtype=float).reshape(-1, 2)])
    return pts.mean(axis=0)


def size_limit_margin(chi: ArrayLike, q: ArrayLike, r_e: float, r_t: float) -> float:
    """Margin of the size limit (4): min(||q_j - p_v||, ||chi_i - p_v|| - r_e) - r_t.

    Parameters
    ----------
    chi : array_like, shape (2, 2)
        Robot positions.
    q : array_like, shape (m, 2)
        Feature points (finite).
    r_e : float
        Robot radius, m.
    r_t : float
        Object radius (minimum enclosing circle), m.

    Returns
    -------
    float
        Positive when an object of radius ``r_t`` fits, i.e. (4) holds; the minimum is
        over all j = 1..m and i = 1, 2.
    """
    chi_a = np.asarray(chi, dtype=float)
    q_a = np.asarray(q, dtype=float).reshape(-1, 2)
    p_v = virtual_center(chi_a, q_a)
    d_q = np.linalg.norm(q_a - p_v, axis=1).min()
    d_chi = np.linalg.norm(chi_a - p_v, axis=1).min() - r_e
    return float(min(d_q, d_chi) - r_t)


def _middle_marker(q: ArrayLike) -> np.ndarray:
    q_a = np.asarray(q, dtype=float).reshape(-1, 2)
    if len(q_a) % 2 == 0:
        raise ValueError(f"m must be odd to have a middle feature point q_M, got m={len(q_a)}")
    return q_a[len(q_a) // 2]


def r2_from_markers(chi: ArrayLike, q: ArrayLike) -> np.ndarray:
    """r_2 = chi_M - q_M of eq. (5), chi_M = (chi_1 + chi_2) / 2, q_M = q_{(m+1)/2}."""
    return np.asarray(chi, dtype=float).mean(axis=0) - _middle_marker(q)


def r2_from_robots(chi: ArrayLike) -> np.ndarray:
    """r_2 = R_r (chi_1 - chi_2) of eq. (10), independent of the tube's shape."""
    chi_a = np.asarray(chi, dtype=float)
    return R_R @ (chi_a[0] - chi_a[1])


def relative_orientation(
    p_t: ArrayLike, chi: ArrayLike, q: ArrayLike, use_eq10: bool = True
) -> float:
    """Relative orientation theta of eq. (5), the angle between r_1 and r_2.

    r_1 = p_t - q_M; r_2 is R_r (chi_1 - chi_2) of eq. (10) when ``use_eq10`` is true,
    else chi_M - q_M. theta = 0 when the object lies straight ahead on the open side,
    pi when it lies behind the tube.

    Parameters
    ----------
    p_t : array_like, shape (2,)
        Object position.
    chi : array_like, shape (2, 2)
        Robot positions.
    q : array_like, shape (m, 2)
        Feature points, m odd (q_M is needed for r_1).
    use_eq10 : bool
        Compute r_2 by eq. (10) rather than from the markers.

    Returns
    -------
    float
        theta in [0, pi]; NaN when r_1 or r_2 is zero (the angle is undefined) or q_M
        is NaN.
    """
    r1 = np.asarray(p_t, dtype=float) - _middle_marker(q)
    r2 = r2_from_robots(chi) if use_eq10 else r2_from_markers(chi, q)
    n1, n2 = np.linalg.norm(r1), np.linalg.norm(r2)
    if n1 == 0.0 or n2 == 0.0:
        return float("nan")
    return float(np.arccos(np.clip(r1 @ r2 / (n1 * n2), -1.0, 1.0)))


def body_angle(chi: ArrayLike) -> float:
    """phi of eq. (26): atan2(y1 - y2, x1 - x2), the angle of chi_1 - chi_2."""
    d = np.asarray(chi, dtype=float)
    return float(np.arctan2(d[0, 1] - d[1, 1], d[0, 0] - d[1, 0]))


def object_displacement_body(p_t_next: ArrayLike, p_t: ArrayLike, chi: ArrayLike) -> np.ndarray:
    """p_t^b[k+1] of eq. (25): the object's step in the body frame sigma_b[k].

    [[cos phi, sin phi], [-sin phi, cos phi]] (p_t[k+1] - p_t[k]) with phi from eq. (26)
    at ``chi`` = chi[k]. X_b is along chi_1 - chi_2 and Y_b along r_2 of eq. (10), so the
    pulling constraint (22f) is y^b >= 0.

    Returns
    -------
    np.ndarray, shape (2,)
        [x_t^b, y_t^b].
    """
    return to_frame(p_t_next, p_t, body_angle(chi))


def _arc_half_angle(ratio: float) -> float:
    """Half-angle a in (0, pi) of a circular arc with chord / length = sin(a) / a = ratio."""
    return float(brentq(lambda a: np.sinc(a / np.pi) - ratio, 0.0, np.pi, xtol=1e-15))


def arc_tube_markers(
    chi1: ArrayLike, chi2: ArrayLike, length: float, m: int, side: int = 1
) -> np.ndarray:
    """Feature points of an inextensible tube bent into a circular arc (a model f(psi) of eq. 2).

    The arc has the given length and passes through both robot positions; it bulges to
    the left of chi_1 -> chi_2 for ``side=+1`` (the open side of eq. (10) is then on the
    right) and to the right for ``side=-1``. Its half-angle a solves
    chord = length sin(a) / a (brentq); a chord equal to the length gives the straight
    segment. The m markers are interior points at arc-length fractions j / (m + 1),
    j = 1..m, ordered from robot 1 to robot 2 (the robots themselves are not included).

    Parameters
    ----------
    chi1, chi2 : array_like, shape (2,)
        Robot positions (distinct).
    length : float
        Tube length L, m.
    m : int
        Number of feature points.
    side : {1, -1}
        Bulge side.

    Returns
    -------
    np.ndarray, shape (m, 2)

    Raises
    ------
    ValueError
        If the robots coincide, ``length`` is shorter than the chord, ``m < 1`` or
        ``side`` is not +-1.
    """
    c1, c2 = np.asarray(chi1, dtype=float), np.asarray(chi2, dtype=float)
    if side not in (1, -1):
        raise ValueError(f"side must be +1 or -1, got {side}")
    if m < 1:
        raise ValueError(f"m must be at least 1, got {m}")
    delta = c2 - c1
    chord = float(np.hypot(*delta))
    if chord == 0.0:
        raise ValueError("the robot positions coincide; the arc's direction is undefined")
    if length < chord * (1 - 1e-12):
        raise ValueError(f"tube length {length} is shorter than the robot distance {chord}")
    s = np.arange(1, m + 1) / (m + 1)
    ratio = chord / length
    if ratio >= 1 - 1e-12:
        return c1 + s[:, None] * delta
    a = _arc_half_angle(ratio)
    radius = length / (2 * a)
    u = delta / chord
    bulge = side * (R_R @ u)
    center = (c1 + c2) / 2 - bulge * radius * np.cos(a)
    beta = a * (2 * s - 1)
    return center + radius * (np.cos(beta)[:, None] * bulge + np.sin(beta)[:, None] * u)


@functools.lru_cache(maxsize=256)
def max_object_radius(
    tube_length: float, m: int, r_e: float, d_min: float, d_max: float, n_grid: int = 201
) -> tuple[float, float]:
    """The largest object radius r_t allowed by (4) for an arc-shaped tube.

    Maximises min(||q_j - p_v||, ||chi_i - p_v|| - r_e) over the robot distance d in
    [d_min, min(d_max, tube_length)], with the tube modelled by :func:`arc_tube_markers`:
    a grid of ``n_grid`` distances, then a bounded scalar search around the best one.

    Parameters
    ----------
    tube_length : float
        Tube length L, m.
    m : int
        Number of feature points.
    r_e : float
        Robot radius, m.
    d_min, d_max : float
        Robot distance limits of (7e), m.
    n_grid : int
        Number of grid distances.

    Returns
    -------
    r_max : float
        The largest r_t (negative if no object fits at any distance).
    best_d : float
        The robot distance achieving it.
    """
    hi = min(d_max, tube_length)
    if not 0.0 < d_min <= hi:
        raise ValueError(f"need 0 < d_min <= min(d_max, tube_length), got {d_min}, {hi}")

    def margin(d: float) -> float:
        chi = np.array([[0.0, 0.0], [d, 0.0]])
        return size_limit_margin(chi, arc_tube_markers(chi[0], chi[1], tube_length, m), r_e, 0.0)

    grid = np.linspace(d_min, hi, n_grid)
    values = np.array([margin(d) for d in grid])
    k = int(np.argmax(values))
    best_r, best_d = float(values[k]), float(grid[k])
    lo, up = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    if up > lo:
        res = minimize_scalar(
            lambda d: -margin(d), bounds=(lo, up), method="bounded", options={"xatol": 1e-12}
        )
        if -res.fun > best_r:
            best_r, best_d = float(-res.fun), float(res.x)
    return best_r, best_d


def max_robot_distance(
    r_t: float,
    tube_length: float,
    m: int,
    r_e: float,
    d_min: float,
    d_max: float,
    n_grid: int = 151,
) -> float:
    """The largest robot distance d in [d_min, d_max] at which an object of radius r_t
    satisfies (4) with the tube an arc (:func:`arc_tube_markers`): beyond it the loop
    is too flat to hold the object. The d of the largest margin of (4) when no d in the
    range satisfies it. Grid of ``n_grid`` distances (1 mm at the default range)."""
    hi = min(d_max, tube_length)
    grid = np.linspace(d_min, hi, n_grid)
    margins = np.array(
        [
            size_limit_margin(
                np.array([[0.0, 0.0], [d, 0.0]]),
                arc_tube_markers((0.0, 0.0), (d, 0.0), tube_length, m),
                r_e,
                r_t,
            )
            for d in grid
        ]
    )
    ok = grid[margins > 0.0]
    return float(ok.max()) if ok.size else float(grid[int(np.argmax(margins))])
