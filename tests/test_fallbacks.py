"""The fallback chain of the MPC controllers, branch by branch, on crafted solver outcomes:
each branch gives the command it must, and is counted once.

The problem's ``solve`` is replaced by a script of results (real ``MPCResult`` objects);
what is under test is the chain's logic: suboptimal, plan, retry, stop.
"""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.control import EnvelopingController, MPCResult, TransportController
from tubeherd.core import Observation
from tubeherd.scenario import parse_scenario

N = 30
N_S = 4


def _result(u0: float, success: bool, violation: float = 0.0, objective: float = 1.0) -> MPCResult:
    """A plan whose input k is [u0 + k, 0, u0 + k, 0] / 1000, so every input is told apart."""
    inputs = np.zeros((N, 4))
    inputs[:, 0] = inputs[:, 2] = (u0 + np.arange(N)) / 1000.0
    return MPCResult(
        inputs=inputs,
        robots=np.zeros((N + 1, 2, 3)),
        markers=np.zeros((N + 1, 3, 2)),
        p_t=None,
        states=np.zeros((N + 1, 12)),
        costs={},
        success=success,
        status="ok" if success else "iteration limit",
        iterations=10,
        solve_time=0.01,
        objective=objective,
        constraint_violation=violation,
    )


class Script:
    """Stands in for problem.solve: returns the scripted results, records the calls."""

    def __init__(self, *results: MPCResult):
        self.results, self.calls = list(results), []

    def __call__(self, *args, **kwargs):
        self.calls.append(kwargs)
        return self.results.pop(0)


@pytest.fixture
def ctrl(base):
    c = EnvelopingController(parse_scenario(base))
    return c


def _obs(c) -> Observation:
    sc = c.scenario
    robots = np.array(sc.robots.initial, dtype=float)
    q = np.array([[0.75, 0.17], [0.70, 0.16], [0.65, 0.17]])
    sq = np.array([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]) + [0.7, 0.45]
    return Observation(0.0, robots, q, (sq,), (), sc.receptacle.rect, sc.arena.rect)


def _steps(c, script, n):
    c.problem.solve = script
    return [np.asarray(c.step(_obs(c))) for _ in range(n)]


def test_a_converged_plan_is_applied_one_input_per_period_for_N_s_periods(ctrl):
    script = Script(_result(0, True), _result(100, True))
    u = _steps(ctrl, script, N_S + 1)
    np.testing.assert_allclose([x[0] for x in u], [0.000, 0.001, 0.002, 0.003, 0.100])
    assert len(script.calls) == 2 and ctrl.stats.failures == 0


def test_suboptimal_a_feasible_early_stop_is_used_as_it_is(ctrl):
    u = _steps(ctrl, Script(_result(7, False, violation=1e-7)), 1)
    np.testing.assert_allclose(u[0], [0.007, 0.0, 0.007, 0.0])
    assert ctrl.last.fallback == "suboptimal"
    s = ctrl.stats
    assert (s.failures, s.suboptimal, s.retries, s.plan_fallbacks, s.safe_stops) == (1, 1, 0, 0, 0)


def test_an_infeasible_early_stop_is_not_used(ctrl):
    """A violation of 1e-3 (well above the 1e-6 threshold) is neither suboptimal nor kept."""
    script = Script(_result(7, False, violation=1e-3), _result(50, True))
    u = _steps(ctrl, script, 1)
    assert ctrl.last.fallback == "retry" and ctrl.stats.suboptimal == 0
    np.testing.assert_allclose(u[0], [0.050, 0.0, 0.050, 0.0])


