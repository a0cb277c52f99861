"""An SQP on the condensed form of a stage-wise optimal control problem.

The MPC problems (7) and (22) are sums of squares: every term of (7a) and
(22a) is, up to a constant, the squared norm of a residual (see
:func:`tubeherd.control.mpc.terms.residual_steer` and its neighbours), so the objective
is f(U) = sum_k ||r_k(x_k, u_k)||^2 over the stages k = 0..N-1, where r_k holds
the input term of u_k and the state terms of x_{k+1}. The robots' states are
eliminated by the rollout x_{k+1} = phi(x_k, u_k) of the unicycle (1) from the
measured x_0 (the condensed, single-shooting form), so the only unknowns are
the N inputs U, and the only constraints the input box (7b) and the path
constraints c_k(x_k, u_k) in [lb_k, ub_k] ((7c)-(7e), (22c)-(22f)).

Each iteration linearises the rollout, the residuals and the constraints
around U (one call of a CasADi function mapped over the stages), condenses
them with the stage sensitivities Z_k = d(x_k, u_k)/dU, and solves the dense
quadratic program

    min_D  1/2 D^T H D + g^T D   s.t.  u_lo - U <= D <= u_hi - U,
                                       lb - c <= A D <= ub - c,

with g the gradient of f, A the constraint Jacobian and H the exact reduced
Hessian of the Lagrangian where it is positive definite (see
:meth:`CondensedSQP._hessian`), else the Gauss-Newton Hessian
2 sum_k Z_k^T J_k^T J_k Z_k (J_k = dr_k/dz_k; positive definite because the
input term is), by DAQP (a dual active-set solver for small dense QPs).
The step is globalised by a backtracking line search on the l1 merit function
f + mu * sum(violation). A real-time iteration (``max_iter=1``) takes the full
step of one QP; with ``rti_step`` it does so whenever that step is small and
iterates on otherwise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np

__all__ = ["SQPOutcome", "CondensedSQP"]

#: DAQP exit flags that mean a solution (1 optimal, 2 soft constraints relaxed).
_QP_OK = (1, 2)


@dataclass
class SQPOutcome:
    """What :meth:`CondensedSQP.solve` returns."""

    U: np.ndarray  # (N, nu) inputs
    X: np.ndarray  # (N + 1, nx) rollout from x_0
    objective: float
    violation: float
    iterations: int
    success: bool
    status: str
    solve_time: float


class _Buffered:
    """A CasADi function evaluated in place on numpy arrays (no DM conversions).

    ``args`` and ``out`` are flat float arrays, one per input and output, in
    CasADi's column-major order; fill ``args``, call, read ``out``.
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self._buf, self._trigger = f.buffer()
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, o in enumerate(self.out):
            self._buf.set_res(i, memoryview(o))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for dst, a in zip(self.args, args, strict=True):
            dst[:] = a
        self._trigger()
        return self.out


