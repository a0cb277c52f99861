"""The camera's commands: ``tubeherd calibrate`` and ``tubeherd track``.

Bad input (unreadable images or video, a calibration of another camera, rig or
resolution, too few board views or corner tags) is an :class:`~tubeherd.errors.InputError`
raised before anything is written: exit status 2 and one line naming the problem.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.errors import InputError

__all__ = ["add_commands", "cmd_calibrate", "cmd_track", "frames_of"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def _overrides(q: argparse.ArgumentParser) -> None:
    q.add_argument(
        "--scenario",
        default="demo",
        help="the scenario whose camera section describes the rig (tags, colours, beads) "
        "and whose arena the corner tags surround (default: demo, the shipped defaults)",
    )
    q.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)"
    )


def add_commands(sub: Any) -> None:
    """Add ``calibrate`` and ``track`` to the command line's subparsers."""
    q = sub.add_parser(
        "calibrate",
        help="the camera's calibration YAML from views of the ChArUco board and the arena's "
        "corner tags",
    )
    q.add_argument(
        "board",
        nargs="+",
        metavar="BOARD_IMAGE",
        help="images of the ChArUco board (files or folders)",
    )
    q.add_argument(
        "--floor", required=True, metavar="IMAGE", help="an image of the arena with its corner tags"
    )
    q.add_argument("--out", default="calibration.yaml", help="the calibration file to write")
    _overrides(q)
    q.set_defaults(func=cmd_calibrate)

    q = sub.add_parser(
        "track",
        help="run the detector and tracker on a video or an image folder: observations.jsonl "
        "and an annotated GIF",
    )
    q.add_argument("video", metavar="VIDEO", help="a video file or a folder of images (by name)")
    q.add_argument("--calibration", required=True, metavar="FILE", help="from tubeherd calibrate")
    q.add_argument("--out", default="out/track", help="output folder")
    q.add_argument(
        "--fps", type=float, help="frame rate of an image folder (default: 1 / control period)"
    )
    q.add_argument("--max-frames", type=int, help="stop after this many frames")
    q.add_argument("--gif-frames", type=int, default=80, help="at most this many frames in the GIF")
    _overrides(q)
    q.set_defaults(func=cmd_track)


def _scenario(args: argparse.Namespace) -> Any:
    from tubeherd.scenario import load_scenario

    return load_scenario(args.scenario, args.set or ())


def _read_image(path: Path) -> np.ndarray | None:
    from tubeherd.perception.opencv import require_cv2

    cv2 = require_cv2()
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else np.zeros(0, np.uint8)
    return cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None


