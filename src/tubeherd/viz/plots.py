"""Figures and animations of runs, drawn with matplotlib only.

Top views are in metres on the world frame of :class:`~tubeherd.types.Observation`
(REP-103: x right, y up in the picture). What is drawn, back to front:

- the floor (white) and the receptacle ``R_z`` (blue rectangle, as in the paper's
  Fig. 8);
- obstacles, each point set filled as its convex hull (grey);
- objects, each boundary outline filled (orange), and optionally their minimum
  enclosing circle (centre ``p_t``, radius ``r_t``, Section II-B);
- the tube as a thick dark line robot 1 -> feature points ``q_j`` -> robot 2,
  with the feature points as red dots (the paper's red markers); NaN (occluded)
  rows are skipped;
- the two robots as discs of radius ``r_e`` with a heading line, robot 1 green
  and robot 2 purple;
- the arena walls as a thick dark outline.

``style="final"`` draws opaque, dark colours; ``style="ghost"`` draws the moving
parts light and transparent, for the intermediate states of a snapshot figure
(the paper's Fig. 8: "the light snapshots are the states during this process,
while the dark snapshots are each task's final configuration").

Figures are built on :class:`matplotlib.figure.Figure` with an Agg canvas, not
through ``pyplot``, so nothing is registered globally, nothing blocks and a
figure is freed as soon as it is no longer referenced. Artists carry ``gid``
tags (``"robot1"``, ``"robot2"``, ``"heading1"``, ``"heading2"``, ``"tube"``,
``"markers"``, ``"object"``, ``"obstacle"``, ``"receptacle"``, ``"walls"``,
``"mec"``, ``"p_t"``, ``"trail"``, ``"clock"``) so that callers and tests can find
them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon, Rectangle
from PIL import Image

from tubeherd.core import Observation, Rect
from tubeherd.model.geometry import convex_hull, minimum_enclosing_circle

__all__ = [
    "Palette",
    "animate",
    "draw_observation",
    "enclosing_circle",
    "scene_png",
    "scene_image",
    "snapshot_figure",
    "timeseries_figure",
]

STYLES = ("final", "ghost")


@dataclass(frozen=True)
class Palette:
    """Colours of a top view (any matplotlib colour specification).

    Attributes
    ----------
    floor : str
        Background of the axes.
    walls : str
        The arena's outline.
    receptacle : str
        Fill and edge of the receptacle ``R_z``.
    obstacle : str
        Fill of obstacles (edges are drawn darker).
    obj : str
        Fill of objects (edges are drawn darker).
    robot1, robot2 : str
        The two robots' discs.
    tube : str
        The tube polyline.
    marker : str
        The tube's feature points ``q_j``.
    mec : str
        The objects' minimum enclosing circle and the trail of ``p_t``.
    """

    floor: str = "#ffffff"
    walls: str = "#2b2b2b"
    receptacle: str = "#2f6fd0"
    obstacle: str = "#8a8a8a"
    obj: str = "#f28e2b"
    robot1: str = "#2ca02c"
    robot2: str = "#8e5bbf"
    tube: str = "#262626"
    marker: str = "#e41a1c"
    mec: str = "#7a3d00"


_PALETTE = Palette()

# z-order of the layers: ghosts stay under the final state, walls on top.
_Z_RECEPTACLE, _Z_OBSTACLE, _Z_GHOST, _Z_FINAL, _Z_WALLS = 1.0, 2.0, 3.0, 6.0, 10.0


def _darker(color: str, factor: float = 0.65) -> tuple[float, float, float]:
    """``color`` scaled towards black by ``factor`` (1 keeps it)."""
    rgb = np.asarray(mcolors.to_rgb(color))
    return tuple(float(c) for c in rgb * factor)


def _lighter(color: str, amount: float) -> tuple[float, float, float]:
    """``color`` blended towards white, ``amount`` in [0, 1] (1 is white)."""
    rgb = np.asarray(mcolors.to_rgb(color))
    return tuple(float(c) for c in rgb + (1.0 - rgb) * amount)


def _check_style(style: str) -> bool:
    """True for ``"ghost"``, False for ``"final"``; ValueError otherwise."""
    if style not in STYLES:
        raise ValueError(f"style must be one of {STYLES}, got {style!r}")
    return style == "ghost"


# --------------------------------------------------------------------------- #
# Small geometry used for drawing
# --------------------------------------------------------------------------- #


def _finite_rows(points: np.ndarray) -> np.ndarray:
    """The rows of an (n, 2) array with no NaN or inf, shape (k, 2)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return p[np.all(np.isfinite(p), axis=1)]


