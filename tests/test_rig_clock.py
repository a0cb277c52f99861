"""The rig's clock with a controller whose solves overrun the period: every period gets
its command on time (the plan's input for it, or the answer), none is skipped, and
the runner catches up. Real sockets on loopback: robot endpoints and a camera stream
served by threads; a test controller whose plan encodes each period's number."""

from __future__ import annotations

import select
import socket
import threading
import time

import numpy as np
import pytest

from tubeherd.core import Command, CommandLimits
from tubeherd.plants.hardware.camera import StandInCamera, decode_subscribe, encode_observation
from tubeherd.plants.hardware.links import UdpLink
from tubeherd.plants.hardware.protocol import Reject, RobotEndpoint, RobotLimits, decode_command
from tubeherd.plants.hardware.rig import PlanAhead, RigPlant
from tubeherd.runner import run_mission
from tubeherd.scenario import load_scenario

KEY = bytes(range(32))
T = 0.15
SOLVE = 0.25  # each solve overruns the 0.15 s period


class Served:
    """Two robot endpoints and a camera on loopback, served by a thread (at most 20 s)."""

    def __init__(self, obs):
        self.answer = True
        self.eps = {r: RobotEndpoint(r, KEY, 500 + r, RobotLimits(v_max=1.0)) for r in (1, 2)}
        self.received: list[tuple[int, float, float]] = []  # robot, host send time, v
        self.socks = {}
        for name in ("1", "2", "cam"):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.socks[name] = s
        self.obs = obs
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def addr(self, name):
        return self.socks[name].getsockname()

    def _run(self):
        end = time.monotonic() + 20
        sub, seq, next_frame = None, 0, 0.0
        while not self._stop.is_set() and time.monotonic() < end:
            ready, _, _ = select.select(list(self.socks.values()), [], [], 0.005)
            for s in ready:
                packet, addr = s.recvfrom(9000)
                if s is self.socks["cam"]:
                    if decode_subscribe(KEY, packet) is not None:
                        sub = addr
                    continue
                r = 1 if s is self.socks["1"] else 2
                verdict, reply = self.eps[r].receive(packet, int(time.monotonic() * 1e6))
                if verdict is Reject.ACCEPTED:
                    c = decode_command(packet)
                    self.received.append((r, c.send_time_us * 1e-6, c.v))
                if reply is not None and self.answer:
                    s.sendto(reply, addr)
            now = time.monotonic()
            if sub is not None and now >= next_frame:
                seq += 1
                self.socks["cam"].sendto(encode_observation(KEY, seq, self.obs), sub)
                next_frame = now + 1 / 30

    def close(self):
        self._stop.set()
        self._t.join()
        for s in self.socks.values():
            s.close()


class SlowPlanner:
    """A stage whose plan's input for period p is v = 0.001 p (robot 1; robot 2 the
    same negated); it re-plans every 4 periods, each time taking SOLVE s."""

    name, outcome = "envelop", "enveloped"

    def __init__(self):
        self.k, self.plan, self.idx, self.last, self.stats = 0, None, 0, None, None

    def reset(self):
        pass

    def step(self, obs):
        k = self.k
        self.k += 1
        if self.plan is None or self.idx >= 4:
            time.sleep(SOLVE)  # the "solve"
            self.plan = [0.001 * (k + j) for j in range(8)]
            self.idx = 0
        v = self.plan[self.idx]
        self.idx += 1
        return Command.of(v, 0.0, -v, 0.0)

    def planned_inputs(self):
        return np.array([[v, 0.0, -v, 0.0] for v in self.plan[self.idx :]]).reshape(-1, 4)

    def done(self, obs):
        return None

    def regress(self, obs):
        return None

    def summary(self):
        return {}


