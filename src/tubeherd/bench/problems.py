"""Recorded MPC problems: the exact ``solve(...)`` arguments of real missions.

:func:`record` runs :func:`tubeherd.runner.run_mission` on scenarios with
:meth:`EnvelopingProblem.solve` and :meth:`TransportProblem.solve` wrapped, and
keeps every call's arguments (the measured state, J or J_t, the object, the
obstacle hyperplanes, the weights and the warm start the controller passed).
:func:`select` keeps a spread of them (moving, near steady state, with
obstacles), :func:`save` writes them to one compressed ``.npz`` and
:func:`load` / :func:`build_problem` replay them without running a mission.

A problem is rebuilt from the settings stored with it (the ``Controller``,
``Robots``, the inner arena, m, the obstacle slots and dt, as they were when it
was recorded), so a later change of the scenario defaults does not change what
a stored problem means.

Regenerate the shipped fixture of the tests and of ``tubeherd bench solver`` with::

    python -m tubeherd.bench.problems src/tubeherd/data/mpc_problems.npz
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.control.mpc.transcription import MPCResult
from tubeherd.control.stages import EnvelopingProblem, TransportProblem
from tubeherd.core import Rect
from tubeherd.scenario import ControllerSettings, Robots, load_scenario

__all__ = ["RecordedProblem", "record", "select", "save", "load", "build_problem", "replay"]

#: The recorded problems shipped with tubeherd (package data), which the tests and the
#: solver benchmark replay.
DEFAULT_FIXTURE = "mpc_problems.npz"


def fixture_path(path: str | Path = DEFAULT_FIXTURE) -> Path:
    """A problems file: the path if it exists, else the one shipped as package data."""
    p = Path(path)
    if p.exists():
        return p
    from importlib import resources

    shipped = resources.files("tubeherd") / "data" / str(path)
    if not shipped.is_file():
        raise FileNotFoundError(f"{path}: no such problems file")
    with resources.as_file(shipped) as f:
        return Path(f)


@dataclass
class RecordedProblem:
    """One recorded ``solve(...)`` call and the settings of the problem it was made on.

    Attributes:
        kind: "envelop" or "transport".
        scenario: name of the scenario it came from.
        t: mission time of the call, s.
        setup: the problem's construction arguments (``controller`` and ``robots``
            as dicts, ``arena`` as [xmin, ymin, xmax, ymax], ``m``, ``n_obstacles``, ``dt``).
        args: the keyword arguments of ``solve`` (arrays; ``obstacles`` a list of
            (w, b); ``warm`` replaced by ``warm_states`` / ``warm_inputs`` or absent).
        recorded: what the recording solver returned (``success``, ``iterations``,
            ``solve_time``, ``objective``), for information.
    """

    kind: str
    scenario: str
    t: float
    setup: dict[str, Any]
    args: dict[str, Any]
    recorded: dict[str, Any] = field(default_factory=dict)

    @property
    def moving(self) -> float:
        """Largest speed |v| of the previous plan's first input (0 without a warm start)."""
        u = self.args.get("warm_inputs")
        return 0.0 if u is None else float(np.max(np.abs(u[:, [0, 2]])))

    def solve_kwargs(self) -> dict[str, Any]:
        """The keyword arguments for ``problem.solve``, the warm start as an :class:`MPCResult`."""
        kw = {k: v for k, v in self.args.items() if k not in ("warm_states", "warm_inputs")}
        if "warm_states" in self.args:
            kw["warm"] = warm_result(self.args["warm_states"], self.args["warm_inputs"])
        return kw


def warm_result(states: np.ndarray, inputs: np.ndarray) -> MPCResult:
    """A stand-in :class:`MPCResult` that carries only a warm start."""
    n = len(inputs)
    return MPCResult(
        inputs=np.asarray(inputs, dtype=float),
        robots=np.zeros((n + 1, 2, 3)),
        markers=None,
        p_t=None,
        states=np.asarray(states, dtype=float),
        costs={},
        success=True,
        status="",
        iterations=0,
        solve_time=0.0,
        objective=0.0,
        constraint_violation=0.0,
    )


# ------------------------------------------------------------------------ recording

_ENV_ARGS = (
    "robots",
    "q",
    "J",
    "p_t",
    "r_t",
    "obstacles",
    "alpha_theta",
    "steer_active",
    "weights",
    "warm",
    "shift",
)
_TR_ARGS = ("robots", "p_t", "J_t", "T_z", "r_t", "obstacles", "weights", "warm", "shift")