def enclosing_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Minimum enclosing circle ``(p_t, r_t)`` of an object outline (Section II-B)."""
    return minimum_enclosing_circle(_finite_rows(points))


# --------------------------------------------------------------------------- #
# Top view
# --------------------------------------------------------------------------- #


def _view_limits(arena: Rect) -> tuple[float, float, float, float]:
    """Axes limits: the arena plus a small margin for the wall outline."""
    pad = 0.02 * float(max(arena.size))
    return arena.xmin - pad, arena.xmax + pad, arena.ymin - pad, arena.ymax + pad


def _points_per_metre(ax: Axes) -> float:
    """Approximate scale of the axes, typographic points per data metre."""
    fig = ax.figure
    width_pt = ax.get_position().width * fig.get_figwidth() * 72.0
    height_pt = ax.get_position().height * fig.get_figheight() * 72.0
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    return float(min(width_pt / abs(x1 - x0), height_pt / abs(y1 - y0)))


def draw_static(
    ax: Axes,
    obs: Observation,
    *,
    style: str = "final",
    label: bool = True,
    palette: Palette = _PALETTE,
) -> None:
    """Draw what does not move: floor, walls, receptacle and obstacles.

    Also sets the limits to the arena, an equal aspect and the axis labels.

    Parameters
    ----------
    ax : Axes
        Target axes.
    obs : Observation
        Supplies ``arena``, ``receptacle`` and ``obstacles``.
    style : {"final", "ghost"}
        Opaque or light drawing.
    label : bool
        Label the axes ``x (m)``, ``y (m)``.
    palette : Palette
        Colours.
    """
    ghost = _check_style(style)
    fade = 0.6 if ghost else 0.0
    x0, x1, y0, y1 = _view_limits(obs.arena)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_facecolor(palette.floor)
    if label:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    ax.tick_params(labelsize=8, direction="out", length=3)

    rz = obs.receptacle
    ax.add_patch(
        Rectangle(
            (rz.xmin, rz.ymin),
            rz.xmax - rz.xmin,
            rz.ymax - rz.ymin,
            facecolor=_lighter(palette.receptacle, 0.55 + 0.6 * fade * 0.5),
            edgecolor=_lighter(palette.receptacle, fade),
            linewidth=1.5,
            zorder=_Z_RECEPTACLE,
            gid="receptacle",
            label="receptacle",
        )
    )
    for pts in obs.obstacles:
        hull = convex_hull(_finite_rows(pts))
        if len(hull) == 0:
            continue
        ax.add_patch(
            Polygon(
                hull,
                closed=True,
                facecolor=_lighter(palette.obstacle, fade),
                edgecolor=_lighter(_darker_hex(palette.obstacle), fade),
                linewidth=1.0,
                joinstyle="miter",
                zorder=_Z_OBSTACLE,
                gid="obstacle",
                label="obstacle",
            )
        )
    a = obs.arena
    ax.add_patch(
        Rectangle(
            (a.xmin, a.ymin),
            a.xmax - a.xmin,
            a.ymax - a.ymin,
            fill=False,
            edgecolor=_lighter(palette.walls, fade),
            linewidth=3.5,
            joinstyle="miter",
            zorder=_Z_WALLS,
            gid="walls",
            label="walls",
        )
    )


def _darker_hex(color: str) -> str:
    return mcolors.to_hex(_darker(color))


class _MovingArtists:
    """The artists of one state of the moving parts (robots, tube, objects),
    created once and updated in place (for animations)."""

    def __init__(
        self,
        ax: Axes,
        obs: Observation,
        *,
        robot_radius: float,
        tube_width: float,
        style: str,
        show_mec: bool,
        label: bool,
        palette: Palette,
    ) -> None:
        ghost = _check_style(style)
        if not robot_radius > 0:
            raise ValueError(f"robot_radius must be positive, got {robot_radius}")
        self.ax = ax
        self.robot_radius = float(robot_radius)
        self.n_objects = len(obs.objects)
        self.show_mec = show_mec
        z = _Z_GHOST if ghost else _Z_FINAL
        alpha = 0.35 if ghost else 1.0
        lw_scale = 0.7 if ghost else 1.0

        # Objects: filled outlines.
        edge_obj = _darker(palette.obj, 0.6)
        self.objects: list[Polygon] = []
        for outline in obs.objects:
            poly = Polygon(
                _outline_xy(outline),
                closed=True,
                facecolor=palette.obj,
                edgecolor=edge_obj,
                linewidth=1.0 * lw_scale,
                alpha=0.3 if ghost else 0.95,
                zorder=z,
                gid="object",
                label="object",
            )
            ax.add_patch(poly)
            self.objects.append(poly)

        # Minimum enclosing circle of all objects (one cluster, as the controller).
        self.mec: Circle | None = None
        self.p_t: Line2D | None = None
        if show_mec:
            c, r = _objects_circle(obs)
            self.mec = Circle(
                c,
                r,
                fill=False,
                edgecolor=palette.mec,
                linestyle=(0, (4, 2)),
                linewidth=1.0 * lw_scale,
                alpha=alpha,
                zorder=z + 0.1,
                gid="mec",
                label="enclosing circle",
            )
            ax.add_patch(self.mec)
            (self.p_t,) = ax.plot(
                [c[0]],
                [c[1]],
                marker="+",
                markersize=6,
                color=palette.mec,
                linestyle="none",
                alpha=alpha,
                zorder=z + 0.1,
                gid="p_t",
            )

        # Tube: robot 1 -> markers -> robot 2.
        ppm = _points_per_metre(ax)
        tube_lw = max(2.2 * lw_scale, tube_width * ppm)
        (self.tube,) = ax.plot(
            *_tube_xy(obs).T,
            color=palette.tube,
            linewidth=tube_lw,
            solid_capstyle="round",
            solid_joinstyle="round",
            alpha=alpha,
            zorder=z + 0.2,
            gid="tube",
            label="tube",
        )
        marker_size = max(3.5, min(7.0, 0.012 * ppm))
        (self.markers,) = ax.plot(
            *_markers_xy(obs).T,
            linestyle="none",
            marker="o",
            markersize=marker_size * (0.85 if ghost else 1.0),
            markerfacecolor=palette.marker,
            markeredgecolor=_darker(palette.marker, 0.55),
            markeredgewidth=0.6,
            alpha=alpha,
            zorder=z + 0.3,
            gid="markers",
            label="markers $q_j$",
        )

        # Robots: discs with a heading line (and their number on the final state).
        self.robots: list[Circle] = []
        self.headings: list[Line2D] = []
        self.numbers: list = []
        for i, color in enumerate((palette.robot1, palette.robot2)):
            disc = Circle(
                (0.0, 0.0),
                self.robot_radius,
                facecolor=color,
                edgecolor=_darker(color, 0.55),
                linewidth=1.0 * lw_scale,
                alpha=0.4 if ghost else 1.0,
                zorder=z + 0.4,
                gid=f"robot{i + 1}",
                label=f"robot {i + 1}",
            )
            ax.add_patch(disc)
            (heading,) = ax.plot(
                [],
                [],
                color="white" if not ghost else _darker(color, 0.6),
                linewidth=1.6 * lw_scale,
                solid_capstyle="round",
                alpha=alpha,
                zorder=z + 0.5,
                gid=f"heading{i + 1}",
            )
            self.robots.append(disc)
            self.headings.append(heading)
            if label and not ghost:
                fontsize = max(5.0, min(8.0, 0.55 * self.robot_radius * ppm))
                text = ax.text(
                    0.0,
                    0.0,
                    str(i + 1),
                    color="white",
                    fontsize=fontsize,
                    fontweight="bold",
                    ha="center",
                    va="center",
                    zorder=z + 0.6,
                    gid=f"number{i + 1}",
                )
                self.numbers.append(text)
        self.update(obs)

    def artists(self) -> list:
        out: list = [
            *self.objects,
            self.tube,
            self.markers,
            *self.robots,
            *self.headings,
            *self.numbers,
        ]
        if self.mec is not None:
            out += [self.mec, self.p_t]
        return out

    def compatible(self, obs: Observation) -> bool:
        return len(obs.objects) == self.n_objects

    def update(self, obs: Observation) -> None:
        """Move the artists to the state ``obs`` (same number of objects)."""
        for poly, outline in zip(self.objects, obs.objects, strict=True):
            poly.set_xy(_outline_xy(outline))
        if self.mec is not None and self.p_t is not None:
            c, r = _objects_circle(obs)
            self.mec.set_center(c)
            self.mec.set_radius(r)
            self.p_t.set_data([c[0]], [c[1]])
        self.tube.set_data(*_tube_xy(obs).T)
        self.markers.set_data(*_markers_xy(obs).T)
        robots = np.asarray(obs.robots, dtype=float).reshape(2, 3)
        for i, (x, y, th) in enumerate(robots):
            ok = bool(np.isfinite(x) and np.isfinite(y))
            self.robots[i].set_visible(ok)
            self.headings[i].set_visible(ok)
            if self.numbers:
                self.numbers[i].set_visible(ok)
            if not ok:
                continue
            self.robots[i].set_center((x, y))
            if np.isfinite(th):
                r = self.robot_radius
                self.headings[i].set_data([x, x + r * np.cos(th)], [y, y + r * np.sin(th)])
            else:
                self.headings[i].set_data([], [])
            if self.numbers:
                # Number on the back half, clear of the heading line.
                back = -0.45 * self.robot_radius
                dx, dy = (back * np.cos(th), back * np.sin(th)) if np.isfinite(th) else (0, 0)
                self.numbers[i].set_position((x + dx, y + dy))

    def remove(self) -> None:
        for artist in self.artists():
            artist.remove()


def _outline_xy(outline: np.ndarray) -> np.ndarray:
    xy = _finite_rows(outline)
    return xy if len(xy) else np.zeros((1, 2))


def _tube_xy(obs: Observation) -> np.ndarray:
    """Vertices of the tube polyline: robot 1, finite markers in order, robot 2."""
    chi = np.asarray(obs.robots, dtype=float).reshape(2, 3)[:, :2]
    pts = np.vstack([chi[:1], np.asarray(obs.markers, dtype=float).reshape(-1, 2), chi[1:]])
    return _finite_rows(pts)


def _markers_xy(obs: Observation) -> np.ndarray:
    return _finite_rows(obs.markers)


def _objects_circle(obs: Observation) -> tuple[np.ndarray, float]:
    pts = _finite_rows(np.vstack(obs.objects)) if obs.objects else np.zeros((0, 2))
    if len(pts) == 0:
        return np.array([np.nan, np.nan]), 0.0
    return enclosing_circle(pts)


def draw_observation(
    ax: Axes,
    obs: Observation,
    *,
    robot_radius: float,
    tube_width: float = 0.006,
    style: str = "final",
    show_mec: bool = False,
    label: bool = True,
    title: str | None = None,
    palette: Palette = _PALETTE,
) -> None:
    """Draw one top view of an observation.

    Parameters
    ----------
    ax : Axes
        Target axes; limits are set to the arena, aspect equal, in metres.
    obs : Observation
        The state to draw.
    robot_radius : float
        ``r_e``, radius of the robot discs, m.
    tube_width : float
        Tube outer diameter, m; the line is drawn at least 2.2 pt wide so that
        it stays visible at figure scale.
    style : {"final", "ghost"}
        ``"final"`` draws opaque and dark, ``"ghost"`` light and transparent
        (intermediate snapshots, Fig. 8).
    show_mec : bool
        Also draw the objects' minimum enclosing circle (centre ``p_t``, radius
        ``r_t``), all objects taken as one cluster.
    label : bool
        Axis labels with units and the robots' numbers.
    title : str, optional
        Axes title.
    palette : Palette
        Colours.
    """
    draw_static(ax, obs, style=style, label=label, palette=palette)
    _MovingArtists(
        ax,
        obs,
        robot_radius=robot_radius,
        tube_width=tube_width,
        style=style,
        show_mec=show_mec,
        label=label,
        palette=palette,
    )
    if title is not None:
        ax.set_title(title, fontsize=10)


# --------------------------------------------------------------------------- #
# Figures
# --------------------------------------------------------------------------- #


def _scene_figure(
    arena: Rect, *, width_in: float, dpi: float, top_in: float = 0.15
) -> tuple[Figure, Axes]:
    """A figure whose single axes fits the arena exactly (fixed margins, inches),
    with a height rounded to whole pixels."""
    left, right, bottom = 0.55, 0.12, 0.42
    x0, x1, y0, y1 = _view_limits(arena)
    ax_w = width_in - left - right
    ax_h = ax_w * (y1 - y0) / (x1 - x0)
    height_in = round((ax_h + bottom + top_in) * dpi) / dpi
    fig = Figure(figsize=(width_in, height_in), dpi=dpi, facecolor="white")
    FigureCanvasAgg(fig)
    ax = fig.add_axes((left / width_in, bottom / height_in, ax_w / width_in, ax_h / height_in))
    return fig, ax


def _legend_handles(obs: Observation, palette: Palette) -> list:
    """Proxy artists for a legend of a top view."""
    handles: list = [
        Patch(
            facecolor=_lighter(palette.receptacle, 0.55),
            edgecolor=palette.receptacle,
            label="receptacle",
        ),
    ]
    if obs.obstacles:
        handles.append(
            Patch(facecolor=palette.obstacle, edgecolor=_darker(palette.obstacle), label="obstacle")
        )
    handles += [
        Patch(facecolor=palette.obj, edgecolor=_darker(palette.obj, 0.6), label="object"),
        Line2D(
            [],
            [],
            color=palette.tube,
            linewidth=2.2,
            marker="o",
            markersize=4.5,
            markerfacecolor=palette.marker,
            markeredgecolor=_darker(palette.marker, 0.55),
            label="tube, markers",
        ),
    ]
    for i, color in ((1, palette.robot1), (2, palette.robot2)):
        handles.append(
            Line2D(
                [],
                [],
                linestyle="none",
                marker="o",
                markersize=7,
                markerfacecolor=color,
                markeredgecolor=_darker(color, 0.55),
                label=f"robot {i}",
            )
        )
    return handles


def _save(fig: Figure, path: str | Path, dpi: float) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out


def _evenly_spaced(n: int, k: int) -> np.ndarray:
    """Up to ``k`` distinct indices evenly spread over ``range(n)``, both ends
    included when k >= 2."""
    if n <= 0 or k <= 0:
        return np.zeros(0, dtype=int)
    if k >= n:
        return np.arange(n)
    if k == 1:
        return np.array([0])
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))


def snapshot_figure(
    observations: Sequence[Observation],
    *,
    robot_radius: float,
    n_ghosts: int = 6,
    title: str | None = None,
    path: str | Path | None = None,
    tube_width: float = 0.006,
    show_mec: bool = False,
    legend: bool = True,
    width_in: float = 6.4,
    dpi: float = 120,
    palette: Palette = _PALETTE,
) -> Figure:
    """Snapshots of a run in one top view, in the style of the paper's Fig. 8.

    ``n_ghosts`` states evenly spaced over the run (the first one included, the
    last one excluded) are drawn light; the last state is drawn dark on top.
    Walls, receptacle and obstacles are drawn once, from the last state.

    Parameters
    ----------
    observations : Sequence[Observation]
        The run's states in time order (at least one).
    robot_radius : float
        ``r_e``, m.
    n_ghosts : int
        Number of light intermediate states (fewer if the run is shorter).
    title : str, optional
        Figure title.
    path : str or Path, optional
        Where to save a PNG (at ``dpi``).
    tube_width : float
        Tube outer diameter, m.
    show_mec : bool
        Draw the objects' enclosing circle on the final state.
    legend : bool
        A one-line legend above the arena.
    width_in : float
        Figure width, inches (the height follows the arena's aspect).
    dpi : float
        Resolution of the saved PNG.
    palette : Palette
        Colours.

    Returns
    -------
    Figure
        The figure (not registered with pyplot).
    """
    if len(observations) == 0:
        raise ValueError("snapshot_figure needs at least one observation")
    if n_ghosts < 0:
        raise ValueError(f"n_ghosts must be >= 0, got {n_ghosts}")
    last = observations[-1]
    top_in = 0.12 + (0.28 if legend else 0.0) + (0.25 if title else 0.0)
    fig, ax = _scene_figure(last.arena, width_in=width_in, dpi=dpi, top_in=top_in)
    draw_static(ax, last, palette=palette)
    for i in _evenly_spaced(len(observations) - 1, n_ghosts):
        _MovingArtists(
            ax,
            observations[int(i)],
            robot_radius=robot_radius,
            tube_width=tube_width,
            style="ghost",
            show_mec=False,
            label=False,
            palette=palette,
        )
    _MovingArtists(
        ax,
        last,
        robot_radius=robot_radius,
        tube_width=tube_width,
        style="final",
        show_mec=show_mec,
        label=True,
        palette=palette,
    )
    if legend:
        ax.legend(
            handles=_legend_handles(last, palette),
            loc="lower center",
            bbox_to_anchor=(0.5, 1.0),
            ncol=6,
            fontsize=7.5,
            frameon=False,
            handlelength=1.6,
            columnspacing=1.2,
            borderaxespad=0.3,
        )
    if title:
        fig.suptitle(title, fontsize=10, y=1.0 - 0.04 / fig.get_figheight(), va="top")
    if path is not None:
        _save(fig, path, dpi)
    return fig


def scene_png(
    obs: Observation,
    path: str | Path,
    *,
    robot_radius: float,
    title: str | None = None,
    tube_width: float = 0.006,
    show_mec: bool = False,
    width_in: float = 6.4,
    dpi: float = 120,
    palette: Palette = _PALETTE,
) -> Path:
    """Save one top view of ``obs`` as a PNG.

    Parameters
    ----------
    obs : Observation
        The state to draw.
    path : str or Path
        Output file.
    robot_radius : float
        ``r_e``, m.
    title : str, optional
        Axes title.
    tube_width : float
        Tube outer diameter, m.
    show_mec : bool
        Draw the objects' enclosing circle.
    width_in, dpi : float
        Figure width (inches) and resolution.
    palette : Palette
        Colours.

    Returns
    -------
    Path
        The written file.
    """
    fig, ax = _scene_figure(obs.arena, width_in=width_in, dpi=dpi, top_in=0.45 if title else 0.15)
    draw_observation(
        ax,
        obs,
        robot_radius=robot_radius,
        tube_width=tube_width,
        show_mec=show_mec,
        title=title,
        palette=palette,
    )
    return _save(fig, path, dpi)


def scene_image(
    obs: Observation,
    *,
    robot_radius: float,
    title: str | None = None,
    width_in: float = 6.4,
    dpi: float = 80,
) -> np.ndarray:
    """One top view of ``obs`` as an (H, W, 3) uint8 array (a Gymnasium frame)."""
    fig, ax = _scene_figure(obs.arena, width_in=width_in, dpi=dpi, top_in=0.45 if title else 0.15)
    draw_observation(ax, obs, robot_radius=robot_radius, show_mec=True, title=title)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


SeriesValue = np.ndarray | Mapping[str, np.ndarray]


def timeseries_figure(
    t: np.ndarray,
    series: Mapping[str, SeriesValue],
    *,
    bands: Mapping[str, tuple[float, float]] | None = None,
    path: str | Path | None = None,
    title: str | None = None,
    xlabel: str = "t (s)",
    width_in: float = 6.4,
    panel_height_in: float = 1.35,
    dpi: float = 120,
) -> Figure:
    """Stacked time series sharing the time axis (the paper's Fig. 8 d-h).

    Parameters
    ----------
    t : np.ndarray
        (T,) time stamps, s.
    series : Mapping[str, np.ndarray or Mapping[str, np.ndarray]]
        One panel per key, the key being the panel's label with its unit, e.g.
        ``"||p_v - p_t|| (m)"``. A value is a (T,) array, a (T, k) array (k
        lines) or a mapping of line labels to (T,) arrays (e.g. measured and
        predicted, with a legend). NaN leaves a gap.
    bands : Mapping[str, tuple[float, float]], optional
        Per panel key, a horizontal band ``(low, high)`` shaded with dashed
        edges, e.g. ``(0, 0.06)`` for the paper's 6 cm bound on the tube's
        prediction error.
    path : str or Path, optional
        Where to save a PNG (at ``dpi``).
    title : str, optional
        Figure title.
    xlabel : str
        Label of the shared time axis.
    width_in, panel_height_in, dpi : float
        Figure width, height per panel (inches) and resolution.

    Returns
    -------
    Figure
        The figure (not registered with pyplot).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if not series:
        raise ValueError("timeseries_figure needs at least one series")
    bands = dict(bands or {})
    unknown = set(bands) - set(series)
    if unknown:
        raise ValueError(f"bands given for unknown series: {sorted(unknown)}")
    lines_per_panel: list[list[tuple[str | None, np.ndarray]]] = []
    for key, value in series.items():
        if isinstance(value, Mapping):
            items = [(str(k), np.asarray(v, dtype=float)) for k, v in value.items()]
        else:
            arr = np.asarray(value, dtype=float)
            if arr.ndim == 1:
                items = [(None, arr)]
            elif arr.ndim == 2:
                items = [(f"[{j}]", arr[:, j]) for j in range(arr.shape[1])]
            else:
                raise ValueError(
                    f"series {key!r}: expected a (T,) or (T, k) array, got shape {arr.shape}"
                )
        for name, arr in items:
            if arr.shape != t.shape:
                what = f"series {key!r}" + (f" line {name!r}" if name else "")
                raise ValueError(
                    f"{what}: {arr.shape[0] if arr.ndim else 0} samples for {len(t)} time stamps"
                )
        lines_per_panel.append(items)

    n = len(series)
    fig = Figure(
        figsize=(width_in, panel_height_in * n + 0.5 + (0.3 if title else 0.0)),
        dpi=dpi,
        layout="constrained",
        facecolor="white",
    )
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0])
    colors = ["#1f4e9a", "#e41a1c", "#2ca02c", "#8e5bbf", "#f28e2b", "#555555"]
    for ax, (key, items) in zip(axes, zip(series, lines_per_panel, strict=True), strict=True):
        if key in bands:
            lo, hi = (float(v) for v in bands[key])
            ax.axhspan(lo, hi, facecolor="#9fd39f", alpha=0.3, linewidth=0, zorder=0, gid="band")
            for level in (lo, hi):
                ax.axhline(
                    level,
                    color="#3a8a3a",
                    linestyle=(0, (4, 2)),
                    linewidth=0.9,
                    zorder=1,
                    gid="band_edge",
                )
        for j, (name, arr) in enumerate(items):
            ax.plot(
                t,
                arr,
                color=colors[j % len(colors)],
                linewidth=1.2,
                linestyle="-" if j == 0 else (0, (5, 1.5)),
                label=name,
                zorder=2,
            )
        ax.set_title(key, loc="left", fontsize=9, pad=3)
        ax.grid(True, color="#e6e6e6", linewidth=0.6, zorder=-1)
        ax.set_axisbelow(True)
        ax.tick_params(labelsize=8)
        if any(name is not None for name, _ in items):
            ax.legend(
                fontsize=7,
                frameon=False,
                loc="lower right",
                bbox_to_anchor=(1.0, 1.0),
                ncol=len(items),
                borderaxespad=0.0,
                handlelength=2.2,
            )
        for spine in ("top", "right"):
            ax.spines[spine].set_visible(False)
    finite_t = t[np.isfinite(t)]
    if len(finite_t):
        axes[-1].set_xlim(float(finite_t.min()), float(finite_t.max()))
    axes[-1].set_xlabel(xlabel)
    if title:
        fig.suptitle(title, fontsize=10)
    if path is not None:
        _save(fig, path, dpi)
    return fig


