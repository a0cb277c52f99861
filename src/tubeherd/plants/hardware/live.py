"""``tubeherd live``: a mission on the real rig (or its stand-in), paced by the clock.

:func:`run_live` reads the rig config, opens the link and the camera, and runs
:func:`tubeherd.run_mission` on a :class:`~.rig.RigPlant` with the scenario's stage
controllers wrapped in :class:`~.rig.PlanAhead`: the same loop, log and summary as a
simulated run (``tubeherd replay`` draws it), plus a ``live`` section (latency, missed
periods, the link's counts). SIGINT and SIGTERM stop both robots at once (from the
clock thread, even while the controller computes) and end the mission as
``interrupted``; any other fault of the rig (a stale frame, a silent robot) ends it
with its reason; an exception stops the robots on the way out.
"""

from __future__ import annotations

import signal
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tubeherd.core import CommandLimits
from tubeherd.errors import InputError
from tubeherd.plants.hardware.camera import StandInCamera
from tubeherd.plants.hardware.config import RigConfig, load_rig
from tubeherd.plants.hardware.links import PacketLink, SerialLink, UdpLink
from tubeherd.plants.hardware.protocol import load_key
from tubeherd.plants.hardware.rig import PlanAhead, RigPlant
from tubeherd.scenario.schema import Scenario

__all__ = ["make_link", "make_rig_plant", "rig_scenario", "run_live", "stop_signals"]


def rig_scenario(cfg: RigConfig, overrides: Sequence[str] = ()) -> Scenario:
    """The rig's mission, checked against what its robots enforce."""
    from tubeherd.scenario import load_scenario

    sc = load_scenario(cfg.scenario, overrides)
    r = cfg.robots
    for name in ("v_max", "w_max"):
        if getattr(r, name) < getattr(sc.robots, name):
            raise InputError(
                f"robots.{name} = {getattr(r, name)}: below the scenario's {getattr(sc.robots, name)}, "
                "so the controller would plan inputs the robots refuse"
            )
    return sc


def key_source(cfg: RigConfig) -> str:
    return f"the key in {cfg.key_file}" if cfg.key_file else f"the key in ${cfg.key_env}"


def make_link(cfg: RigConfig, key: bytes) -> PacketLink:
    """The config's link (not yet opened)."""
    life = cfg.live.lifetime
    if cfg.link.kind == "udp":
        return UdpLink(key, {r.id: (r.host, r.port) for r in cfg.link.robots}, lifetime=life)
    return SerialLink(key, (1, 2), cfg.link.port, cfg.link.baudrate, lifetime=life)


def make_rig_plant(cfg: RigConfig, scenario: Scenario, wakeup_fd: int | None = None) -> RigPlant:
    """The rig's plant: its key, link and camera (the link is opened by ``reset``)."""
    key = load_key(cfg.key_file, cfg.key_env)
    link = make_link(cfg, key)
    try:
        camera = StandInCamera(key, (cfg.camera.host, cfg.camera.port), scenario)
    except BaseException:
        link.close()
        raise
    r = cfg.robots
    limits = CommandLimits(
        min(r.v_max, scenario.robots.v_max),
        min(r.w_max, scenario.robots.w_max),
        r.a_max,
        r.alpha_max,
    )
    lv = cfg.live
    return RigPlant(
        link,
        camera,
        control_period=scenario.simulation.control_period,
        limits=limits,
        max_age=cfg.camera.max_age,
        silence_timeout=lv.silence_timeout,
        resend_interval=lv.resend_interval,
        send_deadline=lv.send_deadline,
        handshake_timeout=lv.handshake_timeout,
        key_source=key_source(cfg),
        wakeup_fd=wakeup_fd,
    )


@contextmanager
def stop_signals(on_signal: Callable[[str], None]) -> Iterator[int]:
    """While inside: SIGINT and SIGTERM call ``on_signal(name)`` (no KeyboardInterrupt)
    and make the yielded descriptor readable at once (``signal.set_wakeup_fd``), even
    while the main thread is inside a solver. Main thread only."""
    r, w = socket.socketpair()
    r.setblocking(False)
    w.setblocking(False)
    old_fd = signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda signum, frame: on_signal(signal.Signals(signum).name))
    try:
        yield r.fileno()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        signal.set_wakeup_fd(old_fd)
        r.close()
        w.close()


class _Interrupt:
    """A signal before the plant exists is remembered, then passed on."""

    def __init__(self) -> None:
        self.plant: RigPlant | None = None
        self.pending: str | None = None

    def __call__(self, name: str) -> None:
        if self.plant is not None:
            self.plant.interrupt(name)
        else:
            self.pending = name


def run_live(
    config: str | Path | RigConfig,
    *,
    out_dir: Path | None = None,
    seed: int = 0,
    overrides: Sequence[str] = (),
    progress: Callable[[str, float], None] | None = None,
    handle_signals: bool = True,
) -> Any:
    """Run the rig's mission live; the :class:`~tubeherd.runner.MissionResult`.

    Bad input (the config, the key, a robot that does not answer, the camera) raises
    InputError before anything is written; once running, a fault ends the mission
    with both robots stopped and the reason in the log and summary."""
    from tubeherd.control.stages import default_stages
    from tubeherd.runner import run_mission

    cfg = config if isinstance(config, RigConfig) else load_rig(config)
    scenario = rig_scenario(cfg, overrides)
    handler = _Interrupt()
    ctx = stop_signals(handler) if handle_signals else _no_signals()
    old_switch = sys.getswitchinterval()
    with ctx as wakeup_fd:
        plant = make_rig_plant(cfg, scenario, wakeup_fd)
        with plant:
            # The robots and the camera first (bad input fails in a second), then the
            # controllers (seconds of CasADi), then the clock.
            plant.connect()
            stages = default_stages(scenario)
            handler.plant = plant
            if handler.pending:  # nothing moved yet: the robots had hellos only
                raise KeyboardInterrupt
            # The clock thread wakes within 1 ms of its tick even while the controller's
            # Python code holds the interpreter (the default switch interval is 5 ms).
            sys.setswitchinterval(0.001)
            try:
                return run_mission(
                    scenario,
                    plant=plant,
                    stages=[PlanAhead(c, plant) for c in stages],
                    seed=seed,
                    out_dir=out_dir,
                    progress=progress,
                    scenario_path=str(cfg.scenario),
                )
            finally:
                sys.setswitchinterval(old_switch)


@contextmanager
def _no_signals() -> Iterator[None]:
    yield None
