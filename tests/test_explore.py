"""A standstill's search (:meth:`ShootingProblem.solve_packed` with ``explore``): solved
again from every pursuit guess, the best converged plan kept."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tubeherd.bench.problems import warm_result
from tubeherd.control import EnvelopingProblem, MPCResult
from tubeherd.control.mpc import terms
from tubeherd.control.mpc.controller import MPCController, tightened
from tubeherd.core import Observation, Rect
from tubeherd.scenario import ControllerSettings, Robots

DATA = json.loads((Path(__file__).parent / "data" / "standstill_approach.json").read_text())


@pytest.fixture(scope="module")
def stalled():
    """The recorded standstill: problem, warm start (the standing plan) and arguments."""
    c = ControllerSettings(max_cpu_time=60.0)
    robots = np.array(DATA["robots"])
    P = EnvelopingProblem(
        tightened(c), Robots(initial=tuple(map(tuple, robots))), Rect(*DATA["arena"]), 3
    )
    states, inputs = np.array(DATA["warm_states"]), np.array(DATA["warm_inputs"])
    warm = warm_result(states, inputs)
    args = (
        robots,
        np.array(DATA["markers"]),
        np.array(DATA["J"]),
        np.array(DATA["p_t"]),
        DATA["r_t"],
    )
    kwargs = dict(
        alpha_theta=DATA["alpha_theta"],
        steer_active=True,
        warm=warm,
        shift=DATA["shift"],
        target=np.array(DATA["target"]),
    )
    return P, args, kwargs


def _reach(res: MPCResult) -> float:
    """How much nearer the plan brings p_v to the target, from its first to its last stage, m."""
    target = np.array(DATA["target"])
    d = [
        np.linalg.norm(
            np.asarray(
                terms.p_v(res.robots[k, 0, :2], res.robots[k, 1, :2], res.markers[k].reshape(-1))
            ).ravel()
            - target
        )
        for k in (0, -1)
    ]
    return float(d[0] - d[1])


def test_a_standstill_explored_converges_to_a_plan_that_moves_and_costs_less(stalled):
    """From the warm start the solve converges to the recorded standing plan (objective
    1.912 in the run, p_v within 5 mm of where it is); explored, all 5 pursuit guesses
    are solved and a converged plan at least 1.0 cheaper is kept (-0.93 when recorded),
    which brings p_v at least 3.5 cm of its 9.3 cm nearer the target (4.4 cm)."""
    P, args, kwargs = stalled
    still = P.solve(*args, **kwargs)
    assert still.success and still.objective == pytest.approx(1.912, abs=0.01)
    assert abs(_reach(still)) < 0.005
    assert still.others == () and not still.explored
    found = P.solve(*args, **kwargs, explore=True)
    assert found.explored and len(found.others) == 5 and found.restarted
    assert found.success and found.objective < still.objective - 1.0
    assert _reach(found) > 0.035


def _obs(t: float, chi: np.ndarray) -> Observation:
    robots = np.hstack([chi, np.zeros((2, 1))])
    return Observation(
        t=t,
        robots=robots,
        markers=np.zeros((3, 2)),
        objects=(),
        obstacles=(),
        arena=Rect(0, 0, 1, 1),
        receptacle=Rect(0, 0, 0.1, 0.1),
    )


def test_explore_only_after_explore_time_still_and_at_most_once_in_it():
    """Still means neither robot STILL_MOTION from where it was the time before: a 4 mm
    creep over 2 s is still, 6 mm is not; a second exploration waits EXPLORE_TIME."""
    c = object.__new__(MPCController)
    c._trail, c._explored_at = [], -np.inf
    chi = np.array([[0.3, 0.3], [0.5, 0.3]])
    dt = 0.15
    t = 0.0
    for k in range(14):  # 1.95 s: not yet
        t = k * dt
        c._track(_obs(t, chi + [0.004 * t / 2.0, 0.0]))
        assert not c._explore(t)
    for k in range(14, 27):  # from 2.1 s on, still: once, then again 2.0 s later
        t = k * dt
        c._track(_obs(t, chi + [0.004 * min(t, 2.0) / 2.0, 0.0]))
        assert c._explore(t) == (k == 14)
    for k, again in ((27, False), (28, True)):  # 1.95 s, 2.1 s after the first
        c._track(_obs(k * dt, chi + [0.004, 0.0]))
        assert c._explore(k * dt) == again
    c._trail = [(0.0, chi), (2.0, chi + [0.006, 0.0])]
    c._explored_at = -np.inf
    assert not c._explore(2.0)
