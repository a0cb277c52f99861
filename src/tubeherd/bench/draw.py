"""``tubeherd bench draw``: how far the draw off a wall carries objects of several shapes.

Each object stands with its point nearest the wall ``gap`` off the arena's bottom wall,
the robots beside it; :class:`tubeherd.control.stages.draw.Drawer` runs the manoeuvre
in the MuJoCo world and the object's travel away from the wall is measured. The
baseline, in the same run, is the same manoeuvre with the robots driven straight out
(no tilt toward each other).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

#: name -> (vertices about the centre, yaw): a spread of widths and of flat or
#: pointed sides to the wall
SHAPES: dict[str, tuple[list[list[float]], float]] = {
    "pentagon r 4 cm": (
        [[0.04, 0.0], [0.0124, 0.038], [-0.0324, 0.0235], [-0.0324, -0.0235], [0.0124, -0.038]],
        0.0,
    ),
    "square 4.9 cm, side on": ([[-0.0247, -0.0247], [0.0247, -0.0247], [0.0247, 0.0247], [-0.0247, 0.0247]], 0.0),
    "square 4.9 cm, corner on": ([[-0.0247, -0.0247], [0.0247, -0.0247], [0.0247, 0.0247], [-0.0247, 0.0247]], math.pi / 4),
    "rectangle 8 x 4 cm, flat": ([[-0.04, -0.02], [0.04, -0.02], [0.04, 0.02], [-0.04, 0.02]], 0.0),
    "rectangle 8 x 4 cm, upright": ([[-0.04, -0.02], [0.04, -0.02], [0.04, 0.02], [-0.04, 0.02]], math.pi / 2),
    "triangle r 2.7 cm": ([[0.027, 0.0], [-0.0135, 0.0234], [-0.0135, -0.0234]], 0.0),
}  # fmt: skip
GAPS = (0.05, 0.06, 0.08)


def run(args: argparse.Namespace) -> dict[str, Any]:
    return bench_draw(quiet=args.json)


def trial(vertices: list[list[float]], yaw: float, gap: float, tilt: float) -> dict[str, Any]:
    """One draw: the object's travel away from the wall (m), the draw's time (s), the
    step that failed ("" if none) and the robots' least rim clearance from the walls."""
    from tubeherd.control.stages.draw import Drawer, scenario_draw
    from tubeherd.core import Command
    from tubeherd.planning.grid import clearance
    from tubeherd.plants import make_plant
    from tubeherd.scenario import parse_scenario

    v = np.asarray(vertices, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    turned = v @ np.array([[c, s], [-s, c]])
    y = gap - float(turned[:, 1].min())
    half = float(np.ptp(turned[:, 0])) / 2 + 0.05
    sc = parse_scenario(
        {
            "schema_version": 1,
            "name": "bench_draw",
            "robots": {
                "initial": [[0.7 - half, y + 0.02, -math.pi / 2], [0.7 + half, y + 0.02, -math.pi / 2]]
            },
            "objects": [{"name": "o", "vertices": v.tolist(), "pose": [0.7, y, yaw], "mass": 0.1, "friction": 0.3}],
            "receptacle": {"center": [0.15, 0.65], "size": [0.25, 0.25]},
        }
    )  # fmt: skip
    g = sc.controller.guidance
    plant = make_plant(sc)
    try:
        obs = plant.reset(0)
        plan = scenario_draw(sc, obs)
        if plan is None:
            return {"drawn_m": 0.0, "time_s": 0.0, "failed": "no plan"}
        drawer = Drawer(plan, obs.t, g.draw_speed, sc.robots.w_max, tilt)
        start, rims = obs.object_outline.mean(axis=0), np.inf
        while not drawer.done and obs.t < 60.0:
            obs = plant.step(Command(drawer.command(obs.t, obs.robots)))
            rims = min(rims, float(clearance(obs.chi, sc.arena.rect, ()).min()) - sc.robots.radius)
        drawn = float((obs.object_outline.mean(axis=0) - start) @ plan.d)
        return {"drawn_m": drawn, "time_s": obs.t, "failed": drawer.failed, "rim_wall_m": rims}
    finally:
        plant.close()


def bench_draw(quiet: bool = False) -> dict[str, Any]:
    """The draw (TILT) and its baseline (no tilt) on every shape at every gap."""
    from tubeherd.control.stages.draw import TILT

    rows = []
    for name, (vertices, yaw) in SHAPES.items():
        for gap in GAPS:
            row: dict[str, Any] = {"shape": name, "gap_m": gap}
            for key, tilt in (("draw", TILT), ("straight", 0.0)):
                row[key] = trial(vertices, yaw, gap, tilt)
            rows.append(row)
    if not quiet:
        print(f"the draw off a wall, the robots tilted {TILT} rad toward each other")
        print("baseline, in the same run: the robots driven straight out")
        print("| object | gap to the wall m | drawn m (tilt) | drawn m (straight) | draw s |")
        print("|---|---|---|---|---|")
        for r in rows:
            d, b = r["draw"], r["straight"]
            note = f" ({d['failed']})" if d["failed"] else ""
            print(
                f"| {r['shape']} | {r['gap_m']:.2f} | {d['drawn_m']:.3f}{note} | "
                f"{b['drawn_m']:.3f} | {d['time_s']:.1f} |"
            )
    return {"rows": rows}
