"""Solver back ends of the MPC problems, one object per problem, picked once.

:data:`BACKENDS` maps a solver's name (the scenario's ``controller.solver`` and the
command line's ``--solver``) to its class:

- ``fatrop``: interior point on the multiple-shooting NLP with its stage structure
  detected (the default);
- ``ipopt``: interior point on the same NLP (the paper's solver);
- ``sqp``: tubeherd's SQP on the condensed form (:mod:`.sqp`), its small stage
  functions compiled and cached (:mod:`.jit`);
- ``rti``: a real-time iteration of the same SQP, one step per solve while that step
  changes no input by more than ``controller.rti_step`` of its range.

A back end builds itself from a :class:`~.transcription.ShootingProblem` and solves
from an initial guess; it never raises on a solver failure (the outcome then says
so).
"""

from __future__ import annotations

import time
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar

import casadi as ca
import numpy as np

#: A :class:`~tubeherd.control.mpc.transcription.ShootingProblem` and the
#: :class:`~tubeherd.scenario.ControllerSettings` (not imported here: the transcription
#: picks its back end from this module, and the schema takes its choices from it).
ShootingProblem = Any
ControllerSettings = Any

__all__ = ["BACKENDS", "Backend", "Outcome", "make_backend", "register_backend"]


@dataclass(frozen=True)
class Outcome:
    """What a back end's solve returns, on the multiple-shooting variables ``w``."""

    w: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time: float
    objective: float
    functions_time: float | None = None  # s in the NLP's functions (nlpsol back ends)


class Backend(ABC):
    """A solver of a :class:`ShootingProblem`.

    Parameters
    ----------
    controller : ControllerSettings
        Iteration and time limits, tolerances.
    jit : bool, optional
        Compile the problem's functions (cached on disk). None: :attr:`compile_default`.
    solver_options : dict, optional
        Extra options of the solver plugin.
    """

    name: ClassVar[str]
    #: Whether ``jit=None`` compiles (when a C compiler exists).
    compile_default: ClassVar[bool] = False

    def __init__(
        self,
        controller: ControllerSettings,
        jit: bool | None = None,
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        self.controller = controller
        self.solver_options = dict(solver_options or {})
        if jit is None:
            jit = self.compile_default and _compiler_available()
        self.jit = bool(jit)
        self.jit_library: str | None = None

    @abstractmethod
    def build(self, problem: ShootingProblem) -> None:
        """Build the solver of ``problem`` (once)."""

    @abstractmethod
    def _solve(
        self, pvec: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, warm: bool
    ) -> Outcome: ...

    def solve(
        self, pvec: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, warm: bool
    ) -> Outcome:
        """Solve from ``w0`` (a warm start if ``warm``); a failure is an outcome, never an
        exception."""
        t0 = time.perf_counter()

        def failed(status: str) -> Outcome:
            return Outcome(w0, False, status, 0, time.perf_counter() - t0, float("nan"))

        if not (np.all(np.isfinite(pvec)) and np.all(np.isfinite(w0))):
            # Checked here because fatrop does not return on NaN data (it has no time limit).
            return failed("invalid input: non-finite parameter or initial guess")
        try:
            return self._solve(pvec, w0, lbx, ubx, warm)
        except Exception as exc:  # noqa: BLE001 - any solver failure is a failed solve
            text = str(exc).strip()
            return failed(f"exception: {text.splitlines()[-1] if text else repr(exc)}")


# ----------------------------------------------------------------- interior point


class _NLPBackend(Backend):
    """A CasADi ``nlpsol`` plugin on the multiple-shooting NLP."""

    plugin: ClassVar[str]

    def build(self, problem: ShootingProblem) -> None:
        self.problem = problem
        opts = self.options(problem.equality)
        nlp = problem.structured_nlp() if self.jit else problem.nlp
        self.solver = ca.nlpsol("mpc", self.plugin, nlp, opts)
        if self.jit:
            from tubeherd.control.mpc.jit import compiled_nlp

            lib = compiled_nlp(self.solver, f"{problem.kind}_{self.plugin}_N{problem.N}")
            if lib is not None:
                self.solver = ca.nlpsol("mpc", self.plugin, str(lib), opts)
                self.jit_library = str(lib)

    @abstractmethod
    def options(self, equality: list[bool]) -> dict[str, Any]: ...

    def _solve(
        self, pvec: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, warm: bool
    ) -> Outcome:
        p = self.problem
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=pvec, lbx=lbx, ubx=ubx, lbg=p._lbg, ubg=p._ubg)
        elapsed = time.perf_counter() - t0
        stats = self.solver.stats()
        w = np.asarray(sol["x"], dtype=float).reshape(-1)
        status = stats.get("return_status", "")
        if not isinstance(status, str):
            status = f"{stats.get('unified_return_status', '')} ({status})"
        return Outcome(
            w=w,
            success=bool(stats.get("success", False)) and bool(np.all(np.isfinite(w))),
            status=status,
            iterations=int(stats.get("iter_count", 0)),
            solve_time=elapsed,
            objective=float(sol["f"]),
            functions_time=float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_"))),
        )


