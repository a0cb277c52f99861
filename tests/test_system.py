"""Kinematics and shape quantities against hand-worked cases and independent references."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.model.kinematics import (
    arc_tube_markers,
    body_angle,
    max_object_radius,
    object_displacement_body,
    psi_from_robots,
    r2_from_markers,
    r2_from_robots,
    relative_orientation,
    size_limit_margin,
    unicycle_rhs,
    unicycle_step,
    virtual_center,
)


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a), np.asarray(b)
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def test_unicycle_rhs_eq1() -> None:
    np.testing.assert_allclose(
        unicycle_rhs([1.0, 2.0, np.pi / 2], [2.0, 0.3]), [0, 2, 0.3], atol=1e-15
    )
    both = unicycle_rhs([[0, 0, 0], [5, 5, np.pi]], [1.0, -0.2, 0.5, 0.1])
    np.testing.assert_allclose(both, [[1, 0, -0.2], [-0.5, 0, 0.1]], atol=1e-15)
    with pytest.raises(ValueError):
        unicycle_rhs([[0, 0, 0], [1, 1, 0]], [1.0, 0.0])


def exact_arc(p: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    x, y, th = p
    if w == 0:
        return np.array([x + v * dt * np.cos(th), y + v * dt * np.sin(th), th])
    return np.array(
        [
            x + v / w * (np.sin(th + w * dt) - np.sin(th)),
            y - v / w * (np.cos(th + w * dt) - np.cos(th)),
            th + w * dt,
        ]
    )


@pytest.mark.parametrize("dt", [0.15, 0.05, 0.01])
def test_unicycle_step_vs_exact_arc(dt: float) -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)])
        v, w = rng.uniform(-0.15, 0.15), rng.choice([-1, 1]) * rng.uniform(0.05, 0.4)
        err = np.linalg.norm(unicycle_step(p, [v, w], dt)[:2] - exact_arc(p, v, w, dt)[:2])
        # Chord v dt against 2 (v / w) sin(w dt / 2) along the same direction.
        assert err == pytest.approx(abs(v) * w**2 * dt**3 / 24, rel=1e-2, abs=1e-14)
        assert unicycle_step(p, [v, w], dt)[2] == pytest.approx(p[2] + w * dt, abs=1e-15)
    p2 = np.array([[0.0, 0.0, 0.3], [1.0, 1.0, -2.0]])
    both = unicycle_step(p2, [0.1, 0.0, 0.1, 0.2], 0.15)
    np.testing.assert_allclose(both[0], exact_arc(p2[0], 0.1, 0.0, 0.15), atol=1e-15)
    np.testing.assert_allclose(both[1], unicycle_step(p2[1], [0.1, 0.2], 0.15), atol=1e-15)


def test_psi_and_virtual_center_eq3() -> None:
    robots = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -1.0]])
    np.testing.assert_array_equal(psi_from_robots(robots), [1, 2, 3, 4])
    chi = np.array([[-1.0, 0.0], [1.0, 0.0]])
    q = np.array([[-1.0, -2.0], [0.0, -2.0], [1.0, -2.0]])
    np.testing.assert_allclose(virtual_center(chi, q), [0.0, -1.2])


def test_size_limit_margin_eq4_hand_worked() -> None:
    chi = np.array([[-1.0, 0.0], [1.0, 0.0]])
    # m = 1, q = (0, -1): p_v = (0, -1/3); ||q - p_v|| = 2/3; ||chi - p_v|| = sqrt(10)/3.
    q1 = np.array([[0.0, -1.0]])
    assert size_limit_margin(chi, q1, 0.5, 0.1) == pytest.approx(np.sqrt(10) / 3 - 0.5 - 0.1)
    assert size_limit_margin(chi, q1, 0.2, 0.1) == pytest.approx(2 / 3 - 0.1)
    # m = 3 on the line y = -2: p_v = (0, -1.2); markers at 0.8 and sqrt(1.64); robots at
    # sqrt(2.44). With r_e = 0.9 the robots bind: sqrt(2.44) - 0.9 = 0.662.
    q3 = np.array([[-1.0, -2.0], [0.0, -2.0], [1.0, -2.0]])
    assert size_limit_margin(chi, q3, 0.9, 0.0) == pytest.approx(np.sqrt(2.44) - 0.9)
    assert size_limit_margin(chi, q3, 0.0, 0.3) == pytest.approx(0.8 - 0.3)
    assert size_limit_margin(chi, q3, 0.0, 0.81) < 0


def test_r2_and_theta_eq5_eq10() -> None:
    # Robot 1 right, robot 2 left: the tube bulges to -y, the open side is +y.
    chi = np.array([[0.1, 0.0], [-0.1, 0.0]])
    q = arc_tube_markers(chi[0], chi[1], 0.3, 3)
    assert q[1, 1] < -0.05 and q[1, 0] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(r2_from_robots(chi), [0.0, 0.2], atol=1e-15)
    np.testing.assert_allclose(r2_from_markers(chi, q), [0.0, -q[1, 1]], atol=1e-15)
    for use_eq10 in (True, False):
        assert relative_orientation([0.0, 0.5], chi, q, use_eq10) == pytest.approx(0, abs=1e-7)
        assert relative_orientation([0.0, -0.5], chi, q, use_eq10) == pytest.approx(np.pi)
        side = [1.0, q[1, 1]]
        assert relative_orientation(side, chi, q, use_eq10) == pytest.approx(np.pi / 2)
        assert relative_orientation([0.3, q[1, 1] + 0.3], chi, q, use_eq10) == pytest.approx(
            np.pi / 4
        )
    assert np.isnan(relative_orientation(q[1], chi, q))
    with pytest.raises(ValueError):
        relative_orientation([0, 1], chi, q[:2])


def test_eq10_agrees_with_markers_for_a_symmetric_tube() -> None:
    rng = np.random.default_rng(3)
    for _ in range(100):
        c1 = rng.uniform(-1, 1, 2)
        ang = rng.uniform(-np.pi, np.pi)
        c2 = c1 + rng.uniform(0.12, 0.27) * np.array([np.cos(ang), np.sin(ang)])
        q = arc_tube_markers(c1, c2, 0.3, 5)
        p_t = rng.uniform(-1, 1, 2)
        chi = np.array([c1, c2])
        assert relative_orientation(p_t, chi, q, True) == pytest.approx(
            relative_orientation(p_t, chi, q, False), abs=1e-9
        )


def test_body_frame_eq25_eq26() -> None:
    chi = np.array([[1.0, 0.0], [0.0, 0.0]])
    assert body_angle(chi) == 0.0
    np.testing.assert_allclose(object_displacement_body([2.0, 3.5], [2.0, 3.0], chi), [0, 0.5])
    chi = np.array([[0.0, 1.0], [0.0, 0.0]])  # phi = pi / 2
    assert body_angle(chi) == pytest.approx(np.pi / 2)
    # Moving along r_2 = R_r (chi_1 - chi_2) = (-1, 0) is forward: y^b > 0.
    np.testing.assert_allclose(
        object_displacement_body([-0.5, 0.0], [0.0, 0.0], chi), [0, 0.5], atol=1e-15
    )
    np.testing.assert_allclose(
        object_displacement_body([0.0, 0.5], [0.0, 0.0], chi), [0.5, 0], atol=1e-15
    )
    chi = np.array([[0.0, 0.0], [1.0, 1.0]])  # phi = -3 pi / 4
    assert body_angle(chi) == pytest.approx(-3 * np.pi / 4)
    c = np.cos(-3 * np.pi / 4)
    np.testing.assert_allclose(object_displacement_body([1.0, 0.0], [0.0, 0.0], chi), [c, -c])


@pytest.mark.parametrize("chord", [0.12, 0.2, 0.27, 0.2999, 0.05])
def test_arc_markers_spacing_and_chord(chord: float) -> None:
    length, m = 0.3, 5
    ang = 0.7
    c1 = np.array([0.3, -0.2])
    c2 = c1 + chord * np.array([np.cos(ang), np.sin(ang)])
    q = arc_tube_markers(c1, c2, length, m)
    pts = np.vstack([c1, q, c2])
    # All on one circle, at equal central angles summing to length / R.
    a, b, c = pts[0], pts[3], pts[-1]
    ab, ac = b - a, c - a
    d = 2 * (ab[0] * ac[1] - ab[1] * ac[0])
    center = (
        a
        + np.array([ac[1] * (ab @ ab) - ab[1] * (ac @ ac), ab[0] * (ac @ ac) - ac[0] * (ab @ ab)])
        / d
    )
    radii = np.linalg.norm(pts - center, axis=1)
    np.testing.assert_allclose(radii, radii[0], rtol=1e-9)
    vec = pts - center
    steps = np.arctan2(cross2(vec[:-1], vec[1:]), np.einsum("ij,ij->i", vec[:-1], vec[1:]))
    np.testing.assert_allclose(steps, steps[0], rtol=1e-9)
    assert abs(steps.sum()) * radii[0] == pytest.approx(length, rel=1e-9)
    # Bulges to the left of chi_1 -> chi_2.
    assert cross2(c2 - c1, q[m // 2] - c1) > 0
    q_right = arc_tube_markers(c1, c2, length, m, side=-1)
    assert cross2(c2 - c1, q_right[m // 2] - c1) < 0


def test_arc_markers_straight_and_errors() -> None:
    q = arc_tube_markers([0.0, 0.0], [0.3, 0.0], 0.3, 3)
    np.testing.assert_allclose(q, [[0.075, 0], [0.15, 0], [0.225, 0]], atol=1e-15)
    with pytest.raises(ValueError):
        arc_tube_markers([0.0, 0.0], [0.31, 0.0], 0.3, 3)
    with pytest.raises(ValueError):
        arc_tube_markers([0.0, 0.0], [0.0, 0.0], 0.3, 3)
    # Robots at distance L / (pi / 2) = 2L / pi form a semicircle: half-angle pi / 2.
    L = 0.3
    q = arc_tube_markers([0.0, 0.0], [2 * L / np.pi, 0.0], L, 1)
    np.testing.assert_allclose(q[0], [L / np.pi, L / np.pi], atol=1e-12)


def brute_force_margin(d: float, length: float, m: int, r_e: float) -> float:
    """(4) for an arc tube built independently: bisection for the half-angle, complex numbers."""
    lo, hi = 1e-12, np.pi
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if np.sin(mid) / mid > d / length else (lo, mid)
    a = (lo + hi) / 2
    radius = length / (2 * a)
    center = d / 2 - 1j * radius * np.cos(a)  # robots at 0 and d; bulge to +y (left of +x)
    angles = np.pi / 2 + a - 2 * a * np.arange(1, m + 1) / (m + 1)
    q = center + radius * np.exp(1j * angles)
    chi = np.array([0.0, d])
    p_v = (chi.sum() + q.sum()) / (m + 2)
    return min(np.abs(q - p_v).min(), np.abs(chi - p_v).min() - r_e)


def test_max_object_radius_paper_setup() -> None:
    r_max, best_d = max_object_radius(0.30, 3, 0.04, 0.12, 0.27)
    ds = np.linspace(0.12, 0.27, 1501)
    ref = np.array([brute_force_margin(d, 0.30, 3, 0.04) for d in ds])
    k = int(ref.argmax())  # refine around the best grid distance
    ds = np.linspace(ds[k - 1], ds[k + 1], 2001)
    ref = np.array([brute_force_margin(d, 0.30, 3, 0.04) for d in ds])
    print(
        f"max_object_radius(L=0.30, m=3, r_e=0.04, d in [0.12, 0.27]) = {r_max:.6f} m "
        f"at d = {best_d:.6f} m (brute force {ref.max():.6f} m at {ds[ref.argmax()]:.6f} m)"
    )
    assert r_max >= ref.max() - 1e-12
    assert r_max == pytest.approx(ref.max(), abs=1e-7)
    assert best_d == pytest.approx(ds[ref.argmax()], abs=1e-6)
    assert brute_force_margin(best_d, 0.30, 3, 0.04) == pytest.approx(r_max, abs=1e-9)
    assert 0.12 <= best_d <= 0.27
    # Without the robot-radius term only the markers bind, so the limit cannot shrink.
    assert max_object_radius(0.30, 3, 0.0, 0.12, 0.27)[0] >= r_max
    with pytest.raises(ValueError):
        max_object_radius(0.30, 3, 0.04, 0.31, 0.4)
