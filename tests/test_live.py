"""The live stack end to end on loopback: ``tubeherd robot-sim`` (a subprocess, the
MuJoCo world in real time behind the protocol) and ``tubeherd live``. Every process is
bounded in time (``--duration``, timeouts) and talks to 127.0.0.1 only.

Timing is asserted only with generous tolerances that still prove the behaviour (the
machine is shared); ``tubeherd bench live`` measures the figures."""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import time
from pathlib import Path

import pytest
import yaml

from tubeherd.cli import main
from tubeherd.plants.hardware.links import UdpLink
from tubeherd.plants.hardware.standin import StandInProcess, live_args, rehearsal_rig, spawn_live
from tubeherd.runner import read_log

# realtime: `make test` runs these alone after the rest. Beside the other worker's tests
# the controller's solves overran their 0.15 s period in 121 of 185 answers, and the
# demo's transport dead-locked (a clean clone, 2026-12-17; 1-4 late answers alone).
pytestmark = [pytest.mark.slow, pytest.mark.realtime]

#: Tolerance of the stand-in's stop times on a loaded machine, s (its physics steps
#: are 5 ms; the processes share two cores with other work).
LOAD_TOLERANCE = 0.06


def tolerance(end: dict) -> float:
    """How late the stand-in's stop may be: the load tolerance, or more when its loop
    itself ran later than that behind the clock (its end record says by how much)."""
    return max(LOAD_TOLERANCE, end["max_lag_s"] + 0.01)


def make_rig(tmp: Path, **live) -> Path:
    return rehearsal_rig(tmp, **live)


