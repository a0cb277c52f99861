"""``tubeherd bench perception``: the top-view camera against the simulator's truth.

For each paper scenario, the mission is run once with the ideal observation and the
world's state recorded every control period. Then, in the same run:

- **accuracy**: 4 ``--runs`` states of each mission (evenly spread, 20 by default) are
  rendered at 1280 x 720 and 1920 x 1080 under four image conditions (clean; dim and
  noisy; unevenly lit with glare; blurred and JPEG-compressed) and detected with the
  camera *calibrated* as a user would (30 synthetic ChArUco views and the rendered
  corner tags): robot position and heading, bead and object-centre errors (p50, p95,
  max), detection rates and how often a bead is hidden;
- **time per frame**: 40 consecutive 1080p frames of each mission through the detector
  and tracker (:class:`~tubeherd.perception.track.CameraPerception`) on one core, beside
  the baseline timed on the same frames, the detector searching the whole frame for tags
  every frame (no tracking), and the renderer timed separately;
- with ``--closed-loop``, every paper scenario and the demo through the camera (the
  ``realistic`` image condition, 2 % of frames lost) beside the ideal observation's
  stage times.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

#: Image conditions of the accuracy table (``camera.effects`` values).
CONDITIONS: dict[str, dict[str, Any]] = {
    "clean": {},
    "dim, noisy": {"brightness": 0.55, "noise": 5.0},
    "uneven, glare": {"light_gradient": 0.45, "glare": 0.9},
    "blur, JPEG": {"blur": 1.2, "noise": 2.0, "jpeg_quality": 70},
}
#: The closed loop's camera: what a decent webcam in a lit room gives.
REALISTIC = {
    "brightness": 0.85,
    "light_gradient": 0.2,
    "blur": 0.6,
    "noise": 2.0,
    "jpeg_quality": 85,
    "frame_dropout": 0.02,
}
RESOLUTIONS = ((1280, 720), (1920, 1080))


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``--runs N``: 4 N states of each mission in the accuracy table (default 20)."""
    return bench_perception(
        states=4 * getattr(args, "runs", 5),
        closed=getattr(args, "closed_loop", False),
        quiet=getattr(args, "json", False),
    )


def _recorder(world: Any) -> Any:
    """``world`` in a plant wrapper that keeps its state after every reset and period
    (``.states``: time, qpos, qvel)."""
    from tubeherd.plants.wrappers import PlantWrapper

    class Recording(PlantWrapper):
        def __init__(self, plant: Any) -> None:
            super().__init__(plant)
            self.states: list[tuple[float, np.ndarray, np.ndarray]] = []

        def _keep(self) -> None:
            d = world.data
            self.states.append((float(d.time), d.qpos.copy(), d.qvel.copy()))

        def reset(self, seed: int | None = 0) -> Any:
            out = self.plant.reset(seed)
            self.states = []
            self._keep()
            return out

        def step(self, command: Any) -> Any:
            out = self.plant.step(command)
            self._keep()
            return out

    return Recording(world)


def _restore(world: Any, state: tuple[float, np.ndarray, np.ndarray]) -> None:
    import mujoco

    t, q, v = state
    world.data.qpos[:] = q
    world.data.qvel[:] = v
    world.data.time = t
    mujoco.mj_forward(world.model, world.data)


def _angle(a: np.ndarray) -> np.ndarray:
    return np.abs((a + math.pi) % (2 * math.pi) - math.pi)


def _stats(x: list[float], scale: float = 1.0) -> dict[str, float | None]:
    if not x:
        return {"p50": None, "p95": None, "max": None, "n": 0}
    a = scale * np.asarray(x)
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
        "n": len(a),
    }


