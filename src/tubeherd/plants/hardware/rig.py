"""The real rig as a :class:`~tubeherd.core.Plant`, paced by the wall clock.

:class:`RigPlant` keeps a ticker thread that owns the clock: at every control period's
tick (t0 + k T, never skipped) it takes the newest camera frame, checks that the
frame and the robots are fresh, and sends at once the command it has for the period:
the plan's input for it (published by :class:`PlanAhead` after each controller step),
or a stop when there is no plan. The runner's loop (:func:`tubeherd.run_mission`) is
unchanged: ``step(command)`` sends the controller's answer for its period at once when
it comes within that period, and returns the observation of the next tick. A solve
that overruns its period therefore delays nothing: its periods got the previous
plan's inputs on time, its answer (for a period gone by) is not sent, and its plan is
sent from the current period on as soon as it exists; ``step`` then returns at once
until the runner has caught up with the clock.

Between ticks the ticker re-sends the current command every ``resend_interval``
(so that one lost packet does not trip the robot's watchdog) and reads the robots'
statuses and the camera. A stale frame, a silent robot or a signal make it send both
robots a stop at once and the next ``step`` raise a :class:`~tubeherd.core.PlantFault`
(the runner then writes the reason); ``close`` sends the stop too. When the process
dies, the robots' watchdogs stop them within a command's lifetime.
"""

from __future__ import annotations

import math
import os
import selectors
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.core import Command, CommandLimits, GroundTruth, Observation, PlantFault
from tubeherd.errors import InputError
from tubeherd.plants.hardware.camera import StandInCamera
from tubeherd.plants.hardware.links import RobotLink

__all__ = ["LiveStats", "PlanAhead", "RigPlant"]


@dataclass
class LiveStats:
    """What the live loop measured (host clock, s)."""

    latency: list[float] = field(default_factory=list)  # answer sent - tick
    beyond_solve: list[float] = field(default_factory=list)  # latency less the solving in it
    tick_lateness: list[float] = field(default_factory=list)  # first send - tick
    observation_age: list[float] = field(default_factory=list)  # tick - frame capture
    periods: int = 0
    missed: int = 0  # periods whose first command went out later than send_deadline
    answers_on_time: int = 0
    answers_late: int = 0  # answers for a period gone by (a solve that overran it)
    from_plan: int = 0  # periods whose tick command came from the plan
    plan_dry: int = 0  # ticks with no plan input for the period: a stop was sent
    resends: int = 0
    solves_overrun: list[float] = field(default_factory=list)

    def summary(self, period: float) -> dict[str, Any]:
        def pct(x: list[float], q: float) -> float | None:
            return float(np.percentile(x, q)) * 1e3 if x else None

        return {
            "control_period_s": period,
            "periods": self.periods,
            "missed_periods": self.missed,
            "answers_on_time": self.answers_on_time,
            "answers_late": self.answers_late,
            "plan_inputs_sent_at_tick": self.from_plan,
            "stops_without_plan": self.plan_dry,
            "resends": self.resends,
            "latency_ms": {
                "p50": pct(self.latency, 50),
                "p95": pct(self.latency, 95),
                "max": pct(self.latency, 100),
            },
            "latency_beyond_solve_ms": {
                "p50": pct(self.beyond_solve, 50),
                "p95": pct(self.beyond_solve, 95),
                "max": pct(self.beyond_solve, 100),
            },
            "tick_lateness_ms": {
                "p50": pct(self.tick_lateness, 50),
                "p95": pct(self.tick_lateness, 95),
                "max": pct(self.tick_lateness, 100),
            },
            "observation_age_ms": {
                "p50": pct(self.observation_age, 50),
                "p95": pct(self.observation_age, 95),
                "max": pct(self.observation_age, 100),
            },
            "overrun_solves_ms": [1e3 * s for s in self.solves_overrun],
        }