def wait_for(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def StandIn(rig: Path, tmp: Path, duration: float = 60, *args: str, key_file=None):  # noqa: N802
    """``tubeherd robot-sim`` for the rig (with another key file if given)."""
    cfg = rig
    if key_file is not None:
        data = yaml.safe_load(rig.read_text())
        data["key_file"] = str(key_file)
        cfg = tmp / "rig-other-key.yaml"
        cfg.write_text(yaml.safe_dump(data))
    return StandInProcess(cfg, tmp / f"events-{time.monotonic_ns()}.jsonl", duration, *args)


def steps_logged(out: Path) -> int:
    log = out / "run.jsonl"
    return log.read_text().count('"type":"step"') if log.exists() else 0


def test_watchdog_stops_a_robot_one_lifetime_after_the_last_command(tmp_path):
    rig = make_rig(tmp_path)
    sim = StandIn(rig, tmp_path, duration=20)
    cfg = yaml.safe_load(rig.read_text())
    key = bytes.fromhex((tmp_path / "rig.key").read_text().strip())
    link = UdpLink(
        key, {r["id"]: (r["host"], r["port"]) for r in cfg["link"]["robots"]}, lifetime=0.3
    )
    try:
        link.open(3.0)
        for k in range(20):  # 1 s of commands at 20 Hz
            if k:
                time.sleep(0.05)
            link.send(1, 0.08, 0.0)
            link.send(2, 0.0, 0.2)
            last = time.monotonic()
        time.sleep(1.0)
    finally:
        link.close()
    end = sim.stop()
    dogs = {e["robot"]: e for e in sim.events("watchdog")}
    assert set(dogs) == {1, 2}
    for r, e in dogs.items():
        assert e["deadline"] - e["last_accept"] == pytest.approx(0.3, abs=1e-6)
        stop = e["mono"] - last
        # The step that would pass the lifetime runs stopped: 0.295-0.300 s after the
        # last command's arrival (sent at `last`, < 1 ms on loopback), plus load.
        assert 0.29 <= stop <= 0.3 + tolerance(end), (r, stop)
    still = {e["robot"] for e in sim.events("standstill")}
    assert 1 in still  # robot 1 drove and came to rest
    assert max(end["speeds"]) < 0.005
    assert end["counters"]["1"]["accepted"] == 20


def test_live_demo_delivers_on_loopback_like_the_simulated_run(tmp_path):
    from tubeherd.runner import run_mission
    from tubeherd.scenario import load_scenario

    sim_run = run_mission(load_scenario("demo"), seed=0).summary
    rig = make_rig(tmp_path)
    sim = StandIn(rig, tmp_path, duration=90)
    out = tmp_path / "live"
    try:
        rc = main(live_args(rig, out, "--set", "simulation.time_limit=40"))
    finally:
        end = sim.stop()
    s = json.loads((out / "summary.json").read_text())
    assert rc == 0 and s["success"] and s["outcome"] == "delivered", s["reason"]
    assert all(end["objects_in_receptacle"]), "the stand-in's world has the object delivered"
    assert s["ground_truth"] is False
    # The bench holds them to 20 %. Here each stage takes from half to twice the
    # simulated run's time, plus 10 periods: 1-4 answers a run come a period late, and
    # the robots then follow the previous plan. On a quiet machine (2026-12-17) 11 of 12
    # runs took 7.65-8.7 s of transport against 7.5 s, and 1 failed the old bound of
    # half plus 1.5 s, as CI's did with 11.25 s; with a sweep beside the suite's 2
    # workers, late answers added 1.5 s to the demo's 2.25 s enveloping.
    for stage in ("envelop_s", "transport_s"):
        t_sim = sim_run["times"][stage]
        assert 0.5 * t_sim - 1.5 <= s["times"][stage] <= 2.0 * t_sim + 1.5, (stage, t_sim)
    lv = s["live"]
    assert lv["periods"] >= s["times"]["total_s"] / 0.15 - 2
    assert lv["missed_periods"] <= 0.05 * lv["periods"]
    assert lv["answers_on_time"] + lv["answers_late"] == len(read_log(out / "run.jsonl")[1]) - 1
    assert lv["link"]["refused"] == 0 and lv["robots"]["1"]["counters"]["accepted"] > 100
    rejected = {k: v for k, v in end["counters"]["1"].items() if k not in ("accepted",)}
    assert sum(rejected.values()) == 0, rejected
    # The log is a run log like a simulated one: replay draws it.
    header, steps, last = read_log(out / "run.jsonl")
    assert last is not None and last["summary"]["outcome"] == "delivered" and len(steps) > 30
    assert main(["replay", str(out)]) == 0
    assert all(
        (out / f).stat().st_size > 1000 for f in ("snapshots.png", "timeseries.png", "run.gif")
    )


def _start_live(tmp_path, *sim_args):
    rig = make_rig(tmp_path)
    sim = StandIn(rig, tmp_path, 90, *sim_args)
    out = tmp_path / "live"
    proc = spawn_live(rig, out)
    try:
        wait_for(
            lambda: {e["robot"] for e in sim.events("moving")} == {1, 2} and steps_logged(out) >= 8,
            60,
            "the robots moving",
        )
    except AssertionError:
        proc.kill()
        sim.stop()
        raise AssertionError(proc.stderr.read()) from None
    return sim, proc, out


def test_sigint_stops_both_robots_and_writes_the_reason(tmp_path):
    sim, proc, out = _start_live(tmp_path)
    t_sig = time.monotonic()
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(timeout=30)
    end = sim.stop()
    assert rc == 130, proc.stderr.read()
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "interrupted" and "SIGINT" in s["reason"]
    stops = {}
    for e in sim.events("stop"):
        if e["mono"] >= t_sig:
            stops.setdefault(e["robot"], e["mono"] - t_sig)
    assert set(stops) == {1, 2}
    assert max(stops.values()) < 0.25, stops  # sent by the clock thread at once
    assert not [e for e in sim.events("watchdog") if e["mono"] >= t_sig]  # stopped, not timed out
    assert max(end["speeds"]) < 0.005
    assert read_log(out / "run.jsonl")[2]["summary"]["outcome"] == "interrupted"


def test_a_killed_controller_leaves_the_robots_to_their_watchdogs(tmp_path):
    sim, proc, out = _start_live(tmp_path)
    t_kill = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    time.sleep(0.8)
    end = sim.stop()
    dogs = {}
    for e in sim.events("watchdog"):
        if e["mono"] >= t_kill - 0.01:
            dogs.setdefault(e["robot"], e["mono"] - t_kill)
    assert set(dogs) == {1, 2}, sim.events()[-5:]
    assert max(dogs.values()) <= 0.3 + tolerance(end), dogs
    assert max(end["speeds"]) < 0.005
    assert read_log(out / "run.jsonl")[2] is None  # killed: no end record, the log still reads


def test_a_stale_camera_stops_the_mission_with_its_reason(tmp_path):
    rig = make_rig(tmp_path)
    sim = StandIn(rig, tmp_path, 60, "--camera-stops-after", "6")
    out = tmp_path / "live"
    try:
        rc = main(live_args(rig, out))
        time.sleep(0.5)  # the robots brake (the stand-in ends at once on SIGTERM)
    finally:
        end = sim.stop()
    s = json.loads((out / "summary.json").read_text())
    assert rc == 1 and s["outcome"] == "stale_observation", s["reason"]
    assert "camera at 127.0.0.1" in s["reason"] and "both robots stopped" in s["reason"]
    quiet = sim.events("camera_quiet")[0]["mono"]
    assert {e["robot"] for e in sim.events("stop") if e["mono"] > quiet} == {1, 2}
    assert {e["robot"] for e in sim.events("standstill") if e["mono"] > quiet} == {1, 2}
    assert max(end["speeds"]) < 0.005


# ------------------------------------------------------------------ bad input


def test_bad_input_exits_2_naming_the_problem(tmp_path, capsys):
    rig = make_rig(tmp_path)
    # nothing listens on the robots' ports
    assert main(["live", str(rig), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "robot 1 at 127.0.0.1:" in err and "nothing listens" in err and "Traceback" not in err
    # a missing key file
    data = yaml.safe_load(rig.read_text())
    data["key_file"] = "gone.key"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert main(["live", str(bad), "--out", str(tmp_path / "o1")]) == 2
    assert f"key file {tmp_path / 'gone.key'}: not found" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists()
    # an unknown key, a bad address
    data = yaml.safe_load(rig.read_text())
    data["link"]["robots"][0]["host"] = "robot-one"
    data["speed"] = 3
    bad.write_text(yaml.safe_dump(data))
    assert main(["live", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "speed: unknown key" in err
    assert "link.robots.0.host = 'robot-one': Value error, must be an IPv4 address" in err
    # the stand-in refuses to listen off loopback
    data = yaml.safe_load(rig.read_text())
    data["link"]["robots"][0]["host"] = "192.168.4.11"
    bad.write_text(yaml.safe_dump(data))
    assert main(["robot-sim", str(bad), "--duration", "1", "--quiet"]) == 2
    assert "robot-sim listens on loopback only" in capsys.readouterr().err


def test_a_robot_that_never_answers_is_named(tmp_path, capsys):
    rig = make_rig(tmp_path)
    cfg = yaml.safe_load(rig.read_text())
    socks = []
    for r in cfg["link"]["robots"]:  # bound, so not refused, but silent
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", r["port"]))
        socks.append(s)
    try:
        assert main(["live", str(rig), "--quiet", "--out", str(tmp_path / "o")]) == 2
    finally:
        for s in socks:
            s.close()
    err = capsys.readouterr().err
    assert "robot 1 at 127.0.0.1:" in err and "never answered (no status within 3 s)" in err
    assert not (tmp_path / "o").exists()


def test_a_key_that_does_not_match_is_named(tmp_path, capsys):
    rig = make_rig(tmp_path)
    other = tmp_path / "other.key"
    other.write_text(secrets.token_hex(32))
    sim = StandIn(rig, tmp_path, 20, key_file=other)
    try:
        assert main(["live", str(rig), "--quiet", "--out", str(tmp_path / "o")]) == 2
    finally:
        end = sim.stop()
    err = capsys.readouterr().err
    assert f"the key in {tmp_path / 'rig.key'} does not match the robot's key" in err
    assert end["counters"]["1"]["accepted"] == 0 and end["counters"]["1"]["unauthenticated"] > 0


def test_robot_sim_serves_both_robots_on_one_serial_radio(tmp_path):
    """robot-sim on a pseudo-terminal (as a USB radio), the host's SerialLink through
    pyserial: the handshake, commands that move both robots, their stop."""
    pytest.importorskip("serial")
    from tubeherd.plants.hardware.links import SerialLink

    rig = make_rig(tmp_path)
    sim = StandIn(rig, tmp_path, 20, "--serial-pty")
    path = sim.events("ready")[0]["serial"]
    key = bytes.fromhex((tmp_path / "rig.key").read_text().strip())
    link = SerialLink(key, (1, 2), path)
    try:
        link.open(3.0)
        for k in range(10):
            if k:
                time.sleep(0.05)
            link.send(1, 0.1, 0.0)
            link.send(2, 0.1, 0.0)
        wait_for(lambda: {e["robot"] for e in sim.events("moving")} == {1, 2}, 5, "both moving")
        link.stop_all()
        time.sleep(0.4)
    finally:
        link.close()
    end = sim.stop()
    assert {e["robot"] for e in sim.events("stop")} == {1, 2}
    for r in ("1", "2"):
        assert end["counters"][r]["accepted"] >= 10
        assert end["counters"][r]["foreign"] == 0  # each frame went to its robot only
    assert max(end["speeds"]) < 0.005
