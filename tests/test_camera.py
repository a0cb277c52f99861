"""The top-view camera on frames rendered by MuJoCo (offscreen, EGL) from the simulation,
whose ground truth is known: the camera model, detection accuracy, the order of the
beads under occlusion, tracking across lost tags and frames, calibration, the closed
loop, and the commands' bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tubeherd.cli import main
from tubeherd.control.stages import EnvelopingController
from tubeherd.core import Observation
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.perception.calibrate import board_views, calibrate, load_calibration
from tubeherd.perception.camera import CameraModel, Frame
from tubeherd.perception.detect import Detector, order_beads
from tubeherd.perception.render import SceneRenderer
from tubeherd.perception.track import CameraPerception
from tubeherd.plants.sim import World
from tubeherd.plants.sim.drive import scripted_command
from tubeherd.scenario import load_scenario

cv2 = pytest.importorskip("cv2")

RESOLUTIONS = [(1280, 720), (1920, 1080)]
#: Image effects of the "harsh" frames: a dim, unevenly lit, blurred, noisy, compressed camera.
HARSH = {
    "brightness": 0.65,
    "light_gradient": 0.35,
    "blur": 1.0,
    "noise": 4.0,
    "jpeg_quality": 75,
}


@pytest.fixture(scope="module")
def scene():
    """The demo under the scripted drive: 8 states from the start to the drag, each with
    its ground truth and clean frames at both resolutions."""
    sc = load_scenario("demo")
    world = World(sc)
    renderers = {res: SceneRenderer(world, sc.camera, resolution=res) for res in RESOLUTIONS}
    obs = world.reset(0)
    states = []
    for _ in range(8):
        states.append((obs, {res: r.render_clean() for res, r in renderers.items()}))
        for _ in range(12):  # 1.8 s apart
            obs = world.step(scripted_command(obs.t))
    yield sc, world, renderers, states
    for r in renderers.values():
        r.close()
    world.close()


def _errors(det, obs):
    rob = np.linalg.norm(det.robots[:, :2] - obs.robots[:, :2], axis=1)
    head = np.abs((det.robots[:, 2] - obs.robots[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    beads = np.linalg.norm(det.markers - obs.markers, axis=1)
    p_t, _ = minimum_enclosing_circle(obs.object_outline)
    p_d, _ = minimum_enclosing_circle(np.vstack(det.objects))
    return rob, head, beads, float(np.linalg.norm(p_d - p_t))


def test_the_camera_model_maps_image_points_back_to_the_plane_they_came_from():
    sc = load_scenario("demo")
    cam = CameraModel.from_settings(sc.camera)
    rng = np.random.default_rng(0)
    for z in (0.0, 0.01, 0.052):
        pts = np.c_[rng.uniform(0, 1.4, 50), rng.uniform(0, 0.8, 50), np.full(50, z)]
        back = cam.to_plane(cam.project(pts), z)
        assert np.abs(back - pts[:, :2]).max() < 1e-7
    # Untilted, undistorted: the point below the camera is the principal point (analytic).
    flat = sc.camera.model_copy(update={"tilt": (0.0, 0.0, 0.0), "distortion": (0.0,) * 5})
    cam0 = CameraModel.from_settings(flat)
    ((u, v),) = cam0.project(np.array([[0.70, 0.40, 0.0]]))
    assert (u, v) == pytest.approx((cam0.K[0, 2], cam0.K[1, 2]), abs=1e-9)


@pytest.mark.parametrize("res", RESOLUTIONS)
def test_the_rendered_frame_is_the_camera_models_image(scene, res):
    """The corner tags' corners found in a rendered frame lie where the camera model
    projects their known places on the floor: MuJoCo's GL camera, the lens remap and
    CameraModel agree within half a pixel at every corner (0.4 px measured, the corner
    detector's own error) and a quarter of a pixel at the tags' centres."""
    from tubeherd.perception.rig import corner_tag_centres, tag_corners

    sc, world, renderers, states = scene
    r = renderers[res]
    det = Detector(r.camera, sc.camera)
    gray = cv2.cvtColor(states[0][1][res], cv2.COLOR_BGR2GRAY)
    found = det.tags(gray)
    centres = corner_tag_centres(sc.arena.width, sc.arena.height, sc.camera.corner_tag_offset)
    errs = []
    for tag_id, (x, y) in zip(sc.camera.corner_tags, centres, strict=True):
        corners = tag_corners(x, y, 0.0, sc.camera.corner_tag_size)
        uv = r.camera.project(np.c_[corners, np.full(4, 0.0004)])
        errs.append(np.linalg.norm(found[tag_id] - uv, axis=1))
        assert np.linalg.norm(found[tag_id].mean(axis=0) - uv.mean(axis=0)) < 0.25
    assert np.max(errs) < 0.5, np.max(errs)


@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("harsh", [False, True], ids=["clean", "harsh"])
def test_detection_on_rendered_frames_is_within_the_tolerances(scene, res, harsh):
    """Against the simulator's ground truth over 8 states of the demo's drive: robots
    within 2 mm and 0.02 rad, beads within 3 mm, the object's centre p_t within 3 mm (the
    issue's p95 floors, asserted here on the worst frame); every robot found."""
    from tubeherd.perception.render import apply_effects

    sc, world, renderers, states = scene
    cam = renderers[res].camera
    det = Detector(cam, sc.camera, 3, 0.30, 0.03)
    fx = sc.camera.effects.model_copy(update=HARSH if harsh else {})
    rng = np.random.default_rng(1)
    rob, head, beads, obj, found = [], [], [], [], 0
    for obs, images in states:
        d = det.detect(apply_effects(images[res], fx, rng, cam), obs.t)
        r, h, b, o = _errors(d, obs)
        rob += list(r)
        head += list(h)
        beads += list(b[np.isfinite(b)])
        found += int(np.isfinite(b).sum())
        obj.append(o)
    assert max(rob) < 2e-3 and max(head) < 0.02, (max(rob), max(head))
    assert max(beads) < 3e-3 and max(obj) < 3e-3, (max(beads), max(obj))
    assert found >= 0.8 * 3 * len(states)


def _chain(m: int = 3):
    """An arc of the 0.30 m tube from chi_1 = (0, 0) to chi_2 = (0.12, 0) and its beads."""
    from tubeherd.model.kinematics import arc_tube_markers

    chi = np.array([[0.0, 0.0], [0.12, 0.0]])
    return chi, arc_tube_markers(chi[0], chi[1], 0.30, m)


def test_beads_are_ordered_from_robot_1_to_robot_2_in_any_order_they_are_found():
    chi, q = _chain(5)
    rng = np.random.default_rng(0)
    for _ in range(10):
        perm = rng.permutation(5)
        assert np.allclose(order_beads(q[perm], chi, 5, 0.30), q)


@pytest.mark.parametrize("hidden", [0, 1, 2])
def test_a_hidden_bead_is_a_nan_row_and_the_others_keep_their_places(hidden):
    chi, q = _chain(3)
    seen = np.delete(q, hidden, axis=0)[::-1]  # found in reverse order
    out = order_beads(seen, chi, 3, 0.30)
    assert np.all(np.isnan(out[hidden]))
    others = [j for j in range(3) if j != hidden]
    assert np.allclose(out[others], q[others])


def test_a_bead_that_could_be_in_several_places_is_not_placed():
    """One bead midway between the robots could be q_1, q_2 or q_3 by the chain's lengths
    alone: without a prediction it stays NaN; with one it goes where it is predicted."""
    chi = np.array([[0.0, 0.0], [0.12, 0.0]])
    bead = np.array([[0.06, 0.03]])
    assert np.all(np.isnan(order_beads(bead, chi, 3, 0.30)))
    pred = np.array([[0.0, 0.07], [0.06, 0.04], [0.12, 0.07]])
    out = order_beads(bead, chi, 3, 0.30, pred, gate=0.05)
    assert np.allclose(out[1], bead[0]) and np.all(np.isnan(out[[0, 2]]))


def _paint(image, camera, xy, z, radius_m, colour):
    """A disc of ``colour`` over the image of the floor point ``xy`` at height ``z``."""
    out = image.copy()
    ((u, v),) = camera.project(np.array([[xy[0], xy[1], z]]))
    r = int(math.ceil(radius_m / camera.metres_per_pixel(z)))
    cv2.circle(out, (int(round(u)), int(round(v))), r, colour, -1)
    return out


def _tracked_start(scene):
    """The first state at 720p: its truth, image, the floor's colour, and a perception
    that has seen it."""
    sc, world, renderers, states = scene
    cam = renderers[RESOLUTIONS[0]].camera
    obs, images = states[0]
    image = images[RESOLUTIONS[0]]
    perc = CameraPerception.from_scenario(sc, cam)
    first = perc.perceive(Frame(0.0, image))
    floor = tuple(int(c) for c in image[5, image.shape[1] // 2])
    return cam, obs, image, floor, perc, first


def test_a_bead_hidden_in_a_rendered_frame_is_bridged_then_becomes_nan(scene):
    """The middle bead painted over with the floor's grey (as the object hides it): the
    frame's detection has it NaN and q_1, q_3 in place; the tracker predicts it for
    marker_bridge_time (0.3 s: two frames of 0.15 s), then reports NaN."""
    cam, obs, image, floor, perc, o = _tracked_start(scene)
    assert np.abs(o.markers - obs.markers).max() < 3e-3
    hidden = _paint(image, cam, obs.markers[1], 0.01, 0.009, floor)
    ages = []
    for k in range(1, 5):
        o = perc.perceive(Frame(0.15 * k, hidden))
        det = perc.last
        assert np.all(np.isnan(det.markers[1])) and np.all(np.isfinite(det.markers[[0, 2]]))
        assert np.abs(o.markers[[0, 2]] - obs.markers[[0, 2]]).max() < 3e-3
        ages.append(o.age["marker_2"])
        assert np.isfinite(o.markers[1]).all() == (o.age["marker_2"] <= 0.3 + 1e-9)
    assert ages == pytest.approx([0.15, 0.30, 0.45, 0.60])


def test_a_robot_tag_lost_in_glare_is_bridged_and_the_controller_stops_when_stale(scene):
    """Robot 1's tag washed out (a white disc over it) from t = 0.15 s: its pose is held
    with its age growing by one period a frame; the enveloping controller commands
    motion while the age is within controller.stale_limit (0.5 s) and a stop after."""
    sc, world, renderers, states = scene
    res = RESOLUTIONS[0]
    cam = renderers[res].camera
    obs, images = states[0]
    perc = CameraPerception.from_scenario(sc, cam)
    ctrl = EnvelopingController(sc)
    o = perc.perceive(Frame(0.0, images[res]))
    assert o.age["robots"] == 0.0
    assert not ctrl.step(o).is_stop
    glare = _paint(images[res], cam, obs.robots[0, :2], 0.052, 0.035, (255, 255, 255))
    for k in range(1, 6):
        o = perc.perceive(Frame(0.15 * k, glare))
        assert np.all(np.isnan(perc.last.robots[0])) and np.isfinite(perc.last.robots[1]).all()
        assert o.age["robot_1"] == pytest.approx(0.15 * k) and o.age["robot_2"] == 0.0
        assert np.linalg.norm(o.robots[0, :2] - obs.robots[0, :2]) < 3e-3  # held still
        cmd = ctrl.step(o)
        stale = o.age["robots"] > sc.controller.stale_limit
        assert cmd.is_stop == stale and (ctrl.last.fallback == "stale") == stale
    assert ctrl.stats.stale_stops == 2  # ages 0.6 and 0.75 s
    o = perc.perceive(Frame(0.9, images[res]))  # the tag is back
    assert o.age["robots"] == 0.0 and np.linalg.norm(o.robots[0, :2] - obs.robots[0, :2]) < 2e-3


def test_a_lost_frame_is_a_stale_observation_not_an_error(scene):
    sc, world, renderers, states = scene
    res = RESOLUTIONS[0]
    perc = CameraPerception.from_scenario(sc, renderers[res].camera)
    perc.perceive(Frame(0.0, states[0][1][res]))
    o = perc.perceive(Frame(0.15, None))
    assert isinstance(o, Observation) and o.t == 0.15 and perc.last.status == "no frame"
    assert o.age["robots"] == pytest.approx(0.15) and o.age["objects"] == pytest.approx(0.15)
    assert perc.summary()["lost_frames"] == 1


def test_calibration_recovers_the_camera_within_a_pixel_and_a_millimetre(scene, tmp_path):
    """From 16 synthetic ChArUco views and the rendered arena (720p): focal lengths within
    0.5 %, principal point within 3 px, k1 within 0.01, RMS reprojection below 0.3 px, and
    the floor mapped within 1 mm of the true camera's mapping over the arena; the YAML
    reads back to the same camera."""
    sc, world, renderers, states = scene
    res = RESOLUTIONS[0]
    true = renderers[res].camera
    views = board_views(true, 16, seed=2)
    cal = calibrate(views, states[0][1][res], sc.camera, (sc.arena.width, sc.arena.height))
    c = cal.camera
    assert c.K[0, 0] == pytest.approx(true.K[0, 0], rel=5e-3)
    assert c.K[1, 1] == pytest.approx(true.K[1, 1], rel=5e-3)
    assert np.abs(c.K[:2, 2] - true.K[:2, 2]).max() < 3.0
    assert abs(c.dist[0] - true.dist[0]) < 0.01 and cal.rms_px < 0.3
    g = np.stack(np.meshgrid(np.linspace(0, 1.4, 8), np.linspace(0, 0.8, 5)), -1).reshape(-1, 2)
    for z in (0.0, 0.052):
        uv = true.project(np.c_[g, np.full(len(g), z)])
        assert np.abs(c.to_plane(uv, z) - g).max() < 1e-3
    back = load_calibration(cal.write(tmp_path / "cal.yaml")).camera
    assert np.allclose(back.K, c.K, atol=1e-5) and np.allclose(back.t, c.t, atol=1e-7)


def test_calibration_refuses_too_few_views_or_tags(scene):
    from tubeherd.errors import InputError

    sc, world, renderers, states = scene
    res = RESOLUTIONS[0]
    cam = renderers[res].camera
    views = board_views(cam, 3, seed=0)
    with pytest.raises(InputError, match="in 3 of 3 images; at least 5"):
        calibrate(views, states[0][1][res], sc.camera, (1.4, 0.8))
    blank = np.full_like(states[0][1][res], 200)
    with pytest.raises(InputError, match="found 0 of the arena's corner tags"):
        calibrate(board_views(cam, 6, seed=0), blank, sc.camera, (1.4, 0.8))


def test_a_mission_through_the_camera_is_delivered_like_the_ideal_one(tmp_path, capsys):
    """``tubeherd run fig8b --perception camera``: the rendered camera, detector and tracker
    in the loop deliver, with stage times within 1.5 s of the ideal observation's (3.45 s
    and 4.35 s, measured)."""
    out = tmp_path / "run"
    argv = ["run", "fig8b", "--perception", "camera", "--quiet", "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "delivered" and s["perception"] == "camera"
    assert s["times"]["envelop_s"] == pytest.approx(3.45, abs=1.5)
    assert s["times"]["transport_s"] == pytest.approx(4.35, abs=1.5)
    stats = s["perception_stats"]
    assert min(stats["robot_detection_rate"]) == 1.0 and stats["bead_detection_rate"] > 0.9
    assert s["solver"]["stale_stops"] == 0


def test_the_camera_refuses_the_ideal_observations_faults(tmp_path, capsys):
    argv = ["run", "fig8b", "--perception", "camera", "--set", "simulation.latency=2"]
    assert main([*argv, "--out", str(tmp_path / "x")]) == 2
    assert "simulation.latency is a fault of the ideal observation" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def rig(tmp_path_factory, scene):
    """Board views, a floor image and 6 frames of the drive written as files, and a
    calibration made from them by the command."""
    sc, world, renderers, states = scene
    res = RESOLUTIONS[0]
    d = tmp_path_factory.mktemp("rig")
    (d / "board").mkdir()
    (d / "frames").mkdir()
    for i, v in enumerate(board_views(renderers[res].camera, 8, seed=5)):
        cv2.imwrite(str(d / "board" / f"view{i}.png"), v)
    cv2.imwrite(str(d / "floor.png"), states[0][1][res])
    for k, (_, images) in enumerate(states[:6]):
        cv2.imwrite(str(d / "frames" / f"f{k}.png"), images[res])
    return d


def test_calibrate_and_track_commands_write_their_files(rig, capsys):
    cal = rig / "cal.yaml"
    assert (
        main(
            ["calibrate", str(rig / "board"), "--floor", str(rig / "floor.png"), "--out", str(cal)]
        )
        == 0
    )
    assert load_calibration(cal).views == 8
    out = rig / "track"
    assert main(["track", str(rig / "frames"), "--calibration", str(cal), "--out", str(out)]) == 0
    lines = [json.loads(x) for x in (out / "observations.jsonl").read_text().splitlines()]
    assert [r["type"] for r in lines] == ["header"] + ["observation"] * 6 + ["end"]
    first = lines[1]
    assert {"t", "robots", "markers", "objects", "age", "status"} <= set(first)
    assert first["status"] == "ok" and len(first["markers"]) == 3
    from PIL import Image

    assert Image.open(out / "track.gif").n_frames == 6


def test_track_reports_a_frame_with_no_tags_by_its_status(rig, capsys):
    blank = rig / "blank"
    blank.mkdir(exist_ok=True)
    cv2.imwrite(str(blank / "a.png"), np.full((720, 1280, 3), 200, np.uint8))
    (blank / "b.png").write_bytes(b"not an image")
    cal = rig / "cal.yaml"
    if not cal.exists():
        main(
            ["calibrate", str(rig / "board"), "--floor", str(rig / "floor.png"), "--out", str(cal)]
        )
    out = rig / "track_blank"
    assert main(["track", str(blank), "--calibration", str(cal), "--out", str(out)]) == 0
    recs = [json.loads(x) for x in (out / "observations.jsonl").read_text().splitlines()]
    assert recs[1]["status"] == "robot 1 and robot 2 and the object not found"
    assert recs[2]["status"] == "unreadable"


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing_video", "no such video file or image folder"),
        ("bad_video", "not a readable video"),
        ("wrong_size", "is for 1280x720 images"),
        ("bad_calibration", "not a tubeherd calibration"),
        ("few_views", "at least 5 are needed"),
    ],
)
def test_the_camera_commands_refuse_bad_input_with_exit_2(rig, tmp_path, capsys, case, message):
    cal = rig / "cal.yaml"
    if not cal.exists():
        main(
            ["calibrate", str(rig / "board"), "--floor", str(rig / "floor.png"), "--out", str(cal)]
        )
    out = tmp_path / "out"
    if case == "missing_video":
        argv = ["track", str(tmp_path / "none.mp4"), "--calibration", str(cal), "--out", str(out)]
    elif case == "bad_video":
        (tmp_path / "v.mp4").write_bytes(b"\x00" * 100)
        argv = ["track", str(tmp_path / "v.mp4"), "--calibration", str(cal), "--out", str(out)]
    elif case == "wrong_size":
        (tmp_path / "big").mkdir()
        cv2.imwrite(str(tmp_path / "big" / "a.png"), np.zeros((1080, 1920, 3), np.uint8))
        argv = ["track", str(tmp_path / "big"), "--calibration", str(cal), "--out", str(out)]
    elif case == "bad_calibration":
        (tmp_path / "c.yaml").write_text("camera: 1\n")
        argv = [
            "track",
            str(rig / "frames"),
            "--calibration",
            str(tmp_path / "c.yaml"),
            "--out",
            str(out),
        ]
    else:
        few = tmp_path / "few"
        few.mkdir()
        for f in sorted((rig / "board").iterdir())[:3]:
            (few / f.name).write_bytes(f.read_bytes())
        out = tmp_path / "c.yaml"
        argv = ["calibrate", str(few), "--floor", str(rig / "floor.png"), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_the_transport_stage_stops_too_when_the_robots_are_stale():
    from dataclasses import replace

    from tubeherd.control.stages import TransportController

    sc = load_scenario("fig8b")
    with World(sc) as world:
        obs = world.reset(0)
    ctrl = TransportController(sc)
    fresh = replace(obs, age={"robots": 0.3})
    stale = replace(obs, age={"robots": 0.6})
    assert ctrl.step(stale).is_stop and ctrl.last.fallback == "stale"
    assert ctrl.stats.stale_stops == 1 and ctrl.stats.n_solves == 0
    ctrl.step(fresh)
    assert ctrl.last.fallback != "stale" and ctrl.stats.n_solves >= 1


def test_bench_perception_is_a_benchmark_target(capsys):
    assert main(["bench", "perception", "--runs", "0"]) == 2
    assert "--runs 0" in capsys.readouterr().err


def test_the_estimators_learn_only_from_measured_observations():
    """A camera's prediction across a lost frame (robots' or objects' age > 0) is not a
    sample of eq. (2) or (6): the controllers compare the next measured observation with
    the last measured one."""
    from dataclasses import replace

    from tubeherd.control.stages import TransportController

    sc = load_scenario("fig8b")
    with World(sc) as world:
        obs0 = world.reset(0)
        obs1 = world.step(np.array([0.05, 0.0, 0.05, 0.0]))
    env = EnvelopingController(sc)
    env.step(obs0)
    env.step(replace(obs1, age={"robots": 0.15}))
    assert env._prev is obs0
    env.step(obs1)
    assert env._prev is obs1
    tra = TransportController(sc)
    tra.step(obs0)
    tra.step(replace(obs1, age={"robots": 0.0, "objects": 0.15}))
    assert tra._prev is obs0


def test_a_hidden_object_keeps_its_last_outline_and_says_how_old_it_is(scene):
    cam, obs, image, floor, perc, o0 = _tracked_start(scene)
    p_t, r_t = minimum_enclosing_circle(obs.object_outline)
    hidden = _paint(image, cam, p_t, 0.015, r_t + 0.02, floor)
    o1 = perc.perceive(Frame(0.15, hidden))
    assert not perc.last.objects and o1.age["objects"] == pytest.approx(0.15)
    assert np.abs(np.vstack(o1.objects) - np.vstack(o0.objects)).max() < 1e-3  # at rest