# --------------------------------------------------------------------------- #
# Animation
# --------------------------------------------------------------------------- #


class _PaletteGifWriter(PillowWriter):
    """PillowWriter that keeps frames as 8-bit palette images (a quarter of the
    memory of RGB), all quantised to the first frame's palette so that the
    colours of still parts do not flicker between frames."""

    def setup(self, fig: Figure, outfile: str | Path, dpi: float | None = None) -> None:
        """Start a GIF of ``fig`` at ``outfile``."""
        super().setup(fig, outfile, dpi=dpi)
        self._palette_image: Image.Image | None = None

    def grab_frame(self, **savefig_kwargs: object) -> None:
        """Render the figure and keep it as a palette image."""
        super().grab_frame(**savefig_kwargs)
        im = self._frames[-1].convert("RGB")
        if self._palette_image is None:
            self._palette_image = im.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
            self._frames[-1] = self._palette_image
        else:
            self._frames[-1] = im.quantize(palette=self._palette_image, dither=Image.Dither.NONE)


def animate(
    observations: Sequence[Observation],
    path: str | Path,
    *,
    robot_radius: float,
    fps: int = 10,
    max_frames: int = 200,
    trail: bool = True,
    tube_width: float = 0.006,
    show_mec: bool = False,
    title: str | None = None,
    width_in: float = 5.0,
    dpi: float = 100,
    palette: Palette = _PALETTE,
) -> Path:
    """Write an animated GIF of a run (matplotlib's Pillow writer, no ffmpeg).

    One figure is reused: walls, receptacle and obstacles are drawn once (from
    the first state) and the moving artists are updated in place. Each frame
    shows its time stamp.

    Parameters
    ----------
    observations : Sequence[Observation]
        The run's states in time order (at least one).
    path : str or Path
        Output ``.gif`` file.
    robot_radius : float
        ``r_e``, m.
    fps : int
        Frames per second of the GIF.
    max_frames : int
        At most this many frames, evenly subsampled, first and last included.
    trail : bool
        Draw the path of the objects' centre ``p_t`` (minimum enclosing circle)
        up to the current frame.
    tube_width : float
        Tube outer diameter, m.
    show_mec : bool
        Draw the objects' enclosing circle.
    title : str, optional
        Text placed before the time stamp.
    width_in, dpi : float
        Figure width (inches) and resolution; the default is 500 px wide.
    palette : Palette
        Colours.

    Returns
    -------
    Path
        The written file.

    Notes
    -----
    Pillow merges consecutive identical frames into one longer frame, so a GIF
    can hold fewer frames than were drawn if two states (and time stamps) are
    identical.
    """
    if len(observations) == 0:
        raise ValueError("animate needs at least one observation")
    if fps <= 0 or max_frames <= 0:
        raise ValueError(f"fps and max_frames must be positive, got {fps}, {max_frames}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames = [observations[int(i)] for i in _evenly_spaced(len(observations), max_frames)]

    fig, ax = _scene_figure(frames[0].arena, width_in=width_in, dpi=dpi, top_in=0.3)
    draw_static(ax, frames[0], palette=palette)
    clock = ax.text(
        0.0,
        1.0,
        "",
        transform=ax.transAxes,
        ha="left",
        va="bottom",
        fontsize=9,
        family="monospace",
        gid="clock",
    )
    trail_line: Line2D | None = None
    centres = np.zeros((0, 2))
    if trail:
        centres = np.array([_objects_circle(o)[0] for o in frames]).reshape(-1, 2)
        (trail_line,) = ax.plot(
            [],
            [],
            color=palette.mec,
            linewidth=1.2,
            linestyle=(0, (1, 1.5)),
            zorder=_Z_FINAL - 0.5,
            gid="trail",
        )
    moving = _MovingArtists(
        ax,
        frames[0],
        robot_radius=robot_radius,
        tube_width=tube_width,
        style="final",
        show_mec=show_mec,
        label=True,
        palette=palette,
    )
    prefix = f"{title}   " if title else ""

    writer = _PaletteGifWriter(fps=fps)
    with writer.saving(fig, str(out), dpi):
        for k, obs in enumerate(frames):
            if not moving.compatible(obs):
                moving.remove()
                moving = _MovingArtists(
                    ax,
                    obs,
                    robot_radius=robot_radius,
                    tube_width=tube_width,
                    style="final",
                    show_mec=show_mec,
                    label=True,
                    palette=palette,
                )
            else:
                moving.update(obs)
            clock.set_text(f"{prefix}t = {obs.t:6.2f} s")
            if trail_line is not None:
                trail_line.set_data(*_finite_rows(centres[: k + 1]).T)
            writer.grab_frame()
    return out


def thumbnail_grid(
    observations: Sequence[Observation | Sequence[Observation]],
    titles: Sequence[str],
    path: str | Path,
    *,
    robot_radius: float,
    cols: int = 5,
    width_in: float = 2.6,
    dpi: float = 100,
    palette: Palette = _PALETTE,
) -> Path:
    """Small top views of many scenes in a grid, one titled panel each (e.g. the
    failed runs of a sweep). A panel given several observations draws all but the last
    light (as the snapshots do) and the last dark."""
    n = max(len(observations), 1)
    cols = min(cols, n)
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(cols * width_in, rows * width_in * 0.75), dpi=dpi, facecolor="white")
    FigureCanvasAgg(fig)
    for k, (obs, title) in enumerate(zip(observations, titles, strict=True)):
        ax = fig.add_subplot(rows, cols, k + 1)
        seq = [obs] if isinstance(obs, Observation) else list(obs)
        for o in seq[:-1]:
            draw_observation(
                ax, o, robot_radius=robot_radius, label=False, style="ghost", palette=palette
            )
        draw_observation(ax, seq[-1], robot_radius=robot_radius, label=False, palette=palette)
        ax.set_title(title, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return _save(fig, path, dpi)