def bench_perception(states: int = 20, closed: bool = False, quiet: bool = False) -> dict[str, Any]:
    from tubeherd.model.geometry import minimum_enclosing_circle
    from tubeherd.perception.calibrate import board_views, calibrate
    from tubeherd.perception.camera import CameraModel, Frame
    from tubeherd.perception.detect import Detector
    from tubeherd.perception.render import SceneRenderer, apply_effects
    from tubeherd.perception.track import CameraPerception
    from tubeherd.plants.sim import World
    from tubeherd.runner import run_mission
    from tubeherd.scenario import load_scenario, packaged_scenarios

    say = (lambda *a: None) if quiet else print  # noqa: E731
    names = sorted(n for n in packaged_scenarios() if n.startswith("paper/"))
    t_start = time.perf_counter()
    ideal: dict[str, dict[str, Any]] = {}
    recordings: dict[str, list[Any]] = {}
    scen = {n: load_scenario(n) for n in names + ["demo"]}
    for n in names + (["demo"] if closed else []):
        world = World(scen[n])
        rec = _recorder(world)
        s = run_mission(scen[n], plant=rec, seed=0).summary
        ideal[n] = s
        recordings[n] = list(rec.states)
        world.close()
    say(
        f"perception benchmark: {len(names)} paper scenarios recorded with the ideal observation "
        f"({time.perf_counter() - t_start:.0f} s)"
    )

    # Calibrate as a user would, once per resolution.
    sc0 = scen[names[0]]
    cams: dict[tuple[int, int], Any] = {}
    calib: dict[str, Any] = {}
    world = World(sc0)
    for res in RESOLUTIONS:
        true = CameraModel.from_settings(sc0.camera, res)
        r = SceneRenderer(world, sc0.camera, true)
        floor = r.render_clean()
        r.close()
        cal = calibrate(
            board_views(true, 30, seed=7), floor, sc0.camera, (sc0.arena.width, sc0.arena.height)
        )
        g = np.stack(np.meshgrid(np.linspace(0, 1.4, 15), np.linspace(0, 0.8, 9)), -1).reshape(
            -1, 2
        )
        err = max(
            float(
                np.abs(cal.camera.to_plane(true.project(np.c_[g, np.full(len(g), z)]), z) - g).max()
            )
            for z in (0.0, sc0.camera.robot_tag_height)
        )
        cams[res] = cal.camera
        calib[f"{res[0]}x{res[1]}"] = {
            "rms_px": cal.rms_px,
            "floor_rms_px": cal.floor_rms_px,
            "views": cal.views,
            "floor_map_error_max_mm": 1e3 * err,
        }
    world.close()

    # Accuracy.
    acc: dict[str, dict[str, Any]] = {}
    render_ms: dict[str, list[float]] = {f"{w}x{h}": [] for w, h in RESOLUTIONS}
    rng = np.random.default_rng(0)
    errs = {
        (res, c): {k: [] for k in ("robot", "heading", "bead", "object")}
        for res in RESOLUTIONS
        for c in CONDITIONS
    }
    counts = {
        (res, c): dict.fromkeys(
            ("robots", "robots_found", "beads", "beads_found", "frames", "objects_found"), 0
        )
        for res in RESOLUTIONS
        for c in CONDITIONS
    }
    for n in names:
        sc = scen[n]
        world = World(sc)
        rec = recordings[n]
        idx = np.linspace(0, len(rec) - 1, min(states, len(rec))).round().astype(int)
        for res in RESOLUTIONS:
            r = SceneRenderer(world, sc.camera, CameraModel.from_settings(sc.camera, res))
            det = Detector(
                cams[res],
                sc.camera,
                sc.tube.markers,
                sc.tube.length,
                max(o.height for o in sc.objects),
                sc.arena.rect,
            )
            for i in idx:
                _restore(world, rec[i])
                truth = world.observe()
                t0 = time.perf_counter()
                clean = r.render_clean()
                render_ms[f"{res[0]}x{res[1]}"].append(1e3 * (time.perf_counter() - t0))
                p_true, _ = minimum_enclosing_circle(truth.object_outline)
                for c, fx in CONDITIONS.items():
                    img = apply_effects(
                        clean, sc.camera.effects.model_copy(update=fx), rng, r.camera
                    )
                    d = det.detect(img, truth.t)
                    e, k = errs[(res, c)], counts[(res, c)]
                    k["frames"] += 1
                    for j in range(2):
                        k["robots"] += 1
                        if np.isfinite(d.robots[j, 0]):
                            k["robots_found"] += 1
                            e["robot"].append(
                                float(np.linalg.norm(d.robots[j, :2] - truth.robots[j, :2]))
                            )
                            e["heading"].append(float(_angle(d.robots[j, 2] - truth.robots[j, 2])))
                    ok = np.all(np.isfinite(d.markers), axis=1)
                    k["beads"] += len(ok)
                    k["beads_found"] += int(ok.sum())
                    e["bead"] += list(np.linalg.norm(d.markers[ok] - truth.markers[ok], axis=1))
                    if d.objects:
                        k["objects_found"] += 1
                        p_d, _ = minimum_enclosing_circle(np.vstack(d.objects))
                        e["object"].append(float(np.linalg.norm(p_d - p_true)))
            r.close()
        world.close()
    for (res, c), e in errs.items():
        k = counts[(res, c)]
        acc.setdefault(f"{res[0]}x{res[1]}", {})[c] = {
            "robot_mm": _stats(e["robot"], 1e3),
            "heading_rad": _stats(e["heading"]),
            "bead_mm": _stats(e["bead"], 1e3),
            "object_centre_mm": _stats(e["object"], 1e3),
            "robot_detection_rate": k["robots_found"] / max(k["robots"], 1),
            "bead_hidden_rate": 1 - k["beads_found"] / max(k["beads"], 1),
            "object_detection_rate": k["objects_found"] / max(k["frames"], 1),
            "frames": k["frames"],
        }

    # Time per 1080p frame: detect + track, and the baseline (whole-frame search every frame).
    res = RESOLUTIONS[1]
    per_frame, baseline, rendered, searched = [], [], [], []
    for n in names:
        sc = scen[n]
        world = World(sc)
        rec = recordings[n]
        r = SceneRenderer(world, sc.camera, CameraModel.from_settings(sc.camera, res))
        start = max(0, len(rec) // 2 - 20)
        frames = []
        for st in rec[start : start + 40]:
            _restore(world, st)
            t0 = time.perf_counter()
            frames.append(
                Frame(
                    st[0],
                    r.render(rng, sc.camera.effects.model_copy(update=CONDITIONS["blur, JPEG"])),
                )
            )
            rendered.append(1e3 * (time.perf_counter() - t0))
        r.close()
        world.close()
        perc = CameraPerception.from_scenario(sc, cams[res])
        for f in frames:
            t0 = time.perf_counter()
            perc.perceive(f)
            per_frame.append(1e3 * (time.perf_counter() - t0))
        searched += perc.searched
        det = perc.detector
        for f in frames:
            t0 = time.perf_counter()
            det.detect(f.image, f.t)
            baseline.append(1e3 * (time.perf_counter() - t0))
    timing = {
        "resolution": f"{res[0]}x{res[1]}",
        "frames": len(per_frame),
        "detect_track_ms": _stats(per_frame),
        "detect_track_mean_ms": float(np.mean(per_frame)),
        "tracking_frames_ms": _stats(
            [t for t, w in zip(per_frame, searched, strict=True) if not w]
        ),
        "search_frames_ms": _stats([t for t, w in zip(per_frame, searched, strict=True) if w]),
        "baseline_whole_frame_ms": _stats(baseline),
        "render_ms": _stats(rendered),
        "render_clean_ms": {k: _stats(v) for k, v in render_ms.items()},
    }
    result: dict[str, Any] = {
        "scenarios": names,
        "states_per_scenario": states,
        "calibration": calib,
        "accuracy": acc,
        "timing": timing,
    }
    if closed:
        result["closed_loop"] = _closed_loop(names + ["demo"], scen, ideal, say)
    result["wall_s"] = time.perf_counter() - t_start
    if not quiet:
        _print(result)
    return result


def _closed_loop(names, scen, ideal, say) -> list[dict[str, Any]]:  # noqa: ANN001
    from tubeherd.perception import make_sensor
    from tubeherd.runner import run_mission
    from tubeherd.scenario import load_scenario

    rows = []
    for n in names:
        sc = load_scenario(n, [f"camera.effects.{k}={v}" for k, v in REALISTIC.items()])
        plant, perc = make_sensor("camera", sc)
        try:
            s = run_mission(sc, plant=plant, perception=perc, seed=0).summary
            render = list(plant.render_times)
        finally:
            plant.close()
        i = ideal[n]
        rows.append(
            {
                "scenario": n,
                "ideal": {
                    "outcome": i["outcome"],
                    "envelop_s": i["times"]["envelop_s"],
                    "transport_s": i["times"]["transport_s"],
                },
                "camera": {
                    "outcome": s["outcome"],
                    "envelop_s": s["times"]["envelop_s"],
                    "transport_s": s["times"]["transport_s"],
                    "stale_stops": s["solver"]["stale_stops"],
                    "min_obstacle_clearance_m": s["clearance"]["min_obstacle_m"],
                    "object_contact_envelop": s["envelop"]["object_contact"],
                    **s["perception_stats"],
                    "render_ms_median": float(np.median(render)) * 1e3 if render else None,
                },
            }
        )
        say(f"  closed loop {n}: ideal {i['outcome']}, camera {s['outcome']}")
    return rows


def _cell(x: dict[str, Any]) -> str:
    t = f"{x['envelop_s']:.2f} + {x['transport_s']:.2f}"
    return t if x["outcome"] == "delivered" else f"{t} ({x['outcome']})"


def _fmt(s: dict[str, Any], digits: int = 2) -> str:
    return (
        "-"
        if s["p95"] is None
        else f"{s['p50']:.{digits}f} / {s['p95']:.{digits}f} / {s['max']:.{digits}f}"
    )


def _print(r: dict[str, Any]) -> None:
    print("camera calibrated from 30 synthetic ChArUco views and the rendered corner tags:")
    for res, c in r["calibration"].items():
        print(
            f"  {res}: RMS {c['rms_px']:.3f} px (board), {c['floor_rms_px']:.3f} px (corner tags); "
            f"floor mapped within {c['floor_map_error_max_mm']:.2f} mm of the true camera's"
        )
    print(
        f"accuracy on {r['states_per_scenario']} states x {len(r['scenarios'])} scenarios, against "
        "the simulator's truth (p50 / p95 / max):"
    )
    print(
        "| resolution | condition | robot mm | heading rad | bead mm | object centre mm | robots found | beads hidden |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for res, conds in r["accuracy"].items():
        for c, a in conds.items():
            print(
                f"| {res} | {c} | {_fmt(a['robot_mm'])} | {_fmt(a['heading_rad'], 4)} | {_fmt(a['bead_mm'])} "
                f"| {_fmt(a['object_centre_mm'])} | {100 * a['robot_detection_rate']:.1f} % "
                f"| {100 * a['bead_hidden_rate']:.1f} % |"
            )
    t = r["timing"]
    print(
        f"time per {t['resolution']} frame on one core ({t['frames']} frames, p50 / p95 / max ms):"
    )
    print(
        f"  detect + track            : {_fmt(t['detect_track_ms'], 1)} (mean {t['detect_track_mean_ms']:.1f})"
    )
    print(
        f"    near the tracks         : {_fmt(t['tracking_frames_ms'], 1)} ({t['tracking_frames_ms']['n']} frames)"
    )
    print(
        f"    whole-frame search      : {_fmt(t['search_frames_ms'], 1)} ({t['search_frames_ms']['n']} "
        "frames: the first of each sequence, then every 30th or on a loss)"
    )
    print(
        f"  baseline, no tracking     : {_fmt(t['baseline_whole_frame_ms'], 1)} (whole-frame tag search every frame)"
    )
    print(f"  rendering (apart)         : {_fmt(t['render_ms'], 1)} (MuJoCo EGL, lens, effects)")
    for res, s in t["render_clean_ms"].items():
        print(f"  rendering {res:>9}     : {_fmt(s, 1)} (clean)")
    if "closed_loop" in r:
        print("closed loop, envelop + transport s (ideal observation | camera, realistic images):")
        print(
            "| scenario | ideal | camera | frames lost | robots found | beads found | stale stops |"
        )
        print("|---|---|---|---|---|---|---|")
        for row in r["closed_loop"]:
            i, c = row["ideal"], row["camera"]
            print(
                f"| {row['scenario']} | {_cell(i)} | {_cell(c)} | {c['lost_frames']}/{c['frames']} "
                f"| {100 * min(c['robot_detection_rate']):.1f} % | {100 * c['bead_detection_rate']:.1f} % | {c['stale_stops']} |"
            )
    print(f"wall time {r['wall_s']:.0f} s; figures from a shared machine")
