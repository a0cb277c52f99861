"""Figures of a run, made from its run log alone (``tubeherd replay`` uses the same).

``snapshots.png`` in the manner of the paper's Fig. 8 (light intermediate states,
the dark final one), ``timeseries.png`` (||p_v - p_t||, theta, the tube
prediction error sum_j ||q_j^p - q_j|| with the paper's 6 cm bound and the object
prediction error with its +-3 cm band) and ``run.gif``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tubeherd.core import Observation, Rect
from tubeherd.runner import read_log
from tubeherd.viz.plots import animate, snapshot_figure, timeseries_figure

FIGURES = ("snapshots.png", "timeseries.png", "run.gif")


def observations(header: dict[str, Any], steps: list[dict[str, Any]]) -> list[Observation]:
    """The observations of a run log, as the controller saw them."""
    obstacles = tuple(np.asarray(o, dtype=float) for o in header["obstacles"])
    receptacle, arena = Rect(**header["receptacle"]), Rect(**header["arena"])
    out = []
    for s in steps:
        markers = np.array(
            [[np.nan if v is None else v for v in row] for row in s["markers"]], dtype=float
        )
        out.append(
            Observation(
                t=s["t"],
                robots=np.asarray(s["robots"], dtype=float),
                markers=markers,
                objects=tuple(np.asarray(o, dtype=float) for o in s["objects"]),
                obstacles=obstacles,
                receptacle=receptacle,
                arena=arena,
            )
        )
    return out


def _series(steps: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if s.get(key) is None else s[key] for s in steps], dtype=float)


def make_figures(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write the run's figures into ``out_dir`` from the log at ``log_path``."""
    header, steps, end = read_log(log_path)
    if not steps:
        raise ValueError(f"{log_path}: the log has no step records")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    obs = observations(header, steps)
    r_e = header["robot_radius"]
    name = header["scenario"]["name"]
    outcome = end["summary"]["outcome"] if end else "killed"
    written = [
        snapshot_figure(
            obs,
            robot_radius=r_e,
            title=f"{name}: {outcome} at t = {obs[-1].t:.1f} s",
            path=out / "snapshots.png",
        )
        and out / "snapshots.png"
    ]
    t = np.array([s["t"] for s in steps])
    tube_err = np.array(
        [
            np.nan
            if s["prediction_error"]["tube_sum_m"] is None
            else s["prediction_error"]["tube_sum_m"]
            for s in steps
        ],
        dtype=float,
    )
    obj = np.full((len(steps), 2), np.nan)
    for k, s in enumerate(steps):
        e = s["prediction_error"]["object_xy_m"]
        if e is not None:
            obj[k] = e
    series = {
        "||p_v - p_t|| (m)": np.where(
            [s["stage"] == "envelop" for s in steps], _series(steps, "distance"), np.nan
        ),
        "theta (rad)": _series(steps, "theta"),
        "tube error sum_j ||q_j^p - q_j|| (m)": tube_err,
        "object error p_t^p - p_t (m)": {"x": obj[:, 0], "y": obj[:, 1]},
    }
    bands = {
        "tube error sum_j ||q_j^p - q_j|| (m)": (0.0, 0.06),
        "object error p_t^p - p_t (m)": (-0.03, 0.03),
    }
    timeseries_figure(
        t,
        series,
        bands=bands,
        path=out / "timeseries.png",
        title=f"{name}: enveloping and transport",
    )
    written.append(out / "timeseries.png")
    animate(obs, out / "run.gif", robot_radius=r_e)
    written.append(out / "run.gif")
    return written
