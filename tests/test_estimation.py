"""Online Jacobian estimators: exact recovery, a nonlinear tube, degenerate motion, NaN rows."""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.model.estimation import (
    BroydenJacobian,
    LeastSquaresJacobian,
    make_estimator,
    marker_prior,
    object_prior,
)
from tubeherd.model.kinematics import arc_tube_markers


def test_priors() -> None:
    J = marker_prior(3)
    assert J.shape == (6, 4)
    dpsi = np.array([0.01, -0.02, 0.03, 0.005])
    s = np.array([0.25, 0.5, 0.75])
    expected = (1 - s)[:, None] * dpsi[:2] + s[:, None] * dpsi[2:]
    np.testing.assert_allclose(J @ dpsi, expected.ravel(), atol=1e-15)
    # Translating both robots translates every marker (the rows of each block sum to I).
    np.testing.assert_allclose(J @ [0.1, 0.2, 0.1, 0.2], [0.1, 0.2] * 3, atol=1e-15)
    np.testing.assert_allclose(object_prior() @ dpsi, (dpsi[:2] + dpsi[2:]) / 2)


@pytest.mark.parametrize("kind", ["lsq", "broyden"])
def test_exact_linear_map_recovered(kind: str) -> None:
    rng = np.random.default_rng(0)
    J_true = rng.normal(size=(6, 4))
    est = make_estimator(kind, marker_prior(3), ridge=0.0)
    n = 10 if kind == "lsq" else 300
    for _ in range(n):
        dpsi = rng.normal(scale=0.01, size=4)
        J = est.update(J_true @ dpsi, dpsi)
    np.testing.assert_allclose(J, J_true, atol=1e-9)
    np.testing.assert_allclose(est.predict([1.0, 2.0, 3.0, 4.0]), J_true @ [1, 2, 3, 4], atol=1e-8)
    assert est.n_updates == n and est.n_skipped == 0
    assert est.excitation > 0.1
    est.reset()
    np.testing.assert_array_equal(est.J, marker_prior(3))
    assert est.n_updates == 0 and est.excitation == 0.0


def test_ridge_pulls_toward_prior_by_the_closed_form() -> None:
    # One sample, one row: J = J_p + (y - J_p x) x^T / (x^T x + lambda).
    prior = object_prior()
    J_true = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    x = np.array([0.01, 0.0, 0.0, 0.01])
    lam = 1e-4
    J = LeastSquaresJacobian(prior, ridge=lam).update(J_true @ x, x)
    expected = prior + np.outer(J_true @ x - prior @ x, x) / (x @ x + lam)
    np.testing.assert_allclose(J, expected, atol=1e-14)


