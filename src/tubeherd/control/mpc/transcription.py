"""The multiple-shooting transcription shared by the MPC problems (7) and (22).

A :class:`ShootingProblem` is built once in CasADi SX with everything that changes
between solves (the measured state, J or J_t, the object, the obstacles, the weights)
as a numeric parameter, so a retry with the lower-weight terms zeroed (the paper's
remark on infeasibility) needs no rebuild. Its decision variables are ordered stage by
stage, ``[x_0, u_0, x_1, u_1, ..., x_N]``, and its constraints too (the dynamics gap of
stage k, then x_0 = x_init at stage 0, then the path constraints of stage k): the
structure that fatrop detects. A solver back end (:mod:`.backends`) is picked once, at
construction; it sees the same problem whichever it is.

The stage state is the robots' poses followed by a part carried by a linear model,
the markers q of eq. (2) or the object p_t of eq. (6), named by a
:class:`StateLayout`:

* robots move by the unicycle (1) discretised with the midpoint rule,
  x+ = x + v dt cos(theta + w dt / 2), y+ = y + v dt sin(theta + w dt / 2),
  theta+ = theta + w dt;
* the carried part follows c[k+1] = c[k] + J (psi[k+1] - psi[k]) with J fixed over
  the horizon.

The horizon sums of (7a) and (22a) run over k = 1..N: the state terms are evaluated
at the predicted states x_1..x_N and the input term at the inputs u_0..u_{N-1} that
lead to them. Each term is a :class:`~tubeherd.control.mpc.terms.Term`, a weighted
least-squares residual: the NLP minimises the weighted sums of squares, the condensed
SQP linearises the same residuals.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from tubeherd.control.mpc.backends import make_backend
from tubeherd.control.mpc.terms import Term, residual_input
from tubeherd.core import Rect
from tubeherd.model.geometry import rotation
from tubeherd.scenario.schema import ControllerSettings, Robots

__all__ = ["MPCResult", "ShootingProblem", "StateLayout", "Constraint"]

#: A path constraint ``lo <= g <= hi`` (g a CasADi expression).
Constraint = tuple[Any, Any, Any]


@dataclass(frozen=True)
class StateLayout:
    """Named parts of a stage state, in order: ``robot1`` and ``robot2`` ([x, y, theta]
    each) and the carried part (``q``, the stacked markers, or ``p_t``)."""

    carried: str
    carried_size: int

    @property
    def size(self) -> int:
        return 6 + self.carried_size

    @property
    def robots(self) -> slice:
        return slice(0, 6)

    def robot(self, i: int) -> slice:
        """Robot i (1 or 2): [x_i, y_i, theta_i]."""
        return slice(3 * (i - 1), 3 * i)

    def chi(self, i: int) -> slice:
        """chi_i = [x_i, y_i]."""
        return slice(3 * (i - 1), 3 * (i - 1) + 2)

    @property
    def rest(self) -> slice:
        """The carried part."""
        return slice(6, self.size)

    def psi(self, x: Any) -> Any:
        """psi = [x1, y1, x2, y2] of eq. (2)."""
        if isinstance(x, np.ndarray):
            return np.concatenate([x[self.chi(1)], x[self.chi(2)]])
        return ca.vertcat(x[self.chi(1)], x[self.chi(2)])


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
        Each term of the objective summed over the horizon: ``"F_u"``, ``"F_d"``, ...
        raw (no weights) and ``"weighted_F_u"``, ... with the weights applied.
    success : bool
        True when the solver reports convergence.
    status : str
        The solver's return status (or the exception text when CasADi raised).
    iterations : int
        Solver iterations (0 when CasADi raised before iterating).
    solve_time : float
        Wall time of the solver call, s.
    objective : float
        Objective value (7a) or (22a) at the returned point, the sum of the
        ``weighted_*`` costs (NaN after an exception).
    constraint_violation : float
        Largest violation of the dynamics, bounds and path constraints at the returned
        point (a failed solve may still return a usable iterate).
    functions_time : float or None
        Of ``solve_time``, the time spent evaluating the NLP's functions (interior-point
        back ends only), s.
    variables : (N, n_z) or None
        The avoidance method's decision variables of each stage (the separating
        hyperplanes of :class:`~tubeherd.avoidance.separating.Separating`), if it has any.
    others : tuple
        The other solver calls of a restart (:meth:`ShootingProblem.solve_packed`), in
        call order: ``(success, status, iterations, solve_time)`` each; the fields above
        are the kept one's.
    restarted : bool
        True when the kept plan is a restart's (from a pursuit guess).
    explored : bool
        True when the restart solved from every pursuit guess (a standstill's search).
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
    functions_time: float | None = None
    variables: np.ndarray | None = None
    others: tuple[tuple[bool, str, int, float], ...] = ()
    restarted: bool = False
    explored: bool = False


#: cos of the heading error beyond which the pursuit guess turns in place.
_COS_TURN = float(np.cos(np.pi / 4))

#: The pursuit guesses head for the goal and for it turned by these angles, rad: the
#: cheapest one is the restart's (a way around what stands between).
_PURSUIT_TURNS = (0.0, np.pi / 4, -np.pi / 4, np.pi / 2, -np.pi / 2)

#: Weight of F_r (:meth:`ShootingProblem.distance_term`): 1 cm beyond d_max costs
#: about 10 per stage, as much as (23) with the object 1 m from its goal.
ALPHA_R = 1e3

#: Commands per stage: [v1, w1, v2, w2].
N_COMMANDS = 4


class ShootingProblem:
    """A stage-wise MPC problem on the robots plus a linearly carried part.

    A stage module (:mod:`tubeherd.control.stages`) subclasses it: it declares its
    parameters with :meth:`param`, and gives the state terms, the extra path
    constraints and the carried part's bounds; then it calls :meth:`build`.

    Parameters
    ----------
    controller : ControllerSettings
        Horizon, limits, solver, tolerances (already tightened by the caller where
        wanted).
    robots : Robots
        Radius r_e and the input box of (7b)/(22b).
    arena : Rect
        The bounded environment of (7c)-(7d), (22c), (22e).
    layout : StateLayout
    backend : str, optional
        A back end of :data:`tubeherd.control.mpc.backends.BACKENDS`
        (default ``controller.solver``).
    dt : float
        Time step of the prediction, s.
    jit : bool, optional
        Compile the problem's functions (cached on disk); None: the back end's default.
    solver_options : dict, optional
        Extra options of the solver plugin.
    """

    #: Decision variables per stage beyond the commands (an avoidance method's).
    n_z = 0

    @property
    def n_u(self) -> int:
        """The stage's input vector: the commands, then the avoidance's variables."""
        return N_COMMANDS + self.n_z

    def __init__(
        self,
        controller: ControllerSettings,
        robots: Robots,
        arena: Rect,
        layout: StateLayout,
        *,
        backend: str | None = None,
        dt: float = 0.15,
        jit: bool | None = None,
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.controller = controller
        self.robots = robots
        self.arena = arena
        self.layout = layout
        self.nx = layout.size
        self.N = controller.horizon
        self.dt = float(dt)
        self.backend = make_backend(backend or controller.solver, controller, jit, solver_options)
        self.solver_name = self.backend.name
        self._pblocks: list[tuple[str, int]] = []
        self._psyms: list[ca.SX] = []

    @property
    def jit_library(self) -> str | None:
        """The compiled library the back end loaded, or None (interpreted)."""
        return self.backend.jit_library

    # -- parameters --------------------------------------------------------------

    def param(self, name: str, n: int) -> ca.SX:
        """Declare a parameter block of ``n`` values (in declaration order)."""
        if name in self.parameter_names:
            raise ValueError(f"parameter {name!r} declared twice")
        s = ca.SX.sym(name, n)
        self._pblocks.append((name, n))
        self._psyms.append(s)
        return s

    @property
    def parameter_names(self) -> list[str]:
        return [n for n, _ in self._pblocks]

    def pack(self, values: dict[str, Any]) -> np.ndarray:
        """The parameter vector of a solve from its blocks by name."""
        parts = []
        if "d_range" not in values and "x_init" in values:
            values = {**values, "d_range": self.d_range(np.asarray(values["x_init"], float))}
        if "r_hi" not in values:
            values = {**values, "r_hi": self.controller.robot_distance[1]}
        for name, n in self._pblocks:
            if name not in values:
                raise ValueError(f"parameter {name}: no value given")
            v = np.asarray(values[name], dtype=float).reshape(-1)
            if v.size != n:
                raise ValueError(f"parameter {name}: expected {n} values, got {v.size}")
            parts.append(v)
        return np.concatenate(parts)

    # -- model ---------------------------------------------------------------------

    def robot_step(self, pose: ca.SX, v: ca.SX, w: ca.SX) -> ca.SX:
        """Midpoint-rule discretisation of the unicycle (1)."""
        dt = self.dt
        heading = pose[2] + w * dt / 2
        return ca.vertcat(
            pose[0] + v * dt * ca.cos(heading),
            pose[1] + v * dt * ca.sin(heading),
            pose[2] + w * dt,
        )

    def robots_step(self, x: ca.SX, u: ca.SX) -> ca.SX:
        L = self.layout
        return ca.vertcat(
            self.robot_step(x[L.robot(1)], u[0], u[1]), self.robot_step(x[L.robot(2)], u[2], u[3])
        )

    def carried_step(self, x: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
        """The robots' next poses and the carried part's change J (psi[k+1] - psi[k])."""
        L = self.layout
        rob = self.robots_step(x, u)
        return rob, ca.mtimes(self._J, L.psi(rob) - L.psi(x))

    def dynamics(self, x: ca.SX, u: ca.SX) -> ca.SX:
        rob, dc = self.carried_step(x, u)
        return ca.vertcat(rob, x[self.layout.rest] + dc)

    def distance_constraint(self, x: ca.SX) -> list[Constraint]:
        """(7e) / (22d) as lo^2 <= ||chi_1 - chi_2||^2 <= hi^2 (smooth, same set). [lo, hi]
        is the parameter ``d_range``: [d_min, d_max], widened to the measured distance
        when the robots are outside it (the tube pulled them apart, say), so that the
        problem stays feasible from where they are. Written as (||.||^2 - mid) c / half
        in [-c, c] with c the nominal half-width (d_max^2 - d_min^2) / 2: constant bounds,
        and the unscaled constraint whenever [lo, hi] = [d_min, d_max] (scaling it to
        [-1, 1] instead takes the SQP five times the iterations)."""
        lo, hi = self._d_range[0], self._d_range[1]
        d_lo, d_hi = self.controller.robot_distance
        c = (d_hi**2 - d_lo**2) / 2
        L = self.layout
        dchi = x[L.chi(1)] - x[L.chi(2)]
        mid, half = (hi**2 + lo**2) / 2, (hi**2 - lo**2) / 2
        return [((ca.dot(dchi, dchi) - mid) * (c / half), -c, c)]

    def distance_term(self, x: ca.SX, terminal: bool = False) -> Term:
        """F_r: how far ||chi_1 - chi_2||^2 lies outside [d_min^2, hi^2], relative to
        [d_min^2, d_max^2], squared, with the fixed weight ALPHA_R. hi is d_max, and at
        the last stage (``terminal``) the parameter ``r_hi`` (d_max unless a solve gives
        a lower one: the transport's, where the loop still holds the object). Zero
        inside the range; where ``d_range`` has been widened to let the robots start
        outside it, it draws the plan back in (without it the widened range let the
        distance ratchet up, solve after solve, until the object slipped out of a
        straight tube). r_hi at every stage took fatrop 51-73 iterations from robots
        5-50 mm beyond it, against 31-38 at the last stage alone (25-27 without)."""
        d_lo, d_hi = self.controller.robot_distance
        L = self.layout
        dchi = x[L.chi(1)] - x[L.chi(2)]
        s = ca.dot(dchi, dchi)
        hi = self._r_hi[0] if terminal else d_hi
        excess = ca.fmax(0.0, s - hi**2) + ca.fmax(0.0, d_lo**2 - s)
        return Term("F_r", self._weights_sym["F_r"], excess / (d_hi**2 - d_lo**2))

    def wall_residuals(self, discs: Sequence[tuple[ca.SX, Any]]) -> ca.SX:
        """The walls as four hyperplanes of the max-margin term: the bump (20) of each
        disc's (centre, radius) clearance from each wall within
        ``controller.guidance.wall_margin`` (none when it is 0)."""
        from tubeherd.avoidance.maxmargin import r_h

        d_min = self.controller.guidance.wall_margin
        if d_min <= 0:
            return ca.SX(0, 1)
        a = self.arena
        out = []
        for h, r in discs:
            for d in (h[0] - a.xmin, a.xmax - h[0], h[1] - a.ymin, a.ymax - h[1]):
                out.append(r_h(d - r, d_min))
        return ca.vertcat(*out)

    def d_range(self, x_init: np.ndarray) -> np.ndarray:
        """[lo, hi] of (7e) / (22d) for a solve from ``x_init``: [d_min, d_max], widened
        to take in the measured distance."""
        d_lo, d_hi = self.controller.robot_distance
        L = self.layout
        d0 = float(np.linalg.norm(x_init[L.chi(1)] - x_init[L.chi(2)]))
        return np.array([min(d_lo, d0), max(d_hi, d0)])

    def robot_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(7c)/(22c): robot centres inside the arena less the robot radius; headings free."""
        a, r_e = self.arena, self.robots.radius
        lo = np.array([a.xmin + r_e, a.ymin + r_e, -np.inf] * 2)
        hi = np.array([a.xmax - r_e, a.ymax - r_e, np.inf] * 2)
        return lo, hi

    # -- what a stage gives --------------------------------------------------------

    def state_terms(self, x: ca.SX, z: ca.SX | None = None) -> list[Term]:
        """The state terms at a predicted state x_k, k = 1..N; ``z`` is the stage's
        avoidance variables (None at stage N, and without any)."""
        raise NotImplementedError

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the avoidance variables of a stage."""
        return np.zeros(0), np.zeros(0)

    def input_constraints(self, x: ca.SX, u: ca.SX) -> list[Constraint]:
        """Path constraints of (x_k, u_k), k = 0..N-1 (none by default)."""
        return []

    def carried_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the carried part at stages 1..N."""
        raise NotImplementedError

    # -- build ---------------------------------------------------------------------

    def build(self, J: ca.SX, weights: dict[str, ca.SX], Q_u: Any) -> None:
        """Assemble the stage-wise NLP and build the back end.

        Parameters
        ----------
        J : SX
            J of eq. (2) or J_t of eq. (6) (parameters), the carried part's model.
        weights : dict
            The weight of each term by name, ``"F_u"`` included.
        Q_u : weight of the input term (8).
        """
        self._J = J
        self._Q_u = Q_u
        self._d_range = self.param("d_range", 2)
        self._r_hi = self.param("r_hi", 1)
        weights = {**weights, "F_r": ca.SX(ALPHA_R)}
        self._weights_sym = weights
        N, nu, nx = self.N, self.n_u, self.nx
        x_init = self._psyms[self.parameter_names.index("x_init")]
        self._x_init_sym = x_init
        X = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
        lo_r, hi_r = self.robot_bounds()
        lo_c, hi_c = self.carried_bounds()
        self._lbx_state = np.concatenate([lo_r, lo_c])
        self._ubx_state = np.concatenate([hi_r, hi_c])
        z_lo, z_hi = self.variable_bounds()
        u_lim = self.robots.limits.bounds
        u_lo, u_hi = np.concatenate([-u_lim, z_lo]), np.concatenate([u_lim, z_hi])
        w_list: list[ca.SX] = []
        lbx: list[np.ndarray] = []
        ubx: list[np.ndarray] = []
        for k in range(N + 1):
            w_list.append(X[k])
            lbx.append(np.full(nx, -np.inf) if k == 0 else self._lbx_state)
            ubx.append(np.full(nx, np.inf) if k == 0 else self._ubx_state)
            if k < N:
                w_list.append(U[k])  # (7b) / (22b) as simple bounds
                lbx.append(u_lo)
                ubx.append(u_hi)

        g: list[ca.SX] = []
        lbg: list[float] = []
        ubg: list[float] = []
        equality: list[bool] = []

        def add(expr: Any, lo: Any, hi: Any, eq: bool = False) -> None:
            expr = ca.vec(expr)
            n = expr.numel()
            g.append(expr)
            lbg.extend(np.broadcast_to(np.asarray(lo, dtype=float), (n,)).tolist())
            ubg.extend(np.broadcast_to(np.asarray(hi, dtype=float), (n,)).tolist())
            equality.extend([eq] * n)

        names = list(weights)
        raw = {name: 0.0 for name in names}
        stage_g: list[list[ca.SX]] = []
        stage_f: list[ca.SX] = []
        for k in range(N + 1):
            n_before = len(g)
            f_k = 0.0
            if k < N:
                add(X[k + 1] - self.dynamics(X[k], U[k]), 0.0, 0.0, eq=True)
                if k == 0:
                    add(X[0] - x_init, 0.0, 0.0, eq=True)
                for expr, lo, hi in self.input_constraints(X[k], U[k]):
                    add(expr, lo, hi)
            if k >= 1:
                for expr, lo, hi in self.distance_constraint(X[k]):
                    add(expr, lo, hi)
            terms = [self.input_term(U[k])] if k < N else []
            if k >= 1:
                terms += self.state_terms(X[k], U[k][N_COMMANDS:] if k < N and self.n_z else None)
                terms.append(self.distance_term(X[k], terminal=k == N))
            for t in terms:
                value = ca.sumsqr(t.residual) - t.offset
                raw[t.name] = raw[t.name] + value
                f_k = f_k + t.weight * value
            stage_g.append(g[n_before:])
            stage_f.append(f_k)

        f = sum(stage_f[1:], stage_f[0])
        wvar = ca.vertcat(*w_list)
        P = ca.vertcat(*self._psyms)
        self._X, self._U, self._P = X, U, P
        self._stage_g, self._stage_f = stage_g, stage_f
        self._lbx = np.concatenate(lbx)
        self._ubx = np.concatenate(ubx)
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        self._n_w = wvar.numel()
        self.equality = equality
        self._term_names = names
        weighted = [weights[n] * raw[n] for n in names]
        self._terms = ca.Function(
            "terms", [wvar, P], [ca.vertcat(*[raw[n] for n in names]), ca.vertcat(*weighted)]
        )
        self._g = ca.Function("g", [wvar, P], [ca.vertcat(*g)])
        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        self._step = ca.Function("dynamics", [xs, us, P], [self.dynamics(xs, us)])
        self.nlp = {"x": wvar, "f": f, "g": ca.vertcat(*g), "p": P}
        self.backend.build(self)

    def input_term(self, u: ca.SX) -> Term:
        """The input term (8), alpha_u u^T Q_u u (of the commands)."""
        return Term("F_u", self._weights_sym["F_u"], residual_input(u[:N_COMMANDS], self._Q_u))

    # -- pieces for the back ends ----------------------------------------------------

    @property
    def kind(self) -> str:
        """A short name of the problem, for the compiled-code cache."""
        return type(self).__name__.replace("Problem", "").lower()

    def structured_nlp(self) -> dict[str, ca.MX]:
        """The same NLP written with one SX function per kind of stage, mapped over the horizon.

        Stage 0 (with x_0 = x_init), the stages 1..N-1 (identical up to their
        arguments) and stage N each become a small SX function of (x_k, u_k, x_{k+1},
        p); the NLP is an MX graph that maps the middle one over the horizon.
        Variables, constraints and their order are those of the expanded form, so
        fatrop sees the same structure; the generated C code is about N times smaller,
        which makes the compile take seconds instead of minutes. Assumes the path
        constraints of stages 1..N-1 depend on k only through their arguments (true of
        (7e), (22d) and (22f)).
        """
        N, nx, nu = self.N, self.nx, self.n_u
        X, U, P, sg, sf = self._X, self._U, self._P, self._stage_g, self._stage_f
        vg = ca.vertcat
        F0 = ca.Function("stage0", [X[0], U[0], X[1], P], [vg(*sg[0]), sf[0]])
        Fk = ca.Function("stage", [X[1], U[1], X[2], P], [vg(*sg[1]), sf[1]])
        FN = ca.Function("stageN", [X[N], P], [vg(*sg[N]) if sg[N] else ca.SX(0, 1), sf[N]])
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

    def condensed(self) -> dict[str, Any]:
        """The problem in the condensed form of the SQP (:mod:`.sqp`).

        Its state is the robots' 6: the carried part is x_init's plus
        J (psi - psi_init), eq. (2) or (6) summed over the horizon. Stage k holds the
        input term of u_k, the state terms, the bounds and (7e)/(22d) of x_{k+1}, and
        the input constraints of (x_k, u_k) (the pulling constraint (22f)).

        Returns a dict with ``step`` (x, u, p) -> x_next, ``stage`` (x, u, p) ->
        (residuals, constraints), ``R`` p -> the input term's Hessian, ``full``
        (mapped over N + 1) x6 -> the full state, ``bounded`` (the indices of bounded
        state entries) and the constant bounds ``lo``, ``hi`` of the other constraints.
        """
        if self.n_z:
            raise ValueError(
                "this avoidance method has decision variables of its own: solve it with "
                "fatrop or ipopt (controller.solver), not the condensed SQP"
            )
        P, J, L = self._P, self._J, self.layout
        x_init = self._x_init_sym

        def full_state(x6: ca.SX) -> ca.SX:
            return ca.vertcat(x6, x_init[L.rest] + ca.mtimes(J, L.psi(x6) - L.psi(x_init)))

        x, u = ca.SX.sym("x", 6), ca.SX.sym("u", self.n_u)
        x_next = self.robots_step(x, u)
        X0, X1 = full_state(x), full_state(x_next)
        terms = [self.input_term(u), *self.state_terms(X1), self.distance_term(X1)]
        res = [ca.sqrt(t.weight) * ca.vec(t.residual) for t in terms]
        bounded = np.flatnonzero(np.isfinite(self._lbx_state) | np.isfinite(self._ubx_state))
        cons = [(X1[int(i)], None, None) for i in bounded]
        cons += self.distance_constraint(X1) + self.input_constraints(X0, u)
        n_b = bounded.size
        u_term = ca.sumsqr(res[0])
        return {
            "step": ca.Function("step", [x, u, P], [x_next]),
            "stage": ca.Function(
                "stage",
                [x, u, P],
                [ca.vertcat(*res), ca.vertcat(*[ca.vec(e) for e, _, _ in cons])],
            ),
            "R": ca.Function("R", [P], [ca.densify(ca.hessian(u_term, u)[0])]),
            "full": ca.Function("full_state", [x, P], [X0]).map(self.N + 1),
            "bounded": bounded,
            "lo": np.array([lo for _, lo, _ in cons[n_b:]], dtype=float),
            "hi": np.array([hi for _, _, hi in cons[n_b:]], dtype=float),
        }

    # -- solving ---------------------------------------------------------------------

    def guess(
        self,
        x_init: np.ndarray,
        warm: MPCResult | None,
        shift: int | None,
        z0: np.ndarray | None = None,
    ) -> np.ndarray:
        """The initial guess: the warm start shifted by ``shift`` (default N_s), the last
        state repeated and zero inputs where nothing is predicted (section IV-A); x_init
        and zero inputs without one. The avoidance variables start at ``z0`` (from the
        feedback) at every stage."""
        N, nx, nz = self.N, self.nx, self.n_z
        zs = np.tile(np.zeros(nz) if z0 is None else np.asarray(z0, float), (N, 1))
        if warm is None:
            cmds = np.zeros((N, N_COMMANDS))
            return self.interleave(np.tile(x_init, (N + 1, 1)), np.hstack([cmds, zs]))
        s = self.controller.control_steps if shift is None else int(shift)
        if not 0 <= s <= N:
            raise ValueError(f"shift must lie in [0, {N}], got {s}")
        prev_x = np.asarray(warm.states, dtype=float).reshape(N + 1, nx)
        prev_u = np.asarray(warm.inputs, dtype=float).reshape(N, N_COMMANDS)
        if not (np.all(np.isfinite(prev_x)) and np.all(np.isfinite(prev_u))):
            return self.guess(x_init, None, None, z0)
        states = np.vstack([prev_x[s:], np.repeat(prev_x[-1:], s, axis=0)])
        cmds = np.vstack([prev_u[s:], np.zeros((s, N_COMMANDS))])
        for i in (1, 2):  # the plan's headings in x_init's turn (observed ones wrap at pi)
            h = self.layout.robot(i).start + 2
            turns = np.round((states[1, h] - x_init[h]) / (2 * np.pi))
            states[1:, h] -= 2 * np.pi * turns
        states[0] = x_init
        prev_z = getattr(warm, "variables", None)
        if nz and prev_z is not None and prev_z.shape == (N, nz) and np.all(np.isfinite(prev_z)):
            zs[: N - s] = prev_z[s:]  # the plan's own variables, shifted; z0 for the rest
        return self.interleave(states, np.hstack([cmds, zs]))

    def rollout(self, x_init: np.ndarray, inputs: np.ndarray, pvec: np.ndarray) -> np.ndarray:
        """The (N + 1, nx) states of the model (1), (2)/(6) under (N, nu) inputs."""
        states = np.empty((self.N + 1, self.nx))
        states[0] = x_init
        for k in range(self.N):
            states[k + 1] = np.asarray(self._step(states[k], inputs[k], pvec)).reshape(-1)
        return states

    def pursuit(self, x_init: np.ndarray, offset: np.ndarray, gain: float = 2.0) -> np.ndarray:
        """(N, 4) inputs that drive each robot to its own position plus ``offset`` (the
        tracked point's way to its goal): turn toward it (in place while the heading
        error e exceeds 45 degrees), drive forward as the heading allows, stop on arrival. A guess that turns before it drives,
        which a gradient method started from standing still does not find: at v = 0
        the cost's gradient in w is zero."""
        v_max, w_max = self.robots.limits.v_max, self.robots.limits.w_max
        dt, L = self.dt, self.layout
        poses = np.asarray(x_init, float)[L.robots].reshape(2, 3).copy()
        goals = poses[:, :2] + np.asarray(offset, float).reshape(1, 2)
        out = np.zeros((self.N, N_COMMANDS))
        for k in range(self.N):
            for i in range(2):
                d = goals[i] - poses[i, :2]
                dist = float(np.hypot(*d))
                e = (np.arctan2(d[1], d[0]) - poses[i, 2] + np.pi) % (2 * np.pi) - np.pi
                w = float(np.clip(gain * e, -w_max, w_max)) if dist > 1e-3 else 0.0
                go = max(0.0, (np.cos(e) - _COS_TURN) / (1.0 - _COS_TURN))
                v = min(v_max * go, dist / dt)
                out[k, 2 * i : 2 * i + 2] = v, w
                h = poses[i, 2] + w * dt / 2
                poses[i] += [v * dt * np.cos(h), v * dt * np.sin(h), w * dt]
        return out

    def interleave(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """The decision vector [x_0, u_0, ..., x_N] of (N + 1, nx) states and (N, nu) inputs."""
        N, nx, nu = self.N, self.nx, self.n_u
        w = np.empty(self._n_w)
        body = w[: N * (nx + nu)].reshape(N, nx + nu)
        body[:, :nx] = states[:N]
        body[:, nx:] = inputs
        w[N * (nx + nu) :] = states[N]
        return w

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (N + 1, nx) and inputs (N, nu) of a decision vector."""
        N, nx, nu = self.N, self.nx, self.n_u
        body = np.asarray(w[: N * (nx + nu)]).reshape(N, nx + nu)
        states = np.vstack([body[:, :nx], np.asarray(w[N * (nx + nu) :]).reshape(1, nx)])
        return states, body[:, nx:].copy()

    def weight_values(
        self, settings: Any, names: Sequence[str], override: dict[str, float] | None
    ) -> dict[str, float]:
        """The weights of a solve: ``settings``' values of ``names``, overridden by name."""
        values = {name: float(getattr(settings, name)) for name in names}
        if override:
            unknown = set(override) - set(values)
            if unknown:
                raise ValueError(f"unknown weight(s) {sorted(unknown)}; allowed: {list(names)}")
            values.update({k: float(v) for k, v in override.items()})
        return values

    def solve_packed(
        self,
        pvec: np.ndarray,
        x_init: np.ndarray,
        warm: MPCResult | None,
        shift: int | None,
        lbx: np.ndarray | None = None,
        ubx: np.ndarray | None = None,
        finish: Callable[[np.ndarray], dict[str, Any]] | None = None,
        z0: np.ndarray | None = None,
        pursuit: np.ndarray | None = None,
        explore: bool = False,
    ) -> MPCResult:
        """Solve from the warm start with the parameter vector ``pvec``; never raises on a
        solver failure (``success`` is then False). ``finish(states)`` gives the
        stage's own fields of the result (``markers`` or ``p_t``).

        With ``pursuit`` (the offset of :meth:`pursuit`), a local minimum is not taken
        for the answer when a plan that turns toward the goal (or 45 or 90 degrees to
        either side of it) and drives costs less: the problem is solved again from the
        cheapest such plan and the better converged one kept. With ``explore`` too (the
        robots stand still away from their goal), it is solved again from every such
        plan, whatever its cost: a plan that costs more before the solver has turned it
        round an obstacle may converge below the standstill.
        """
        lbx = self._lbx if lbx is None else lbx
        ubx = self._ubx if ubx is None else ubx
        w0 = self.guess(x_init, warm, shift, z0)
        out = self.backend.solve(pvec, w0, lbx, ubx, warm is not None)
        restarted, others = False, []
        if pursuit is not None:
            zs = np.tile(np.zeros(self.n_z) if z0 is None else np.asarray(z0, float), (self.N, 1))
            guesses = []
            for a in _PURSUIT_TURNS:
                inputs = np.hstack([self.pursuit(x_init, rotation(a) @ pursuit), zs])
                w = self.interleave(self.rollout(x_init, inputs, pvec), inputs)
                guesses.append((self.objective_of(w, pvec), w))
            guesses.sort(key=lambda g: g[0])
            f_0 = out.objective if out.success and np.isfinite(out.objective) else np.inf
            if not explore:
                guesses = [g for g in guesses[:1] if g[0] < f_0 - max(1e-3, 0.05 * abs(f_0))]
            for _, w_p in guesses:
                again = self.backend.solve(pvec, w_p, lbx, ubx, True)
                if again.success and (not out.success or again.objective < out.objective):
                    out, again, restarted = again, out, True
                others.append((again.success, again.status, again.iterations, again.solve_time))
        states, inputs = self.split(out.w)
        return MPCResult(
            inputs=inputs[:, :N_COMMANDS].copy(),
            variables=inputs[:, N_COMMANDS:].copy() if self.n_z else None,
            robots=states[:, self.layout.robots].reshape(self.N + 1, 2, 3),
            states=states,
            costs=self._costs(out.w, pvec),
            success=out.success,
            status=out.status,
            iterations=out.iterations,
            solve_time=out.solve_time,
            objective=out.objective,
            constraint_violation=self._violation(out.w, pvec, lbx, ubx),
            functions_time=out.functions_time,
            others=tuple(others),
            restarted=restarted,
            explored=explore and pursuit is not None,
            **({"markers": None, "p_t": None} | (finish(states) if finish else {})),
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

    def objective_of(self, w: np.ndarray, pvec: np.ndarray) -> float:
        """The objective (7a) or (22a) at ``w``: the sum of the weighted terms."""
        return float(np.sum(np.asarray(self._terms(w, pvec)[1])))


def robots_state(robots: np.ndarray) -> np.ndarray:
    """The (6,) robot part of a state from (2, 3) poses."""
    r = np.asarray(robots, dtype=float)
    if r.shape != (2, 3):
        raise ValueError(f"robots must be (2, 3) [x, y, theta] rows, got {r.shape}")
    return r.reshape(6)