class Fatrop(_NLPBackend):
    """fatrop: an interior point that exploits the stage structure (the default)."""

    name = plugin = "fatrop"

    def options(self, equality: list[bool]) -> dict[str, Any]:
        c = self.controller
        # fatrop has no time limit option (CasADi 3.8.2): only iterations bound it.
        # No second-order correction: on the recorded enveloping problems its steps raised
        # the cost up to 50x over the warm start (a solve of 101 iterations takes 55 without).
        inner = {"print_level": 0, "max_iter": c.max_iter, "tol": c.tolerance, "max_soc": 0}
        inner.update(self.solver_options)
        return {
            "structure_detection": "auto",
            "equality": equality,
            "fatrop": inner,
            "print_time": False,
            "error_on_fail": False,
        }


class Ipopt(_NLPBackend):
    """IPOPT, the paper's solver (MUMPS, the only linear solver in the wheel)."""

    name = plugin = "ipopt"

    def options(self, equality: list[bool]) -> dict[str, Any]:
        c = self.controller
        inner: dict[str, Any] = {
            "print_level": 0,
            "sb": "yes",
            "max_iter": c.max_iter,
            "max_cpu_time": c.max_cpu_time,
            "tol": c.tolerance,
        }
        inner.update(self.solver_options)
        return {"ipopt": inner, "print_time": False, "error_on_fail": False}


# --------------------------------------------------------------------------- SQP


class SQP(Backend):
    """The condensed SQP of :mod:`.sqp`: exact reduced Hessian where positive definite,
    Gauss-Newton elsewhere, DAQP for the QPs, an l1-merit line search."""

    name = "sqp"
    compile_default = True
    #: Stop after a step that moves no input by more than this share of its range.
    rti: ClassVar[bool] = False

    def build(self, problem: ShootingProblem) -> None:
        from tubeherd.control.mpc.sqp import CondensedSQP

        self.problem = problem
        c = problem.condensed()
        compile = None
        if self.jit:
            from tubeherd.control.mpc.jit import compiled_functions

            compile = partial(compiled_functions, name=f"{problem.kind}_sqp_N{problem.N}")
        self.sqp = CondensedSQP(c["step"], c["R"], c["stage"], problem.N, compile=compile)
        self.jit_library = None if self.sqp.jit_library is None else str(self.sqp.jit_library)
        self._full = c["full"]
        self._bounded = c["bounded"]
        self._lo, self._hi = c["lo"], c["hi"]

    def _solve(
        self, pvec: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, warm: bool
    ) -> Outcome:
        """Solve from the inputs of ``w0``. The real-time iteration takes one SQP step from
        a warm start when that step changes no input by more than ``rti_step`` of its
        range, and iterates to convergence otherwise (without a warm start, the first
        solve of a stage, always), so that it starts from an optimal plan and follows it."""
        p = self.problem
        N, nx, nu = p.N, p.nx, p.n_u
        stride = nx + nu
        states, inputs = p.split(w0)
        sel = np.array([k * stride + i for k in range(1, N + 1) for i in self._bounded])
        n_b = self._bounded.size
        lb = np.hstack([lbx[sel].reshape(N, n_b), np.tile(self._lo, (N, 1))])
        ub = np.hstack([ubx[sel].reshape(N, n_b), np.tile(self._hi, (N, 1))])
        c = self.controller
        out = self.sqp.solve(
            states[0, p.layout.robots],
            inputs,
            pvec,
            lb,
            ub,
            lbx[nx:stride],
            ubx[nx:stride],
            max_iter=c.max_iter,
            rti_step=c.rti_step if self.rti and warm else None,
            tol=c.sqp_tolerance,
            max_time=c.max_cpu_time,
        )
        w = p.interleave(np.asarray(self._full(out.X.T, pvec)).T, out.U)
        return Outcome(
            w=w,
            success=out.success,
            status=out.status,
            iterations=out.iterations,
            solve_time=out.solve_time,
            objective=p.objective_of(w, pvec),
        )


class RTI(SQP):
    """The real-time iteration of the SQP (meant for ``controller.control_steps = 1``)."""

    name = "rti"
    rti = True


# ---------------------------------------------------------------------- registry

#: The back ends by name.
BACKENDS: dict[str, type[Backend]] = {}


def register_backend(cls: type[Backend]) -> type[Backend]:
    """Add a back end under ``cls.name`` (usable as a class decorator)."""
    BACKENDS[cls.name] = cls
    return cls


for _cls in (Fatrop, Ipopt, SQP, RTI):
    register_backend(_cls)


def make_backend(
    name: str,
    controller: ControllerSettings,
    jit: bool | None = None,
    solver_options: dict[str, Any] | None = None,
) -> Backend:
    """An unbuilt back end of the registered solver ``name``."""
    try:
        cls = BACKENDS[name]
    except KeyError:
        raise ValueError(f"solver must be one of {sorted(BACKENDS)}, got {name!r}") from None
    return cls(controller, jit, solver_options)


def _compiler_available() -> bool:
    """Whether a C compiler exists; warns once per call site when none does."""
    from tubeherd.control.mpc.jit import JITUnavailableWarning, find_compiler

    if find_compiler() is not None:
        return True
    warnings.warn(
        "no C compiler found (set $CC or install gcc): the MPC uses interpreted "
        "CasADi functions, about 5-10x slower",
        JITUnavailableWarning,
        stacklevel=5,
    )
    return False
