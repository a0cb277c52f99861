"""``tubeherd robot-sim``: a stand-in for the two robots and the top-view camera (a
digital twin), so that the whole live stack runs on one machine.

It listens on loopback only: one UDP port per robot (or, with a pseudo-terminal, one
serial "radio" for both) and one for the camera stream. Each robot is a
:class:`~.protocol.RobotEndpoint` (the firmware's rules and watchdog); their motor
outputs drive the scenario's MuJoCo world in real time, one physics step (5 ms) at a
time, so a watchdog stop lands within a step. Every packet in either direction can be
lost, delayed, jittered and reordered (:class:`NetEm`). The camera serves the world's
ideal observation at ``fps`` to every host that subscribed in the last 3 s.

Events (JSON Lines, ``--events FILE``) are dated on ``time.monotonic()``, which all
processes of one machine share: ``ready``, each robot's first ``moving``, each
``stop`` (an explicit stop command), each ``watchdog`` stop of a robot that was
running (with the last accepted command's arrival and its deadline), ``standstill`` and at the end the counters, the world's truth and
the timing.
"""

from __future__ import annotations

import heapq
import ipaddress
import json
import math
import os
import secrets
import selectors
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.core import Command
from tubeherd.errors import InputError
from tubeherd.plants.hardware.camera import decode_subscribe, encode_observation
from tubeherd.plants.hardware.protocol import (
    Flag,
    FrameReader,
    Reject,
    RobotEndpoint,
    RobotLimits,
    cobs_decode,
    cobs_encode,
    decode_command,
)
from tubeherd.scenario.schema import Scenario

__all__ = [
    "NetEm",
    "NetEmSettings",
    "RobotSim",
    "StandInProcess",
    "free_udp_ports",
    "read_events",
    "rehearsal_rig",
]


