"""``tubeherd bench live``: the live stack against ``tubeherd robot-sim`` on this
machine (loopback only), with its baseline, the simulated run, measured in the same
run because the machine is shared and noisy.

1. The demo simulated (``run_mission``): the baseline stage times.
2. The demo through ``tubeherd live`` against robot-sim: delivered, the stage times
   against the baseline, the latency from the observation's tick to the command sent
   (p50, p95, max; and beyond the solve), missed periods.
3. The same with 10 % packet loss and 50 ms of jitter each way.
4. The controller killed (SIGKILL) while the robots move, ``--runs`` times: when each
   robot stopped after the kill (its watchdog, in the stand-in).
5. 10,000 hostile packets at a robot over UDP: each rejected and counted by kind,
   none moves it.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from tubeherd.errors import InputError

WAIT = threading.Event()


def run(args: argparse.Namespace) -> dict[str, Any]:
    return bench_live(runs=min(args.runs, 10), quiet=args.json, seed=0)


def _say(quiet: bool, *lines: str) -> None:
    if not quiet:
        for line in lines:
            print(line, flush=True)


def _pct(d: dict[str, Any]) -> str:
    return f"p50 {d['p50']:.1f} ms, p95 {d['p95']:.1f} ms, max {d['max']:.1f} ms"


def _live_run(folder: Path, seed: int, *sim_args: str) -> dict[str, Any]:
    from tubeherd.plants.hardware.live import run_live
    from tubeherd.plants.hardware.standin import StandInProcess, rehearsal_rig

    rig = rehearsal_rig(folder)
    sim = StandInProcess(rig, folder / "events.jsonl", 120, "--seed", str(seed), *sim_args)
    try:
        result = run_live(rig, out_dir=folder / "live", overrides=["simulation.time_limit=60"])
    finally:
        WAIT.wait(0.5)
        end = sim.stop()
    s = result.summary
    return {
        "delivered": bool(s["success"]),
        "outcome": s["outcome"],
        "reason": s["reason"],
        "times": {k: s["times"][k] for k in ("envelop_s", "transport_s", "total_s")},
        "solver_ms": {k: s["solver"][k] for k in ("median_ms", "p95_ms", "max_ms")},
        "live": s["live"],
        "standin": {
            "objects_in_receptacle": end["objects_in_receptacle"],
            "counters": end["counters"],
            "network": end["network"],
            "max_lag_ms": 1e3 * end["max_lag_s"],
            "watchdog_stops": len(sim.events("watchdog")),
        },
    }


def _kill_trial(folder: Path, seed: int) -> dict[str, Any]:
    from tubeherd.plants.hardware.standin import StandInProcess, rehearsal_rig, spawn_live

    rig = rehearsal_rig(folder)
    sim = StandInProcess(rig, folder / "events.jsonl", 120, "--seed", str(seed))
    out = folder / "live"
    proc = spawn_live(rig, out)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            moving = {e["robot"] for e in sim.events("moving")}
            log = out / "run.jsonl"
            if moving == {1, 2} and log.exists() and log.read_text().count('"type":"step"') >= 12:
                break
            if proc.poll() is not None:
                raise RuntimeError(f"tubeherd live ended early: {proc.stderr.read()[-300:]}")
            WAIT.wait(0.05)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        WAIT.wait(1.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        sim.stop()
    stop = {}
    for e in sim.events("watchdog"):
        if e["mono"] >= t_kill - 0.01:
            stop.setdefault(e["robot"], e["mono"] - t_kill)
    still = {}
    for e in sim.events("standstill"):
        if e["mono"] >= t_kill:
            still.setdefault(e["robot"], e["mono"] - t_kill)
    return {"stop_s": stop, "standstill_s": still}


def _fuzz(folder: Path, n: int, seed: int) -> dict[str, Any]:
    import yaml

    from tubeherd.plants.hardware.fuzz import fuzz_packets
    from tubeherd.plants.hardware.links import UdpLink
    from tubeherd.plants.hardware.protocol import (
        WireCommand,
        encode_command,
        load_key,
    )
    from tubeherd.plants.hardware.standin import StandInProcess, rehearsal_rig

    rig = rehearsal_rig(folder)
    cfg = yaml.safe_load(rig.read_text())
    key = load_key(folder / "rig.key")
    port = cfg["link"]["robots"][0]["port"]
    sim = StandInProcess(rig, folder / "events.jsonl", 120, "--seed", str(seed))
    link = UdpLink(key, {r["id"]: ("127.0.0.1", r["port"]) for r in cfg["link"]["robots"]})
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        link.open(3.0)
        session = link.session(1)
        captured = []
        seq = time.time_ns() // 1000 + 10**9
        for k in range(200):  # valid commands at rest, recorded by the "attacker"
            t_us = int(time.monotonic() * 1e6)
            p = encode_command(key, WireCommand(1, seq + k, session, t_us, 0.0, 0.0))
            sock.sendto(p, ("127.0.0.1", port))
            captured.append(p)
            WAIT.wait(0.002)
        WAIT.wait(0.5)
        old = [encode_command(key, WireCommand(1, 1, session ^ 0xA5A5, 0, 0.1, 0.0))]
        packets = fuzz_packets(key, 1, captured, old, n, seed)
        t0 = time.monotonic()
        for i, (_, _, p) in enumerate(packets):
            sock.sendto(p, ("127.0.0.1", port))
            if i % 100 == 99:
                WAIT.wait(0.01)  # paced: the stand-in's socket buffer never overflows
        send_s = time.monotonic() - t0
        WAIT.wait(0.5)
        link.open(3.0)  # a hello: the robot's counters come back in its status
        after = link.status(1).counters
    finally:
        sock.close()
        link.close()
        end = sim.stop()
    expected: dict[str, int] = {}
    for _, verdict, _ in packets:
        expected[verdict.name.lower()] = expected.get(verdict.name.lower(), 0) + 1
    counted = dict(after)
    counted["accepted"] -= len(captured)  # the recorded commands were accepted before
    rejected = sum(v for k, v in counted.items() if k != "accepted")
    return {
        "packets": n,
        "sent_in_s": send_s,
        "expected_by_kind": expected,
        "counted_by_kind": {k: v for k, v in counted.items() if v},
        "rejected": rejected,
        "accepted": counted["accepted"],
        "captured_accepted": after["accepted"],
        "robot_moved": bool(sim.events("moving")),
        "final_speeds": end["speeds"],
    }


def bench_live(runs: int = 3, quiet: bool = False, seed: int = 0) -> dict[str, Any]:
    """The figures of the real-robot targets (see the module's docstring)."""
    from tubeherd.runner import run_mission
    from tubeherd.scenario import load_scenario

    if runs < 1:
        raise InputError(f"--runs {runs}: must be at least 1")
    _say(
        quiet,
        "live benchmark: tubeherd live against tubeherd robot-sim on loopback (shared machine)",
    )
    base = run_mission(load_scenario("demo"), seed=seed).summary
    bt = base["times"]
    _say(
        quiet,
        f"  simulated demo (baseline): envelop {bt['envelop_s']:.2f} s, transport {bt['transport_s']:.2f} s; "
        f"solves median {base['solver']['median_ms']:.0f} ms, max {base['solver']['max_ms']:.0f} ms",
    )
    out: dict[str, Any] = {
        "baseline": {
            "times": {k: bt[k] for k in ("envelop_s", "transport_s", "total_s")},
            "outcome": base["outcome"],
        }
    }
    with tempfile.TemporaryDirectory(prefix="tubeherd-bench-live-") as tmp:
        tmp_p = Path(tmp)
        for name, args in (
            ("nominal", ()),
            ("loss10_jitter50", ("--loss", "0.1", "--jitter", "0.05")),
        ):
            r = _live_run(tmp_p / name, seed, *args)
            r["stage_time_ratio"] = {
                k: r["times"][k] / bt[k] if bt[k] else None for k in ("envelop_s", "transport_s")
            }
            out[name] = r
            lv = r["live"]
            _say(
                quiet,
                f"  live, {name}: {r['outcome']} ({'delivered' if r['delivered'] else r['reason']}); "
                f"envelop {r['times']['envelop_s']:.2f} s ({100 * (r['stage_time_ratio']['envelop_s'] - 1):+.0f} %), "
                f"transport {r['times']['transport_s']:.2f} s ({100 * (r['stage_time_ratio']['transport_s'] - 1):+.0f} %)",
                f"    {lv['periods']} periods, {lv['missed_periods']} missed; tick to command {_pct(lv['latency_ms'])}",
                f"    beyond the solve {_pct(lv['latency_beyond_solve_ms'])}; {lv['answers_late']} of "
                f"{lv['answers_late'] + lv['answers_on_time']} answers late (solve overran its period: the plan went out on time)",
                f"    tick lateness {_pct(lv['tick_lateness_ms'])}; frame age at tick {_pct(lv['observation_age_ms'])}",
                f"    stand-in: packets lost in/out {r['standin']['network']['in_lost']}/{r['standin']['network']['out_lost']}, "
                f"watchdog stops {r['standin']['watchdog_stops']}, robot 1 rejected {sum(v for k, v in r['standin']['counters']['1'].items() if k != 'accepted')} "
                f"({', '.join(f'{k} {v}' for k, v in r['standin']['counters']['1'].items() if v and k != 'accepted') or 'none'})",
            )
        kills = [_kill_trial(tmp_p / f"kill{i}", seed + i) for i in range(runs)]
        stops = [v for k in kills for v in k["stop_s"].values()]
        still = [v for k in kills for v in k["standstill_s"].values()]
        out["sigkill"] = {
            "trials": kills,
            "stop_s_max": max(stops) if stops else None,
            "stop_s_min": min(stops) if stops else None,
            "standstill_s_max": max(still) if still else None,
            "robots_stopped": len(stops),
            "robots_expected": 2 * runs,
        }
        _say(
            quiet,
            f"  SIGKILL of tubeherd live, {runs} trials: {len(stops)}/{2 * runs} robots stopped by their watchdogs "
            f"{min(stops):.3f}-{max(stops):.3f} s after the kill (lifetime 0.3 s), at rest by {max(still):.3f} s"
            if stops
            else f"  SIGKILL: no watchdog stop recorded ({kills})",
        )
        fz = _fuzz(tmp_p / "fuzz", 10_000, seed)
        out["fuzz"] = fz
        _say(
            quiet,
            f"  fuzzing over UDP: {fz['packets']} packets, {fz['rejected']} rejected and counted, "
            f"{fz['accepted']} accepted, robot moved: {fz['robot_moved']}",
            f"    counted: {', '.join(f'{k} {v}' for k, v in sorted(fz['counted_by_kind'].items()))}",
            f"    expected: {', '.join(f'{k} {v}' for k, v in sorted(fz['expected_by_kind'].items()))}",
        )
    return out