class RigPlant:
    """Two robots behind a :class:`~.links.RobotLink` and a camera, one control period
    per :meth:`step`, paced by the clock (see the module's docstring).

    Parameters
    ----------
    link : RobotLink
        The link to the robots (opened by :meth:`reset`).
    camera : StandInCamera
        The observation source (anything with the same methods).
    control_period : float
        T, s.
    limits : CommandLimits
        What the host lets out, whatever the controller says: the input box, and a
        change of at most a_max T and alpha_max T from one period's command to the next.
    robots : (int, int)
        The ids of robot 1 and robot 2 of the observation.
    max_age : float
        A frame older than this at a tick is a fault (``stale_observation``), s.
    silence_timeout : float
        A robot whose last status is older than this is a fault (``robot_silent``), s.
    resend_interval : float
        The current command is sent again after this long without a send, s.
    send_deadline : float
        A period whose first command went out later than this after its tick counts as
        missed, s.
    handshake_timeout : float
        How long :meth:`reset` waits for the robots and the first frame, s.
    wakeup_fd : int, optional
        A descriptor that becomes readable on a signal (``signal.set_wakeup_fd``): the
        ticker then stops the robots at once, even while the controller computes.
    clock : callable
        The host clock, s (monotonic).
    """

    def __init__(
        self,
        link: RobotLink,
        camera: StandInCamera,
        *,
        control_period: float,
        limits: CommandLimits,
        robots: tuple[int, int] = (1, 2),
        max_age: float = 0.5,
        silence_timeout: float = 1.0,
        resend_interval: float = 0.075,
        send_deadline: float = 0.02,
        handshake_timeout: float = 2.0,
        key_source: str = "the key",
        wakeup_fd: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link, self.camera = link, camera
        self.control_period = float(control_period)
        self.limits = limits
        self.robot_ids = robots
        self.max_age, self.silence_timeout = max_age, silence_timeout
        self.resend_interval, self.send_deadline = resend_interval, send_deadline
        self.handshake_timeout, self.key_source = handshake_timeout, key_source
        self.wakeup_fd, self.clock = wakeup_fd, clock
        self.stats = LiveStats()
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closing = False
        self._fault: PlantFault | None = None
        self._k = 0  # the runner's period
        self._period = -1  # the clock's period
        self._t0 = 0.0
        self._obs: dict[int, Observation] = {}
        self._plan: dict[int, np.ndarray] = {}  # period -> the plan's input
        self._solve_s: float = 0.0
        self._answered = -1  # the last period whose answer was taken
        self._solves: deque[tuple[float, float]] = deque(maxlen=8)  # recent solves (begin, end)
        self._sent: dict[int, np.ndarray] = {}  # period -> the last command sent in it
        self._last_send = 0.0
        self._current = np.zeros(4)

    # ------------------------------------------------------------------ protocol

    def connect(self) -> None:
        """The handshake with both robots and a fresh frame from the camera (InputError
        naming what failed); :meth:`reset` does it (again: a connection made earlier
        must still answer)."""
        self.link.open(self.handshake_timeout, key_source=self.key_source)
        start = self.clock()
        end = start + self.handshake_timeout
        sel = selectors.DefaultSelector()
        sel.register(self.camera.fileno(), selectors.EVENT_READ)

        def fresh() -> bool:
            c = self.camera.latest_capture
            return c is not None and start - c < self.max_age / 2

        try:
            self.camera.poll()
            while not fresh() and self.clock() < end:
                self.camera.subscribe_if_due()
                sel.select(min(0.1, max(0.0, end - self.clock())))
                self.camera.poll()
        finally:
            sel.close()
        if not fresh():
            self.link.stop_all()
            raise InputError(
                f"camera at {self.camera.describe()}: no observation within {self.handshake_timeout:g} s"
            )

    def reset(self, seed: int | None = 0) -> Observation:
        """Connect (if not yet), start the clock; the observation of tick 0. ``seed`` is
        unused (the world is real)."""
        if self._thread is not None:
            raise RuntimeError("a RigPlant runs one mission; make a new one")
        self.connect()
        self._t0 = self.clock()
        with self._cv:
            self._tick(self._t0)
        self._thread = threading.Thread(target=self._run, name="tubeherd-rig-clock", daemon=True)
        self._thread.start()
        return self._obs[0]

    def step(self, command: Command | np.ndarray) -> Observation:
        """Send the answer for the runner's period at once if that period is still on (and
        :meth:`schedule` has not sent it already); the observation of the next tick (at
        once when the runner is behind the clock)."""
        u = np.asarray(command, dtype=float).reshape(4)
        with self._cv:
            k = self._k
            if self._answered != k:
                self._answer_locked(k, u)
            self._solve_s = 0.0
            while self._period < k + 1 and self._fault is None:
                self._cv.wait(0.05)
            if self._fault is not None:
                raise self._fault
            if k + 1 not in self._obs:
                # the runner fell more than 64 periods behind the clock (the frames kept):
                # it goes on from the newest frame, not from one already dropped
                k = max(self._obs) - 1
            self._k = k + 1
            return self._obs[k + 1]

    def schedule(
        self, inputs: np.ndarray, solve_time: float = 0.0, answer: np.ndarray | None = None
    ) -> None:
        """The plan's inputs for the periods after the runner's current one (next
        first), the solve time that made the current answer (for the latency's part
        beyond the solve) and, when given, the answer itself, sent at once (before the
        runner logs the period). A plan input for the period now on the clock (the
        runner is behind it) goes out at once."""
        inputs = np.asarray(inputs, dtype=float).reshape(-1, 4)
        with self._cv:
            k = self._k
            self._solve_s = float(solve_time)
            if solve_time > 0:
                now = self.clock()
                self._solves.append((now - solve_time, now))
            if answer is not None:
                self._answer_locked(k, np.asarray(answer, dtype=float).reshape(4))
            for p in [p for p in self._plan if p > k]:
                del self._plan[p]
            for j, u in enumerate(inputs, start=k + 1):
                self._plan[j] = u
            p = self._period
            if p > k and p in self._plan and self._fault is None:
                self._send_locked(p, self._plan[p])

    def _answer_locked(self, k: int, u: np.ndarray) -> None:
        """The controller's answer for period k: sent if period k is on, else counted late."""
        self._answered = k
        if self._fault is not None:
            return
        if k == self._period:
            self._send_locked(k, u)
            tick, now = self._t0 + k * self.control_period, self.clock()
            # Beyond the solve: the time from the tick to the send less the time spent
            # in solves within it (this period's, or the end of an earlier one that ran
            # past this tick).
            solving = sum(max(0.0, min(e, now) - max(b, tick)) for b, e in self._solves)
            self.stats.latency.append(now - tick)
            self.stats.beyond_solve.append(now - tick - solving)
            self.stats.answers_on_time += 1
        else:
            self.stats.answers_late += 1
            self.stats.solves_overrun.append(self._solve_s)

    def truth(self) -> GroundTruth | None:
        return None

    def interrupt(self, why: str) -> None:
        """End the mission as interrupted (called from a signal handler: it sends
        nothing itself; the clock thread, woken through ``wakeup_fd``, stops the robots
        at once, and keeps sending stops every period)."""
        with self._cv:
            if self._fault is None:
                self._fault = PlantFault(f"interrupted ({why}): both robots stopped", "interrupted")
                self._current = np.zeros(4)
                self._plan.clear()
            self._cv.notify_all()

    def close(self) -> None:
        """Stop both robots (three stops each) and the clock; close the link and camera."""
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            self.link.stop_all()
        finally:
            self.link.close()
            self.camera.close()

    def __enter__(self) -> RigPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def report(self) -> dict[str, Any]:
        """The live figures for the summary (``live``)."""
        out = self.stats.summary(self.control_period)
        s = getattr(self.link, "stats", None)
        if s is not None:
            out["link"] = dict(s.__dict__)
        out["robots"] = {}
        for r in self.robot_ids:
            st = self.link.status(r)
            if st is not None:
                out["robots"][str(r)] = {
                    "battery_v": st.battery if math.isfinite(st.battery) else None,
                    "odometry": list(st.odometry),
                    "counters": dict(st.counters),
                }
        out["camera"] = {
            "frames": self.camera.frames,
            "bad": self.camera.bad,
            "out_of_order": self.camera.out_of_order,
        }
        return {"live": out}

    # ------------------------------------------------------------------ the clock

    def _limited(self, p: int, u: np.ndarray) -> np.ndarray:
        """``u`` within the box and the rate limits from period p - 1's command."""
        u = np.asarray(Command(u).clipped(self.limits))
        prev = self._sent.get(p - 1)
        lim, dt = self.limits, self.control_period
        if prev is not None and (lim.a_max is not None or lim.alpha_max is not None):
            big = np.inf
            a = lim.a_max if lim.a_max is not None else big
            al = lim.alpha_max if lim.alpha_max is not None else big
            rate = np.array([a, al, a, al]) * dt
            u = np.clip(u, prev - rate, prev + rate)
        return u

    def _send_locked(self, p: int, u: np.ndarray) -> np.ndarray:
        u = self._limited(p, u)
        r1, r2 = self.robot_ids
        self.link.send(r1, u[0], u[1])
        self.link.send(r2, u[2], u[3])
        self._sent[p] = u
        self._sent.pop(p - 3, None)
        self._current = u
        self._last_send = self.clock()
        return u

    def fail(self, fault: PlantFault) -> None:
        """End the mission with ``fault``: both robots get a stop at once."""
        self._fail(fault)

    def _fail(self, fault: PlantFault) -> None:
        with self._cv:
            if self._fault is None:
                self._fault = fault
            self._current = np.zeros(4)
            self._plan.clear()
            self._cv.notify_all()
        self.link.stop_all()

    def _tick(self, now: float) -> None:
        """Period p begins: its observation, the checks, its first command (locked)."""
        first = p = self._period + 1
        T = self.control_period
        behind = int((now - (self._t0 + p * T)) // T)
        if behind > 0:  # the clock thread was starved past whole periods
            self.stats.missed += behind
            p += behind
        self._period = p
        tick = self._t0 + p * T
        self.stats.periods += 1
        capture = self.camera.latest_capture
        age = now - capture if capture is not None else math.inf
        self.stats.observation_age.append(age)
        if age > self.max_age:
            self._fault = PlantFault(
                f"stale observation at t = {p * T:.2f} s: the newest frame from the camera at "
                f"{self.camera.describe()} is {age:.2f} s old (limit {self.max_age:g} s); both robots stopped",
                "stale_observation",
            )
        for r in self.robot_ids:
            heard = self.link.last_heard(r)
            if self._fault is None and (heard is None or now - heard > self.silence_timeout):
                quiet = math.inf if heard is None else now - heard
                self._fault = PlantFault(
                    f"robot {r} at {self.link.describe(r)} silent for {quiet:.2f} s at t = {p * T:.2f} s "
                    f"(limit {self.silence_timeout:g} s); both robots stopped",
                    "robot_silent",
                )
        obs = self.camera.observation(
            t=capture - self._t0 if capture is not None else p * T, age=age
        )
        for q in range(first, p + 1):  # a skipped period sees this frame too
            self._obs[q] = obs
        for q in [q for q in self._obs if q < p - 64]:
            del self._obs[q]
        if self._fault is not None:
            self._current = np.zeros(4)
            self._cv.notify_all()
            self.link.stop_all()
            return
        u = self._plan.pop(p, None)
        for old in [q for q in self._plan if q < p]:
            del self._plan[old]
        if u is None:
            self.stats.plan_dry += p > 0
            u = np.zeros(4)
        else:
            self.stats.from_plan += 1
        self._send_locked(p, u)
        late = self.clock() - tick
        self.stats.tick_lateness.append(late)
        if late > self.send_deadline:
            self.stats.missed += 1
        self._cv.notify_all()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        fds = list(self.link.fileno_list()) + [self.camera.fileno()]
        for fd in fds:
            sel.register(fd, selectors.EVENT_READ, "io")
        if self.wakeup_fd is not None:
            sel.register(self.wakeup_fd, selectors.EVENT_READ, "signal")
        T = self.control_period
        try:
            while True:
                with self._cv:
                    if self._closing:
                        return
                    next_tick = self._t0 + (self._period + 1) * T
                    next_resend = self._last_send + self.resend_interval
                wait = max(0.0, min(next_tick, next_resend) - self.clock())
                for key, _ in sel.select(wait):
                    if key.data == "signal":
                        try:
                            got = os.read(key.fd, 64)
                        except OSError:
                            got = b""
                        known = signal.Signals._value2member_map_
                        names = [signal.Signals(b).name for b in got if b in known]
                        why = names[0] if names else "a signal"
                        self._fail(
                            PlantFault(f"interrupted ({why}): both robots stopped", "interrupted")
                        )
                self.link.poll()
                self.camera.poll()
                self.camera.subscribe_if_due()
                now = self.clock()
                with self._cv:
                    if self._closing:
                        return
                    if now >= self._t0 + (self._period + 1) * T:
                        if self._fault is None:
                            self._tick(now)
                        else:
                            self._period += 1
                            self.link.stop_all(1)
                            self._last_send = now
                            self._cv.notify_all()
                    elif now >= self._last_send + self.resend_interval:
                        if self._fault is None:
                            r1, r2 = self.robot_ids
                            u = self._current
                            self.link.send(r1, u[0], u[1])
                            self.link.send(r2, u[2], u[3])
                            self.stats.resends += 1
                        else:
                            self.link.stop_all(1)
                        self._last_send = now
        except Exception as e:  # noqa: BLE001 - the clock must never die silently
            self._fail(
                PlantFault(f"the rig's clock thread failed: {type(e).__name__}: {e}", "plant_fault")
            )
        finally:
            sel.close()


class PlanAhead:
    """A stage controller that hands its answer and its plan to a :class:`RigPlant`
    after every step: the answer goes out at once, the inputs for the coming periods
    on time while a later solve runs, and the step's solve time is kept for the
    latency's part beyond the solve. An exception of the inner controller stops both
    robots and ends the mission as ``controller_error`` (its type, message and place as
    the reason). Everything else is the inner controller's. A controller without ``planned_inputs()`` publishes nothing (the
    plant then sends a stop while it waits)."""

    def __init__(self, inner: Any, plant: RigPlant) -> None:
        self.inner, self.plant = inner, plant
        self.name, self.outcome = inner.name, inner.outcome

    @property
    def last(self) -> Any:
        return self.inner.last

    @property
    def stats(self) -> Any:
        return self.inner.stats

    def reset(self) -> None:
        self.inner.reset()

    def step(self, obs: Observation) -> Command:
        try:
            u = self.inner.step(obs)
        except Exception as e:  # noqa: BLE001 - on the rig an exception is a fault like any
            tb = e.__traceback__
            while tb is not None and tb.tb_next is not None:
                tb = tb.tb_next
            where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}" if tb else ""
            fault = PlantFault(
                f"the {self.name} controller raised {type(e).__name__}: {e}{where}; both robots stopped",
                "controller_error",
            )
            self.plant.fail(fault)
            raise fault from e
        rec = self.inner.last
        solve = sum(a.solve_time for a in getattr(rec, "attempts", ()) or ())
        planned = getattr(self.inner, "planned_inputs", None)
        self.plant.schedule(planned() if callable(planned) else np.zeros((0, 4)), solve, u)
        return u

    def done(self, obs: Observation) -> str | None:
        return self.inner.done(obs)

    def regress(self, obs: Observation) -> tuple[str, str] | None:
        return self.inner.regress(obs)

    def summary(self) -> dict[str, Any]:
        return self.inner.summary()