@dataclass(frozen=True)
class NetEmSettings:
    """A network's faults, each direction: ``loss`` (probability), ``delay`` + a uniform
    ``jitter`` (s), and ``reorder`` (probability that a packet is held back by a further
    ``2 jitter + 10 ms``, so that later ones overtake it)."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    reorder: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "reorder"):
            if not 0 <= getattr(self, name) <= 1:
                raise InputError(f"--{name} {getattr(self, name)}: must lie in [0, 1]")
        for name in ("delay", "jitter"):
            if not 0 <= getattr(self, name) <= 5:
                raise InputError(f"--{name} {getattr(self, name)}: must lie in [0, 5] s")


class NetEm:
    """Packets held until their delivery time (or dropped)."""

    def __init__(self, settings: NetEmSettings, rng: np.random.Generator) -> None:
        self.s, self.rng = settings, rng
        self._q: list[tuple[float, int, Any]] = []
        self._n = 0
        self.lost = 0
        self.passed = 0

    def submit(self, now: float, item: Any) -> None:
        s = self.s
        if s.loss and self.rng.random() < s.loss:
            self.lost += 1
            return
        due = now + s.delay + (self.rng.uniform(0, s.jitter) if s.jitter else 0.0)
        if s.reorder and self.rng.random() < s.reorder:
            due += 2 * s.jitter + 0.01
        self._n += 1
        heapq.heappush(self._q, (due, self._n, item))

    def due(self, now: float) -> list[Any]:
        out = []
        while self._q and self._q[0][0] <= now:
            out.append(heapq.heappop(self._q)[2])
        self.passed += len(out)
        return out

    def next_due(self) -> float:
        return self._q[0][0] if self._q else math.inf


def _loopback(host: str, what: str) -> None:
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise InputError(
            f"{what} {host}: robot-sim listens on loopback only (127.0.0.1); use a rehearsal "
            "config whose addresses are 127.0.0.1"
        )


def _bind(host: str, port: int, what: str) -> socket.socket:
    _loopback(host, what)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise InputError(f"{what} {host}:{port}: cannot listen there ({e.strerror or e})") from None
    s.setblocking(False)
    return s


class RobotSim:
    """The stand-in (see the module's docstring).

    Parameters
    ----------
    scenario : Scenario
        The world to simulate.
    key : bytes
        The rig's key.
    robots : dict
        ``{1: (host, port), 2: (host, port)}`` (UDP), or None with ``serial``.
    camera : (str, int)
        The camera stream's address.
    limits : RobotLimits
        What each robot enforces.
    netem : NetEmSettings
    seed : int
        The world's start jitter and the network's faults.
    fps : float
        Camera frames per second.
    events : Path, optional
        The events file (JSON Lines).
    serial : bool
        Serve both robots on one pseudo-terminal (its path in the ``ready`` event and
        in :attr:`serial_path`) instead of UDP.
    camera_stops_after : float, optional
        Fault injection: the camera sends nothing from this many seconds after its first
        subscriber on.
    clock : callable
        Monotonic seconds.
    """

    def __init__(
        self,
        scenario: Scenario,
        key: bytes,
        robots: dict[int, tuple[str, int]] | None,
        camera: tuple[str, int],
        limits: RobotLimits | None = None,
        netem: NetEmSettings | None = None,
        seed: int = 0,
        fps: float = 30.0,
        events: Path | None = None,
        serial: bool = False,
        camera_stops_after: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from tubeherd.plants.sim import World

        if not 0 < fps <= 1000:
            raise InputError(f"--fps {fps}: must lie in (0, 1000]")
        self.clock = clock
        self.key = key
        self.fps = fps
        self.camera_stops_after = camera_stops_after
        sim = scenario.simulation
        self.dt = sim.timestep
        # The world steps one physics step at a time, so that a command (and a
        # watchdog stop) takes effect within 5 ms.
        fine = scenario.model_copy(
            update={"simulation": sim.model_copy(update={"control_period": sim.timestep})}
        )
        self.world = World(fine)
        self.scenario = scenario
        self.seed = seed
        limits = limits or RobotLimits()
        netem = netem or NetEmSettings()
        rng = np.random.default_rng([seed, 7])
        self.inbound = NetEm(netem, rng)
        self.outbound = NetEm(netem, np.random.default_rng([seed, 8]))
        self.netem = netem
        self.endpoints = {
            r: RobotEndpoint(r, key, secrets.randbelow(2**32 - 1) + 1, limits) for r in (1, 2)
        }
        self._events_f = events.open("w") if events is not None else None
        self._socks: dict[str, socket.socket] = {}
        self._reply_to: dict[int, tuple[str, int]] = {}
        self.serial_path: str | None = None
        self._pty: int | None = None
        self._frames = FrameReader()
        try:
            if serial:
                self._open_pty()
            else:
                if robots is None:
                    raise InputError("robot-sim needs the robots' addresses or --serial-pty")
                for r, (host, port) in robots.items():
                    self._socks[f"robot{r}"] = _bind(host, port, f"robot {r} at")
            self._socks["camera"] = _bind(camera[0], camera[1], "camera at")
        except BaseException:
            self.close()
            raise
        self._subscribers: dict[tuple[str, int], float] = {}
        self._obs_seq = 0
        self._first_subscriber: float | None = None
        self._camera_quiet = False
        self._stop_requested: str | None = None
        self.max_lag = 0.0
        self.stats: dict[str, Any] = {"frames_sent": 0, "steps": 0}

    # -------------------------------------------------------------- plumbing

    def _open_pty(self) -> None:
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._pty = master
        self.serial_path = os.ttyname(slave)
        self._pty_slave = slave  # held open so that the master never reads EOF

    def event(self, kind: str, **fields: Any) -> None:
        if self._events_f is None:
            return
        rec = {"event": kind, "mono": self.clock(), **fields}
        self._events_f.write(json.dumps(rec) + "\n")
        self._events_f.flush()

    def close(self) -> None:
        for s in self._socks.values():
            s.close()
        self._socks = {}
        if self._pty is not None:
            os.close(self._pty)
            os.close(self._pty_slave)
            self._pty = None
        if self._events_f is not None:
            self._events_f.close()
            self._events_f = None

    def request_stop(self, why: str) -> None:
        self._stop_requested = why

    # ------------------------------------------------------------------- run

    def _receive(self, now: float) -> None:
        for name, s in list(self._socks.items()):
            for _ in range(512):
                try:
                    packet, addr = s.recvfrom(9000)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                except OSError:
                    break
                self.inbound.submit(now, (name, addr, packet))
        if self._pty is not None:
            try:
                data = os.read(self._pty, 4096)
            except (BlockingIOError, OSError):
                data = b""
            for frame in self._frames.feed(data):
                packet = cobs_decode(frame)
                self.inbound.submit(
                    now, ("serial", None, packet if packet is not None else frame + b"\x00")
                )

    def _deliver(self, now: float) -> None:
        now_us = int(now * 1e6)
        for name, addr, packet in self.inbound.due(now):
            if name == "camera":
                if decode_subscribe(self.key, packet) is not None:
                    self._subscribers[addr] = now
                continue
            if name.startswith("robot"):
                r = int(name[5:])
            else:  # one radio for both: the packet's robot id says whose it is
                c = decode_command(packet)
                r = c.robot if c is not None and c.robot in self.endpoints else 1
            ep = self.endpoints[r]
            was_stopped = ep.deadline_us is None or ep.watchdog_stopped
            verdict, reply = ep.receive(packet, now_us)
            if verdict is Reject.ACCEPTED:
                c = decode_command(packet)
                if c is not None and c.flags & Flag.STOP:
                    self.event("stop", robot=r, seq=c.seq)
                elif was_stopped and c is not None and (c.v or c.w):
                    self.event("command", robot=r, v=c.v, w=c.w)
            if reply is not None:
                self.outbound.submit(now, (name, addr, reply))
        for name, addr, packet in self.outbound.due(now):
            try:
                if name == "serial":
                    os.write(self._pty, cobs_encode(packet))
                else:
                    self._socks[name].sendto(packet, addr)
            except OSError:
                pass

    def _camera(self, now: float, obs: Any) -> None:
        self._subscribers = {a: t for a, t in self._subscribers.items() if now - t < 3.0}
        if not self._subscribers:
            return
        if self._first_subscriber is None:
            self._first_subscriber = now
        quiet = self.camera_stops_after
        if quiet is not None and now - self._first_subscriber > quiet:
            if not self._camera_quiet:
                self._camera_quiet = True
                self.event("camera_quiet")
            return
        self._obs_seq += 1
        packet = encode_observation(self.key, self._obs_seq, obs, 0)
        for addr in self._subscribers:
            self.outbound.submit(now, ("camera", addr, packet))
        self.stats["frames_sent"] += 1

    def run(self, duration: float | None = None) -> dict[str, Any]:
        """Serve until ``duration`` s have passed or :meth:`request_stop`; the end record."""
        sel = selectors.DefaultSelector()
        for s in self._socks.values():
            sel.register(s, selectors.EVENT_READ)
        if self._pty is not None:
            sel.register(self._pty, selectors.EVENT_READ)
        obs = self.world.reset(self.seed)
        start_poses = obs.robots.copy()
        started = self.clock()
        self.event(
            "ready",
            robots={
                str(r): self._socks[f"robot{r}"].getsockname()
                for r in (1, 2)
                if f"robot{r}" in self._socks
            },
            camera=self._socks["camera"].getsockname(),
            serial=self.serial_path,
            sessions={str(r): e.session for r, e in self.endpoints.items()},
            netem=self.netem.__dict__,
        )
        dt = self.dt
        step = 0
        next_frame = started
        moving = {1: False, 2: False}
        stopping: dict[int, dict[str, Any]] = {}
        was_watchdog = {1: False, 2: False}
        why = "duration"
        try:
            while True:
                now = self.clock()
                if self._stop_requested:
                    why = self._stop_requested
                    break
                if duration is not None and now - started >= duration:
                    break
                t_step = started + step * dt
                if now >= t_step:
                    self.max_lag = max(self.max_lag, now - t_step)
                    self._receive(now)
                    self._deliver(now)
                    now_us = int(now * 1e6)
                    u = np.zeros(4)
                    for r in (1, 2):
                        ep = self.endpoints[r]
                        running = ep.target != (0.0, 0.0) or ep.out != (0.0, 0.0)
                        v, w = ep.tick(now_us, dt)
                        u[2 * (r - 1) : 2 * r] = (v, w)
                        if ep.watchdog_stopped and not was_watchdog[r] and running:
                            self.event(
                                "watchdog",
                                robot=r,
                                last_accept=ep.last_accept_us * 1e-6,
                                deadline=(ep.deadline_us or 0) * 1e-6,
                            )
                        was_watchdog[r] = ep.watchdog_stopped
                    obs = self.world.step(Command(u))
                    self.stats["steps"] += 1
                    speeds = self._speeds()
                    for r in (1, 2):
                        ep = self.endpoints[r]
                        if ep.out != (0.0, 0.0) and not moving[r]:
                            moving[r] = True
                            self.event("moving", robot=r)
                            stopping.pop(r, None)
                        if moving[r] and ep.out == (0.0, 0.0):
                            moving[r] = False
                            stopping[r] = {"since": now}
                        if r in stopping and speeds[r - 1] < 0.005:
                            self.event("standstill", robot=r, stopped_at=stopping.pop(r)["since"])
                    self._odometry(obs, start_poses, now - started)
                    if now >= next_frame:
                        self._camera(now, obs)
                        next_frame += 1.0 / self.fps
                        if next_frame < now:
                            next_frame = now + 1.0 / self.fps
                    step += 1
                    continue
                wait = min(t_step, self.inbound.next_due(), self.outbound.next_due()) - now
                if wait > 0:
                    if sel.select(wait):
                        self._receive(self.clock())
                self._deliver(self.clock())
        finally:
            sel.close()
        return self._end(why, started)

    def _speeds(self) -> np.ndarray:
        d = self.world.data
        out = np.zeros(2)
        for i, (vx, vy, _) in enumerate(self.world._robot_lateral_idx):
            out[i] = math.hypot(d.qvel[vx], d.qvel[vy])
        return out

    def _odometry(self, obs: Any, start: np.ndarray, elapsed: float) -> None:
        for r in (1, 2):
            x0, y0, th0 = start[r - 1]
            x, y, th = obs.robots[r - 1]
            c, s = math.cos(th0), math.sin(th0)
            dx, dy = x - x0, y - y0
            ep = self.endpoints[r]
            ep.odometry = (
                c * dx + s * dy,
                -s * dx + c * dy,
                math.atan2(math.sin(th - th0), math.cos(th - th0)),
            )
            ep.battery = 4.1 - 0.005 * elapsed / 60.0  # a LiPo cell, slowly draining

    def _end(self, why: str, started: float) -> dict[str, Any]:
        truth = self.world.truth()
        obs = self.world.observe()
        rz = self.scenario.receptacle.rect
        rec = {
            "why": why,
            "seconds": self.clock() - started,
            "steps": self.stats["steps"],
            "frames_sent": self.stats["frames_sent"],
            "max_lag_s": self.max_lag,
            "counters": {str(r): dict(e.counters.values) for r, e in self.endpoints.items()},
            "network": {
                "in_lost": self.inbound.lost,
                "in_passed": self.inbound.passed,
                "out_lost": self.outbound.lost,
                "out_passed": self.outbound.passed,
            },
            "robots": obs.robots.tolist(),
            "speeds": self._speeds().tolist(),
            "object_poses": truth.object_poses.tolist(),
            "objects_in_receptacle": [bool(rz.contains(o).all()) for o in obs.objects],
            "contacts_now": {k: bool(v) for k, v in truth.contacts.items()},
        }
        self.event("end", **rec)
        return rec


def install_stop_signals(sim: RobotSim) -> None:
    """SIGINT and SIGTERM end the stand-in's loop (its end record is still written)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: sim.request_stop(signal.Signals(signum).name))


# ------------------------------------------------------------- rehearsal helpers


def free_udp_ports(n: int) -> list[int]:
    """``n`` UDP ports free on 127.0.0.1 now (bound and released at once)."""
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def rehearsal_rig(
    folder: Path, scenario: str = "demo", key: str | None = None, **live: Any
) -> Path:
    """A rig config on free loopback ports with a fresh key, written into ``folder``
    (``rig.yaml`` and ``rig.key``); ``live`` overrides its timing."""
    import yaml

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "rig.key").write_text((key or secrets.token_hex(32)) + "\n")
    cam, p1, p2 = free_udp_ports(3)
    cfg = {
        "schema_version": 1,
        "name": "rehearsal",
        "scenario": scenario,
        "key_file": "rig.key",
        "link": {
            "kind": "udp",
            "robots": [
                {"id": 1, "host": "127.0.0.1", "port": p1},
                {"id": 2, "host": "127.0.0.1", "port": p2},
            ],
        },
        "camera": {"kind": "robot-sim", "host": "127.0.0.1", "port": cam},
        "live": {"handshake_timeout": 3.0, **live},
    }
    path = folder / "rig.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def read_events(path: Path, kind: str | None = None) -> list[dict[str, Any]]:
    """The events of a robot-sim events file (a torn last line ends it)."""
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            break
        if kind is None or e.get("event") == kind:
            out.append(e)
    return out