def _image_files(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        elif p.is_file():
            out.append(p)
        else:
            raise InputError(f"{p}: no such image file or folder")
    return out


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Calibrate from board images and a floor image; write the calibration YAML."""
    from tubeherd.perception.calibrate import calibrate

    sc = _scenario(args)
    out = Path(args.out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"--out {args.out}: expected a file ending in .yaml or .yml")
    files = _image_files(args.board)
    images = []
    for f in files:
        im = _read_image(f)
        if im is None:
            raise InputError(f"{f}: not a readable image")
        images.append(im)
    floor = _read_image(Path(args.floor))
    if floor is None:
        raise InputError(f"{args.floor}: not a readable image")
    cal = calibrate(images, floor, sc.camera, (sc.arena.width, sc.arena.height))
    cal.write(out)
    c = cal.camera
    print(
        f"calibrated {c.width}x{c.height}: fx {c.K[0, 0]:.1f} fy {c.K[1, 1]:.1f} px, "
        f"centre ({c.K[0, 2]:.1f}, {c.K[1, 2]:.1f}) px, k1 {c.dist[0]:+.4f} k2 {c.dist[1]:+.4f}"
    )
    print(
        f"  board: {cal.views} of {len(images)} views, RMS reprojection {cal.rms_px:.3f} px; "
        f"floor: tags {list(cal.tags)}, RMS {cal.floor_rms_px:.3f} px; camera "
        f"{c.center[2]:.3f} m above the floor"
    )
    print(f"wrote {out}")
    return 0


def frames_of(source: str, fps: float) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
    """``(index, t, image or None, name)`` of each frame of a video file or an image folder
    (an unreadable image in a folder is a None image); InputError when the source cannot
    be read at all."""
    from tubeherd.perception.opencv import require_cv2

    cv2 = require_cv2()
    p = Path(source)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError(f"{source}: a folder with no images ({', '.join(IMAGE_SUFFIXES)})")
        for i, f in enumerate(files):
            yield i, i / fps, _read_image(f), f.name
        return
    if not p.is_file():
        raise InputError(f"{source}: no such video file or image folder")
    cap = cv2.VideoCapture(str(p))
    try:
        ok, image = cap.read() if cap.isOpened() else (False, None)
        if not ok:
            raise InputError(f"{source}: not a readable video")
        rate = cap.get(cv2.CAP_PROP_FPS) or fps
        i = 0
        while ok:
            yield i, i / rate, image, f"frame {i}"
            ok, image = cap.read()
            i += 1
    finally:
        cap.release()


def cmd_track(args: argparse.Namespace) -> int:
    """Detect and track in every frame; write observations.jsonl and track.gif."""
    from tubeherd.perception.calibrate import load_calibration
    from tubeherd.perception.camera import Frame
    from tubeherd.perception.draw import draw_detection
    from tubeherd.perception.opencv import require_cv2
    from tubeherd.perception.track import CameraPerception
    from tubeherd.runner import _jsonable, observation_record

    cv2 = require_cv2()
    sc = _scenario(args)
    cal = load_calibration(args.calibration)
    cs = sc.camera
    rig = cal.rig
    for key in ("dictionary", "robot_tags"):
        want = cs.dictionary if key == "dictionary" else list(cs.robot_tags)
        if key in rig and rig[key] != want:
            raise InputError(
                f"{args.calibration}: made for {key} {rig[key]}, the scenario's camera has {want}"
            )
    fps = args.fps or 1.0 / sc.simulation.control_period
    if not fps > 0:
        raise InputError(f"--fps {args.fps}: must be positive")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames}: must be at least 1")
    out = Path(args.out)  # made once the input is known good (an OSError: exit 2)
    frames = frames_of(args.video, fps)
    first = next(frames)
    image = first[2]
    if image is None:
        raise InputError(f"{args.video}: its first frame ({first[3]}) is not a readable image")
    H, W = image.shape[:2]
    cam = cal.camera
    if (W, H) != cam.size:
        raise InputError(
            f"{args.calibration} is for {cam.width}x{cam.height} images; {args.video} has "
            f"{W}x{H}: calibrate this camera at this resolution"
        )
    perception = CameraPerception.from_scenario(sc, cam, priors=False)
    out.mkdir(parents=True, exist_ok=True)
    log_path, gif_path = out / "observations.jsonl", out / "track.gif"
    gif: list[np.ndarray] = []
    every = 1
    n = 0
    with log_path.open("w") as log:

        def write(rec: dict[str, Any]) -> None:
            log.write(json.dumps(_jsonable(rec), separators=(",", ":")) + "\n")

        write(
            {
                "type": "header",
                "source": str(args.video),
                "calibration": str(args.calibration),
                "scenario": sc.name,
                "image_size": [W, H],
            }
        )
        for i, t, img, name in _chain(first, frames):
            if args.max_frames is not None and i >= args.max_frames:
                break
            if img is not None and img.shape[:2] != (H, W):
                img = None
                name += " (another size: skipped)"
            obs = perception.perceive(Frame(t, img, i))
            det = perception.last
            status = det.status if img is not None or det.status != "no frame" else "unreadable"
            write(
                {
                    "type": "observation",
                    "frame": i,
                    "name": name,
                    "status": status,
                    **observation_record(obs),
                    "detected": {"robots": det.robots, "markers": det.markers},
                }
            )
            n += 1
            if img is not None and i % every == 0:
                small = draw_detection(img, det, obs, cam)
                scale = 640 / W
                small = cv2.resize(small, (640, round(H * scale)), interpolation=cv2.INTER_AREA)
                gif.append(cv2.cvtColor(small, cv2.COLOR_BGR2RGB))
                if len(gif) > args.gif_frames:
                    gif, every = gif[::2], every * 2
        write({"type": "end", "frames": n, "summary": perception.summary()})
    _write_gif(gif, gif_path, 1000.0 * every / fps)
    s = perception.summary()
    rates = s["robot_detection_rate"]
    print(
        f"{n} frames: robots found in {100 * rates[0]:.0f} % and {100 * rates[1]:.0f} %, "
        f"the object in {100 * s['object_detection_rate']:.0f} %, beads "
        f"{100 * s['bead_detection_rate']:.0f} %; {s['perceive_ms_median']:.1f} ms a frame (median)"
    )
    print(f"wrote {log_path}")
    print(f"wrote {gif_path}")
    return 0


def _chain(first: Any, rest: Iterator[Any]) -> Iterator[Any]:
    yield first
    yield from rest


def _write_gif(frames: list[np.ndarray], path: Path, ms: float) -> None:
    from PIL import Image

    if not frames:
        frames = [np.zeros((8, 8, 3), np.uint8)]
    ims = [Image.fromarray(f) for f in frames]
    ims[0].save(path, save_all=True, append_images=ims[1:], duration=max(20, round(ms)), loop=0)
