"""Online estimation of the shape-motion Jacobians J of eq. (2) and J_t of eq. (6).

Both models are linear maps from the robots' displacement dpsi (4,) to a displacement
dq of stacked points: the m feature points for J (2m x 4), the object p_t for J_t
(2 x 4). An estimator is fed one sample per control step::

    J = est.update(dq, dpsi)      # dq = q(t + dt) - q(t), dpsi = psi(t + dt) - psi(t)
    dq_pred = est.predict(dpsi)

Samples with ||dpsi|| < ``min_motion`` carry no information and are skipped. A point
whose row pair of dq is NaN (an occluded marker) leaves its rows of J unchanged; the
other rows are updated. Both estimators are regularised toward a prior so that
directions of dpsi never excited (robots moving in lockstep) keep the prior's values.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import ArrayLike


def marker_prior(m: int) -> np.ndarray:
    """Prior for J of eq. (2): each marker a fixed blend of the robot positions.

    q_j = (1 - s_j) chi_1 + s_j chi_2 with s_j = j / (m + 1), j = 1..m, so the block of
    marker j is [(1 - s_j) I_2, s_j I_2].

    Returns
    -------
    np.ndarray, shape (2m, 4)
    """
    s = np.arange(1, m + 1) / (m + 1)
    eye = np.eye(2)
    return np.vstack([np.hstack([(1 - sj) * eye, sj * eye]) for sj in s])


def object_prior() -> np.ndarray:
    """Prior for J_t of eq. (6): the object follows the robots' midpoint, [I/2, I/2]."""
    return 0.5 * np.hstack([np.eye(2), np.eye(2)])


class JacobianEstimator(ABC):
    """Common interface and bookkeeping of the online Jacobian estimators (eqs. 2 and 6).

    Parameters
    ----------
    prior : array_like, shape (2n, 4)
        J_prior: the initial estimate and the regularisation target.
    window : int
        Number of recent accepted dpsi samples kept for :attr:`excitation` (and, for
        least squares, for the fit).
    min_motion : float
        Samples with ||dpsi|| below this (m) are skipped and counted in
        :attr:`n_skipped`.
    """

    def __init__(self, prior: ArrayLike, window: int, min_motion: float) -> None:
        prior_a = np.array(prior, dtype=float)
        if prior_a.ndim != 2 or prior_a.shape[1] != 4 or prior_a.shape[0] % 2:
            raise ValueError(f"prior must have shape (2n, 4), got {prior_a.shape}")
        if not np.all(np.isfinite(prior_a)):
            raise ValueError("prior must be finite")
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        if min_motion < 0:
            raise ValueError(f"min_motion must be non-negative, got {min_motion}")
        self.prior = prior_a
        self.window = int(window)
        self.min_motion = float(min_motion)
        self.reset()

    def reset(self) -> None:
        """Back to the prior, with empty windows and zero counters."""
        self._J = self.prior.copy()
        self._dpsi: deque[np.ndarray] = deque(maxlen=self.window)
        self._dq: deque[np.ndarray] = deque(maxlen=self.window)
        self.n_updates = 0
        self.n_skipped = 0

    @property
    def J(self) -> np.ndarray:
        """The current estimate (a copy), shape (2n, 4)."""
        return self._J.copy()

    @property
    def excitation(self) -> float:
        """How well the window of accepted dpsi samples spans R^4, in [0, 1].

        sigma_min / sigma_max of the (window x 4) matrix of dpsi rows: the smallest
        singular value normalised by the step size. 1 for isotropic excitation, 0 with
        fewer than 4 samples or when some direction of dpsi was never excited.
        """
        if len(self._dpsi) < 4:
            return 0.0
        sv = np.linalg.svd(np.array(self._dpsi), compute_uv=False)
        return float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0

    def predict(self, dpsi: ArrayLike) -> np.ndarray:
        """Predicted dq = J dpsi (eqs. 2, 6), shape (2n,)."""
        return self._J @ np.asarray(dpsi, dtype=float).reshape(4)

    def update(self, dq: ArrayLike, dpsi: ArrayLike) -> np.ndarray:
        """Feed one sample and return the current J.

        Parameters
        ----------
        dq : array_like, shape (2n,) or (n, 2)
            Displacement of the points over the sample time; NaN for an unseen point.
        dpsi : array_like, shape (4,)
            Displacement of the robots over the same time.

        Returns
        -------
        np.ndarray, shape (2n, 4)
            The estimate after the update (unchanged if the sample was skipped).
        """
        dq_a = np.asarray(dq, dtype=float).reshape(-1)
        dpsi_a = np.asarray(dpsi, dtype=float).reshape(4)
        if dq_a.shape[0] != self.prior.shape[0]:
            raise ValueError(f"dq has {dq_a.shape[0]} entries, J has {self.prior.shape[0]} rows")
        if not np.all(np.isfinite(dpsi_a)) or np.linalg.norm(dpsi_a) < self.min_motion:
            self.n_skipped += 1
            return self.J
        finite = np.all(np.isfinite(dq_a.reshape(-1, 2)), axis=1).repeat(2)
        self._dpsi.append(dpsi_a)
        self._dq.append(dq_a)
        self._update(dq_a, dpsi_a, finite)
        self.n_updates += 1
        return self.J

    @abstractmethod
    def _update(self, dq: np.ndarray, dpsi: np.ndarray, finite: np.ndarray) -> None:
        """Update the rows of ``self._J`` where ``finite`` is true."""