class StandInProcess:
    """``tubeherd robot-sim CONFIG`` in a subprocess, bounded by ``duration`` s; ready
    when its ``ready`` event is written. :meth:`stop` ends it (SIGTERM) and returns its
    ``end`` record."""

    def __init__(self, config: Path, events: Path, duration: float, *args: str) -> None:
        import subprocess
        import sys

        self.events_path = events
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tubeherd.cli",
                "robot-sim",
                str(config),
                "--quiet",
                "--duration",
                str(duration),
                "--events",
                str(events),
                *args,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        end = time.monotonic() + 60
        pause = threading.Event()
        while time.monotonic() < end and self.proc.poll() is None and not self.events("ready"):
            pause.wait(0.05)
        if not self.events("ready"):
            self.proc.kill()
            err = self.proc.communicate(timeout=10)[1]
            raise RuntimeError(f"robot-sim did not start: {err.strip()[-500:]}")

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        return read_events(self.events_path, kind)

    def stop(self) -> dict[str, Any]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)
        ends = self.events("end")
        if not ends:
            raise RuntimeError(
                f"robot-sim ended without its end record: {self.proc.stderr.read()[-500:]}"
            )
        return ends[-1]


def live_args(config: Path, out: Path, *extra: str) -> list[str]:
    """The command line of a quiet ``tubeherd live`` run without figures."""
    return ["live", str(config), "--out", str(out), "--quiet", "--no-figures", *extra]


def spawn_live(config: Path, out: Path, *extra: str) -> Any:
    """``tubeherd live`` in a subprocess (stderr piped), to be interrupted or killed."""
    import subprocess
    import sys

    return subprocess.Popen(
        [sys.executable, "-m", "tubeherd.cli", *live_args(config, out, *extra)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