def test_plan_the_previous_plan_covers_failures_for_at_most_2_N_s_periods(ctrl):
    bad = [_result(900, False, violation=1.0) for _ in range(N_S + 1)]
    script = Script(_result(0, True), *bad, _result(500, False, violation=1.0))
    u = _steps(ctrl, script, 2 * N_S + 1)
    # periods 0-3: the plan; 4-7: its inputs 4-7 while each re-solve fails ("plan")
    np.testing.assert_allclose([x[0] for x in u[: 2 * N_S]], np.arange(2 * N_S) / 1000.0)
    assert ctrl.stats.plan_fallbacks == N_S
    # period 8: the plan is 2 N_s old: no more of it; the retry fails too: a stop
    np.testing.assert_allclose(u[2 * N_S], 0.0)
    assert ctrl.last.fallback == "stop" and ctrl.stats.safe_stops == 1


def test_retry_drops_the_task_terms_and_keeps_the_safety_terms(ctrl):
    s = ctrl.settings
    script = Script(_result(0, False, violation=1.0), _result(30, True))
    u = _steps(ctrl, script, 1)
    first, retry = script.calls
    # the first solve overrides no weight but the wall term's, off outside the approach
    assert ctrl.phase == "envelop" and first["weights"] == {"alpha_w": 0.0}
    assert first["steer_active"] in (True, False)
    assert retry["weights"] == {
        "alpha_u": s.alpha_u,
        "alpha_d": 0.0,
        "alpha_t": s.alpha_t,
        "alpha_o": s.alpha_o,
        "alpha_w": 0.0,
    }
    assert retry["alpha_theta"] == 0.0 and retry["steer_active"] is False
    np.testing.assert_allclose(u[0], [0.030, 0.0, 0.030, 0.0])
    st = ctrl.stats
    assert (st.failures, st.retries, st.retries_ok, st.n_solves) == (1, 1, 1, 2)
    assert [a.success for a in ctrl.last.attempts] == [False, True]  # both calls logged


def test_stop_when_the_retry_fails_too_the_robots_stop_and_the_plan_is_dropped(ctrl):
    script = Script(
        _result(0, False, violation=1.0),
        _result(0, False, violation=1.0),
        _result(40, True),
    )
    (u,) = _steps(ctrl, script, 1)
    np.testing.assert_array_equal(u, np.zeros(4))
    assert ctrl.last.fallback == "stop" and ctrl._plan is None
    # no plan left: the next period solves again (and applies the new plan)
    (u,) = _steps(ctrl, script, 1)
    np.testing.assert_allclose(u, [0.040, 0.0, 0.040, 0.0])


def test_from_the_10th_stop_in_a_row_stops_are_held_twice_as_long_each_up_to_4_N_s(ctrl):
    # Every solve fails: each period solves (a call and its retry) up to the 10th stop
    # in a row (period 9), which is held N_s periods; the next ones 2 N_s and 4 N_s,
    # and no longer (periods 13, 21, 37, 53); a converged solve ends it.
    script = Script(*[_bad() for _ in range(26)], _result(0, True))
    ctrl.problem.solve = script
    solving = []
    for k in range(54):
        calls = len(script.calls)
        ctrl.step(_obs(ctrl))
        if len(script.calls) > calls:
            solving.append(k)
    assert solving == [*range(10), 13, 21, 37, 53] and ctrl.stats.safe_stops == 13
    assert ctrl.last.fallback == "" and ctrl._stops == 0


def test_a_converged_solve_during_a_hold_ends_it(ctrl):
    # 10 stops in a row (periods 0-9), the 10th held; a solve forced during the hold
    # (by a note: a dead-lock, a replan) converges: the hold ends with it, so that
    # its plan is re-solved on the cadence, not when the hold would have ended.
    script = Script(*[_bad() for _ in range(20)], _result(0, True))
    ctrl.problem.solve = script
    for _ in range(10):
        ctrl.step(_obs(ctrl))
    assert ctrl._hold == N_S - 1 and ctrl._stops == 10
    _, fallback = ctrl._solve_with_fallbacks(lambda weights: script())
    assert fallback == "" and ctrl._hold == 0 and ctrl._stops == 0 and ctrl._due()


