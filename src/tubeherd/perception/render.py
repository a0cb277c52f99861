"""Frames of the top-view camera rendered from the simulated state.

MuJoCo's offscreen renderer draws the world (floor, walls, obstacles, objects, the tube,
the robots) through EGL or OSMesa, which need no GPU and no display (``MUJOCO_GL=egl``,
the default here, or ``osmesa``; Debian's ``libegl1 libegl-mesa0 libgl1-mesa-dri`` or
``libosmesa6``). What the real rig adds is drawn into MuJoCo's scene as decoration each
frame (it never touches the physics): the ArUco tag on each robot's white top, the
corner tags on the floor, the red beads at the tube's m feature points, the blue
receptacle. MuJoCo renders an ideal pinhole looking along the camera's axis; the lens
(principal point, distortion) is then applied with :func:`cv2.remap`, and what a real
camera adds (:class:`~tubeherd.scenario.schema.ImageEffects`: lighting, glare, blur,
sensor noise, JPEG) after that.

:class:`CameraPlant` is a plant whose sensor is this camera: ``step`` returns a
:class:`~tubeherd.perception.camera.Frame`. :func:`render_board_view` makes a view of the
ChArUco board for calibration (a homography of OpenCV's board image, then the same lens).
"""

from __future__ import annotations

import functools
import math
import os
from typing import Any

import numpy as np

from tubeherd.core import Command, Observation
from tubeherd.errors import InputError
from tubeherd.perception.camera import CameraModel, Frame
from tubeherd.perception.opencv import require_cv2
from tubeherd.perception.rig import BoardSpec, corner_tag_centres, tag_cells, tag_frame
from tubeherd.plants.wrappers import PlantWrapper

__all__ = [
    "COLOURS",
    "CameraPlant",
    "RenderUnavailable",
    "SceneRenderer",
    "apply_effects",
    "render_board_view",
]

#: Colours of what the renderer adds (RGBA, 0-1).
COLOURS = {
    "bead": (0.85, 0.08, 0.08, 1.0),
    "receptacle": (0.25, 0.40, 0.85, 1.0),
    "white": (0.95, 0.95, 0.95, 1.0),
    "black": (0.04, 0.04, 0.04, 1.0),
}
_ROBOT_TOP = 0.05  # height of a robot's top face, m (mjcf: ROBOT_Z + ROBOT_HALF_HEIGHT)
_LAYER = 0.0002  # thickness of a flat decoration, m


class RenderUnavailable(InputError):
    """No offscreen OpenGL (EGL or OSMesa) could be had."""


def _gl_context(width: int, height: int) -> Any:
    """An offscreen OpenGL context of MUJOCO_GL's kind (egl unless osmesa), made current."""
    kind = os.environ.get("MUJOCO_GL", "egl").strip().lower()
    kind = kind if kind in ("egl", "osmesa") else "egl"
    try:
        if kind == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.egl import GLContext
        ctx = GLContext(width, height)
        ctx.make_current()
    except Exception as e:  # noqa: BLE001 - any failure of the GL stack means the same
        raise RenderUnavailable(
            f"no offscreen OpenGL ({kind}) for rendering the camera: {type(e).__name__}: {e}. "
            "Install Debian's libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 with "
            "MUJOCO_GL=osmesa (make test does it)"
        ) from None
    return ctx


def _ideal_camera(camera: CameraModel) -> tuple[np.ndarray, int, int, np.ndarray, np.ndarray]:
    """The ideal pinhole (K0, W0, H0) that sees every ray of ``camera``, looking along its
    axis with square pixels, and the maps from ``camera``'s pixels into its image."""
    return _ideal_lens(camera.width, camera.height, camera.K.tobytes(), camera.dist.tobytes())


