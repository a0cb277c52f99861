"""MCAP export and the live view: the file read back with the ``mcap`` reader (every
channel, every count, decoded contents), camera frames, bad input, and a real WebSocket
client on loopback receiving the live channels during a short run."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image

from tubeherd.bench.gym import Viewer
from tubeherd.cli import main
from tubeherd.runner import read_log, run_mission
from tubeherd.scenario import load_scenario
from tubeherd.viz.live import LiveView
from tubeherd.viz.mcap_export import mcap_summary

SCENE = {"/scene", "/robots", "/tube", "/object", "/plan", "/tf", "/metrics", "/events"}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    run_mission(load_scenario("demo"), out_dir=out)
    return out


def _messages(path, topics=None):
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out = []
        for schema, channel, message in reader.iter_messages(topics=topics):
            if channel.message_encoding == "json":
                out.append((channel.topic, message.log_time, json.loads(message.data)))
            else:
                decoder = DecoderFactory().decoder_for(channel.message_encoding, schema)
                out.append((channel.topic, message.log_time, decoder(message.data)))
        return out


def test_the_mcap_file_reads_back_with_every_channel_and_count(demo_run, tmp_path, capsys):
    mcap = tmp_path / "demo.mcap"
    assert main(["export", str(demo_run), "--mcap", str(mcap)]) == 0
    assert f"wrote {mcap}" in capsys.readouterr().out
    header, steps, end = read_log(demo_run / "run.jsonl")
    n = len(steps)
    solves = sum(1 for s in steps if (s.get("solver") or {}).get("plan_robots") is not None)
    summary = mcap_summary(mcap)
    channels = summary["channels"]
    assert set(channels) == SCENE  # no camera in this run: no camera channel
    assert {t: c["messages"] for t, c in channels.items()} == {
        "/scene": 1,
        "/robots": n,
        "/tube": n,
        "/object": n,
        "/tf": n,
        "/metrics": n,
        "/plan": solves,
        "/events": 1 + len(end["summary"]["transitions"]) + 1,  # start, stages, outcome
    }
    # one step per control period of the whole mission, a solve every N_s = 4 mostly
    dt = steps[1]["t"] - steps[0]["t"]
    assert n == round(end["summary"]["times"]["total_s"] / dt) + 1 and n > 40
    assert solves >= n / 8
    assert channels["/metrics"]["encoding"] == "json"
    assert channels["/robots"]["schema"] == "foxglove.SceneUpdate"
    assert channels["/tf"]["schema"] == "foxglove.FrameTransforms"
    assert summary["end_s"] == pytest.approx(steps[-1]["t"])

    msgs = _messages(mcap)
    static = next(m for t, _, m in msgs if t == "/scene")
    assert [e.id for e in static.entities] == ["floor", "walls", "receptacle", "obstacle_0"]
    assert all(e.frame_id == "arena" for e in static.entities)
    robots = [(lt, m) for t, lt, m in msgs if t == "/robots"]
    for (lt, m), s in zip(robots, steps, strict=True):
        assert lt == round(s["t"] * 1e9)
        for e, (x, y, _) in zip(m.entities, s["robots"], strict=True):
            assert (e.cylinders[0].pose.position.x, e.cylinders[0].pose.position.y) == (x, y)
    tf = [m for t, _, m in msgs if t == "/tf"][-1]
    assert [tr.child_frame_id for tr in tf.transforms] == ["robot1", "robot2"]
    assert tf.transforms[1].translation.x == steps[-1]["robots"][1][0]
    tube = [m for t, _, m in msgs if t == "/tube"][0].entities[0]
    assert len(tube.lines[0].points) == len(steps[0]["truth"]["tube_nodes"])  # the true shape
    assert len(tube.spheres) == 3  # the markers
    metrics = [m for t, _, m in msgs if t == "/metrics"]
    assert [m["distance_m"] for m in metrics] == [s.get("distance") for s in steps]
    assert metrics[0]["stage"] == "envelop" and metrics[-1]["stage"] == "done"
    events = [m.message for t, _, m in msgs if t == "/events"]
    assert events[1:] == [
        "stage envelop -> transport",
        "stage transport -> done",
        "delivered: the whole object inside the receptacle",
    ]


def test_camera_frames_named_by_the_log_become_images(demo_run, tmp_path, capsys):
    run = tmp_path / "run"
    (run / "frames").mkdir(parents=True)
    lines = (demo_run / "run.jsonl").read_text().splitlines()
    out = []
    written = 0
    for i, line in enumerate(lines):
        rec = json.loads(line)
        if rec["type"] == "step" and i % 10 == 1:
            rec["frame"] = f"frames/{i:04d}.png"
            if i != 11:  # one frame the log names is missing
                Image.new("RGB", (32, 18), (i, 0, 0)).save(run / rec["frame"])
                written += 1
        out.append(json.dumps(rec))
    (run / "run.jsonl").write_text("\n".join(out) + "\n")
    mcap = tmp_path / "cam.mcap"
    assert main(["export", str(run / "run.jsonl"), "--mcap", str(mcap)]) == 0
    assert "1 camera frames named in the log were not found" in capsys.readouterr().out
    channels = mcap_summary(mcap)["channels"]
    assert channels["/camera/image"] == {
        "schema": "foxglove.CompressedImage",
        "encoding": "protobuf",
        "messages": written,
    }
    first = next(m for t, _, m in _messages(mcap, ["/camera/image"]))
    assert first.format == "png" and first.data == (run / "frames/0001.png").read_bytes()


def test_bad_input_to_export_is_one_line_and_writes_nothing(demo_run, tmp_path, capsys):
    torn = tmp_path / "torn.jsonl"
    torn.write_text('{"type": "step", "t": 0}\n')
    cases = [
        ([str(tmp_path / "nowhere"), "--mcap", str(tmp_path / "a.mcap")], "no run log there"),
        ([str(demo_run), "--mcap", str(tmp_path / "a.txt")], "ending in .mcap"),
        ([str(torn), "--mcap", str(tmp_path / "a.mcap")], "not a readable run log"),
    ]
    for args, message in cases:
        assert main(["export", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["torn.jsonl"]


def test_a_websocket_client_receives_the_live_channels_during_a_run(tmp_path):
    with LiveView(0) as view:
        assert view.url.startswith("ws://127.0.0.1:")
        client = Viewer(view.url)
        try:
            assert set(client.topics.values()) == SCENE | {"/camera/image"}
            assert view.wait_for_viewer(5)
            result = run_mission(
                load_scenario("demo"), until="envelop", out_dir=tmp_path, observer=view
            )
            _, steps, _ = read_log(tmp_path / "run.jsonl")
            client.wait_for("/events", 3)
            client.wait_for("/robots", len(steps))
        finally:
            client.close()
    assert result.summary["outcome"] == "enveloped"
    n = len(steps)
    counts = client.counts
    for topic in ("/robots", "/tube", "/object", "/tf", "/metrics"):
        assert counts[topic] == n, topic
    assert counts["/scene"] >= 1 and counts["/plan"] >= 3
    assert counts["/events"] == 3  # start, envelop -> done, the outcome
    assert client.times == n  # the server's clock follows the simulated time
    assert "/camera/image" not in counts


def test_tubeherd_run_with_the_live_view(tmp_path, capsys):
    args = ["run", "demo", "--until", "envelop", "--out", str(tmp_path), "--no-figures", "--quiet"]
    assert main([*args, "--live-view", "0"]) == 0
    assert "live view: open ws://127.0.0.1:" in capsys.readouterr().err
    with LiveView(0) as busy:
        assert main([*args, "--live-view", str(busy.port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "address already in use" in err[0].lower()


def test_without_the_foxglove_sdk_the_commands_say_what_to_install(demo_run, tmp_path):
    code = (
        "import sys; sys.modules['foxglove'] = None; from tubeherd.cli import main; "
        f"sys.exit(main(['export', {str(demo_run)!r}, '--mcap', {str(tmp_path / 'x.mcap')!r}]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "tubeherd: error: tubeherd export needs the Foxglove SDK and mcap: "
        "pip install 'tubeherd[foxglove]'"
    )
    assert not (tmp_path / "x.mcap").exists()


def test_a_killed_runs_log_exports_what_it_has(demo_run, tmp_path):
    """No end record (the run was killed) and a torn last line: every whole step exports."""
    lines = (demo_run / "run.jsonl").read_text().splitlines()
    steps = [json.loads(x) for x in lines if json.loads(x)["type"] == "step"][:40]
    killed = tmp_path / "run.jsonl"
    killed.write_text("\n".join([lines[0], *map(json.dumps, steps), lines[41][:50]]))
    mcap = tmp_path / "killed.mcap"
    assert main(["export", str(killed), "--mcap", str(mcap), "--quiet"]) == 0
    s = mcap_summary(mcap)
    assert s["channels"]["/robots"]["messages"] == 40
    assert s["channels"]["/events"]["messages"] == 2  # the start, envelop -> transport
    assert s["end_s"] == pytest.approx(steps[-1]["t"])
