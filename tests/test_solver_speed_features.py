"""Solver speed features: recorded problems, the JIT cache and the Opti baseline.

No timing assertions: these check that the features give the same answers.
"""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.bench.problems import DEFAULT_FIXTURE, build_problem, load, save
from tubeherd.control.mpc import jit


@pytest.fixture(scope="module")
def recorded():
    return load(DEFAULT_FIXTURE)


def _pick(recorded, kind, with_obstacles=True):
    return next(
        p
        for p in recorded
        if p.kind == kind and bool(p.args["obstacles"]) == with_obstacles and p.recorded["success"]
    )


def test_fixture_has_both_kinds_obstacles_and_warm_starts(recorded, tmp_path):
    kinds = {p.kind for p in recorded}
    assert kinds == {"envelop", "transport"}
    assert any(p.args["obstacles"] for p in recorded)
    assert any("warm_states" in p.args for p in recorded)
    save(recorded[:3], tmp_path / "x.npz")  # round trip
    again = load(tmp_path / "x.npz")
    np.testing.assert_array_equal(again[0].args["robots"], recorded[0].args["robots"])


def test_a_recorded_loop_distance_is_kept_and_replayed(recorded, tmp_path):
    """r_hi (the transport's loop distance) survives the file and reaches the solve:
    the replayed plan ends at it (F_r's upper end at the last stage), within 5 mm; an
    absent r_hi (the guidance off) stays absent."""
    import copy

    from tubeherd.bench.problems import _TR_ARGS, _capture

    assert "r_hi" not in _capture("transport", _TR_ARGS, (), {"r_hi": None})
    p = copy.deepcopy(_pick(recorded, "transport", with_obstacles=False))
    p.args["r_hi"] = 0.15
    save([p], tmp_path / "r.npz")
    (q,) = load(tmp_path / "r.npz")
    assert q.args["r_hi"] == 0.15
    res = build_problem(q, jit=False).solve(**q.solve_kwargs())
    assert np.linalg.norm(np.subtract(*res.robots[-1, :, :2])) <= 0.155


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("jitcache")
    mp = pytest.MonkeyPatch()
    mp.setenv("TUBEHERD_CACHE", str(d))
    yield d
    mp.undo()


def _short(p):
    """The recorded problem on a short horizon (N = 4): a compile of seconds."""
    import copy

    q = copy.deepcopy(p)
    q.setup["controller"]["horizon"] = 4
    q.setup["controller"]["control_steps"] = 1
    q.args.pop("warm_states", None)
    q.args.pop("warm_inputs", None)
    q.args.pop("shift", None)
    return q


@pytest.mark.parametrize("solver", ["fatrop", "sqp"])
def test_jit_matches_interpreted_and_cache_is_reused(recorded, cache, solver):
    p = _short(_pick(recorded, "transport"))
    interp = build_problem(p, jit=False, solver=solver)
    n0 = jit.COMPILE_COUNT["n"]
    compiled = build_problem(p, jit=True, solver=solver)
    assert compiled.jit_library is not None
    assert jit.COMPILE_COUNT["n"] == n0 + 1
    lib = compiled.jit_library
    import os

    mtime = os.stat(lib).st_mtime_ns
    again = build_problem(p, jit=True, solver=solver)  # same structure: the cached library
    assert jit.COMPILE_COUNT["n"] == n0 + 1
    assert again.jit_library == lib and os.stat(lib).st_mtime_ns == mtime
    a = interp.solve(**p.solve_kwargs())
    b = again.solve(**p.solve_kwargs())
    assert a.success and b.success
    np.testing.assert_allclose(b.inputs, a.inputs, atol=1e-6)
    assert b.objective == pytest.approx(a.objective, rel=1e-8, abs=1e-10)


@pytest.mark.parametrize("solver", ["fatrop", "sqp"])
def test_no_compiler_falls_back_with_a_warning(recorded, cache, monkeypatch, solver):
    p = _short(_pick(recorded, "transport"))
    monkeypatch.setattr(jit, "find_compiler", lambda: None)
    with pytest.warns(jit.JITUnavailableWarning):
        P = build_problem(p, jit=True, solver=solver)
    assert P.jit_library is None
    assert P.solve(**p.solve_kwargs()).success