def smooth_tube_run(seed: int, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """psi (n, 4) and markers (n, 6) of an arc tube (L = 0.3) on random smooth robot paths."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)

    def smooth(amp: float) -> np.ndarray:
        f, ph, a = rng.uniform(0.002, 0.02, 3), rng.uniform(0, 2 * np.pi, 3), rng.normal(size=3)
        return amp * (a[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(0)

    mid = np.column_stack([smooth(0.15), smooth(0.15)])
    phi = smooth(0.8)
    d = 0.2 + 0.06 * np.tanh(smooth(0.6))  # stays within [0.14, 0.26]
    u = np.column_stack([np.cos(phi), np.sin(phi)])
    c1, c2 = mid - d[:, None] / 2 * u, mid + d[:, None] / 2 * u
    q = np.array([arc_tube_markers(a, b, 0.3, 3).ravel() for a, b in zip(c1, c2, strict=True)])
    return np.hstack([c1, c2]), q


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nonlinear_tube_one_step_prediction(seed: int) -> None:
    psi, q = smooth_tube_run(seed)
    dpsi, dq = np.diff(psi, axis=0), np.diff(q, axis=0)
    step = np.median(np.linalg.norm(dpsi.reshape(-1, 2, 2), axis=2))
    assert 0.004 < step < 0.02  # robots move about 1 cm a step
    prior_err = np.median(np.linalg.norm((dq - dpsi @ marker_prior(3).T).reshape(-1, 3, 2), axis=2))
    medians = {}
    for kind in ("lsq", "broyden"):
        est = make_estimator(kind, marker_prior(3))
        errs = []
        for a, b in zip(dq, dpsi, strict=True):
            errs.append(np.linalg.norm((a - est.predict(b)).reshape(3, 2), axis=1))
            est.update(a, b)
        medians[kind] = np.median(errs[20:])
    print(
        f"seed {seed}: step {step * 1e3:.1f} mm, one-step median error per marker "
        f"lsq {medians['lsq'] * 1e3:.3f} mm, broyden {medians['broyden'] * 1e3:.3f} mm, "
        f"prior {prior_err * 1e3:.3f} mm"
    )
    assert medians["lsq"] < 0.5e-3 and medians["lsq"] < 0.2 * prior_err
    assert medians["broyden"] < 1e-3 and medians["broyden"] < 0.5 * prior_err


@pytest.mark.parametrize("kind", ["lsq", "broyden"])
def test_lockstep_motion_keeps_prior_on_unexcited_directions(kind: str) -> None:
    rng = np.random.default_rng(1)
    prior = marker_prior(3)
    J_true = prior + rng.normal(scale=0.3, size=(6, 4))
    est = make_estimator(kind, prior)
    for _ in range(200):
        a = rng.uniform(0, 2 * np.pi)
        half = 0.01 * np.array([np.cos(a), np.sin(a)])
        dpsi = np.concatenate([half, half])  # both robots move 1 cm identically
        J = est.update(J_true @ dpsi, dpsi)
    assert np.all(np.isfinite(J)) and np.linalg.norm(J) < 2 * np.linalg.norm(J_true)
    assert est.excitation < 1e-12
    # Excited: translations; unexcited: moving the robots apart.
    for v in (np.array([1.0, 0, -1.0, 0]), np.array([0, 1.0, 0, -1.0])):
        np.testing.assert_allclose(J @ v, prior @ v, atol=1e-9)
    for v in (np.array([1.0, 0, 1.0, 0]), np.array([0, 1.0, 0, 1.0])):
        # Learned up to the ridge's bias, about ridge / ||dpsi||^2 = 0.5 % per sample.
        np.testing.assert_allclose(J @ v, J_true @ v, atol=0.01)


@pytest.mark.parametrize("kind", ["lsq", "broyden"])
def test_nan_rows_do_not_poison_j(kind: str) -> None:
    rng = np.random.default_rng(2)
    J_true = rng.normal(size=(6, 4))
    est = make_estimator(kind, marker_prior(3), ridge=0.0)
    for k in range(400):
        dpsi = rng.normal(scale=0.01, size=4)
        dq = J_true @ dpsi
        before = est.J
        if k % 3 == 0:
            dq[2:4] = np.nan  # marker 2 occluded
            J = est.update(dq, dpsi)
            np.testing.assert_array_equal(J[2:4], before[2:4])
            if 0 < k < 30:
                assert not np.allclose(J[[0, 1, 4, 5]], before[[0, 1, 4, 5]], atol=0, rtol=0)
        else:
            J = est.update(dq, dpsi)
        assert np.all(np.isfinite(J))
    np.testing.assert_allclose(est.J, J_true, atol=1e-9)
    # A marker never seen keeps its prior rows.
    est = make_estimator(kind, marker_prior(3))
    for _ in range(20):
        dpsi = rng.normal(scale=0.01, size=4)
        dq = (J_true @ dpsi).reshape(3, 2)
        dq[0] = np.nan
        est.update(dq, dpsi)
    np.testing.assert_array_equal(est.J[:2], marker_prior(3)[:2])


@pytest.mark.parametrize("cls", [LeastSquaresJacobian, BroydenJacobian])
def test_small_and_nonfinite_motion_is_skipped(cls: type) -> None:
    est = cls(object_prior(), min_motion=1e-3)
    J0 = est.J
    est.update([0.1, 0.1], [1e-4, 0, 0, 0])
    est.update([0.1, 0.1], [np.nan, 0.01, 0, 0])
    np.testing.assert_array_equal(est.J, J0)
    assert est.n_skipped == 2 and est.n_updates == 0
    est.update([0.02, 0.0], [0.01, 0, 0.01, 0])  # not what the prior predicts
    assert est.n_updates == 1 and not np.array_equal(est.J, J0)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="kalman"):
        make_estimator("kalman", marker_prior(3))
    with pytest.raises(TypeError):
        make_estimator("lsq", marker_prior(3), gain=0.5)
    with pytest.raises(ValueError):
        LeastSquaresJacobian(np.zeros((3, 4)))
    with pytest.raises(ValueError):
        BroydenJacobian(marker_prior(3), gain=2.5)
    with pytest.raises(ValueError):
        LeastSquaresJacobian(marker_prior(3)).update(np.zeros(4), np.ones(4))