class CondensedSQP:
    """Gauss-Newton SQP over the inputs of an N-stage problem.

    Parameters
    ----------
    step : casadi.Function
        (x, u, p) -> x_next, the discrete dynamics.
    R : casadi.Function
        p -> the Hessian of the stage objective in u that is constant and
        positive definite (the input term's 2 alpha_u Q_u): the rest of each
        stage's Hessian is clipped to positive semidefinite, this part is kept.
    stage : casadi.Function
        (x, u, p) -> (r, c): the residual vector of stage k (its squared norm is
        the stage's share of the objective) and its path constraints.
    N : int
        Horizon.
    compile : callable, optional
        ``compile(functions) -> (functions, library)``: replaces the CasADi
        functions by compiled ones (:func:`tubeherd.control.jit.compiled_functions`);
        interpreted when None. The library's path is kept as ``jit_library``.
    hessian : {"exact", "gauss-newton"}
        The QP's Hessian after the first iteration: the exact reduced Hessian
        where positive definite (:meth:`_hessian`; measured on the recorded
        problems: 9 iterations median instead of 18), or always Gauss-Newton.
    """

    def __init__(
        self,
        step: ca.Function,
        R: ca.Function,
        stage: ca.Function,
        N: int,
        compile=None,  # noqa: ANN001
        hessian: str = "exact",
    ) -> None:
        self.N = N
        nx, nu, n_p = step.size1_in(0), step.size1_in(1), step.size1_in(2)
        self.nx, self.nu, self.n_p = nx, nu, n_p
        self._R = R
        x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", n_p)
        z = ca.vertcat(x, u)
        x_next = step(x, u, p)
        r, c = stage(x, u, p)
        self.nc = c.numel()
        f_k = ca.dot(r, r)
        Jr = ca.jacobian(r, z)
        # The Gauss-Newton Hessian of the stage, less its constant input part R.
        W = 2 * ca.mtimes(Jr.T, Jr) - ca.diagcat(ca.SX.zeros(nx, nx), R(p))
        lin = ca.Function(
            "sqp_stage",
            [x, u, p],
            [
                ca.densify(ca.jacobian(x_next, z)),
                ca.densify(W),
                ca.densify(ca.gradient(f_k, z)),
                ca.densify(ca.jacobian(c, z)),
            ],
        )
        # The rollout and the objective and constraints along it, in one function
        # (an MX graph of the mapped stage functions: small generated code).
        x0, U, P = ca.MX.sym("x0", nx), ca.MX.sym("U", nu, N), ca.MX.sym("p", n_p)
        X = step.mapaccum("rollout_x", N, [0], [0])(x0, U, ca.repmat(P, 1, N))
        X = ca.horzcat(x0, X)
        r_all, c_all = stage.map(N)(X[:, :N], U, P)
        rollout = ca.Function("sqp_rollout", [x0, U, P], [X, ca.sumsqr(r_all), ca.vec(c_all)])
        # The exact Hessian block of the stage's Lagrangian (costate lam of the dynamics,
        # multipliers mu of the path constraints), less R.
        lam_s, mu_s = ca.SX.sym("lam", nx), ca.SX.sym("mu", self.nc)
        lag = f_k + ca.dot(lam_s, x_next) + ca.dot(mu_s, c)
        Wx = ca.hessian(lag, z)[0] - ca.diagcat(ca.SX.zeros(nx, nx), R(p))
        hess = ca.Function("sqp_hess", [x, u, p, lam_s, mu_s], [ca.densify(Wx)])
        functions = [
            lin.map("sqp_stages", "serial", N, [2], []),
            rollout,
            hess.map("sqp_hessians", "serial", N, [2], []),
        ]  # p shared
        self.jit_library = None
        if compile is not None:
            functions, self.jit_library = compile(functions)
        self._lin, self._rollout, self._hess = (_Buffered(f) for f in functions)
        if hessian not in ("exact", "gauss-newton"):
            raise ValueError(f"hessian must be 'exact' or 'gauss-newton', got {hessian!r}")
        self.hessian = hessian
        nz = nx + nu
        self._Z = np.zeros((N, nz, N * nu))  # Z_k = d(x_k, u_k)/dU
        for k in range(N):
            self._Z[k, nx:, k * nu : (k + 1) * nu] = np.eye(nu)

    # ------------------------------------------------------------------------------

    def _evaluate(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray):
        """Rollout X (N + 1, nx), objective and constraints (N * nc,) of the flat inputs U."""
        X, f, c = self._rollout(x0, U, p)  # U flat is the (nu, N) column-major matrix
        return X.reshape(self.N + 1, self.nx).copy(), float(f[0]), c.copy()

    @staticmethod
    def _violation(c: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        return np.maximum(np.maximum(lb - c, c - ub), 0.0)

    def _qp(
        self,
        X: np.ndarray,
        U: np.ndarray,
        p: np.ndarray,
        R: np.ndarray,
        mu: np.ndarray | None,
        at_bound: np.ndarray | None,
    ):
        """H, g and A of the QP (condensed) at the rollout X of the flat inputs U.

        ``mu`` (N * nc,) are the path constraints' multipliers of the previous QP
        and ``at_bound`` (N * nu,) its inputs at their bounds; without them (the
        first iteration) H is the Gauss-Newton Hessian, else see :meth:`_hessian`.
        """
        N, nx, nu, nc = self.N, self.nx, self.nu, self.nc
        nz = nx + nu
        AB, W, gz, Jc = self._lin(X[:N].reshape(-1), U, p)
        AB = AB.reshape(N, nz, nx).transpose(0, 2, 1)
        W = W.reshape(N, nz, nz).copy()  # symmetric: the column-major order does not matter
        W[:, nx:, nx:] += R
        gz = gz.reshape(N, nz)
        Jc = Jc.reshape(N, nz, nc).transpose(0, 2, 1)
        Z = self._Z
        for k in range(N - 1):
            Z[k + 1, :nx] = AB[k] @ Z[k]
        H = self._condense(W)
        if mu is not None and self.hessian == "exact":
            H = self._hessian(H, X, U, p, R, AB, gz, Jc, mu.reshape(N, nc), at_bound)
        g = np.einsum("kzi,kz->i", Z, gz)
        return H, g, np.matmul(Jc, Z).reshape(N * nc, -1)

    def _condense(self, W: np.ndarray) -> np.ndarray:
        """sum_k Z_k^T W_k Z_k for the stage blocks W (N, nz, nz)."""
        Z = self._Z
        n = Z.shape[0] * Z.shape[1]
        return Z.reshape(n, -1).T @ np.matmul(W, Z).reshape(n, -1)

    def _exact_hessian(self, X, U, p, R, AB, gz, Jc, mu) -> np.ndarray:  # noqa: ANN001
        """The exact reduced Hessian of the Lagrangian f(U) + mu^T c(U).

        Its stage blocks are the Hessians in z_k of f_k + lam_k^T phi(z_k) +
        mu_k^T c_k, with the costates lam_k = d(cost to go)/dx_{k+1} from the
        backward recursion lam_k = grad_x (f + mu^T c)_{k+1} + A_{k+1}^T lam_{k+1},
        lam_{N-1} = 0; the reduced Hessian is sum_k Z_k^T block_k Z_k.
        """
        N, nx = self.N, self.nx
        lam = np.zeros((N, nx))
        for k in range(N - 2, -1, -1):
            nxt = gz[k + 1, :nx] + Jc[k + 1, :, :nx].T @ mu[k + 1]
            lam[k] = nxt + AB[k + 1, :, :nx].T @ lam[k + 1]
        (W,) = self._hess(X[:N].reshape(-1), U, p, lam.reshape(-1), mu.reshape(-1))
        W = W.reshape(N, nx + self.nu, nx + self.nu).copy()
        W[:, nx:, nx:] += R
        return self._condense(W)

    def _hessian(self, H_gn, X, U, p, R, AB, gz, Jc, mu, at_bound):  # noqa: ANN001
        """The exact reduced Hessian (:meth:`_exact_hessian`), made positive definite cheaply.

        Near a local minimum it is positive definite on the inputs that are free;
        the inputs at a bound get a large diagonal (which keeps the QP's solution
        where the active set stays, and damps a change of it). If it is still not
        positive definite, it is blended with the Gauss-Newton Hessian H_gn (1/2,
        1/4), and else H_gn is used.
        """
        H = self._exact_hessian(X, U, p, R, AB, gz, Jc, mu)
        if at_bound is not None and at_bound.any():
            i = np.flatnonzero(at_bound)
            H[i, i] += 10.0 * np.abs(H).max()
        for beta in (1.0, 0.5, 0.25):
            Hb = H_gn + beta * (H - H_gn)
            try:
                np.linalg.cholesky(Hb)
                return Hb
            except np.linalg.LinAlgError:
                continue
        return H_gn

    @staticmethod
    def _qp_solve(H, g, A, dlo, dhi, clo, chi, lam):  # noqa: ANN001, ANN205
        """The QP step D, the multipliers (all constraints; 0 for the screened out) and
        whether the constraints had to be softened.

        Only the path constraints near activity are passed to DAQP: those active
        in the previous QP and those with a slack below what a change of a tenth
        of the input box could use up (|A| |D|max / 10); a screened-out row that
        the step violates is added and the QP re-solved, so the step is the
        QP's with all rows.
        The linearised constraints are softened when they are inconsistent (their
        multipliers are then on the scale of the slack penalty, not the problem's).
        DAQP's primal tolerance is 1e-10: at its default 1e-6 a step could break a
        kept row by that much, which on (22f) (of order 1e-3) made the predicted
        merit slope wrong and stalled the line search.
        """
        n = H.shape[0]
        reach = np.abs(A) @ (0.1 * (dhi - dlo))
        keep = (clo > -reach) | (chi < reach)
        if lam is not None:
            keep |= lam[n:] != 0
        while True:
            rows = np.flatnonzero(keep)
            bl = np.concatenate([dlo, clo[rows]])
            bu = np.concatenate([dhi, chi[rows]])
            ds = None if lam is None else np.concatenate([lam[:n], lam[n:][rows]])
            D, _, flag, info = daqp.solve(H, g, A[rows], bu, bl, dual_start=ds, primal_tol=1e-10)
            softened = flag not in _QP_OK
            if softened:
                sense = np.zeros(bu.size, dtype=np.int32)
                sense[n:] = 8  # soft
                D, _, flag, info = daqp.solve(H, g, A[rows], bu, bl, sense, primal_tol=1e-10)
                if flag not in _QP_OK:
                    return None
            D = np.asarray(D)
            AD = A @ D
            missed = ~keep & ((AD < clo - 1e-9) | (AD > chi + 1e-9))
            if not missed.any():
                break
            keep |= missed
        full = np.zeros(n + A.shape[0])
        full[:n] = np.asarray(info["lam"])[:n]
        full[n + rows] = np.asarray(info["lam"])[n:]
        return D, full, softened

    def solve(
        self,
        x0: np.ndarray,
        U0: np.ndarray,
        p: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        u_lo: np.ndarray,
        u_hi: np.ndarray,
        *,
        max_iter: int = 50,
        tol: float = 1e-6,
        max_time: float = np.inf,
        rti_step: float | None = None,
    ) -> SQPOutcome:
        """Minimise f(U) from U0.

        Parameters
        ----------
        x0 : (nx,)
            Measured state.
        U0 : (N, nu)
            Initial inputs (clipped into the box).
        p : (n_p,)
            Parameters of ``step`` and ``stage``.
        lb, ub : (N, nc)
            Bounds of the path constraints.
        u_lo, u_hi : (nu,)
            Input box.
        max_iter : int
            SQP iterations (1: a real-time iteration).
        rti_step : float, optional
            Stop after any step that changes no input by more than this share of
            its range, taking it in full (a real-time iteration while the plan
            changes little; more iterations when it changes much, e.g. when an
            obstacle comes into view).
        tol : float
            Converged when the QP step's largest input change is at most ``tol``
            (times the input range) and the constraints hold to 1e-6.
        max_time : float
            CPU-time limit, s (checked between iterations).
        """
        t0, cpu0 = time.perf_counter(), time.process_time()
        N, nu = self.N, self.nu
        lo, hi = np.tile(u_lo, N), np.tile(u_hi, N)
        scale = np.maximum(hi - lo, 1e-12)
        U = np.clip(np.asarray(U0, dtype=float).reshape(-1), lo, hi)
        lbf, ubf = lb.reshape(-1), ub.reshape(-1)
        X, f, c = self._evaluate(x0, U, p)
        viol = float(self._violation(c, lbf, ubf).sum())
        mu = 1.0
        lam = None
        R = np.asarray(self._R(p))
        status, success, it = "iteration limit", False, 0
        while it < max_iter:
            it += 1
            mu_c, at_bound = (None, None) if lam is None else (lam[U.size :], lam[: U.size] != 0)
            H, g, A = self._qp(X, U, p, R, mu_c, at_bound)
            qp = self._qp_solve(H, g, A, lo - U, hi - U, lbf - c, ubf - c, lam)
            if qp is None:
                status = "QP failed"
                break
            D, lam, softened = qp
            if softened:  # slack-scaled multipliers: neither the penalty nor the Hessian's
                lam = None
            else:
                mu = max(mu, 2.0 * float(np.max(np.abs(lam), initial=0.0)))
            step = float(np.max(np.abs(D) / scale))
            if max_iter == 1 or (rti_step is not None and step <= rti_step):
                # real-time iteration: the full step, kept if it is feasible (else iterate)
                Ut = U + D
                Xt, ft, ct = self._evaluate(x0, Ut, p)
                vt = float(self._violation(ct, lbf, ubf).sum())
                if max_iter == 1 or vt <= 1e-6:
                    U, X, f, c, viol = Ut, Xt, ft, ct, vt
                    success = viol <= 1e-6
                    status = "real-time iteration" + ("" if success else ", infeasible")
                    break
            merit = f + mu * viol
            slope = float(g @ D) - mu * viol
            alpha, accepted = 1.0, False
            while alpha >= 1e-6:
                Ut = U + alpha * D
                Xt, ft, ct = self._evaluate(x0, Ut, p)
                vt = float(self._violation(ct, lbf, ubf).sum())
                if ft + mu * vt <= merit + 1e-4 * alpha * min(slope, 0.0):
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:  # no decrease along the QP step: stop at the current iterate
                status = "line search failed"
                break
            U, X, f, c, viol = Ut, Xt, ft, ct, vt
            if step <= tol and viol <= 1e-6:  # the full QP step, not the damped one
                success, status = True, "converged"
                break
            if time.process_time() - cpu0 > max_time:
                status = "time limit"
                break
        return SQPOutcome(
            U=U.reshape(N, nu),
            X=X,
            objective=f,
            violation=float(np.max(self._violation(c, lbf, ubf), initial=0.0)),
            iterations=it,
            success=success,
            status=status,
            solve_time=time.perf_counter() - t0,
        )
