"""``tubeherd bench solver``: MPC solve times on problems recorded from real missions.

Replays the problems of ``tests/data/mpc_problems.npz`` (see
:mod:`tubeherd.bench.problems`; enveloping and transport, with obstacles, moving
and near steady state) on one core and compares, in the same run:

- ``opti-ipopt``: the baseline most users would write, CasADi ``Opti`` (MX) with
  IPOPT, the same costs (:mod:`tubeherd.control.mpc.terms`) and constraints;
- ``tubeherd-ipopt``: tubeherd's SX multiple-shooting form with IPOPT;
- ``tubeherd-fatrop``: the same with fatrop (the controllers' default);
- ``tubeherd-fatrop-jit``: the same with compiled functions (cached, see
  :mod:`tubeherd.control.jit`);
- ``tubeherd-sqp``: the condensed SQP (:mod:`tubeherd.control.sqp`),
  compiled;
- ``tubeherd-rti``: its real-time iteration, one SQP step from the warm start
  while that step is small (10 % of the input range), more otherwise.

Each problem is solved with the warm start the controller passed when it was
recorded; for the CasADi solvers the time per iteration is split into the
function evaluations and the solver's own work. Then a scaling table: fatrop and
SQP solve times for m in {3, 5, 9, 15} and N in {15, 30, 60} on synthetic
enveloping states, and the floor of fatrop and HPIPM on this machine
(:func:`solver_floor`, on the smallest problem of this kind). With ``--closed-loop``,
the paper's scenarios are run with fatrop, the SQP and the RTI mode (N_s = 1):
outcome and mission time of each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from tubeherd.bench.problems import RecordedProblem, build_problem, load
from tubeherd.control.mpc import terms
from tubeherd.control.mpc.transcription import ALPHA_R
from tubeherd.control.stages import EnvelopingProblem

BASELINE = "opti-ipopt"
DEFAULT = "tubeherd-fatrop"


def run(args: argparse.Namespace) -> dict[str, Any]:
    from tubeherd.errors import InputError

    methods = None
    if getattr(args, "methods", None):
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        unknown = [m for m in methods if m not in METHODS]
        if unknown or not methods:
            raise InputError(
                f"--methods {args.methods}: unknown {', '.join(unknown) or 'empty list'} "
                f"(choose from {', '.join(METHODS)})"
            )
    problems = load()
    n = getattr(args, "problems", None)
    if n is not None:
        if n < 1:
            raise InputError(f"--problems {n}: must be at least 1")
        problems = problems[:n]
    result = bench_solver(
        problems, methods, quiet=args.json, scaling=not getattr(args, "no_scaling", False)
    )
    if getattr(args, "closed_loop", False):
        result["closed_loop"] = closed_loop(quiet=args.json)
    return result


# ------------------------------------------------------------------ Opti baseline


class OptiProblem:
    """The enveloping (7) or transport (22) MPC as most users would write it: CasADi
    Opti (MX), one variable per stage quantity, IPOPT. Same terms (the residuals of
    :mod:`tubeherd.control.mpc.terms` and of the max-margin method), constraints and
    tolerance as tubeherd's problem ``ref`` (its settings, arena, horizon, dt).

    Built once, with everything that changes between solves as an Opti parameter
    (the way tubeherd's problems are built), so that a solve is timed the same way for
    both: ``build_time`` is the construction (and the first solve, where Opti builds
    its solver), kept apart.
    """

    def __init__(self, ref, kind: str) -> None:  # noqa: ANN001
        from tubeherd.avoidance.maxmargin import d_hyperplane, r_h

        t0 = time.perf_counter()
        self.ref, self.kind = ref, kind
        N, dt, ctrl, rob, ar = ref.N, ref.dt, ref.controller, ref.robots, ref.arena
        opti = self.opti = ca.Opti()
        nx = ref.nx
        X = self.X = opti.variable(nx, N + 1)
        U = self.U = opti.variable(4, N)
        self.x_init = opti.parameter(nx)
        opti.subject_to(X[:, 0] == self.x_init)
        envelop = kind == "envelop"
        s = ctrl.envelop if envelop else ctrl.transport
        self.w = {n: opti.parameter() for n in ref.weight_names}
        nJ = 2 * ref.m if envelop else 2
        self.J = opti.parameter(nJ, 4)
        self.target = opti.parameter(2)  # what (9) draws p_v to, or T_z (transport)
        self.p_t = opti.parameter(2)  # the object's centre (enveloping)
        self.r_t = opti.parameter()
        self.d_range = opti.parameter(2)  # [lo, hi] of (7e) / (22d)
        self.alpha_theta = opti.parameter()
        self.planes = [
            (opti.parameter(2), opti.parameter(), opti.parameter()) for _ in range(ref.n_obstacles)
        ]
        obj = 0
        lo, hi = self.d_range[0], self.d_range[1]
        u_lim = rob.limits.bounds
        for k in range(N):
            xk, uk = X[:, k], U[:, k]
            nxt = []
            for i in range(2):
                th = xk[3 * i + 2] + uk[2 * i + 1] * dt / 2
                nxt += [
                    xk[3 * i] + uk[2 * i] * dt * ca.cos(th),
                    xk[3 * i + 1] + uk[2 * i] * dt * ca.sin(th),
                    xk[3 * i + 2] + uk[2 * i + 1] * dt,
                ]
            rob_next = ca.vertcat(*nxt)
            psi = ca.vertcat(xk[0], xk[1], xk[3], xk[4])
            psi_n = ca.vertcat(rob_next[0], rob_next[1], rob_next[3], rob_next[4])
            dc = ca.mtimes(self.J, psi_n - psi)
            opti.subject_to(X[:, k + 1] == ca.vertcat(rob_next, xk[6:] + dc))
            opti.subject_to(opti.bounded(-u_lim, uk, u_lim))
            obj += self.w["alpha_u"] * ca.sumsqr(terms.residual_input(uk, s.Q_u))
            if not envelop:
                opti.subject_to((xk[0] - xk[3]) * dc[1] - (xk[1] - xk[4]) * dc[0] >= 0)  # (22f)
        for k in range(1, N + 1):
            xk = X[:, k]
            chi1, chi2 = xk[0:2], xk[3:5]
            r_e = rob.radius
            opti.subject_to(opti.bounded(ar.xmin + r_e, ca.vertcat(xk[0], xk[3]), ar.xmax - r_e))
            opti.subject_to(opti.bounded(ar.ymin + r_e, ca.vertcat(xk[1], xk[4]), ar.ymax - r_e))
            dchi = chi1 - chi2
            opti.subject_to(opti.bounded(lo**2, ca.dot(dchi, dchi), hi**2))
            obj += ALPHA_R * ca.sumsqr(ref.distance_term(xk).residual)
            if envelop:
                m, M = ref.m, (ref.m - 1) // 2
                q = xk[6:]
                for j in range(m):
                    opti.subject_to(opti.bounded(ar.xmin, q[2 * j], ar.xmax))
                    opti.subject_to(opti.bounded(ar.ymin, q[2 * j + 1], ar.ymax))
                pts = [chi1] + [q[2 * j : 2 * j + 2] for j in range(m)] + [chi2]
                pv = terms.p_v(chi1, chi2, q)
                obj += self.w["alpha_d"] * ca.sumsqr(
                    terms.residual_distance(pv, self.target, s.K_d)
                )
                steer = terms.residual_steer(chi1, chi2, q[2 * M : 2 * M + 2], self.p_t)
                obj += self.alpha_theta * (ca.sumsqr(steer) - 1.0)
                obj += self.w["alpha_t"] * ca.sumsqr(
                    terms.residual_target(chi1, chi2, q, self.p_t, self.r_t, r_e, s.k_t)
                )
                obj += self.w["alpha_w"] * ca.sumsqr(ref._wall_residuals(chi1, chi2, q))
            else:
                pt = xk[6:8]
                opti.subject_to(opti.bounded(ar.xmin + self.r_t, pt[0], ar.xmax - self.r_t))
                opti.subject_to(opti.bounded(ar.ymin + self.r_t, pt[1], ar.ymax - self.r_t))
                obj += self.w["alpha_d"] * ca.sumsqr(
                    terms.residual_distance(pt, self.target, s.K_d)
                )
                obj += self.w["alpha_w"] * ca.sumsqr(ref._wall_residuals(pt, self.r_t))
                pts = [chi1, pt, chi2]
            for w, b, active in self.planes:
                for h in pts:
                    obj += (
                        self.w["alpha_o"] * active * r_h(d_hyperplane(h, w, b), s.safe_margin) ** 2
                    )
        self.obj = obj
        opti.minimize(obj)
        opti.solver(
            "ipopt",
            {"print_time": False, "error_on_fail": False},
            {"print_level": 0, "sb": "yes", "tol": ctrl.tolerance, "max_iter": ctrl.max_iter},
        )
        self.construction_time = time.perf_counter() - t0

    def solve(self, p: RecordedProblem) -> dict[str, Any]:
        ref, a, opti = self.ref, p.args, self.opti
        envelop = self.kind == "envelop"
        x_init = (
            np.concatenate([a["robots"].reshape(6), a["q"].reshape(-1)])
            if envelop
            else np.concatenate([a["robots"].reshape(6), a["p_t"]])
        )
        opti.set_value(self.x_init, x_init)
        opti.set_value(self.J, a["J"] if envelop else a["J_t"])
        opti.set_value(self.target, a.get("target", a["p_t"]) if envelop else a["T_z"])
        opti.set_value(self.p_t, a["p_t"])
        opti.set_value(self.r_t, a["r_t"])
        opti.set_value(self.d_range, ref.d_range(x_init))
        opti.set_value(
            self.alpha_theta, a.get("alpha_theta", 0.0) if a.get("steer_active") else 0.0
        )
        for name, v in ref.weight_values(ref.settings, ref.weight_names, a.get("weights")).items():
            opti.set_value(self.w[name], v)
        obstacles = list(a["obstacles"])
        for k, (w, b, active) in enumerate(self.planes):
            used = k < len(obstacles)
            opti.set_value(w, obstacles[k][0] if used else np.array([1.0, 0.0]))
            opti.set_value(b, obstacles[k][1] if used else 0.0)
            opti.set_value(active, 1.0 if used else 0.0)
        warm = _Warm(a["warm_states"], a["warm_inputs"]) if "warm_states" in a else None
        st, inp = ref.split(ref.guess(x_init, warm, a.get("shift")))
        opti.set_initial(self.X, st.T)
        opti.set_initial(self.U, inp.T)
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            stats = sol.stats()
            f = float(sol.value(self.obj))
        except RuntimeError:
            stats = opti.stats()
            f = float("nan")
        elapsed = time.perf_counter() - t0
        return {
            "success": bool(stats.get("success", False)),
            "iterations": int(stats.get("iter_count", 0)),
            "solve_time": elapsed,
            "objective": f,
        }


class _Warm:
    def __init__(self, states: np.ndarray, inputs: np.ndarray) -> None:
        self.states, self.inputs = states, inputs


# ----------------------------------------------------------------------- methods


@dataclass(frozen=True)
class Method:
    """A solver method of the benchmark: ``build(p)`` makes the problem object of a
    recorded problem's setup (once per setup, timed apart as construction), ``solve(obj,
    p)`` solves one recorded problem on it (timed: the solver call alone)."""

    build: Callable[[RecordedProblem], Any]
    solve: Callable[[Any, RecordedProblem], dict]


def _tubeherd_solve(problem: Any, p: RecordedProblem) -> dict:
    r = problem.solve(**p.solve_kwargs())
    extra_its = sum(o[2] for o in r.others)
    extra_time = sum(o[3] for o in r.others)
    out = {  # a restart's other solver calls count: all calls' iterations and time
        "success": r.success,
        "iterations": r.iterations + extra_its,
        "solve_time": r.solve_time + extra_time,
        "objective": r.objective,
    }
    if r.functions_time is not None:  # an nlpsol: its time in function evaluations
        out["functions_time"] = r.functions_time
    return out


def _tubeherd(**kwargs: Any) -> Method:
    return Method(lambda p: build_problem(p, **kwargs), _tubeherd_solve)


METHODS: dict[str, Method] = {
    BASELINE: Method(
        lambda p: OptiProblem(build_problem(p, solver="ipopt"), p.kind),
        lambda obj, p: obj.solve(p),
    ),
    "tubeherd-ipopt": _tubeherd(solver="ipopt"),
    "tubeherd-fatrop": _tubeherd(solver="fatrop"),
    "tubeherd-fatrop-jit": _tubeherd(solver="fatrop", jit=True),
    "tubeherd-sqp": _tubeherd(solver="sqp", jit=True),
    "tubeherd-rti": _tubeherd(solver="rti", jit=True),
}


def _setup_key(p: RecordedProblem) -> tuple[str, str]:
    return p.kind, json.dumps(p.setup, sort_keys=True)


def _functions_time(stats: dict[str, Any]) -> float:
    """Wall time an nlpsol spent in its NLP functions (f, g and their derivatives), s."""
    return float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))


def _per_iteration(rows: Sequence[dict]) -> dict[str, float]:
    """ms per iteration over all rows; for an nlpsol, split into its function
    evaluations and the rest (the solver's own work)."""
    its = max(sum(r["iterations"] for r in rows), 1)
    total = 1e3 * sum(r["solve_time"] for r in rows) / its
    out = {"ms_per_iteration": total}
    if rows and all("functions_time" in r for r in rows):
        functions = 1e3 * sum(r["functions_time"] for r in rows) / its
        out.update(functions_ms_per_iteration=functions, solver_ms_per_iteration=total - functions)
    return out


def _stats(rows: Sequence[dict]) -> dict[str, Any]:
    ms = np.array([1e3 * r["solve_time"] for r in rows])
    ok = np.array([r["success"] for r in rows])
    conv = ms[ok] if ok.any() else ms
    return {
        **_per_iteration(rows),
        "n": len(rows),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "converged_median_ms": float(np.median(conv)),
        "converged_p99_ms": float(np.percentile(conv, 99)),
        "iterations_median": float(statistics.median(r["iterations"] for r in rows)),
        "failures": int((~ok).sum()),
    }


def _pin_one_core() -> None:
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        except OSError:
            pass


def bench_solver(
    problems: Sequence[RecordedProblem] | None = None,
    methods: Sequence[str] | None = None,
    quiet: bool = False,
    scaling: bool = True,
) -> dict[str, Any]:
    """Solve every recorded problem with every method; the statistics per method and kind."""
    _pin_one_core()
    problems = list(load() if problems is None else problems)
    names = list(METHODS if methods is None else methods)
    out_methods = []
    for name in names:
        method = METHODS[name]
        built: dict[tuple[str, str], Any] = {}
        construction = 0.0
        for p in problems:  # build once per setup, and a first solve, outside the timing
            key = _setup_key(p)
            if key not in built:
                t0 = time.perf_counter()
                built[key] = method.build(p)
                method.solve(built[key], p)  # Opti builds its solver here; JIT loads
                construction += time.perf_counter() - t0
        rows: dict[str, list[dict]] = {"envelop": [], "transport": []}
        for p in problems:
            rows[p.kind].append(method.solve(built[_setup_key(p)], p))
        entry = {
            "name": name,
            **_stats(rows["envelop"] + rows["transport"]),
            "by_kind": {k: _stats(v) for k, v in rows.items() if v},
            "construction_s": construction,
            "setups": len(built),
        }
        out_methods.append(entry)
        if not quiet:
            _print_row(entry)
    result: dict[str, Any] = {
        "methods": out_methods,
        "default": DEFAULT,
        "baseline": BASELINE,
        "problems": len(problems),
    }
    base = next((m for m in out_methods if m["name"] == BASELINE), None)
    dflt = next((m for m in out_methods if m["name"] == DEFAULT), None)
    if base and dflt:
        result["speedup_default_vs_baseline"] = base["median_ms"] / dflt["median_ms"]
    if not scaling:
        return result
    result["scaling"] = scaling_table(quiet=quiet)
    result["floor"] = solver_floor(quiet=quiet)
    if dflt and "solver_ms_per_iteration" in result["floor"]["fatrop"]:
        # what the default's iterations cost inside fatrop alone, at the floor's rate
        result["floor"]["default_median_ms_at_floor"] = (
            dflt["iterations_median"] * result["floor"]["fatrop"]["solver_ms_per_iteration"]
        )
        if not quiet:
            print(
                f"the default takes {dflt['iterations_median']:.0f} iterations (median): at that "
                f"rate {result['floor']['default_median_ms_at_floor']:.1f} ms inside fatrop alone",
                flush=True,
            )
    return result


def _print_row(e: dict) -> None:
    print(
        f"{e['name']:22s} all       median {e['median_ms']:8.2f}  p95 {e['p95_ms']:8.2f}  "
        f"p99 {e['p99_ms']:8.2f}  max {e['max_ms']:8.2f} ms  it {e['iterations_median']:5.1f}  "
        f"failures {e['failures']}/{e['n']}",
        flush=True,
    )
    split = ""
    if "solver_ms_per_iteration" in e:
        split = (
            f" ({e['functions_ms_per_iteration']:.3f} in function evaluations, "
            f"{e['solver_ms_per_iteration']:.3f} inside the solver)"
        )
    print(f"{'':22s} per iteration {e['ms_per_iteration']:.3f} ms{split}", flush=True)
    print(
        f"{'':22s} construction {e['construction_s']:.2f} s for {e['setups']} problem setups "
        "(build and a first solve, not timed above)",
        flush=True,
    )
    for k, s in e["by_kind"].items():
        print(
            f"{'':22s} {k:9s} median {s['median_ms']:8.2f}  p95 {s['p95_ms']:8.2f}  "
            f"p99 {s['p99_ms']:8.2f}  max {s['max_ms']:8.2f} ms  it {s['iterations_median']:5.1f}  "
            f"failures {s['failures']}/{s['n']}  (converged: median {s['converged_median_ms']:.2f}, "
            f"p99 {s['converged_p99_ms']:.2f})",
            flush=True,
        )


def scaling_table(
    ms: Sequence[int] = (3, 5, 9, 15),
    Ns: Sequence[int] = (15, 30, 60),
    repeats: int = 5,
    quiet: bool = False,
) -> list[dict[str, Any]]:
    """Median solve time of fatrop and of the SQP (cold start, synthetic state: robots
    0.2 m apart, the tube a bulge, the object 0.3 m ahead, one obstacle hyperplane)
    per (m, N)."""
    from tubeherd.core import Rect
    from tubeherd.scenario import ControllerSettings, Robots

    rows = []
    robots = np.array([[0.8, 0.25, np.pi / 2], [0.6, 0.25, np.pi / 2]])
    for m in ms:
        s = np.arange(1, m + 1) / (m + 1)
        J = np.zeros((2 * m, 4))
        for j in range(m):
            J[2 * j : 2 * j + 2, 0:2] = (1 - s[j]) * np.eye(2)
            J[2 * j : 2 * j + 2, 2:4] = s[j] * np.eye(2)
        q = (1 - s)[:, None] * robots[0, :2] + s[:, None] * robots[1, :2]
        q = q + np.array([0.0, -0.09]) * np.sin(np.pi * s)[:, None]
        for N in Ns:
            for solver in ("fatrop", "sqp"):
                P = EnvelopingProblem(
                    ControllerSettings(horizon=N, max_cpu_time=60.0),
                    Robots(initial=((0.8, 0.25, 1.57), (0.6, 0.25, 1.57))),
                    Rect(0.015, 0.015, 1.385, 0.785),
                    m,
                    n_obstacles=1,
                    solver=solver,
                )
                w = np.array([-20.0, 0.0])
                obstacles = [(w, -1.0 + 20.0 * 1.0)]  # H_- at x = 1.0
                ts, its, ok = [], [], 0
                for _ in range(repeats):
                    r = P.solve(robots, q, J, np.array([0.7, 0.55]), 0.04, obstacles)
                    ts.append(1e3 * r.solve_time)
                    its.append(r.iterations)
                    ok += r.success
                rows.append(
                    {
                        "solver": solver,
                        "m": m,
                        "N": N,
                        "median_ms": float(np.median(ts)),
                        "iterations": float(np.median(its)),
                        "ms_per_iteration": float(np.median(ts) / max(np.median(its), 1)),
                        "converged": ok,
                        "repeats": repeats,
                    }
                )
    if not quiet:
        print("\nscaling (cold start, synthetic enveloping state, one obstacle)")
        print("solver     m    N   median ms   iterations   ms/iteration   converged")
        for r in rows:
            print(
                f"{r['solver']:8s} {r['m']:4d} {r['N']:4d} {r['median_ms']:11.2f} "
                f"{r['iterations']:12.0f} {r['ms_per_iteration']:14.3f}   "
                f"{r['converged']}/{r['repeats']}"
            )
    return rows


def minimal_ocp(N: int = 30, dt: float = 0.15) -> dict[str, Any]:
    """The smallest problem of the kind of (7): two unicycles (1) (midpoint rule), 6 states
    and 4 inputs per stage, the input box (7b) and the robot distance (7e) with the
    default limits, and the cost ||(chi_1 + chi_2) / 2 - p_goal||^2 + 0.1 ||u||^2 over
    the stages, ordered stage by stage as fatrop and HPIPM detect it.

    Returns a dict with ``nlp`` (x, f, g, p = [x_init, p_goal]), ``lbx``, ``ubx``,
    ``lbg``, ``ubg`` and ``equality``.
    """
    from tubeherd.scenario import ControllerSettings, Robots

    rob = Robots.model_fields
    v_max, w_max = rob["v_max"].default, rob["w_max"].default
    d_lo, d_hi = ControllerSettings.model_fields["robot_distance"].default
    p = ca.SX.sym("p", 8)
    X = [ca.SX.sym(f"x{k}", 6) for k in range(N + 1)]
    U = [ca.SX.sym(f"u{k}", 4) for k in range(N)]

    def step(x, u):  # noqa: ANN001, ANN202
        out = []
        for i, (v, w) in ((0, (u[0], u[1])), (3, (u[2], u[3]))):
            h = x[i + 2] + w * dt / 2
            out += [x[i] + v * dt * ca.cos(h), x[i + 1] + v * dt * ca.sin(h), x[i + 2] + w * dt]
        return ca.vertcat(*out)

    w, g, f = [], [], 0
    lbx, ubx, lbg, ubg, equality = [], [], [], [], []
    for k in range(N + 1):
        w.append(X[k])
        lbx += [-np.inf] * 6
        ubx += [np.inf] * 6
        if k < N:
            w.append(U[k])
            lbx += [-v_max, -w_max] * 2
            ubx += [v_max, w_max] * 2
            g.append(X[k + 1] - step(X[k], U[k]))
            if k == 0:
                g.append(X[0] - p[:6])
            n_eq = 12 if k == 0 else 6
            lbg += [0.0] * n_eq
            ubg += [0.0] * n_eq
            equality += [True] * n_eq
            f += 0.1 * ca.sumsqr(U[k])
        if k >= 1:
            f += ca.sumsqr((X[k][0:2] + X[k][3:5]) / 2 - p[6:8])
            g.append(ca.sumsqr(X[k][0:2] - X[k][3:5]))
            lbg.append(d_lo**2)
            ubg.append(d_hi**2)
            equality.append(False)
    nlp = {"x": ca.vertcat(*w), "f": f, "g": ca.vertcat(*g), "p": p}
    return {"nlp": nlp, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "equality": equality}


#: Start states and goals of :func:`solver_floor`: robots 0.2 m apart facing the goal.
_FLOOR_STARTS = [
    (np.array([0.5, 0.3, 0.0, 0.5, 0.5, 0.0]), np.array([1.0, 0.4 + 0.02 * i])) for i in range(10)
]


def solver_floor(N: int = 30, quiet: bool = False) -> dict[str, Any]:
    """What the solvers in the CasADi wheel cost on this machine, on :func:`minimal_ocp`.

    fatrop: ms per iteration, split into the function evaluations and the rest
    (inside fatrop); HPIPM: one QP of the same structure (the problem's
    linearisation at its start), ms per QP and per interior-point iteration.
    The floor of any solve of problems (7) and (22) with these solvers, whatever
    their function evaluations cost.
    """
    ocp = minimal_ocp(N)
    nlp, bounds = ocp["nlp"], {k: ocp[k] for k in ("lbx", "ubx", "lbg", "ubg")}
    opts = {
        "structure_detection": "auto",
        "equality": ocp["equality"],
        "fatrop": {"print_level": 0, "tol": 1e-6},
        "print_time": False,
        "error_on_fail": False,
    }
    fatrop = ca.nlpsol("floor", "fatrop", nlp, opts)
    rows = []
    for x0, goal in _FLOOR_STARTS:
        guess = np.concatenate([np.concatenate([x0, np.zeros(4)])] * N + [x0])
        t0 = time.perf_counter()
        fatrop(x0=guess, p=np.concatenate([x0, goal]), **bounds)
        elapsed = time.perf_counter() - t0
        st = fatrop.stats()
        rows.append(
            {
                "success": bool(st["success"]),
                "iterations": int(st["iter_count"]),
                "solve_time": elapsed,
                "functions_time": _functions_time(st),
            }
        )
    out: dict[str, Any] = {
        "N": N,
        "fatrop": {
            **_per_iteration(rows),
            "iterations_median": float(np.median([r["iterations"] for r in rows])),
            "converged": sum(r["success"] for r in rows),
            "solves": len(rows),
        },
    }
    out["hpipm"] = _hpipm_floor(ocp, *_FLOOR_STARTS[0])
    if not quiet:
        fa, hp = out["fatrop"], out["hpipm"]
        print(
            f"\nsolver floor on this machine (two unicycles, N = {N}, 6 states, 4 inputs):\n"
            f"fatrop  {fa['ms_per_iteration']:.3f} ms per iteration "
            f"({fa['solver_ms_per_iteration']:.3f} inside fatrop), "
            f"{fa['iterations_median']:.0f} iterations, {fa['converged']}/{fa['solves']} converged\n"
            f"HPIPM   {hp['ms_per_qp']:.3f} ms per QP, {hp['iterations']} interior-point "
            f"iterations ({hp['ms_per_qp'] / max(hp['iterations'], 1):.3f} ms each)",
            flush=True,
        )
    return out


def _hpipm_floor(
    ocp: dict[str, Any], x0: np.ndarray, goal: np.ndarray, repeats: int = 200
) -> dict[str, Any]:
    """One QP of :func:`minimal_ocp` (the Hessian of its cost, the constraints linearised
    at the guess x_k = x0, u_k = 0) solved by CasADi's HPIPM: ms per QP, its
    iterations, and the largest difference from the same QP solved densely by DAQP."""
    import daqp

    nlp = ocp["nlp"]
    x, p = nlp["x"], nlp["p"]
    N = (x.numel() - 6) // 10
    guess = np.concatenate([np.concatenate([x0, np.zeros(4)])] * N + [x0])
    lin = ca.Function(
        "lin",
        [x, p],
        [ca.hessian(nlp["f"], x)[0], ca.gradient(nlp["f"], x), ca.jacobian(nlp["g"], x), nlp["g"]],
    )
    H, grad, A, gv = lin(guess, np.concatenate([x0, goal]))
    gv = np.asarray(gv).ravel()
    big = 1e9  # HPIPM and DAQP take finite bounds
    args = {
        "h": H,
        "g": grad,
        "a": A,
        "lba": np.asarray(ocp["lbg"]) - gv,
        "uba": np.asarray(ocp["ubg"]) - gv,
        "lbx": np.maximum(np.asarray(ocp["lbx"]), -big) - guess,
        "ubx": np.minimum(np.asarray(ocp["ubx"]), big) - guess,
    }
    qp = ca.conic(
        "floor_qp", "hpipm", {"h": H.sparsity(), "a": A.sparsity()}, {"error_on_fail": False}
    )
    args = {k: ca.DM(v) for k, v in args.items()}
    sol = qp(**args)
    t0 = time.perf_counter()
    for _ in range(repeats):
        qp(**args)
    elapsed = (time.perf_counter() - t0) / repeats
    st = qp.stats()
    dense = {k: np.asarray(ca.densify(v)) for k, v in args.items()}
    ref, _, flag, _ = daqp.solve(
        dense["h"],
        dense["g"].ravel(),
        dense["a"],
        np.concatenate([dense["ubx"].ravel(), dense["uba"].ravel()]),
        np.concatenate([dense["lbx"].ravel(), dense["lba"].ravel()]),
        primal_tol=1e-10,
    )
    return {
        "ms_per_qp": 1e3 * elapsed,
        "iterations": int(st.get("iter_count", 0)),
        "success": bool(st.get("success", False)),
        "max_difference_from_dense": float(np.max(np.abs(np.asarray(sol["x"]).ravel() - ref)))
        if flag == 1
        else float("nan"),
    }


#: The closed-loop variants of ``--closed-loop``: name, solver, N_s.
CLOSED_LOOP = (("fatrop", "fatrop", 4), ("sqp", "sqp", 4), ("rti-Ns1", "rti", 1))


def closed_loop(quiet: bool = False) -> list[dict[str, Any]]:
    """Each paper scenario (seed 0) with each variant of :data:`CLOSED_LOOP`: outcome,
    envelop and transport time, and the median and largest solve time."""
    from tubeherd.runner import run_mission
    from tubeherd.scenario import load_scenario, packaged_scenarios

    paths = [name for name in packaged_scenarios() if name.startswith("paper/")]
    rows = []
    for path in paths:
        base = load_scenario(path)
        for name, solver, n_s in CLOSED_LOOP:
            ctrl = base.controller.model_copy(update={"solver": solver, "control_steps": n_s})
            res = run_mission(base.model_copy(update={"controller": ctrl}))
            s = res.summary
            row = {
                "scenario": base.name,
                "variant": name,
                "outcome": s["outcome"],
                "envelop_s": s["times"]["envelop_s"],
                "transport_s": s["times"]["transport_s"],
                "solve_ms_median": s["solver"]["median_ms"],
                "solve_ms_max": s["solver"]["max_ms"],
            }
            rows.append(row)
            if not quiet:
                print(
                    f"{row['scenario']:12s} {name:8s} {row['outcome']:10s} envelop "
                    f"{row['envelop_s']:6.1f} s  transport {row['transport_s']:6.1f} s  solve "
                    f"{row['solve_ms_median']:6.1f} / {row['solve_ms_max']:6.1f} ms",
                    flush=True,
                )
    return rows