def _setup(problem: EnvelopingProblem | TransportProblem) -> dict[str, Any]:
    a = problem.arena
    return {
        "controller": problem.controller.model_dump(mode="json"),
        "robots": problem.robots.model_dump(mode="json"),
        "arena": [a.xmin, a.ymin, a.xmax, a.ymax],
        "m": getattr(problem, "m", None),
        "n_obstacles": problem.n_obstacles,
        "dt": problem.dt,
    }


def _capture(kind: str, names: Sequence[str], args: tuple, kwargs: dict) -> dict[str, Any]:
    bound = dict(zip(names, args, strict=False))
    bound.update(kwargs)
    out: dict[str, Any] = {}
    for k, v in bound.items():
        if k == "warm":
            if v is not None:
                out["warm_states"] = np.array(v.states, dtype=float)
                out["warm_inputs"] = np.array(v.inputs, dtype=float)
        elif k == "obstacles":
            out[k] = [(np.array(w, dtype=float).reshape(2), float(b)) for w, b in v]
        elif k == "weights":
            if v is not None:
                out[k] = {n: float(x) for n, x in v.items()}
        elif isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif k in ("r_t", "alpha_theta", "r_hi"):
            if v is not None:
                out[k] = float(v)
        elif k == "shift":
            if v is not None:
                out[k] = int(v)
        else:
            out[k] = np.array(v, dtype=float)
    return out


def record(scenarios: Sequence[str | Path], seed: int = 0) -> list[RecordedProblem]:
    """Run each scenario's mission with the problems' ``solve`` wrapped; every call.

    Only the max-margin avoidance is recorded (the obstacles are ``(w, b)`` pairs).
    """
    from tubeherd.runner import run_mission

    out: list[RecordedProblem] = []
    originals = {
        EnvelopingProblem: EnvelopingProblem.solve,
        TransportProblem: TransportProblem.solve,
    }
    clock = {"t": 0.0}

    def wrap(cls, kind, names, name):  # noqa: ANN001, ANN202
        orig = originals[cls]

        def solve(self, *args, **kwargs):  # noqa: ANN001, ANN202
            captured = _capture(kind, names, args, kwargs)
            res = orig(self, *args, **kwargs)
            out.append(
                RecordedProblem(
                    kind,
                    name,
                    clock["t"],
                    _setup(self),
                    captured,
                    {
                        "success": res.success,
                        "iterations": res.iterations,
                        "solve_time": res.solve_time,
                        "objective": res.objective,
                    },
                )
            )
            return res

        return solve

    for path in scenarios:
        sc = load_scenario(path)
        if sc.controller.avoidance != "maxmargin":
            continue
        EnvelopingProblem.solve = wrap(EnvelopingProblem, "envelop", _ENV_ARGS, sc.name)
        TransportProblem.solve = wrap(TransportProblem, "transport", _TR_ARGS, sc.name)
        try:
            run_mission(sc, seed=seed, progress=lambda _s, t: clock.__setitem__("t", t))
        finally:
            for cls, f in originals.items():
                cls.solve = f
    return out


def select(
    problems: Sequence[RecordedProblem], per_kind: int = 40, seed: int = 0
) -> list[RecordedProblem]:
    """A spread of ``per_kind`` problems of each kind: about a third with obstacles,
    a third while the robots move fast, a third near steady state (the slowest), from
    every scenario."""
    rng = np.random.default_rng(seed)
    chosen: list[RecordedProblem] = []
    for kind in ("envelop", "transport"):
        pool = [p for p in problems if p.kind == kind]
        # no scenario's share above 3 per_kind / scenarios (evenly spaced in time): a
        # long mission must not fill the fixture
        by_scene: dict[str, list[RecordedProblem]] = {}
        for p in pool:
            by_scene.setdefault(p.scenario, []).append(p)
        cap = max(10, 3 * per_kind // max(len(by_scene), 1))
        pool = [
            ps[int(i)]
            for ps in by_scene.values()
            for i in np.unique(np.linspace(0, len(ps) - 1, min(cap, len(ps))).round())
        ]
        if len(pool) <= per_kind:
            chosen += pool
            continue
        idx: set[int] = set()
        obst = [i for i, p in enumerate(pool) if p.args.get("obstacles")]
        speed = np.array([p.moving for p in pool])
        order = list(np.argsort(speed))
        groups = [obst, order[::-1], order]  # obstacles, fastest, slowest
        k = 0
        while len(idx) < per_kind and any(groups):
            g = groups[k % 3]
            k += 1
            if not g:
                continue
            i = g.pop(int(rng.integers(len(g))) if g is obst else 0)
            idx.add(int(i))
        chosen += [pool[i] for i in sorted(idx)]
    return chosen


# ----------------------------------------------------------------------- storage


def save(problems: Sequence[RecordedProblem], path: str | Path) -> None:
    """Write the problems to one compressed ``.npz`` (arrays) with a JSON index."""
    arrays: dict[str, np.ndarray] = {}
    index = []
    setups: list[dict] = []
    for i, p in enumerate(problems):
        if p.setup not in setups:
            setups.append(p.setup)
        meta: dict[str, Any] = {
            "kind": p.kind,
            "scenario": p.scenario,
            "t": p.t,
            "setup": setups.index(p.setup),
            "recorded": p.recorded,
            "scalars": {},
            "arrays": [],
            "obstacles": [],
        }
        for k, v in p.args.items():
            if k == "obstacles":
                meta["obstacles"] = [[float(w[0]), float(w[1]), b] for w, b in v]
            elif isinstance(v, np.ndarray):
                # A warm start is only an initial guess: float32 halves the file.
                arrays[f"{i}/{k}"] = v.astype(np.float32) if k.startswith("warm_") else v
                meta["arrays"].append(k)
            else:
                meta["scalars"][k] = v
        index.append(meta)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, __index__=np.array(json.dumps({"setups": setups, "problems": index})), **arrays
    )