class LeastSquaresJacobian(JacobianEstimator):
    """Sliding-window least squares for J (eq. 2) or J_t (eq. 6), ridge toward a prior.

    For each point (row pair of J) seen in the newest sample, J minimises over the last
    ``window`` accepted samples k in which that point was seen

        sum_k ||dq_k - J dpsi_k||^2 + ridge ||J - J_prior||_F^2,

    the paper's least-squares fit regularised toward the prior; directions of dpsi that
    the window does not excite keep J_prior's values exactly. Solved as a stacked
    least-squares problem in J - J_prior (so ``ridge=0`` gives the minimum-norm
    correction to the prior).

    Parameters
    ----------
    prior : array_like, shape (2n, 4)
        J_prior, e.g. :func:`marker_prior` or :func:`object_prior`.
    window : int
        Number of samples in the fit.
    ridge : float
        lambda, m^2: the prior weighs like one sample of sqrt(lambda) motion in every
        direction. The default is 1 mm of motion, against the about 10 mm steps of
        the paper's setup.
    min_motion : float
        Samples with ||dpsi|| below this (m) are skipped.
    """

    def __init__(
        self,
        prior: ArrayLike,
        window: int = 10,
        ridge: float = 1e-6,
        min_motion: float = 1e-4,
    ) -> None:
        if ridge < 0:
            raise ValueError(f"ridge must be non-negative, got {ridge}")
        self.ridge = float(ridge)
        super().__init__(prior, window, min_motion)

    def _update(self, dq: np.ndarray, dpsi: np.ndarray, finite: np.ndarray) -> None:
        dpsi_w, dq_w = np.array(self._dpsi), np.array(self._dq)
        reg = np.sqrt(self.ridge) * np.eye(4)
        for r in range(0, len(dq), 2):
            if not finite[r]:
                continue
            rows = slice(r, r + 2)
            seen = np.all(np.isfinite(dq_w[:, rows]), axis=1)
            d = dpsi_w[seen]
            resid = dq_w[seen, rows] - d @ self.prior[rows].T
            a = np.vstack([d, reg])
            b = np.vstack([resid, np.zeros((4, 2))])
            delta = np.linalg.lstsq(a, b, rcond=None)[0]
            self._J[rows] = self.prior[rows] + delta.T


class BroydenJacobian(JacobianEstimator):
    """Broyden-style rank-1 update of J (eq. 2) or J_t (eq. 6) with a leak toward a prior.

    Each accepted sample takes a normalised gradient step on
    ||dq - J dpsi||^2 + ridge ||J - J_prior||_F^2:

        J += gain [(dq - J dpsi) dpsi^T + ridge (J_prior - J)] / (dpsi^T dpsi + ridge + eps),

    which is the classical Broyden update J += gain (dq - J dpsi) dpsi^T / (dpsi^T dpsi)
    for ``ridge=0`` and otherwise leaks every direction toward the prior by the fraction
    gain ridge / (dpsi^T dpsi + ridge) per sample. Only rows of points seen in the
    sample change.

    Parameters
    ----------
    prior : array_like, shape (2n, 4)
        J_prior.
    gain : float
        Step size in (0, 2); 1 makes J reproduce the newest sample exactly when
        ``ridge=0``.
    ridge : float
        Weight of the prior, m^2 (same meaning as in :class:`LeastSquaresJacobian`).
    min_motion : float
        Samples with ||dpsi|| below this (m) are skipped.
    window : int
        Number of recent samples kept for :attr:`excitation` only.
    eps : float
        Guard of the denominator, m^2.
    """

    def __init__(
        self,
        prior: ArrayLike,
        gain: float = 0.5,
        ridge: float = 1e-6,
        min_motion: float = 1e-4,
        window: int = 10,
        eps: float = 1e-12,
    ) -> None:
        if not 0 < gain < 2:
            raise ValueError(f"gain must be in (0, 2), got {gain}")
        if ridge < 0 or eps < 0:
            raise ValueError(f"ridge and eps must be non-negative, got {ridge}, {eps}")
        self.gain, self.ridge, self.eps = float(gain), float(ridge), float(eps)
        super().__init__(prior, window, min_motion)

    def _update(self, dq: np.ndarray, dpsi: np.ndarray, finite: np.ndarray) -> None:
        J = self._J[finite]
        resid = dq[finite] - J @ dpsi
        grad = np.outer(resid, dpsi) + self.ridge * (self.prior[finite] - J)
        self._J[finite] = J + self.gain * grad / (dpsi @ dpsi + self.ridge + self.eps)


def make_estimator(kind: str, prior: ArrayLike, **kw: Any) -> JacobianEstimator:
    """An estimator of J (eq. 2) or J_t (eq. 6) by name.

    Parameters
    ----------
    kind : {"lsq", "broyden"}
        :class:`LeastSquaresJacobian` or :class:`BroydenJacobian`.
    prior : array_like, shape (2n, 4)
        J_prior.
    **kw
        Keyword arguments of that class (unknown ones raise TypeError).

    Raises
    ------
    ValueError
        For an unknown ``kind``.
    """
    kinds: dict[str, type[JacobianEstimator]] = {
        "lsq": LeastSquaresJacobian,
        "broyden": BroydenJacobian,
    }
    if kind not in kinds:
        raise ValueError(f"unknown estimator kind {kind!r}; expected one of {sorted(kinds)}")
    return kinds[kind](prior, **kw)
