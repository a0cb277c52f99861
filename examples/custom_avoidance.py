"""A custom obstacle-avoidance term, registered from outside the package and chosen by
name like the built-in ones.

Each obstacle in range becomes a disc (its centroid and circumradius); every system
point closer than the safe margin d_min to the disc pays (1 - gap / d_min)^2. The MPC
sees it as least-squares residuals, like every term of (7a) and (22a).

    python examples/custom_avoidance.py
"""

import sys

import casadi as ca
import numpy as np

import tubeherd as th


@th.register_avoidance
class Discs(th.AvoidanceMethod):
    name = "discs"

    def declare(self, param):
        """Per obstacle slot: centre, radius and an on/off switch, as parameters."""
        self._slots = [
            (param(f"c{k}", 2), param(f"R{k}", 1)[0], param(f"on{k}", 1)[0])
            for k in range(self.slots)
        ]

    def residuals(self, points):
        out = []
        for c, R, on in self._slots:
            for h in points:
                gap = ca.sqrt(ca.sumsqr(h - c) + 1e-12) - R
                out.append(on * ca.if_else(gap < self.d_min, 1 - gap / self.d_min, 0.0))
        return out

    def feedback(self, points, obstacles):
        discs = []
        for i in self.in_range(points, obstacles):
            o = np.asarray(obstacles[i])
            c = o.mean(axis=0)
            discs.append((c, float(np.linalg.norm(o - c, axis=1).max())))
        discs.sort(key=lambda d: np.min(np.linalg.norm(points - d[0], axis=1)) - d[1])
        return discs[: self.slots]

    def values(self, feedback):
        self._check_count(feedback)
        out = {}
        for k in range(self.slots):
            c, R = feedback[k] if k < len(feedback) else (np.zeros(2), 0.0)
            out[f"c{k}"], out[f"R{k}"], out[f"on{k}"] = c, R, float(k < len(feedback))
        return out


scenario = th.load_scenario(
    "paper/table1_2x4", ["controller.avoidance=discs", "simulation.time_limit=60"]
)
s = th.run_mission(scenario, until="envelop").summary
print(
    f"{s['scenario']} with the '{s['avoidance']}' term: {s['outcome']} in "
    f"{s['times']['envelop_s']:.1f} s, closest approach to the cubes "
    f"{s['clearance']['min_obstacle_m']:.3f} m"
)
sys.exit(0 if s["success"] and s["clearance"]["min_obstacle_m"] > 0 else 1)