@pytest.mark.slow
def test_overrunning_solves_never_delay_a_period():
    from tubeherd.plants.sim import World

    sc = load_scenario("demo", ["simulation.time_limit=4.2"])
    with World(sc) as w:
        obs = w.reset(0)
    served = Served(obs)
    plant = _rig(served, sc)
    try:
        with plant:
            result = run_mission(sc, plant=plant, stages=[PlanAhead(SlowPlanner(), plant)])
    finally:
        served.close()
    s = result.summary
    assert s["outcome"] == "timeout"  # the test stage never completes: the time limit ends it
    lv = s["live"]
    periods = lv["periods"]
    assert periods >= 4.2 / T - 1
    # Each command the robots accepted, by the period of its sending: always that
    # period's plan input (0.001 p), whoever sent it (tick, answer, resend or plan).
    t0 = plant._t0
    by_period: dict[int, set[float]] = {}
    for r, t_sent, v in served.received:
        if r != 1:
            continue
        p = int((t_sent - t0) // T)
        by_period.setdefault(p, set()).add(round(v, 6))
    stop_at_end = max(by_period)
    silent = [p for p in range(2, periods - 1) if not by_period.get(p)]
    assert len(silent) <= lv["missed_periods"], silent  # only a starved clock skips one
    for p in range(2, periods - 1):
        if p in by_period and p != stop_at_end:
            assert by_period[p] == {round(0.001 * p, 6)}, (p, by_period[p])
    # The first solve held periods 0 and 1 without a plan: stops, then the new plan's
    # input for period 1 as soon as it existed.
    assert by_period[0] == {0.0} and by_period[1] <= {0.0, 0.001}
    assert lv["answers_late"] >= periods // 4 - 1  # every solve's own answer came late
    assert lv["plan_inputs_sent_at_tick"] >= periods - periods // 4 - 3
    assert lv["missed_periods"] <= 2  # a loaded machine may starve a tick or two


class Failing(SlowPlanner):
    """Plans quickly, then raises at its sixth step."""

    def step(self, obs):
        if self.k == 5:
            raise ZeroDivisionError("a bug")
        self.plan, self.idx = [0.05] * 8, 0
        self.k += 1
        return Command.of(0.05, 0.0, 0.05, 0.0)


def _rig(served, sc, **kw):
    link = UdpLink(KEY, {1: served.addr("1"), 2: served.addr("2")})
    camera = StandInCamera(KEY, served.addr("cam"), sc)
    return RigPlant(link, camera, control_period=T, limits=CommandLimits(1.0, 1.0), **kw)


@pytest.mark.slow
def test_an_exception_of_the_controller_stops_both_robots_and_is_the_reason():
    from tubeherd.plants.sim import World

    sc = load_scenario("demo", ["simulation.time_limit=4"])
    with World(sc) as w:
        served = Served(w.reset(0))
    plant = _rig(served, sc)
    try:
        with plant:
            s = run_mission(sc, plant=plant, stages=[PlanAhead(Failing(), plant)]).summary
        time.sleep(0.05)
    finally:
        served.close()
    assert s["outcome"] == "controller_error"
    assert "raised ZeroDivisionError: a bug at test_rig_clock.py:" in s["reason"]
    for r in (1, 2):
        assert served.eps[r].target == (0.0, 0.0)  # the last command it accepted was a stop
        assert served.eps[r].counters.values["accepted"] > 5


@pytest.mark.slow
def test_a_robot_that_falls_silent_stops_the_mission():
    from tubeherd.plants.sim import World

    sc = load_scenario("demo", ["simulation.time_limit=6"])
    with World(sc) as w:
        served = Served(w.reset(0))
    plant = _rig(served, sc, silence_timeout=0.4)
    stage = SlowPlanner()
    try:
        with plant:
            timer = threading.Timer(1.5, lambda: setattr(served, "answer", False))
            timer.start()
            s = run_mission(sc, plant=plant, stages=[PlanAhead(stage, plant)]).summary
            timer.join()
    finally:
        served.close()
    assert s["outcome"] == "robot_silent"
    assert "robot 1 at 127.0.0.1:" in s["reason"] and "(limit 0.4 s)" in s["reason"]
    t_end = s["times"]["total_s"]
    assert 1.5 + 0.4 - 0.2 <= t_end <= 1.5 + 0.4 + 1.0  # silent at 1.5 s, limit 0.4 s
    assert served.eps[1].target == (0.0, 0.0)