@pytest.mark.parametrize("kind", ["envelop", "transport"])
def test_sqp_reaches_fatrops_objective_on_recorded_problems(recorded, kind):
    """On a third of the recorded problems (every third), the compiled SQP converges in
    at least 85 % of them, and where both converge it ends at an objective no worse than
    fatrop's (to 1e-3 relative) in at least 80 % of the problems (both are local methods
    on a non-convex problem; measured at fatrop's tolerance 1e-4: enveloping 20 of 20
    both, SQP no worse in 20; transport 18 of 20 SQP vs 20 of 20 fatrop, SQP no worse in
    17 of the 18)."""
    import copy

    ps = [copy.deepcopy(p) for p in recorded if p.kind == kind][::3]
    for p in ps:  # iterations, not the machine's load, bound the solves
        p.setup["controller"]["max_cpu_time"] = 60.0
    probs: dict = {}
    ok = {"fatrop": 0, "sqp": 0}
    better_or_equal, both = 0, 0
    for p in ps:
        key = str(p.setup)
        if key not in probs:
            probs[key] = (build_problem(p, solver="fatrop"), build_problem(p, solver="sqp"))
        a, b = (P.solve(**p.solve_kwargs()) for P in probs[key])
        ok["fatrop"] += a.success
        ok["sqp"] += b.success
        if a.success and b.success:
            both += 1
            better_or_equal += b.objective <= a.objective + 1e-3 * abs(a.objective) + 1e-6
    assert ok["sqp"] >= 0.85 * len(ps)
    assert both >= 0.5 * len(ps)
    assert better_or_equal >= 0.8 * both


@pytest.mark.parametrize("kind", ["envelop", "transport"])
def test_opti_baseline_reaches_the_same_objective(recorded, kind):
    import copy

    from tubeherd.bench.solver import OptiProblem

    p = copy.deepcopy(_pick(recorded, kind))
    # the same objective, not the same speed: from the same start IPOPT on the Opti
    # takes many more iterations on some problems (348 against 24 on this one)
    p.setup["controller"].update(max_iter=500, max_cpu_time=60.0)
    ref = build_problem(p, solver="ipopt")
    ours = ref.solve(**p.solve_kwargs())
    base = OptiProblem(ref, kind).solve(p)
    assert ours.success and base["success"]
    assert base["objective"] == pytest.approx(ours.objective, rel=1e-4, abs=1e-6)


def test_floor_problem_fatrop_matches_ipopt_and_meets_its_constraints():
    """The minimal OCP of the solver-floor probe is solved right, so its timings are of a solve."""
    import casadi as ca

    from tubeherd.bench.solver import _FLOOR_STARTS, minimal_ocp

    ocp = minimal_ocp(30)
    x0, goal = _FLOOR_STARTS[3]
    guess = np.concatenate([np.concatenate([x0, np.zeros(4)])] * 30 + [x0])
    bounds = {k: ocp[k] for k in ("lbx", "ubx", "lbg", "ubg")}
    p = np.concatenate([x0, goal])
    opts = {"print_time": False, "error_on_fail": False}
    fatrop = ca.nlpsol(
        "f",
        "fatrop",
        ocp["nlp"],
        {
            **opts,
            "structure_detection": "auto",
            "equality": ocp["equality"],
            "fatrop": {"print_level": 0},
        },
    )
    ipopt = ca.nlpsol("i", "ipopt", ocp["nlp"], {**opts, "ipopt": {"print_level": 0, "sb": "yes"}})
    a = fatrop(x0=guess, p=p, **bounds)
    b = ipopt(x0=guess, p=p, **bounds)
    assert fatrop.stats()["success"] and ipopt.stats()["success"]
    assert float(a["f"]) == pytest.approx(float(b["f"]), rel=1e-5)
    w = np.asarray(a["x"]).ravel()
    X = np.array([w[k * 10 : k * 10 + 6] for k in range(31)])
    U = np.array([w[k * 10 + 6 : k * 10 + 10] for k in range(30)])
    d = np.linalg.norm(X[1:, 0:2] - X[1:, 3:5], axis=1)
    assert np.all(d >= 0.12 - 1e-6) and np.all(d <= 0.27 + 1e-6)  # (7e), default limits
    assert np.all(np.abs(U[:, [0, 2]]) <= 0.15 + 1e-8) and np.all(
        np.abs(U[:, [1, 3]]) <= 0.4 + 1e-8
    )
    mid = (X[:, 0:2] + X[:, 3:5]) / 2
    assert np.linalg.norm(mid[-1] - goal) < np.linalg.norm(mid[0] - goal) - 0.3  # it drives there


def test_floor_hpipm_qp_equals_the_dense_solution():
    from tubeherd.bench.solver import _FLOOR_STARTS, _hpipm_floor, minimal_ocp

    out = _hpipm_floor(minimal_ocp(30), *_FLOOR_STARTS[0], repeats=1)
    assert out["success"]
    assert out["max_difference_from_dense"] < 1e-6
