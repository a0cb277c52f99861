"""Tests of the drawing layer: pixel colours at known data points, artist
geometry, frame counts. Everything is rendered on Agg canvases in memory or in
pytest's tmp_path."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from PIL import Image

from tubeherd.core import Observation, Rect
from tubeherd.viz import plots

R_E = 0.04
ARENA = Rect(0.0, 0.0, 1.4, 0.8)
RECEPTACLE = Rect(0.0, 0.55, 0.3, 0.8)
BOX = np.array([[0.9, 0.15], [1.1, 0.15], [1.1, 0.3], [0.9, 0.3], [1.0, 0.22], [0.95, 0.2]])
# An L of 0.15 m legs, 0.05 m thick, corner at (0.55, 0.35).
L_SHAPE = np.array(
    [[0.0, 0.0], [0.15, 0.0], [0.15, 0.05], [0.05, 0.05], [0.05, 0.15], [0.0, 0.15]]
) + [0.55, 0.35]
ROBOTS = np.array([[0.45, 0.55, 0.0], [0.45, 0.22, 0.0]])
MARKERS = np.array([[0.80, 0.58], [0.85, 0.40], [0.80, 0.22]])


def make_obs(t: float = 0.0, shift: float = 0.0, markers: np.ndarray = MARKERS) -> Observation:
    d = np.array([shift, 0.0])
    return Observation(
        t=t,
        robots=ROBOTS + [shift, 0.0, 0.0],
        markers=markers + d,
        objects=(L_SHAPE + d,),
        obstacles=(BOX,),
        receptacle=RECEPTACLE,
        arena=ARENA,
    )


def render(obs: Observation, **kwargs) -> tuple[Figure, object, np.ndarray]:
    """Draw ``obs`` on a fresh Agg figure; return figure, axes and RGB in [0, 1]."""
    fig = Figure(figsize=(6.4, 3.9), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.1, 0.12, 0.85, 0.8))
    plots.draw_observation(ax, obs, robot_radius=R_E, **kwargs)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3].astype(float) / 255.0
    return fig, ax, rgb


def pixel(ax, rgb: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    """RGB of the pixel at data point ``xy`` (image rows run top-down)."""
    x, y = ax.transData.transform(xy)
    return rgb[rgb.shape[0] - 1 - int(round(y)), int(round(x))]


def is_blueish(c: np.ndarray) -> bool:
    return c[2] > c[0] + 0.15 and c[2] > c[1] + 0.05


def is_grey(c: np.ndarray) -> bool:
    return float(np.ptp(c)) < 0.04 and 0.3 < c.mean() < 0.75


def is_orange(c: np.ndarray) -> bool:
    return c[0] > 0.85 and 0.4 < c[1] < 0.7 and c[2] < 0.35


def is_red(c: np.ndarray) -> bool:
    return c[0] > 0.7 and c[1] < 0.3 and c[2] < 0.3


def is_floor(c: np.ndarray) -> bool:
    return bool(np.all(c > 0.98))


def gid_artists(ax, gid: str) -> list:
    return [a for a in itertools.chain(ax.patches, ax.lines, ax.texts) if a.get_gid() == gid]


def test_colours_at_known_points() -> None:
    _, ax, rgb = render(make_obs())
    assert is_blueish(pixel(ax, rgb, (0.15, 0.67))), pixel(ax, rgb, (0.15, 0.67))
    assert is_grey(pixel(ax, rgb, (1.0, 0.26))), pixel(ax, rgb, (1.0, 0.26))
    # The corner square of the L and both legs are orange ...
    for xy in [(0.575, 0.375), (0.67, 0.375), (0.575, 0.47)]:
        assert is_orange(pixel(ax, rgb, xy)), (xy, pixel(ax, rgb, xy))
    # ... the notch of the L (inside its hull) is floor: the outline is not hulled.
    assert is_floor(pixel(ax, rgb, (0.66, 0.46)))
    for q in MARKERS:
        assert is_red(pixel(ax, rgb, tuple(q))), (q, pixel(ax, rgb, tuple(q)))
    assert is_floor(pixel(ax, rgb, (1.2, 0.6)))
    assert is_floor(pixel(ax, rgb, (0.3, 0.1)))
    # Robot 1 green, robot 2 purple, sampled beside the heading line.
    c1 = pixel(ax, rgb, (0.45, 0.55 + 0.6 * R_E))
    c2 = pixel(ax, rgb, (0.45, 0.22 + 0.6 * R_E))
    assert c1[1] > c1[0] + 0.2 and c1[1] > c1[2] + 0.2, c1
    assert c2[2] > c2[1] + 0.2 and c2[0] > c2[1] + 0.1, c2
    # Walls: dark outline on the arena's edge.
    assert pixel(ax, rgb, (0.7, 0.0)).mean() < 0.3
    assert pixel(ax, rgb, (1.4, 0.4)).mean() < 0.3


def test_axes_limits_units_and_aspect() -> None:
    _, ax, _ = render(make_obs(), title="a title")
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert x0 < 0.0 < 1.4 < x1 and x1 - x0 < 1.5
    assert y0 < 0.0 < 0.8 < y1 and y1 - y0 < 0.9
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    assert ax.get_title() == "a title"
    # Robots are discs of r_e, the heading line is r_e long along theta.
    disc = gid_artists(ax, "robot1")[0]
    assert isinstance(disc, Circle) and disc.get_radius() == pytest.approx(R_E)
    hx, hy = gid_artists(ax, "heading1")[0].get_data()
    assert np.hypot(hx[1] - hx[0], hy[1] - hy[0]) == pytest.approx(R_E)
    assert np.arctan2(hy[1] - hy[0], hx[1] - hx[0]) == pytest.approx(ROBOTS[0, 2])
    # Obstacle filled as its convex hull: the two interior points are dropped.
    (obstacle,) = gid_artists(ax, "obstacle")
    assert len(obstacle.get_xy()) - 1 == 4  # Polygon closes itself


def test_ghost_is_lighter_than_final() -> None:
    _, _, final = render(make_obs(), style="final")
    _, _, ghost = render(make_obs(), style="ghost")
    assert ghost.mean() > final.mean() + 0.003
    with pytest.raises(ValueError, match="style"):
        render(make_obs(), style="bogus")


def test_nan_markers_are_skipped() -> None:
    markers = MARKERS.copy()
    markers[1] = np.nan
    _, ax, rgb = render(make_obs(markers=markers))
    (tube,) = gid_artists(ax, "tube")
    xy = np.asarray(tube.get_xydata())
    assert xy.shape == (4, 2)  # robot 1, q_1, q_3, robot 2
    np.testing.assert_allclose(xy[0], ROBOTS[0, :2])
    np.testing.assert_allclose(xy[1:3], MARKERS[[0, 2]])
    np.testing.assert_allclose(xy[-1], ROBOTS[1, :2])
    (dots,) = gid_artists(ax, "markers")
    assert np.asarray(dots.get_xydata()).shape == (2, 2)
    assert is_red(pixel(ax, rgb, tuple(MARKERS[0])))
    assert not is_red(pixel(ax, rgb, tuple(MARKERS[1])))

    _, ax, _ = render(make_obs(markers=np.full((3, 2), np.nan)))
    assert np.asarray(gid_artists(ax, "tube")[0].get_xydata()).shape == (2, 2)
    assert np.asarray(gid_artists(ax, "markers")[0].get_xydata()).shape == (0, 2)


def test_tube_polyline_vertices_all_markers() -> None:
    _, ax, _ = render(make_obs())
    xy = np.asarray(gid_artists(ax, "tube")[0].get_xydata())
    np.testing.assert_allclose(xy, np.vstack([ROBOTS[:1, :2], MARKERS, ROBOTS[1:, :2]]))


def test_enclosing_circle_drawn() -> None:
    _, ax, _ = render(make_obs(), show_mec=True)
    (mec,) = gid_artists(ax, "mec")
    # The L's farthest corners (0.15, 0) and (0, 0.15) span the circle.
    np.testing.assert_allclose(mec.center, [0.55 + 0.075, 0.35 + 0.075], atol=1e-9)
    assert mec.get_radius() == pytest.approx(0.15 / np.sqrt(2), abs=1e-9)
    _, ax, _ = render(make_obs())
    assert gid_artists(ax, "mec") == []


def run(n: int) -> list[Observation]:
    return [make_obs(t=0.15 * k, shift=-0.3 * k / max(n - 1, 1)) for k in range(n)]


def test_snapshot_figure_counts_robot_pairs(tmp_path) -> None:
    path = tmp_path / "snap.png"
    fig = plots.snapshot_figure(run(30), robot_radius=R_E, n_ghosts=6, title="t", path=path)
    (ax,) = fig.axes
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(circles) == 2 * (6 + 1)
    for gid in ("robot1", "robot2"):
        discs = gid_artists(ax, gid)
        assert len(discs) == 7
        alphas = sorted(d.get_alpha() for d in discs)
        assert alphas[-1] == 1.0 and alphas[-2] < 0.5  # one dark, six light
    # The dark pair is the last state, the first ghost the first state.
    final = [d for d in gid_artists(ax, "robot1") if d.get_alpha() == 1.0][0]
    np.testing.assert_allclose(final.center, ROBOTS[0, :2] + [-0.3, 0.0])
    xs = sorted(d.center[0] for d in gid_artists(ax, "robot1"))
    assert xs[-1] == pytest.approx(ROBOTS[0, 0])
    with Image.open(path) as im:
        assert im.size[0] == round(6.4 * 120)
    # A run shorter than n_ghosts shows every state once.
    fig = plots.snapshot_figure(run(3), robot_radius=R_E, n_ghosts=6)
    assert len([p for p in fig.axes[0].patches if isinstance(p, Circle)]) == 2 * 3
    fig = plots.snapshot_figure(run(1), robot_radius=R_E, n_ghosts=6)
    assert len([p for p in fig.axes[0].patches if isinstance(p, Circle)]) == 2


def test_scene_png(tmp_path) -> None:
    out = plots.scene_png(
        make_obs(), tmp_path / "sub" / "scene.png", robot_radius=R_E, title="scene"
    )
    assert out == tmp_path / "sub" / "scene.png"
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] == round(6.4 * 120)
        rgb = np.asarray(im.convert("RGB"), dtype=float) / 255.0
    # Some orange (object), red (markers) and blue (receptacle) pixels exist.
    assert (
        np.sum((rgb[..., 0] > 0.85) & (np.abs(rgb[..., 1] - 0.56) < 0.08) & (rgb[..., 2] < 0.3))
        > 200
    )
    assert np.sum((rgb[..., 0] > 0.8) & (rgb[..., 1] < 0.2) & (rgb[..., 2] < 0.2)) > 10
    assert np.sum((rgb[..., 2] > rgb[..., 0] + 0.15) & (rgb[..., 2] > 0.8)) > 5000


def test_animate_frames_and_size(tmp_path) -> None:
    out = plots.animate(run(25), tmp_path / "a.gif", robot_radius=R_E, fps=10, max_frames=10)
    with Image.open(out) as im:
        assert im.n_frames == 10
        assert im.size[0] == 500 and 300 < im.size[1] < 350
        assert im.info["duration"] == 100
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=float)
        im.seek(9)
        last = np.asarray(im.convert("RGB"), dtype=float)
    orange = (first[..., 0] > 220) & (first[..., 2] < 90) & (first[..., 1] > 100)
    assert orange.sum() > 50
    # The object moved 0.3 m left: its orange centroid moves 0.3 m times the scale,
    # 433 px of axes over the arena's 1.4 m plus a 2 % margin each side (89 px).
    orange_last = (last[..., 0] > 220) & (last[..., 2] < 90) & (last[..., 1] > 100)
    dx = np.nonzero(orange_last)[1].mean() - np.nonzero(orange)[1].mean()
    assert -0.3 * 433 / (1.4 * 1.04) == pytest.approx(dx, abs=3)

    # Fewer observations than max_frames: one frame each; other size and fps.
    out = plots.animate(
        run(4), tmp_path / "b.gif", robot_radius=R_E, fps=5, trail=False, width_in=4.0, dpi=80
    )
    with Image.open(out) as im:
        assert im.n_frames == 4 and im.size[0] == 320
        assert im.info["duration"] == 200


def test_animate_time_stamp_and_trail(tmp_path) -> None:
    frames: list = []

    class Spy(plots._PaletteGifWriter):
        def grab_frame(self, **kwargs):
            ax = self.fig.axes[0]
            frames.append(
                (
                    gid_artists(ax, "clock")[0].get_text(),
                    len(gid_artists(ax, "trail")[0].get_xdata()),
                )
            )
            super().grab_frame(**kwargs)

    original = plots._PaletteGifWriter
    plots._PaletteGifWriter = Spy
    try:
        plots.animate(run(5), tmp_path / "c.gif", robot_radius=R_E)
    finally:
        plots._PaletteGifWriter = original
    assert [n for _, n in frames] == [1, 2, 3, 4, 5]
    assert frames[0][0].strip() == "t =   0.00 s"
    assert frames[-1][0].strip() == "t =   0.60 s"


def test_timeseries_figure(tmp_path) -> None:
    t = np.linspace(0.0, 10.0, 101)
    err = np.abs(np.sin(t)) * 0.05
    err[40:50] = np.nan
    series = {
        "||p_v - p_t|| (m)": err,
        "theta (rad)": np.cos(t),
        "tube prediction error (m)": {"measured": err, "predicted": 0.9 * err},
        "object prediction error (m)": np.c_[err - 0.02, 0.01 - err],
    }
    path = tmp_path / "ts.png"
    fig = plots.timeseries_figure(
        t, series, bands={"tube prediction error (m)": (0.0, 0.06)}, path=path
    )
    axes = fig.axes
    assert len(axes) == 4
    assert [ax.get_title(loc="left") for ax in axes] == list(series)
    assert all(ax.get_shared_x_axes().joined(axes[0], ax) for ax in axes)
    assert axes[-1].get_xlabel() == "t (s)"
    assert axes[0].get_xlim() == pytest.approx((0.0, 10.0))
    data_lines = [ln for ln in axes[0].lines if ln.get_gid() is None]
    assert len(data_lines) == 1
    y = np.asarray(data_lines[0].get_ydata(), dtype=float)
    assert np.isnan(y[40:50]).all() and np.isfinite(y[:40]).all()
    assert len([ln for ln in axes[2].lines if ln.get_gid() is None]) == 2
    assert len([ln for ln in axes[3].lines if ln.get_gid() is None]) == 2
    (band,) = [p for p in axes[2].patches if p.get_gid() == "band"]
    ys = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1]
    assert (ys.min(), ys.max()) == pytest.approx((0.0, 0.06))
    edges = [ln.get_ydata()[0] for ln in axes[2].lines if ln.get_gid() == "band_edge"]
    assert sorted(edges) == pytest.approx([0.0, 0.06])
    assert not [p for p in axes[0].patches if p.get_gid() == "band"]
    assert path.stat().st_size > 0

    with pytest.raises(ValueError, match="theta"):
        plots.timeseries_figure(t, {"theta": t[:-1]})
    with pytest.raises(ValueError, match="unknown"):
        plots.timeseries_figure(t, {"theta": t}, bands={"nope": (0, 1)})


def test_gid_lines_are_line2d() -> None:
    _, ax, _ = render(make_obs(), show_mec=True)
    for gid in ("tube", "markers", "heading1", "heading2", "p_t"):
        (a,) = gid_artists(ax, gid)
        assert isinstance(a, Line2D)
