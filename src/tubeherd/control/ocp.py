"""The two MPC optimisation problems: enveloping (7) and transport (22).

Both are CasADi SX nonlinear programs in multiple-shooting form with the
decision variables ordered stage by stage, ``[x_0, u_0, x_1, u_1, ..., x_N]``,
and the constraints ordered stage by stage too (the dynamics gap of stage k,
then x_0 = x_init at stage 0, then the path constraints of stage k), which is
the structure that fatrop detects. Each problem is built once per (settings,
m, number of obstacle slots, solver); everything that changes between solves
(the measured state, J or J_t, the object, the obstacles, the weights) is a
numeric parameter, so a retry with the lower-weight terms zeroed (the paper's
remark on infeasibility) needs no rebuild.

With ``solver="sqp"`` (or ``"rti"``, mostly one step of it per solve) the same problem
is solved by the condensed SQP of :mod:`tubeherd.control.sqp`: the
state is then the robots' 6 (the markers and the object follow from them by
q[k] = q[0] + J (psi[k] - psi[0]), the horizon sum of (2) or (6)), each term is
written as its least-squares residual (:mod:`tubeherd.control.costs`), and its
small stage functions are compiled and cached (:mod:`tubeherd.control.jit`).
The results (states, costs, constraint violation) are reported on the same
multiple-shooting variables whichever solver ran.

Robots move by the unicycle model (1) discretised with the midpoint rule,
x+ = x + v dt cos(theta + w dt / 2), y+ = y + v dt sin(theta + w dt / 2),
theta+ = theta + w dt. The markers follow eq. (2) and the object eq. (6),
discretised as q[k+1] = q[k] + J (psi[k+1] - psi[k]) with J fixed over the
horizon.

The horizon sums of (7a) and (22a) run over k = 1..N: the state terms are
evaluated at the predicted states x_1..x_N and the input term at the inputs
u_0..u_{N-1} that lead to them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import Any, get_args

import casadi as ca
import numpy as np

from tubeherd.config import Controller, Robots, Solver
from tubeherd.control import costs
from tubeherd.types import Rect

__all__ = ["SOLVERS", "MPCResult", "EnvelopingProblem", "TransportProblem"]

#: The solvers of the problems (:data:`tubeherd.config.Solver`).
SOLVERS = get_args(Solver)

#: The real-time iteration stops after the first SQP step when no input moved by
#: more than this share of its range (else it iterates on, to convergence).
RTI_STEP = 0.1


@dataclass(frozen=True)
class MPCResult:
    """The outcome of one MPC solve.

    Attributes
    ----------
    inputs : (N, 4)
        Predicted inputs ``[v1, w1, v2, w2]`` for steps 0..N-1.
    robots : (N + 1, 2, 3)
        Predicted robot poses ``[x, y, theta]``; row 0 is the measured state.
    markers : (N + 1, m, 2) or None
        Predicted markers q (enveloping problem only).
    p_t : (N + 1, 2) or None
        Predicted object centre (transport problem only).
    states : (N + 1, nx)
        The stacked stage states, as the solver sees them (used for warm starts).
    costs : dict of str to float
        Each term of the objective summed over the horizon: ``"F_u"``,
        ``"F_d"``, ... raw (no weights) and ``"weighted_F_u"``, ... with the
        weights applied (these add up to ``objective``).
    success : bool
        True when the solver reports convergence.
    status : str
        The solver's return status (or the exception text when CasADi raised).
    iterations : int
        Solver iterations (0 when CasADi raised before iterating).
    solve_time : float
        Wall time of the solver call, s.
    objective : float
        Objective value (7a) or (22a) at the returned point (NaN after an exception).
    constraint_violation : float
        Largest violation of the dynamics, bounds and path constraints at the
        returned point (a failed solve may still return a usable iterate).
    """

    inputs: np.ndarray
    robots: np.ndarray
    markers: np.ndarray | None
    p_t: np.ndarray | None
    states: np.ndarray
    costs: dict[str, float]
    success: bool
    status: str
    iterations: int
    solve_time: float
    objective: float
    constraint_violation: float


# ----------------------------------------------------------------------------- base


class _MultipleShootingProblem:
    """Shared machinery: parameters, stage-wise NLP, solver, warm start, results.

    A subclass sets the state layout and calls :meth:`_build` with the
    dynamics, the state cost terms, the path constraints and the weights.
    """

    n_u = 4
    _weight_names: tuple[str, ...] = ()
    #: Convergence of the SQP: the largest input change of a step, relative to the input range.
    _sqp_tol = 1e-4

    def __init__(
        self,
        controller: Controller,
        robots: Robots,
        arena: Rect,
        solver: str | None,
        dt: float,
        tol: float | None,
        solver_options: dict[str, Any] | None,
        jit: bool | None = None,
    ) -> None:
        self.controller = controller
        self.robots = robots
        self.arena = arena
        self.N = controller.horizon
        self.dt = float(dt)
        self.solver_name = solver or controller.solver
        if self.solver_name not in SOLVERS:
            raise ValueError(f"solver must be one of {list(SOLVERS)}, got {self.solver_name!r}")
        if self.dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self._tol = tol
        self._solver_options = dict(solver_options or {})
        if jit is None:  # compile the SQP's small functions; fatrop's and IPOPT's on request
            jit = None if self.solver_name in ("sqp", "rti") else False
        self._jit = _want_jit(jit) if jit is not False else False
        self._pblocks: list[tuple[str, int]] = []
        self._psyms: list[ca.SX] = []

    # -- parameters ----------------------------------------------------------------

    def _param(self, name: str, n: int) -> ca.SX:
        s = ca.SX.sym(name, n)
        self._pblocks.append((name, n))
        self._psyms.append(s)
        return s

    def _pack(self, values: dict[str, Any]) -> np.ndarray:
        parts = []
        for name, n in self._pblocks:
            v = np.asarray(values[name], dtype=float).reshape(-1)
            if v.size != n:
                raise ValueError(f"parameter {name}: expected {n} values, got {v.size}")
            parts.append(v)
        return np.concatenate(parts)

    # -- dynamics -------------------------------------------------------------------

    def _robot_step(self, pose: ca.SX, v: ca.SX, w: ca.SX) -> ca.SX:
        """Midpoint-rule discretisation of the unicycle (1)."""
        dt = self.dt
        heading = pose[2] + w * dt / 2
        return ca.vertcat(
            pose[0] + v * dt * ca.cos(heading),
            pose[1] + v * dt * ca.sin(heading),
            pose[2] + w * dt,
        )

    def _robots_step(self, x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.vertcat(
            self._robot_step(x[0:3], u[0], u[1]), self._robot_step(x[3:6], u[2], u[3])
        )

    def _distance(self, x: ca.SX) -> list:
        """(7e) / (22d) as d_min^2 <= ||chi_1 - chi_2||^2 <= d_max^2 (smooth, same set)."""
        d_lo, d_hi = self.controller.robot_distance
        dchi = x[0:2] - x[3:5]
        return [(ca.dot(dchi, dchi), d_lo**2, d_hi**2)]

    @staticmethod
    def _psi(x: ca.SX) -> ca.SX:
        """psi = [x1, y1, x2, y2] of eq. (2) from the robot part of a state."""
        return ca.vertcat(x[0], x[1], x[3], x[4])

    # -- NLP --------------------------------------------------------------------------

    def _build(
        self,
        nx: int,
        dynamics,
        state_terms,
        input_term,
        path,
        weights: dict[str, ca.SX],
        lbx_state: np.ndarray,
        ubx_state: np.ndarray,
    ) -> None:
        """Assemble the stage-wise NLP and the solver.

        Parameters
        ----------
        nx : int
            State dimension.
        dynamics : callable (x, u) -> x_next
        state_terms : callable x -> dict of raw cost terms (SX scalars), for x_1..x_N
        input_term : callable u -> raw input cost (SX scalar), for u_0..u_{N-1}
        path : callable (x, u or None, k) -> list of (g, lb, ub)
            Path constraints of stage k (u is None at stage N).
        weights : dict of term name to weight (SX expression of the parameters)
        lbx_state, ubx_state : (nx,)
            State bounds for stages 1..N (stage 0 is fixed by x_0 = x_init).
        """
        N, nu = self.N, self.n_u
        self.nx = nx
        x_init = self._psyms[self._param_index("x_init")]
        X = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
        w_list: list[ca.SX] = []
        lbx: list[np.ndarray] = []
        ubx: list[np.ndarray] = []
        u_lim = np.array([self.robots.v_max, self.robots.w_max] * 2)
        for k in range(N + 1):
            w_list.append(X[k])
            if k == 0:
                lbx.append(np.full(nx, -np.inf))
                ubx.append(np.full(nx, np.inf))
            else:
                lbx.append(lbx_state)
                ubx.append(ubx_state)
            if k < N:
                w_list.append(U[k])  # (7b) / (22b) as simple bounds
                lbx.append(-u_lim)
                ubx.append(u_lim)

        g: list[ca.SX] = []
        lbg: list[float] = []
        ubg: list[float] = []
        equality: list[bool] = []

        def add(expr, lo, hi, eq=False):
            expr = ca.vec(expr)
            n = expr.numel()
            g.append(expr)
            lbg.extend(np.broadcast_to(np.asarray(lo, dtype=float), (n,)).tolist())
            ubg.extend(np.broadcast_to(np.asarray(hi, dtype=float), (n,)).tolist())
            equality.extend([eq] * n)

        names = list(weights)
        raw = {name: 0.0 for name in names}
        stage_g: list[list[ca.SX]] = []  # per stage, for the structured (per-stage) form
        stage_f: list[ca.SX] = []
        for k in range(N + 1):
            n_before = len(g)
            f_k = 0.0
            if k < N:
                add(X[k + 1] - dynamics(X[k], U[k]), 0.0, 0.0, eq=True)
                if k == 0:
                    add(X[0] - x_init, 0.0, 0.0, eq=True)
            for expr, lo, hi in path(X[k], U[k] if k < N else None, k):
                add(expr, lo, hi)
            if k < N:
                val = input_term(U[k])
                raw["F_u"] = raw["F_u"] + val
                f_k = f_k + weights["F_u"] * val
            if k >= 1:
                for name, val in state_terms(X[k]).items():
                    raw[name] = raw[name] + val
                    f_k = f_k + weights[name] * val
            stage_g.append(g[n_before:])
            stage_f.append(f_k)

        weighted = {name: weights[name] * raw[name] for name in names}
        f = sum(weighted.values())
        wvar = ca.vertcat(*w_list)
        P = ca.vertcat(*self._psyms)
        self._lbx = np.concatenate(lbx)
        self._ubx = np.concatenate(ubx)
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        self._n_w = wvar.numel()
        self._term_names = names
        self._terms = ca.Function(
            "terms",
            [wvar, P],
            [ca.vertcat(*[raw[n] for n in names]), ca.vertcat(*[weighted[n] for n in names])],
        )
        self._g = ca.Function("g", [wvar, P], [ca.vertcat(*g)])
        self._equality = equality
        self._P = P
        if self.solver_name in ("sqp", "rti"):
            return
        if self._jit:
            nlp = self._structured_nlp(X, U, P, stage_g, stage_f)
        else:
            nlp = {"x": wvar, "f": f, "g": ca.vertcat(*g), "p": P}
        self._nlp = nlp
        self._solver, self.jit_library = self._make_solver(nlp)

    def _build_sqp(
        self,
        J: ca.SX,
        residuals,
        input_constraints,
        weights: dict[str, ca.SX],
        lbx_state: np.ndarray,
        ubx_state: np.ndarray,
    ) -> None:
        """The condensed SQP of the same problem (:mod:`tubeherd.control.sqp`).

        Its state is the robots' 6: the rest of the stage state (the markers or the
        object) is x_init[6:] + J (psi - psi_init), eq. (2) or (6) summed over the
        horizon. Stage k holds the input term of u_k, the state terms, the bounds
        and (7e)/(22d) of x_{k+1}, and the input constraints of (x_k, u_k) (the
        pulling constraint (22f)).

        Parameters
        ----------
        J : SX
            J of eq. (2) or J_t of eq. (6) (parameters).
        residuals : callable full state -> dict of term name to residual list
        input_constraints : callable (x, u) -> list of (g, lo, hi)
        weights, lbx_state, ubx_state : as for :meth:`_build`
        """
        from tubeherd.control.sqp import CondensedSQP

        P = self._P
        x_init = self._psyms[self._param_index("x_init")]

        def full_state(x6):
            return ca.vertcat(x6, x_init[6:] + ca.mtimes(J, self._psi(x6) - self._psi(x_init)))

        x, u = ca.SX.sym("x", 6), ca.SX.sym("u", self.n_u)
        x_next = self._robots_step(x, u)
        X0, X1 = full_state(x), full_state(x_next)
        res = [ca.sqrt(weights["F_u"]) * ca.mtimes(_root(self._settings.Q_u), u)]
        for name, r in residuals(X1).items():
            res.append(ca.sqrt(weights[name]) * ca.vertcat(*r))
        bounded = np.flatnonzero(np.isfinite(lbx_state) | np.isfinite(ubx_state))
        cons = [(X1[int(i)], None, None) for i in bounded]
        cons += self._distance(X1) + input_constraints(X0, u)
        step = ca.Function("step", [x, u, P], [x_next])
        stage = ca.Function(
            "stage", [x, u, P], [ca.vertcat(*res), ca.vertcat(*[ca.vec(e) for e, _, _ in cons])]
        )
        compile = None
        if self._jit:
            from tubeherd.control.jit import compiled_functions

            kind = type(self).__name__.replace("Problem", "").lower()
            compile = partial(compiled_functions, name=f"{kind}_sqp_N{self.N}")
        u_term = ca.sumsqr(res[0])
        R = ca.Function("R", [P], [ca.densify(ca.hessian(u_term, u)[0])])
        self._sqp = CondensedSQP(step, R, stage, self.N, compile=compile)
        self.jit_library = None if self._sqp.jit_library is None else str(self._sqp.jit_library)
        self._full = ca.Function("full_state", [x, P], [X0]).map(self.N + 1)
        self._sqp_bounded = bounded
        n_b = bounded.size
        self._sqp_lo = np.array([lo for _, lo, _ in cons[n_b:]], dtype=float)
        self._sqp_hi = np.array([hi for _, _, hi in cons[n_b:]], dtype=float)

    def _run_sqp(
        self, pvec: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, warm: bool
    ) -> dict:
        """Solve by the condensed SQP from the inputs of ``w0``; the result as :meth:`_run`'s.

        A real-time iteration takes one SQP step from a warm start when that step
        changes no input by more than :data:`RTI_STEP` of its range, and iterates
        to convergence otherwise (without a warm start, the first solve of a stage,
        always), so that it starts from an optimal plan and follows it.
        """
        N, nx, nu = self.N, self.nx, self.n_u
        stride = nx + nu
        states, inputs = self._split(w0)
        sel = np.array([k * stride + i for k in range(1, N + 1) for i in self._sqp_bounded])
        n_b = self._sqp_bounded.size
        lb = np.hstack([lbx[sel].reshape(N, n_b), np.tile(self._sqp_lo, (N, 1))])
        ub = np.hstack([ubx[sel].reshape(N, n_b), np.tile(self._sqp_hi, (N, 1))])
        c = self.controller
        out = self._sqp.solve(
            states[0, :6],
            inputs,
            pvec,
            lb,
            ub,
            lbx[nx:stride],
            ubx[nx:stride],
            max_iter=c.max_iter,
            rti_step=RTI_STEP if self.solver_name == "rti" and warm else None,
            tol=self._sqp_tol,
            max_time=c.max_cpu_time,
        )
        w = self._interleave(np.asarray(self._full(out.X.T, pvec)).T, out.U)
        return {
            "w": w,
            "success": out.success,
            "status": out.status,
            "iterations": out.iterations,
            "solve_time": out.solve_time,
            "objective": float(np.sum(np.asarray(self._terms(w, pvec)[1]))),
        }

    def _structured_nlp(self, X, U, P, stage_g, stage_f) -> dict[str, ca.MX]:  # noqa: ANN001
        """The same NLP written with one SX function per kind of stage, mapped over the horizon.

        Stage 0 (with x_0 = x_init), the stages 1..N-1 (identical up to their
        arguments) and stage N each become a small SX function of
        (x_k, u_k, x_{k+1}, p); the NLP is an MX graph that maps the middle one
        over the horizon. Variables, constraints and their order are those of
        the expanded form, so fatrop sees the same structure; the generated C
        code is about N times smaller than the expanded form's, which is what
        makes the compile take seconds instead of minutes.

        Assumes the path constraints of the stages 1..N-1 depend on k only
        through their arguments (true of (7e), (22d) and (22f)).
        """
        N, nx, nu = self.N, self.nx, self.n_u
        vg = ca.vertcat
        F0 = ca.Function("stage0", [X[0], U[0], X[1], P], [vg(*stage_g[0]), stage_f[0]])
        Fk = ca.Function("stage", [X[1], U[1], X[2], P], [vg(*stage_g[1]), stage_f[1]])
        FN = ca.Function(
            "stageN", [X[N], P], [vg(*stage_g[N]) if stage_g[N] else ca.SX(0, 1), stage_f[N]]
        )
        w = ca.MX.sym("w", self._n_w)
        p = ca.MX.sym("p", P.numel())
        W = ca.reshape(w[: N * (nx + nu)], nx + nu, N)
        Xs, Us = W[:nx, :], W[nx:, :]
        xN = w[N * (nx + nu) :]
        Xn = ca.horzcat(Xs[:, 1:], xN)
        g0, f0 = F0(Xs[:, 0], Us[:, 0], Xn[:, 0], p)
        G, Fm = Fk.map(N - 1)(Xs[:, 1:], Us[:, 1:], Xn[:, 1:], p)
        gN, fN = FN(xN, p)
        return {"x": w, "p": p, "f": f0 + ca.sum2(Fm) + fN, "g": vg(g0, ca.vec(G), gN)}

    def _make_solver(self, nlp: dict) -> tuple[ca.Function, str | None]:
        """The solver on the interpreted NLP, or on its compiled functions when ``jit``."""
        plugin, opts = self.solver_name, self._options(self._equality)
        solver = ca.nlpsol("mpc", plugin, nlp, opts)
        if not self._jit:
            return solver, None
        from tubeherd.control.jit import compiled_nlp

        kind = type(self).__name__.replace("Problem", "").lower()
        lib = compiled_nlp(solver, f"{kind}_{plugin}_N{self.N}")
        if lib is None:
            return solver, None
        return ca.nlpsol("mpc", plugin, str(lib), opts), str(lib)

    def _param_index(self, name: str) -> int:
        return [n for n, _ in self._pblocks].index(name)

    def _options(self, equality: list[bool]) -> dict[str, Any]:
        c = self.controller
        if self.solver_name == "ipopt":
            inner: dict[str, Any] = {
                "print_level": 0,
                "sb": "yes",
                "max_iter": c.max_iter,
                "max_cpu_time": c.max_cpu_time,
            }
            if self._tol is not None:
                inner["tol"] = self._tol
            inner.update(self._solver_options)
            return {"ipopt": inner, "print_time": False, "error_on_fail": False}
        # fatrop has no time limit option (CasADi 3.8.2): only iterations bound it.
        inner = {"print_level": 0, "max_iter": c.max_iter}
        if self._tol is not None:
            inner["tol"] = self._tol
        inner.update(self._solver_options)
        return {
            "structure_detection": "auto",
            "equality": equality,
            "fatrop": inner,
            "print_time": False,
            "error_on_fail": False,
        }

    # -- solving ---------------------------------------------------------------------

    def _weights(self, override: dict[str, float] | None) -> dict[str, float]:
        s = self._settings
        values = {name: float(getattr(s, name)) for name in self._weight_names}
        if override:
            unknown = set(override) - set(values)
            if unknown:
                raise ValueError(
                    f"unknown weight(s) {sorted(unknown)}; allowed: {list(self._weight_names)}"
                )
            values.update({k: float(v) for k, v in override.items()})
        return values

    def _guess(self, x_init: np.ndarray, warm: MPCResult | None, shift: int | None) -> np.ndarray:
        N, nx, nu = self.N, self.nx, self.n_u
        if warm is None:
            states = np.tile(x_init, (N + 1, 1))
            inputs = np.zeros((N, nu))
        else:
            s = self.controller.control_steps if shift is None else int(shift)
            if not 0 <= s <= N:
                raise ValueError(f"shift must lie in [0, {N}], got {s}")
            prev_x = np.asarray(warm.states, dtype=float).reshape(N + 1, nx)
            prev_u = np.asarray(warm.inputs, dtype=float).reshape(N, nu)
            if not (np.all(np.isfinite(prev_x)) and np.all(np.isfinite(prev_u))):
                return self._guess(x_init, None, None)
            states = np.vstack([prev_x[s:], np.repeat(prev_x[-1:], s, axis=0)])
            inputs = np.vstack([prev_u[s:], np.zeros((s, nu))])
            states[0] = x_init
        return self._interleave(states, inputs)

    def _interleave(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """The decision vector [x_0, u_0, ..., x_N] of (N + 1, nx) states and (N, nu) inputs."""
        N, nx, nu = self.N, self.nx, self.n_u
        w = np.empty(self._n_w)
        body = w[: N * (nx + nu)].reshape(N, nx + nu)
        body[:, :nx] = states[:N]
        body[:, nx:] = inputs
        w[N * (nx + nu) :] = states[N]
        return w

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        N, nx, nu = self.N, self.nx, self.n_u
        stride = nx + nu
        states = np.empty((N + 1, nx))
        inputs = np.empty((N, nu))
        for k in range(N + 1):
            states[k] = w[k * stride : k * stride + nx]
            if k < N:
                inputs[k] = w[k * stride + nx : (k + 1) * stride]
        return states, inputs

    def _run(
        self, pvec: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, warm: bool
    ) -> dict:
        """Call the solver from ``w0`` (a warm start if ``warm``); never raises (a CasADi
        exception becomes a failed outcome)."""
        t0 = time.perf_counter()
        if not (np.all(np.isfinite(pvec)) and np.all(np.isfinite(w0))):
            # Checked here because fatrop does not return on NaN data (it has no time limit).
            return {
                "w": w0,
                "success": False,
                "status": "invalid input: non-finite parameter or initial guess",
                "iterations": 0,
                "solve_time": time.perf_counter() - t0,
                "objective": float("nan"),
            }
        try:
            if self.solver_name in ("sqp", "rti"):
                return self._run_sqp(pvec, w0, lbx, ubx, warm)
            sol = self._solver(x0=w0, p=pvec, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
            elapsed = time.perf_counter() - t0
            stats = self._solver.stats()
            w = np.asarray(sol["x"], dtype=float).reshape(-1)
            status = stats.get("return_status", "")
            if not isinstance(status, str):
                status = f"{stats.get('unified_return_status', '')} ({status})"
            success = bool(stats.get("success", False)) and bool(np.all(np.isfinite(w)))
            return {
                "w": w,
                "success": success,
                "status": status,
                "iterations": int(stats.get("iter_count", 0)),
                "solve_time": elapsed,
                "objective": float(sol["f"]),
            }
        except Exception as exc:  # noqa: BLE001 - any CasADi failure is a failed solve
            return {
                "w": w0,
                "success": False,
                "status": f"exception: {str(exc).strip().splitlines()[-1] if str(exc) else exc!r}",
                "iterations": 0,
                "solve_time": time.perf_counter() - t0,
                "objective": float("nan"),
            }

    def _solve(
        self,
        pvec: np.ndarray,
        x_init: np.ndarray,
        warm: MPCResult | None,
        shift: int | None,
        lbx: np.ndarray,
        ubx: np.ndarray,
    ) -> MPCResult:
        """Solve from the warm start; the result without ``markers`` and ``p_t``."""
        out = self._run(pvec, self._guess(x_init, warm, shift), lbx, ubx, warm is not None)
        states, inputs = self._split(out["w"])
        return MPCResult(
            inputs=inputs,
            robots=states[:, 0:6].reshape(self.N + 1, 2, 3),
            markers=None,
            p_t=None,
            states=states,
            costs=self._costs(out["w"], pvec),
            success=out["success"],
            status=out["status"],
            iterations=out["iterations"],
            solve_time=out["solve_time"],
            objective=out["objective"],
            constraint_violation=self._violation(out["w"], pvec, lbx, ubx),
        )

    def _violation(
        self, w: np.ndarray, pvec: np.ndarray, lbx: np.ndarray, ubx: np.ndarray
    ) -> float:
        gv = np.asarray(self._g(w, pvec), dtype=float).reshape(-1)
        parts = [lbx - w, w - ubx, self._lbg - gv, gv - self._ubg]
        v = max(float(np.max(np.nan_to_num(x, nan=np.inf, neginf=0.0))) for x in parts)
        return max(v, 0.0)

    def _costs(self, w: np.ndarray, pvec: np.ndarray) -> dict[str, float]:
        raw, weighted = self._terms(w, pvec)
        raw = np.asarray(raw, dtype=float).reshape(-1)
        weighted = np.asarray(weighted, dtype=float).reshape(-1)
        out = {name: float(v) for name, v in zip(self._term_names, raw, strict=True)}
        for name, v in zip(self._term_names, weighted, strict=True):
            out[f"weighted_{name}"] = float(v)
        return out

    # -- obstacle parameters --------------------------------------------------------

    def _obstacle_params(self, n_points: int) -> None:
        """Declare the obstacle parameters of ``n_obstacles`` slots."""
        if self.controller.avoidance == "maxmargin":
            self._hyp = [
                (self._param(f"w{k}", 2), self._param(f"b{k}", 1), self._param(f"active{k}", 1))
                for k in range(self.n_obstacles)
            ]
        else:
            self._apf = [
                (self._param(f"o{k}", 2 * n_points), self._param(f"active{k}", 1))
                for k in range(self.n_obstacles)
            ]

    def _obstacle_term(self, points: list, d_min: float):
        if self.controller.avoidance == "maxmargin":
            return costs.F_o(points, [(w, b[0], a[0]) for w, b, a in self._hyp], d_min)
        closest = [[o[2 * i : 2 * i + 2] for i in range(len(points))] for o, _ in self._apf]
        active = [a[0] for _, a in self._apf]
        return costs.F_apf(points, closest, active, self._apf_gain, self._apf_range)

    def _obstacle_residuals(self, points: list, d_min: float) -> list:
        """Residuals of :meth:`_obstacle_term` (their squares sum to it)."""
        if self.controller.avoidance == "maxmargin":
            return costs.r_o(points, [(w, b[0], a[0]) for w, b, a in self._hyp], d_min)
        return [
            ca.sqrt(a[0]) * costs.r_apf(h, o[2 * i : 2 * i + 2], self._apf_gain, self._apf_range)
            for o, a in self._apf
            for i, h in enumerate(points)
        ]

    def _obstacle_values(self, obstacles: Sequence, n_points: int) -> dict[str, np.ndarray]:
        obstacles = list(obstacles)
        if len(obstacles) > self.n_obstacles:
            raise ValueError(
                f"{len(obstacles)} obstacles given but the problem has {self.n_obstacles} slots"
            )
        values: dict[str, np.ndarray] = {}
        for k in range(self.n_obstacles):
            used = k < len(obstacles)
            if self.controller.avoidance == "maxmargin":
                if used:
                    w, b = obstacles[k]
                    w = np.asarray(w, dtype=float).reshape(2)
                    if not np.linalg.norm(w) > 0:
                        raise ValueError(f"obstacle {k}: hyperplane normal w must be non-zero")
                else:
                    w, b = np.array([1.0, 0.0]), 0.0  # harmless, weighted by active = 0
                values[f"w{k}"] = w
                values[f"b{k}"] = np.array([float(b)])
            else:
                if used:
                    o = np.asarray(obstacles[k], dtype=float)
                    if o.shape != (n_points, 2):
                        raise ValueError(
                            f"obstacle {k}: expected ({n_points}, 2) closest points, got {o.shape}"
                        )
                else:
                    o = np.full((n_points, 2), 1e3)  # far away, weighted by active = 0
                values[f"o{k}"] = o.reshape(-1)
            values[f"active{k}"] = np.array([1.0 if used else 0.0])
        return values

    def _setup_apf(self, d_min: float, apf_gain: float | None, apf_range: float | None) -> None:
        self._apf_range = float(d_min if apf_range is None else apf_range)
        self._apf_gain = float(2.0 * self._apf_range**2 if apf_gain is None else apf_gain)


def _want_jit(jit: bool | None) -> bool:
    """``jit=None`` means compile when a C compiler exists (else warn, see :mod:`.jit`)."""
    if jit is None:
        from tubeherd.control.jit import find_compiler

        return find_compiler() is not None or _warn_no_compiler()
    return bool(jit)


def _warn_no_compiler() -> bool:
    import warnings

    from tubeherd.control.jit import JITUnavailableWarning

    warnings.warn(
        "no C compiler found (set $CC or install gcc): the MPC uses interpreted "
        "CasADi functions, about 5-10x slower",
        JITUnavailableWarning,
        stacklevel=4,
    )
    return False


def _root(M) -> np.ndarray:
    """L with L^T L = M for a weight given as its diagonal or as the matrix (x^T M x = ||L x||^2)."""
    a = np.asarray(M, dtype=float)
    return np.linalg.cholesky(np.diag(a) if a.ndim == 1 else a).T


def _robots_state(robots: np.ndarray) -> np.ndarray:
    r = np.asarray(robots, dtype=float)
    if r.shape != (2, 3):
        raise ValueError(f"robots must be (2, 3) [x, y, theta] rows, got {r.shape}")
    return r.reshape(6)


def _robot_bounds(arena: Rect, r_e: float) -> tuple[np.ndarray, np.ndarray]:
    """(7c)/(22c): robot centres inside the arena less the robot radius; headings free."""
    lo = np.array([arena.xmin + r_e, arena.ymin + r_e, -np.inf] * 2)
    hi = np.array([arena.xmax - r_e, arena.ymax - r_e, np.inf] * 2)
    return lo, hi


# ------------------------------------------------------------------------ enveloping


class EnvelopingProblem(_MultipleShootingProblem):
    """Problem 1: the enveloping MPC of eq. (7).

    State per stage ``x = [x1, y1, th1, x2, y2, th2, q_1, ..., q_m]`` (6 + 2m),
    input ``u = [v1, w1, v2, w2]``. Objective (7a) with the terms (8), (9),
    the steer term with (10), (14)-(15) and the obstacle term (19)-(21)
    (max-margin) or the APF baseline, according to ``controller.avoidance``;
    constraints (7b)-(7e), with (7e) written as
    d_min^2 <= ||chi_1 - chi_2||^2 <= d_max^2 (smooth, same set).

    Parameters
    ----------
    controller : Controller
        Horizon, limits, solver and the weights of ``controller.envelop``.
    robots : Robots
        Radius r_e and the input limits of (7b).
    arena : Rect
        The bounded environment of (7c)-(7d).
    m : int
        Number of markers (odd).
    n_obstacles : int
        Obstacle slots; unused slots are switched off by a 0/1 parameter.
    solver : {"sqp", "rti", "fatrop", "ipopt"}, optional
        Defaults to ``controller.solver``.
    dt : float
        Time step of the prediction, s (the control period, 0.15 s in the paper).
    tol : float, optional
        Solver convergence tolerance (``tol`` of fatrop and IPOPT; the solver's
        default 1e-8 when None). 1e-6 by default: at 1e-8 fatrop often fails to
        terminate where an optimum lies on the C1 kink of (15) or (20).
    solver_options : dict, optional
        Extra options of the solver plugin (``ipopt`` or ``fatrop`` dict).
    apf_gain, apf_range : float, optional
        eta and rho_0 of the APF baseline; rho_0 defaults to the safe margin
        d_min of (20) (the paper: "the same safe margin") and eta to
        2 rho_0^2, which makes the APF penalty at rho_0 / 2 equal to 1, the
        value of the bump (20) at d_min / 2.
    jit : bool, optional
        Compile the problem's functions (cached on disk). None, the default:
        compile the SQP's (seconds, once) and not fatrop's or IPOPT's (minutes).
        The SQP converges when a step changes no input by more than 1e-4 of its
        range.
    """

    _weight_names = ("alpha_u", "alpha_d", "alpha_t", "alpha_o")

    def __init__(
        self,
        controller: Controller,
        robots: Robots,
        arena: Rect,
        m: int,
        n_obstacles: int = 4,
        solver: str | None = None,
        *,
        dt: float = 0.15,
        tol: float | None = 1e-6,
        solver_options: dict[str, Any] | None = None,
        apf_gain: float | None = None,
        apf_range: float | None = None,
        jit: bool | None = None,
    ) -> None:
        super().__init__(controller, robots, arena, solver, dt, tol, solver_options, jit)
        if m < 1 or m % 2 == 0:
            raise ValueError(f"m must be a positive odd number, got {m}")
        if n_obstacles < 0:
            raise ValueError(f"n_obstacles must be non-negative, got {n_obstacles}")
        self.m = m
        self.n_obstacles = n_obstacles
        self._settings = s = controller.envelop
        self._setup_apf(s.safe_margin, apf_gain, apf_range)
        nx = 6 + 2 * m
        n_points = m + 2

        self._param("x_init", nx)
        J = ca.reshape(self._param("J", 2 * m * 4), 2 * m, 4)
        p_t = self._param("p_t", 2)
        r_t = self._param("r_t", 1)[0]
        a = {name: self._param(name, 1)[0] for name in ("alpha_u", "alpha_d", "alpha_theta")}
        a.update({name: self._param(name, 1)[0] for name in ("alpha_t", "alpha_o")})
        steer_active = self._param("steer_active", 1)[0]
        self._obstacle_params(n_points)
        r_e = robots.radius
        M = (m - 1) // 2

        def dynamics(x, u):
            rob = self._robots_step(x[0:6], u)
            q_next = x[6:] + ca.mtimes(J, self._psi(rob) - self._psi(x))  # eq. (2)
            return ca.vertcat(rob, q_next)

        def state_terms(x):
            chi1, chi2, q = x[0:2], x[3:5], x[6:]
            pts = [chi1] + [q[2 * j : 2 * j + 2] for j in range(m)] + [chi2]
            return {
                "F_d": costs.F_d(costs.p_v(chi1, chi2, q), p_t, s.K_d),
                "F_theta": costs.F_theta(chi1, chi2, q[2 * M : 2 * M + 2], p_t),
                "F_t": costs.F_t(chi1, chi2, q, p_t, r_t, r_e, s.k_t),
                "F_o": self._obstacle_term(pts, s.safe_margin),
            }

        lo_r, hi_r = _robot_bounds(arena, r_e)
        lo_q = np.array([arena.xmin, arena.ymin] * m)  # (7d)
        hi_q = np.array([arena.xmax, arena.ymax] * m)
        weights = {
            "F_u": a["alpha_u"],
            "F_d": a["alpha_d"],
            "F_theta": a["alpha_theta"] * steer_active,
            "F_t": a["alpha_t"],
            "F_o": a["alpha_o"],
        }
        lbx, ubx = np.concatenate([lo_r, lo_q]), np.concatenate([hi_r, hi_q])
        self._build(
            nx,
            dynamics,
            state_terms,
            lambda u: costs.F_u(u, s.Q_u),
            lambda x, u, k: self._distance(x) if k >= 1 else [],  # (7e)
            weights,
            lbx,
            ubx,
        )
        if self.solver_name in ("sqp", "rti"):
            L_d = _root(s.K_d)

            def residuals(x):
                chi1, chi2, q = x[0:2], x[3:5], x[6:]
                pts = [chi1] + [q[2 * j : 2 * j + 2] for j in range(m)] + [chi2]
                return {
                    "F_d": [ca.mtimes(L_d, costs.p_v(chi1, chi2, q) - p_t)],
                    "F_theta": [costs.r_theta(chi1, chi2, q[2 * M : 2 * M + 2], p_t)],
                    "F_t": costs.r_t(chi1, chi2, q, p_t, r_t, r_e, s.k_t),
                    "F_o": self._obstacle_residuals(pts, s.safe_margin),
                }

            self._build_sqp(J, residuals, lambda x, u: [], weights, lbx, ubx)

    def solve(
        self,
        robots: np.ndarray,
        q: np.ndarray,
        J: np.ndarray,
        p_t: np.ndarray,
        r_t: float,
        obstacles: Sequence = (),
        alpha_theta: float = 0.0,
        steer_active: bool = False,
        weights: dict[str, float] | None = None,
        warm: MPCResult | None = None,
        shift: int | None = None,
    ) -> MPCResult:
        """Solve problem (7) from the measured state.

        Parameters
        ----------
        robots : (2, 3)
            Measured ``[x, y, theta]`` of robot 1 and robot 2.
        q : (m, 2)
            Measured markers, robot 1 to robot 2.
        J : (2m, 4)
            Jacobian of eq. (2) (estimated from feedback).
        p_t : (2,)
            Object centre (centre of its minimum enclosing circle).
        r_t : float
            Radius of the minimum enclosing circle.
        obstacles : sequence
            With ``avoidance="maxmargin"``: one ``(w, b)`` hyperplane (16)-(18)
            per obstacle; with ``"apf"``: one (m + 2, 2) array per obstacle of
            its points closest to ``[chi_1, q_1, ..., q_m, chi_2]``. At most
            ``n_obstacles``.
        alpha_theta : float
            Weight of the steer term, eq. (11) (see :func:`costs.alpha_theta`).
        steer_active : bool
            Whether the steer term is on (the caller's ||p^v - p_t|| < d_a test).
        weights : dict, optional
            Overrides of ``alpha_u``, ``alpha_d``, ``alpha_t``, ``alpha_o``
            (e.g. zeros for an infeasibility retry); other keys are errors.
        warm : MPCResult, optional
            A previous result to warm-start from, shifted by ``shift``.
        shift : int, optional
            Steps to shift the warm start (default ``controller.control_steps``).

        Returns
        -------
        MPCResult
            Never raises on a solver failure: ``success`` is then False.
        """
        m, N = self.m, self.N
        q = np.asarray(q, dtype=float)
        if q.shape != (m, 2):
            raise ValueError(f"q must be ({m}, 2), got {q.shape}")
        J = np.asarray(J, dtype=float)
        if J.shape != (2 * m, 4):
            raise ValueError(f"J must be ({2 * m}, 4), got {J.shape}")
        x_init = np.concatenate([_robots_state(robots), q.reshape(-1)])
        w = self._weights(weights)
        values = {
            "x_init": x_init,
            "J": J.reshape(-1, order="F"),
            "p_t": np.asarray(p_t, dtype=float).reshape(2),
            "r_t": float(r_t),
            "alpha_theta": float(alpha_theta),
            "steer_active": 1.0 if steer_active else 0.0,
            **w,
            **self._obstacle_values(obstacles, m + 2),
        }
        pvec = self._pack(values)
        result = self._solve(pvec, x_init, warm, shift, self._lbx, self._ubx)
        return replace(result, markers=result.states[:, 6:].reshape(N + 1, m, 2))


# ------------------------------------------------------------------------- transport


class TransportProblem(_MultipleShootingProblem):
    """Problem 2: the transport MPC of eq. (22).

    State per stage ``x = [x1, y1, th1, x2, y2, th2, x_t, y_t]`` (8), input
    ``u = [v1, w1, v2, w2]``; p_t[k+1] = p_t[k] + J_t (psi[k+1] - psi[k])
    (eq. 6). Objective (22a) with (8), (23) toward T_z and (24) over
    ``{chi_1, p_t, chi_2}`` with ``controller.transport.safe_margin``.
    Constraints (22b)-(22e) (the object centre inside the arena less r_t) and
    the pulling constraint (22f), y_t^b[k+1] >= 0 for k = 0..N-1.

    With (25)-(26), y_t^b = (-(y1 - y2) dx + (x1 - x2) dy) / ||chi_1 - chi_2||
    where (dx, dy) = p_t[k+1] - p_t[k] and chi at step k. Since (22d) keeps
    ||chi_1 - chi_2|| >= d_min > 0, (22f) is imposed as the equivalent smooth
    (x1 - x2) dy - (y1 - y2) dx >= 0, without atan2 or a division. With
    (dx, dy) = J_t (psi[k+1] - psi[k]) and psi[k+1] from the dynamics it is a
    path constraint of stage k.

    Parameters
    ----------
    controller, robots, arena, n_obstacles, solver, dt, tol, solver_options, apf_gain, apf_range
        As for :class:`EnvelopingProblem`; the weights are ``controller.transport``'s
        and d_min (and the default APF range) is its ``safe_margin``.
    """

    _weight_names = ("alpha_u", "alpha_d", "alpha_o")

    def __init__(
        self,
        controller: Controller,
        robots: Robots,
        arena: Rect,
        n_obstacles: int = 4,
        solver: str | None = None,
        *,
        dt: float = 0.15,
        tol: float | None = 1e-6,
        solver_options: dict[str, Any] | None = None,
        apf_gain: float | None = None,
        apf_range: float | None = None,
        jit: bool | None = None,
    ) -> None:
        super().__init__(controller, robots, arena, solver, dt, tol, solver_options, jit)
        if n_obstacles < 0:
            raise ValueError(f"n_obstacles must be non-negative, got {n_obstacles}")
        self.n_obstacles = n_obstacles
        self._settings = s = controller.transport
        self._setup_apf(s.safe_margin, apf_gain, apf_range)
        nx = 8

        self._param("x_init", nx)
        J_t = ca.reshape(self._param("J_t", 8), 2, 4)
        T_z = self._param("T_z", 2)
        a = {name: self._param(name, 1)[0] for name in self._weight_names}
        self._obstacle_params(3)

        def object_step(x, u):
            rob = self._robots_step(x[0:6], u)
            return rob, ca.mtimes(J_t, self._psi(rob) - self._psi(x))  # eq. (6)

        def dynamics(x, u):
            rob, dp = object_step(x, u)
            return ca.vertcat(rob, x[6:8] + dp)

        def state_terms(x):
            chi1, chi2, pt = x[0:2], x[3:5], x[6:8]
            return {
                "F_d": costs.F_d(pt, T_z, s.K_d),  # (23)
                "F_o": self._obstacle_term([chi1, pt, chi2], s.safe_margin),  # (24)
            }

        def input_constraints(x, u):
            _, dp = object_step(x, u)
            pull = (x[0] - x[3]) * dp[1] - (x[1] - x[4]) * dp[0]  # (22f) times ||chi1-chi2||
            return [(pull, 0.0, np.inf)]

        def path(x, u, k):
            return (self._distance(x) if k >= 1 else []) + (  # (22d)
                input_constraints(x, u) if u is not None else []
            )

        lo_r, hi_r = _robot_bounds(arena, robots.radius)
        # The object bounds (22e) depend on r_t and are set at each solve.
        weights = {"F_u": a["alpha_u"], "F_d": a["alpha_d"], "F_o": a["alpha_o"]}
        lbx = np.concatenate([lo_r, [arena.xmin, arena.ymin]])
        ubx = np.concatenate([hi_r, [arena.xmax, arena.ymax]])
        self._build(
            nx, dynamics, state_terms, lambda u: costs.F_u(u, s.Q_u), path, weights, lbx, ubx
        )
        if self.solver_name in ("sqp", "rti"):
            L_d = _root(s.K_d)

            def residuals(x):
                chi1, chi2, pt = x[0:2], x[3:5], x[6:8]
                return {
                    "F_d": [ca.mtimes(L_d, pt - T_z)],  # (23)
                    "F_o": self._obstacle_residuals([chi1, pt, chi2], s.safe_margin),  # (24)
                }

            self._build_sqp(J_t, residuals, input_constraints, weights, lbx, ubx)

    def solve(
        self,
        robots: np.ndarray,
        p_t: np.ndarray,
        J_t: np.ndarray,
        T_z: np.ndarray,
        r_t: float,
        obstacles: Sequence = (),
        weights: dict[str, float] | None = None,
        warm: MPCResult | None = None,
        shift: int | None = None,
    ) -> MPCResult:
        """Solve problem (22) from the measured state.

        Parameters
        ----------
        robots : (2, 3)
            Measured robot poses.
        p_t : (2,)
            Measured object centre.
        J_t : (2, 4)
            Jacobian of eq. (6).
        T_z : (2,)
            Centre of the receptacle R_z.
        r_t : float
            Object radius; the object centre is kept r_t inside the arena (22e).
        obstacles : sequence
            As for :meth:`EnvelopingProblem.solve`, the system points being
            ``[chi_1, p_t, chi_2]`` (APF closest points: (3, 2) per obstacle).
        weights : dict, optional
            Overrides of ``alpha_u``, ``alpha_d``, ``alpha_o``.
        warm, shift
            Warm start as for :meth:`EnvelopingProblem.solve`.

        Returns
        -------
        MPCResult
            ``markers`` is None and ``p_t`` holds the predicted object centre.
        """
        N = self.N
        J_t = np.asarray(J_t, dtype=float)
        if J_t.shape != (2, 4):
            raise ValueError(f"J_t must be (2, 4), got {J_t.shape}")
        p_t = np.asarray(p_t, dtype=float).reshape(2)
        x_init = np.concatenate([_robots_state(robots), p_t])
        values = {
            "x_init": x_init,
            "J_t": J_t.reshape(-1, order="F"),
            "T_z": np.asarray(T_z, dtype=float).reshape(2),
            **self._weights(weights),
            **self._obstacle_values(obstacles, 3),
        }
        pvec = self._pack(values)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        stride = self.nx + self.n_u
        r_t = float(r_t)
        for k in range(1, N + 1):  # (22e)
            i = k * stride + 6
            lbx[i : i + 2] = [self.arena.xmin + r_t, self.arena.ymin + r_t]
            ubx[i : i + 2] = [self.arena.xmax - r_t, self.arena.ymax - r_t]
        result = self._solve(pvec, x_init, warm, shift, lbx, ubx)
        return replace(result, p_t=result.states[:, 6:8])