def test_transport_retry_drops_the_distance_term(base):
    c = TransportController(parse_scenario(base))
    s = c.settings
    script = Script(_result(0, False, violation=1.0), _result(30, True))
    c.problem.solve = script
    c.step(_obs(c))
    assert script.calls[1]["weights"] == {
        "alpha_u": s.alpha_u,
        "alpha_d": 0.0,
        "alpha_o": s.alpha_o,
        "alpha_w": s.alpha_w,  # the walls stay (guidance on, far from the receptacle)
    }


def test_the_feasibility_threshold_of_an_early_stop(ctrl):
    """An early stop is used up to a violation of 1e-6 (FEASIBLE) and not beyond: at
    1.5e-6 the chain moves on to the retry."""
    u = _steps(ctrl, Script(_result(7, False, violation=1e-6)), 1)
    assert ctrl.last.fallback == "suboptimal"
    np.testing.assert_allclose(u[0], [0.007, 0.0, 0.007, 0.0])
    ctrl.reset()
    u = _steps(ctrl, Script(_result(7, False, violation=1.5e-6), _result(50, True)), 1)
    assert ctrl.last.fallback == "retry"
    np.testing.assert_allclose(u[0], [0.050, 0.0, 0.050, 0.0])


def test_every_counter_of_the_chain_over_a_crafted_run(ctrl):
    """A plan, N_s failures covered by it, a failed retry (a stop), then a failure whose
    retry works: each counter as the chain's rules give it, from zero, and fallbacks
    = retries_ok + plan_fallbacks + safe_stops."""
    s = ctrl.stats
    assert (s.n_solves, s.failures, s.suboptimal, s.retries, s.retries_ok) == (0, 0, 0, 0, 0)
    assert (s.plan_fallbacks, s.safe_stops, s.stale_stops, s.restarts, s.restarts_kept) == (
        0,
        0,
        0,
        0,
        0,
    )
    bad = [_result(900, False, violation=1.0) for _ in range(N_S + 1)]
    script = Script(
        _result(0, True), *bad, _result(500, False, violation=1.0), bad[0], _result(30, True)
    )
    u = _steps(ctrl, script, 2 * N_S + 2)
    np.testing.assert_allclose(u[2 * N_S], 0.0)  # the stop
    np.testing.assert_allclose(u[2 * N_S + 1], [0.030, 0.0, 0.030, 0.0])  # the retry's plan
    assert (s.failures, s.suboptimal, s.retries, s.retries_ok) == (N_S + 2, 0, 2, 1)
    assert (s.plan_fallbacks, s.safe_stops, s.stale_stops, s.restarts) == (N_S, 1, 0, 0)
    assert s.n_solves == len(script.calls) == 1 + N_S + 2 + 2
    assert s.fallbacks == 1 + N_S + 1


def _early(u0: float) -> MPCResult:
    return _result(u0, False, violation=1e-7)


def _bad() -> MPCResult:
    return _result(900, False, violation=1.0)


def test_each_branch_counts_every_time_it_is_taken(ctrl):
    """Each branch twice (the plan dropped in between): every counter adds one per
    branch taken, the period's ``fallback`` names the branch, and every call is a solve."""
    s = ctrl.stats
    _steps(ctrl, Script(_early(1), _early(2)), N_S + 1)
    assert ctrl.last.fallback == "suboptimal" and (s.failures, s.suboptimal) == (2, 2)
    ctrl.reset()
    _steps(ctrl, Script(_result(0, True), _bad(), _bad()), N_S + 2)
    assert ctrl.last.fallback == "plan" and s.plan_fallbacks == 2
    ctrl.reset()
    u = _steps(ctrl, Script(*[_bad() for _ in range(4)]), 2)
    np.testing.assert_array_equal(u, np.zeros((2, 4)))
    assert ctrl.last.fallback == "stop" and (s.safe_stops, s.retries, s.retries_ok) == (2, 2, 0)
    ctrl.reset()
    _steps(ctrl, Script(_bad(), _result(10, True)), 1)
    ctrl.reset()
    u = _steps(ctrl, Script(_bad(), _result(20, True)), 1)
    np.testing.assert_allclose(u[0], [0.020, 0.0, 0.020, 0.0])
    assert ctrl.last.fallback == "retry" and (s.retries, s.retries_ok) == (4, 2)
    assert s.failures == 8 and s.n_solves == 2 + 3 + 4 + 4
    assert s.fallbacks == s.retries_ok + s.plan_fallbacks + s.safe_stops == 6