@functools.lru_cache(maxsize=8)
def _ideal_lens(
    W: int, H: int, K_bytes: bytes, dist_bytes: bytes
) -> tuple[np.ndarray, int, int, np.ndarray, np.ndarray]:
    cv2 = require_cv2()
    K = np.frombuffer(K_bytes).reshape(3, 3)
    dist = np.frombuffer(dist_bytes)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
    xy = cv2.undistortPoints(pts, K, dist, None, None, None, crit).reshape(-1, 2)
    f0 = float(K[0, 0])
    W0 = 2 * math.ceil(f0 * np.abs(xy[:, 0]).max()) + 6
    H0 = 2 * math.ceil(f0 * np.abs(xy[:, 1]).max()) + 6
    K0 = np.array([[f0, 0, (W0 - 1) / 2], [0, f0, (H0 - 1) / 2], [0, 0, 1]])
    mx = (f0 * xy[:, 0] + K0[0, 2]).reshape(H, W).astype(np.float32)
    my = (f0 * xy[:, 1] + K0[1, 2]).reshape(H, W).astype(np.float32)
    mx, my = cv2.convertMaps(mx, my, cv2.CV_16SC2)  # fixed point: remaps 3x faster
    return K0, W0, H0, mx, my


class SceneRenderer:
    """Renders a :class:`~tubeherd.plants.sim.World` as the camera of ``settings`` sees it.

    Parameters
    ----------
    world : World
        The simulated world (its model's visual settings are set for offscreen rendering).
    settings : CameraSettings
        The scenario's ``camera`` section (the rig's tags and colours, the effects).
    camera : CameraModel, optional
        The camera (default: the one ``settings`` describes).
    resolution : (int, int), optional
        Render at this size instead (the same lens and mount).
    """

    def __init__(
        self,
        world: Any,
        settings: Any,
        camera: CameraModel | None = None,
        resolution: tuple[int, int] | None = None,
    ) -> None:
        import mujoco

        self.mujoco = mujoco
        self.world = world
        self.settings = settings
        self.camera = camera or CameraModel.from_settings(settings, resolution)
        self.K0, self.W0, self.H0, self._mx, self._my = _ideal_camera(self.camera)
        m = world.model
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.W0)
        m.vis.global_.offheight = max(m.vis.global_.offheight, self.H0)
        m.vis.headlight.ambient[:] = 0.45
        m.vis.headlight.diffuse[:] = 0.55
        m.vis.headlight.specular[:] = 0.0
        m.vis.quality.offsamples = 4
        self._ctx = _gl_context(self.W0, self.H0)
        self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(m, maxgeom=m.ngeom + 1500)
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._rect = mujoco.MjrRect(0, 0, self.W0, self.H0)
        self._rgb = np.empty((self.H0, self.W0, 3), dtype=np.uint8)
        self._robot_cells = [tag_cells(settings.dictionary, i) for i in settings.robot_tags]
        self._corner_cells = [tag_cells(settings.dictionary, i) for i in settings.corner_tags]
        sc = world.scenario
        self._corners = corner_tag_centres(
            sc.arena.width, sc.arena.height, settings.corner_tag_offset
        )

    # ---------------------------------------------------------------- rendering

    def render_ideal(self) -> np.ndarray:
        """The ideal pinhole's RGB image (H0, W0, 3) of the world's state now."""
        mj = self.mujoco
        w = self.world
        mj.mjv_updateScene(
            w.model, w.data, self._opt, None, self._cam, mj.mjtCatBit.mjCAT_ALL, self._scene
        )
        C = self.camera.center
        R = self.camera.R
        near, far = 0.05, 10.0
        for gl in self._scene.camera:
            gl.pos[:] = C
            gl.forward[:] = R[2]  # the camera's z axis in the world
            gl.up[:] = -R[1]
            gl.frustum_near, gl.frustum_far = near, far
            half = near * (self.H0 / 2) / self.K0[1, 1]
            gl.frustum_bottom, gl.frustum_top = -half, half
            gl.frustum_center, gl.frustum_width = 0.0, 0.0
            gl.orthographic = 0
        self._decorate()
        mj.mjr_render(self._rect, self._scene, self._con)
        mj.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return np.flipud(self._rgb)

    def render_clean(self) -> np.ndarray:
        """The camera's BGR image (H, W, 3) of the state now, through its lens, no effects."""
        cv2 = require_cv2()
        ideal = self.render_ideal()
        img = cv2.remap(ideal, self._mx, self._my, cv2.INTER_LINEAR, borderValue=(0, 0, 0))
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)

    def render(self, rng: np.random.Generator | None = None, effects: Any = None) -> np.ndarray:
        """The camera's BGR image of the state now with the settings' image effects."""
        img = self.render_clean()
        fx = self.settings.effects if effects is None else effects
        return apply_effects(img, fx, rng or np.random.default_rng(0), self.camera)

    def close(self) -> None:
        if self._con is not None:
            self._ctx.make_current()
            self._con.free()
            self._con = None
            self._ctx.free()

    # --------------------------------------------------------------- decoration

    def _geom(self, kind: Any, size: Any, pos: Any, rgba: Any, yaw: float = 0.0) -> None:
        s = self._scene
        if s.ngeom >= s.maxgeom:
            return
        c, si = math.cos(yaw), math.sin(yaw)
        mat = np.array([[c, -si, 0], [si, c, 0], [0, 0, 1]], dtype=float).ravel()
        self.mujoco.mjv_initGeom(
            s.geoms[s.ngeom],
            kind,
            np.asarray(size, dtype=float),
            np.asarray(pos, dtype=float),
            mat,
            np.asarray(rgba, dtype=np.float32),
        )
        s.ngeom += 1

    def _tag(self, cells: np.ndarray, x: float, y: float, theta: float, size: float, z: float):
        """A tag whose black cells' top is at height ``z``: the cells (runs along each row
        merged) over a white square with a one-cell quiet zone."""
        box = self.mujoco.mjtGeom.mjGEOM_BOX
        n = len(cells)
        cell = size / n
        f, r = tag_frame(x, y, theta)
        half = _LAYER / 2
        white = COLOURS["white"]
        self._geom(
            box, [size / 2 + cell, size / 2 + cell, half], [x, y, z - 3 * half], white, theta
        )
        for i, row in enumerate(cells):
            j = 0
            while j < n:
                if not row[j]:
                    j += 1
                    continue
                k = j
                while k < n and row[k]:
                    k += 1
                a = ((j + k) / 2) * cell - size / 2  # along the columns (the heading)
                b = (i + 0.5) * cell - size / 2  # along the rows (the right)
                p = np.array([x, y]) + a * f + b * r
                self._geom(
                    box,
                    [(k - j) * cell / 2, cell / 2, half],
                    [p[0], p[1], z - half],
                    COLOURS["black"],
                    theta,
                )
                j = k

    def _decorate(self) -> None:
        mj, cs, w = self.mujoco, self.settings, self.world
        sc = w.scenario
        rz = sc.receptacle.rect
        self._geom(
            mj.mjtGeom.mjGEOM_BOX,
            [*(rz.size / 2), _LAYER / 2],
            [*rz.center, _LAYER / 2],
            COLOURS["receptacle"],
        )
        for (x, y), cells in zip(self._corners, self._corner_cells, strict=True):
            self._tag(cells, x, y, 0.0, cs.corner_tag_size, 2 * _LAYER)
        obs = w.observe()
        for q in obs.markers:
            self._geom(
                mj.mjtGeom.mjGEOM_SPHERE,
                [cs.bead_diameter / 2, 0, 0],
                [q[0], q[1], cs.bead_height],
                COLOURS["bead"],
            )
        z = max(cs.robot_tag_height, _ROBOT_TOP + 3 * _LAYER)
        for (x, y, th), cells in zip(obs.robots, self._robot_cells, strict=True):
            # a white plate on the robot's top, up to the tag's
            h = (z - 2 * _LAYER - _ROBOT_TOP) / 2
            self._geom(
                mj.mjtGeom.mjGEOM_CYLINDER,
                [sc.robots.radius * 0.95, h, 0],
                [x, y, _ROBOT_TOP + h],
                COLOURS["white"],
            )
            self._tag(cells, x, y, th, cs.robot_tag_size, z)