def load(path: str | Path = DEFAULT_FIXTURE) -> list[RecordedProblem]:
    """Read problems written by :func:`save`."""
    with np.load(fixture_path(path), allow_pickle=False) as z:
        index = json.loads(str(z["__index__"]))
        out = []
        for i, meta in enumerate(index["problems"]):
            args: dict[str, Any] = dict(meta["scalars"])
            for k in meta["arrays"]:
                args[k] = np.array(z[f"{i}/{k}"], dtype=float)
            args["obstacles"] = [(np.array(o[:2]), float(o[2])) for o in meta["obstacles"]]
            out.append(
                RecordedProblem(
                    meta["kind"],
                    meta["scenario"],
                    meta["t"],
                    index["setups"][meta["setup"]],
                    args,
                    meta["recorded"],
                )
            )
    return out


def build_problem(p: RecordedProblem, **kwargs: Any) -> EnvelopingProblem | TransportProblem:
    """The problem object a recorded call was made on (``kwargs`` go to its constructor:
    ``solver``, ``jit``, ...)."""
    s = p.setup
    controller = dict(s["controller"])
    # Settings added after a problem was recorded are what the problem was made without.
    controller["transport"] = {"bight": False, **controller.get("transport", {})}
    # The tolerance is the solver's, not the problem's: replayed at today's default.
    controller["tolerance"] = ControllerSettings.model_fields["tolerance"].default
    ctrl = ControllerSettings.model_validate(controller)
    robots = Robots.model_validate(s["robots"])
    arena = Rect(*s["arena"])
    if p.kind == "envelop":
        return EnvelopingProblem(
            ctrl, robots, arena, s["m"], n_obstacles=s["n_obstacles"], dt=s["dt"], **kwargs
        )
    return TransportProblem(ctrl, robots, arena, n_obstacles=s["n_obstacles"], dt=s["dt"], **kwargs)


def replay(problem: EnvelopingProblem | TransportProblem, p: RecordedProblem) -> MPCResult:
    """Solve a recorded call on ``problem``."""
    return problem.solve(**p.solve_kwargs())


def main(argv: Sequence[str] | None = None) -> int:
    """Record from the paper scenarios and the smoke suite's generated scenes and write
    the fixture: ``[OUT] [PER_KIND] [SCENARIO ...]``."""
    import tempfile

    from tubeherd.sweep import generate, load_suite, write_scenes

    argv = list(sys.argv[1:] if argv is None else argv)
    out = Path(argv[0]) if argv else Path("mpc_problems.npz")
    per_kind = int(argv[1]) if len(argv) > 1 else 40
    names = argv[2:] or ["fig8a", "fig9a", "fig9d", "table1_1x2"]
    with tempfile.TemporaryDirectory() as tmp:
        scenes = write_scenes(generate(load_suite("smoke")), Path(tmp))
        rec = record([f"paper/{n}" for n in names] + [str(p) for p in scenes])
    chosen = select(rec, per_kind)
    save(chosen, out)
    kinds = {k: sum(p.kind == k for p in chosen) for k in ("envelop", "transport")}
    scen = sorted({p.scenario for p in chosen})
    print(
        f"recorded {len(rec)} solves, kept {kinds} from {len(scen)} scenarios -> {out} "
        f"({out.stat().st_size / 1e3:.0f} kB)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