def test_a_converged_retry_is_used_whatever_violation_it_reports(ctrl):
    """The solver's own convergence test stands: a converged retry is applied even with
    a violation above FEASIBLE (IPOPT's default tolerance is 1e-4)."""
    u = _steps(ctrl, Script(_bad(), _result(30, True, violation=1e-4)), 1)
    assert ctrl.last.fallback == "retry" and ctrl.stats.retries_ok == 1
    np.testing.assert_allclose(u[0], [0.030, 0.0, 0.030, 0.0])


def test_a_restart_is_two_solver_calls_each_counted_and_logged(ctrl):
    """A restart (``other``: the call not kept) is two solves: both times, iterations
    and statuses recorded in call order, ``restarts_kept`` only when the second won."""
    from dataclasses import replace

    from tubeherd.control.mpc.controller import SolveRecord

    first = replace(
        _result(0, True), others=((False, "iteration limit", 25, 0.02),), restarted=True
    )
    second = replace(_result(100, True), others=((True, "ok", 12, 0.03),), restarted=False)
    _steps(ctrl, Script(first, second), N_S + 1)
    s = ctrl.stats
    assert (s.restarts, s.restarts_kept, s.n_solves) == (2, 1, 4)
    assert s.statuses == ["iteration limit", "ok", "ok", "ok"]
    assert s.iterations == [25, 10, 12, 10]
    assert s.solve_times == [0.02, 0.01, 0.03, 0.01]
    assert ctrl.last.attempts == (
        SolveRecord(True, "ok", 12, 0.03),
        SolveRecord(True, "ok", 10, 0.01),
    )


def test_poses_older_than_the_stale_limit_stop_the_robots_at_the_limit_not(ctrl):
    """Robots' poses aged exactly ``stale_limit`` are used; older ones stop the robots
    without a solve, drop the plan and count a stale stop."""
    from dataclasses import replace

    limit = ctrl.scenario.controller.stale_limit
    script = Script(_result(0, True), _result(100, True))
    ctrl.problem.solve = script
    ctrl.step(replace(_obs(ctrl), age={"robots": limit, "markers": 5 * limit}))
    assert len(script.calls) == 1 and ctrl.last.fallback == ""
    u = ctrl.step(replace(_obs(ctrl), age={"robots": 1.01 * limit}))
    np.testing.assert_array_equal(np.asarray(u), np.zeros(4))
    assert ctrl.last.fallback == "stale" and ctrl.stats.stale_stops == 1
    assert len(script.calls) == 1 and ctrl._plan is None
    last = ctrl.last
    assert last.solved is False and last.attempts == () and last.result is None
    np.testing.assert_array_equal(last.command, np.zeros(4))
    assert last.excitation == ctrl.estimator.excitation
    ctrl.step(replace(_obs(ctrl), age={"robots": 2.0 * limit}))
    assert ctrl.stats.stale_stops == 2
    # fresh poses again: a solve at once, its one call the period's only attempt
    u = ctrl.step(_obs(ctrl))
    assert len(script.calls) == 2 and len(ctrl.last.attempts) == 1
    np.testing.assert_allclose(np.asarray(u), [0.100, 0.0, 0.100, 0.0])


def test_the_enveloping_retry_keeps_the_wall_term_only_in_the_approach(ctrl):
    s = ctrl.settings
    assert s.alpha_w not in (0.0, 1.0)
    ctrl.phase = "approach"
    assert ctrl._retry_weights()["alpha_w"] == s.alpha_w
    ctrl.phase = "envelop"
    assert ctrl._retry_weights()["alpha_w"] == 0.0