def apply_effects(
    img: np.ndarray, effects: Any, rng: np.random.Generator, camera: CameraModel
) -> np.ndarray:
    """What a real camera adds to a clean BGR image: gain and a linear fall-off of the
    light, a glare spot, Gaussian blur, sensor noise and JPEG compression (each off at
    its default)."""
    cv2 = require_cv2()
    e = effects
    H, W = img.shape[:2]
    out = img
    if e.brightness != 1.0 or e.light_gradient > 0 or e.glare > 0:
        gain = np.full((1, W), e.brightness, dtype=np.float32)
        if e.light_gradient > 0:
            gain = gain * (1.0 - e.light_gradient * np.linspace(0, 1, W, dtype=np.float32))
        out = img.astype(np.float32) * gain[:, :, None]
        if e.glare > 0:
            cx, cy = rng.uniform(0, W), rng.uniform(0, H)
            s = e.glare_radius / camera.metres_per_pixel()
            gx = np.exp(-((np.arange(W, dtype=np.float32) - cx) ** 2) / (2 * s * s))
            gy = np.exp(-((np.arange(H, dtype=np.float32) - cy) ** 2) / (2 * s * s))
            out += (255.0 * e.glare) * np.outer(gy, gx)[:, :, None]
        out = np.clip(out, 0, 255).astype(np.uint8)
    if e.blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), e.blur)
    if e.noise > 0:
        cv2.setRNGSeed(int(rng.integers(2**31)))
        noise = np.empty(out.shape, np.int16)
        cv2.randn(noise, 0, e.noise)
        out = cv2.add(out, noise, dtype=cv2.CV_8U)  # saturating
    if e.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(e.jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def render_board_view(
    camera: CameraModel,
    board: BoardSpec,
    dictionary: str,
    rvec: np.ndarray,
    tvec: np.ndarray,
    background: int = 150,
) -> np.ndarray:
    """A BGR view of the ChArUco board with its top-left corner at board pose
    (``rvec``, ``tvec``: board to camera), through the camera's lens."""
    cv2 = require_cv2()
    b = board.board(dictionary)
    depth = float(np.asarray(tvec, dtype=float).reshape(3)[2])
    # board art at about twice the image's scale, whole pixels per square and margin
    ppm = 100.0 * max(1, round(0.02 * camera.K[0, 0] / max(depth, 0.2)))
    bw, bh = board.squares[0] * board.square, board.squares[1] * board.square
    margin = board.square / 2
    size = (round((bw + 2 * margin) * ppm), round((bh + 2 * margin) * ppm))
    art = b.generateImage(size, marginSize=round(margin * ppm), borderBits=1)
    K0, W0, H0, mx, my = _ideal_camera(camera)
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    t = np.asarray(tvec, dtype=float).reshape(3)
    # board image pixel (p, q) -> board point ((p + 0.5) / ppm - margin, ...) on z = 0
    S = np.array([[1 / ppm, 0, 0.5 / ppm - margin], [0, 1 / ppm, 0.5 / ppm - margin], [0, 0, 1]])
    Hm = K0 @ np.c_[R[:, :2], t] @ S
    ideal = cv2.warpPerspective(
        art, Hm, (W0, H0), flags=cv2.INTER_LINEAR, borderValue=int(background)
    )
    img = cv2.remap(ideal, mx, my, cv2.INTER_LINEAR, borderValue=int(background))
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


class CameraPlant(PlantWrapper):
    """A simulated world whose sensor is the top-view camera: ``reset`` and ``step`` return
    a :class:`Frame` rendered at the end of the period (stamped with its time), or one
    with no image with probability ``effects.frame_dropout``. ``truth()`` passes through.

    Parameters
    ----------
    plant : Plant
        The world (a :class:`~tubeherd.plants.sim.World`, possibly wrapped in command
        wrappers).
    settings : CameraSettings
        The scenario's ``camera`` section.
    resolution : (int, int), optional
        Render at this size instead of ``settings.resolution``.
    """

    def __init__(self, plant: Any, settings: Any, resolution: tuple[int, int] | None = None):
        super().__init__(plant)
        self.settings = settings
        self.resolution = resolution or tuple(settings.resolution)
        self.camera = CameraModel.from_settings(settings, self.resolution)
        self.renderer: SceneRenderer | None = None
        self._gen = np.random.default_rng(0)
        self._index = 0
        self.render_times: list[float] = []

    def _frame(self, reading: Observation) -> Frame:
        import time

        if self.renderer is None:
            self.renderer = SceneRenderer(self.unwrapped, self.settings, self.camera)
        self._index += 1
        if self._gen.random() < self.settings.effects.frame_dropout:
            return Frame(reading.t, None, self._index)
        t0 = time.perf_counter()
        img = self.renderer.render(self._gen)
        self.render_times.append(time.perf_counter() - t0)
        return Frame(reading.t, img, self._index)

    def reset(self, seed: int | None = 0) -> Frame:
        self._gen = self._rng(seed)
        self._index = 0
        return self._frame(self.plant.reset(seed))

    def step(self, command: Command | np.ndarray) -> Frame:
        return self._frame(self.plant.step(command))

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        self.plant.close()
