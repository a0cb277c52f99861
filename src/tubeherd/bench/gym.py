"""``tubeherd bench gym``: the Gymnasium environment's speed, the MCAP export's and the
live view's cost.

Every figure has its baseline timed in the same run (the machine is shared and noisy):

- environment steps per second and real-time factor, one process, the ideal
  observation, under the scripted drive of ``bench world`` and under a random policy
  (resets included), beside the bare world (``World.step`` + ``observe``) under the same
  commands;
- a vector environment of 2 workers (sync and async) against one environment;
- the MCAP export of a 300 s run log (a mission whose enveloping never completes, so the
  MPC plans for the whole time limit);
- the live view's share of a run's wall time: the demo mission with and without it,
  alternated, a WebSocket viewer (a process of its own, as Foxglove is) subscribed to
  every channel, and the time spent in the live view's observer itself.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.errors import InputError

_ID = "tubeherd.envs:tubeherd/TubeHerd-v0"


def run(args: argparse.Namespace) -> dict[str, Any]:
    try:
        import foxglove  # noqa: F401
        import gymnasium  # noqa: F401
    except ImportError:
        raise InputError("bench gym needs the extras: pip install 'tubeherd[ecosystem]'") from None
    return bench_gym(args.runs, args.seconds, quiet=args.json)


def _env_rate(env: Any, steps: int, policy: str, seed: int) -> tuple[float, float]:
    """(steps/s, real-time factor) of ``steps`` environment steps."""
    from tubeherd.plants.sim.drive import scripted_command

    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    done, sim = 0, 0.0
    t0 = time.perf_counter()
    while done < steps:
        if policy == "scripted":
            u = scripted_command(env.unwrapped.observation.t)
        else:
            u = rng.uniform(env.action_space.low, env.action_space.high)
        _, _, term, trunc, info = env.step(u)
        done += 1
        sim += env.unwrapped.scenario.simulation.control_period
        if term or trunc:
            env.reset(seed=int(rng.integers(2**31 - 1)))
    wall = time.perf_counter() - t0
    return done / wall, sim / wall


def _world_rate(world: Any, steps: int, seed: int) -> tuple[float, float]:
    from tubeherd.plants.sim.drive import scripted_command

    obs = world.reset(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs = world.step(scripted_command(obs.t))
    wall = time.perf_counter() - t0
    return steps / wall, steps * world.control_period / wall


def _vector_rate(mode: str, steps: int) -> float:
    """Environment steps per second (all workers together) of a vector environment of 2
    workers (``mode`` sync or async), or of one environment (``mode`` one), all driving
    slowly ahead."""
    import gymnasium as gym

    n = 1 if mode == "one" else 2
    if mode == "one":
        vec = gym.make(_ID, scenario="demo")
        vec.reset(seed=0)
    else:
        vec = gym.make_vec(_ID, num_envs=n, vectorization_mode=mode, scenario="demo")
        vec.reset(seed=list(range(n)))
    u = np.array([0.05, 0.0, 0.05, 0.0]) if n == 1 else np.tile([0.05, 0.0, 0.05, 0.0], (n, 1))
    try:
        vec.step(u)  # warm
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = vec.step(u)
            if n == 1 and (term or trunc):  # as a vector environment's autoreset does
                vec.reset()
        return n * steps / (time.perf_counter() - t0)
    finally:
        vec.close()


def _long_log(folder: Path, seconds: float) -> Path:
    """A run log of the demo ``seconds`` long: enveloping that never completes, the MPC
    planning all the time."""
    from tubeherd.runner import run_mission
    from tubeherd.scenario import apply_overrides, parse_scenario, read_yaml, resolve_scenario

    data = apply_overrides(
        read_yaml(resolve_scenario("demo")),
        ["controller.envelop.done_distance=1e-9", f"simulation.time_limit={seconds}"],
    )
    run_mission(parse_scenario(data, "demo (300 s)"), out_dir=folder, until="envelop")
    return folder / "run.jsonl"


class Viewer(threading.Thread):
    """A Foxglove WebSocket client on loopback: it subscribes to every channel the live
    view advertises and counts the messages per topic, and the server's time messages.
    Bounded: it stops on :meth:`close` or after ``limit`` s."""

    def __init__(self, url: str, limit: float = 120.0) -> None:
        super().__init__(daemon=True)
        from websockets.sync.client import connect

        from tubeherd.viz.scene3d import TOPICS

        self._exit = contextlib.ExitStack()
        self.ws = self._exit.enter_context(
            connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5, close_timeout=2)
        )
        self.topics: dict[int, str] = {}  # channel id -> topic
        deadline = time.monotonic() + 5
        while len(self.topics) < len(TOPICS) and time.monotonic() < deadline:
            msg = json.loads(self.ws.recv(timeout=5))
            if msg["op"] == "advertise":
                self.topics.update({c["id"]: c["topic"] for c in msg["channels"]})
        self._subs = dict(enumerate(self.topics, start=1))  # subscription id -> channel id
        subscribe = [{"id": i, "channelId": c} for i, c in self._subs.items()]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscribe}))
        self.counts: dict[str, int] = {}
        self.times = 0
        self._halt = threading.Event()
        self._deadline = time.monotonic() + limit
        self.start()

    @property
    def received(self) -> int:
        """Messages received on the subscriptions."""
        return sum(self.counts.values())

    def run(self) -> None:
        while not self._halt.is_set() and time.monotonic() < self._deadline:
            try:
                m = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:
                return
            if isinstance(m, bytes) and m[:1] == b"\x01":  # message data: op, subscription, ...
                topic = self.topics[self._subs[int.from_bytes(m[1:5], "little")]]
                self.counts[topic] = self.counts.get(topic, 0) + 1
            elif isinstance(m, bytes) and m[:1] == b"\x02":  # the server's time
                self.times += 1

    def wait_for(self, topic: str, n: int, timeout: float = 10.0) -> bool:
        """Wait up to ``timeout`` s until ``n`` messages of ``topic`` have come."""
        deadline = time.monotonic() + timeout
        while self.counts.get(topic, 0) < n and time.monotonic() < deadline:
            self._halt.wait(0.05)
        return self.counts.get(topic, 0) >= n

    def close(self) -> None:
        self._halt.set()
        self.join(5)
        self._exit.close()


def _viewer_process(url: str, ready: Any, done: Any, out: Any) -> None:
    """A :class:`Viewer` in a process of its own (as Foxglove is): subscribes, then counts
    until ``done`` is set (at most 120 s), and puts the count in ``out``."""
    viewer = Viewer(url)
    ready.set()
    done.wait(120)
    viewer.close()
    out.put(viewer.received)


def _live_overhead(runs: int) -> dict[str, Any]:
    from tubeherd.runner import run_mission
    from tubeherd.scenario import load_scenario
    from tubeherd.viz.live import LiveView

    sc = load_scenario("demo")
    plain, live, inside, received = [], [], [], []
    try:
        import websockets  # noqa: F401

        viewer = True
    except ImportError:
        viewer = False
    run_mission(sc)  # warm: the first run pays for imports and caches
    for _ in range(runs):
        t0 = time.perf_counter()
        run_mission(sc)
        plain.append(time.perf_counter() - t0)
        with LiveView(0) as view:
            if viewer:
                ctx = multiprocessing.get_context("spawn")
                ready, done, out = ctx.Event(), ctx.Event(), ctx.Queue()
                client = ctx.Process(target=_viewer_process, args=(view.url, ready, done, out))
                client.start()
                ready.wait(60)
                view.wait_for_viewer(5)
            spent = [0.0]

            def observer(rec: dict[str, Any], view: LiveView = view, spent: list = spent) -> None:
                t = time.perf_counter()
                view(rec)
                spent[0] += time.perf_counter() - t

            t0 = time.perf_counter()
            run_mission(sc, observer=observer)
            live.append(time.perf_counter() - t0)
            inside.append(spent[0] / live[-1])
            if viewer:
                done.set()
                received.append(out.get(timeout=60))
                client.join(30)
    p, q = statistics.median(plain), statistics.median(live)
    return {
        "runs": runs,
        "viewer": viewer,
        "wall_s_without": p,
        "wall_s_with": q,
        "overhead_fraction": q / p - 1.0,
        "observer_fraction": statistics.median(inside),
        "messages_received": received,
    }


def bench_gym(
    runs: int = 5, seconds: float = 15.0, quiet: bool = False, export_run_s: float = 300.0
) -> dict[str, Any]:
    """The figures of the module; ``runs`` repetitions of ``seconds`` simulated each, and
    the export of a run ``export_run_s`` long."""
    import gymnasium as gym

    from tubeherd.plants import make_plant
    from tubeherd.scenario import load_scenario
    from tubeherd.viz.mcap_export import export_mcap, mcap_summary

    sc = load_scenario("demo")
    steps = max(1, round(seconds / sc.simulation.control_period))
    env = gym.make(_ID, scenario="demo")
    world = make_plant(sc)
    _env_rate(env, 5, "scripted", 0)  # warm
    scripted, random_, bare = [], [], []
    for r in range(runs):
        scripted.append(_env_rate(env, steps, "scripted", r))
        random_.append(_env_rate(env, steps, "random", r))
        bare.append(_world_rate(world, steps, r))
    world.close()
    single = statistics.median(s for s, _ in scripted)
    vec_steps = max(20, steps // 2)
    env.close()
    vec = {mode: _vector_rate(mode, vec_steps) for mode in ("sync", "async")}
    one = _vector_rate("one", vec_steps)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        log = _long_log(Path(tmp) / "long", export_run_s)
        make_s = time.perf_counter() - t0
        times, report = [], None
        for _ in range(max(1, min(runs, 3))):
            report = export_mcap(log, Path(tmp) / "long.mcap")
            times.append(report.seconds)
        summary = mcap_summary(Path(tmp) / "long.mcap")
        log_mb = log.stat().st_size / 1e6
    live = _live_overhead(max(1, min(runs, 5)))

    med = statistics.median
    result = {
        "scenario": sc.name,
        "cores": len(os.sched_getaffinity(0)),
        "steps_per_run": steps,
        "env_steps_per_s": single,
        "env_real_time_factor": med(x for _, x in scripted),
        "env_real_time_factor_random_policy": med(x for _, x in random_),
        "env_steps_per_s_random_policy": med(s for s, _ in random_),
        "world_steps_per_s": med(s for s, _ in bare),
        "world_real_time_factor": med(x for _, x in bare),
        "env_overhead_fraction": med(s for s, _ in bare) / single - 1.0,
        "vector_steps_per_s": vec,
        "vector_one_env_steps_per_s": one,
        "vector_scaling": {m: v / one for m, v in vec.items()},
        "mcap_export_s": med(times),
        "mcap_run_s": summary["end_s"],
        "mcap_messages": summary["messages"],
        "mcap_mb": report.bytes / 1e6,
        "mcap_log_mb": log_mb,
        "mcap_log_made_in_s": make_s,
        "live_view": live,
    }
    if not quiet:
        _print(result)
    return result


def _print(r: dict[str, Any]) -> None:
    print(
        f"gym benchmark: {r['scenario']}, {r['steps_per_run']} steps a run, ideal observation, "
        f"{r['cores']} core(s) available"
    )
    print(
        f"  env.step (scripted drive) : {r['env_steps_per_s']:7.1f} steps/s, "
        f"{r['env_real_time_factor']:5.1f}x real time"
    )
    print(
        f"  env.step (random policy)  : {r['env_steps_per_s_random_policy']:7.1f} steps/s, "
        f"{r['env_real_time_factor_random_policy']:5.1f}x real time (resets included)"
    )
    print(
        f"  bare world (same drive)   : {r['world_steps_per_s']:7.1f} steps/s, "
        f"{r['world_real_time_factor']:5.1f}x real time (baseline, same run)"
    )
    print(
        f"  environment overhead      : {100 * r['env_overhead_fraction']:5.1f} % of the world's step"
    )
    v, s = r["vector_steps_per_s"], r["vector_scaling"]
    print(
        f"  vector env, 2 workers     : sync {v['sync']:.1f} steps/s ({s['sync']:.2f}x), "
        f"async {v['async']:.1f} steps/s ({s['async']:.2f}x one env's "
        f"{r['vector_one_env_steps_per_s']:.1f})"
    )
    print(
        f"  MCAP export               : {r['mcap_run_s']:.0f} s run, {r['mcap_messages']} messages, "
        f"{r['mcap_mb']:.1f} MB (log {r['mcap_log_mb']:.1f} MB) in {r['mcap_export_s']:.2f} s"
    )
    lv = r["live_view"]
    print(
        f"  live view                 : demo run {lv['wall_s_without']:.2f} s without, "
        f"{lv['wall_s_with']:.2f} s with ({100 * lv['overhead_fraction']:+.1f} %); "
        f"{100 * lv['observer_fraction']:.1f} % of the run spent publishing"
        + (f"; the viewer received {lv['messages_received']}" if lv["viewer"] else "; no viewer")
    )
