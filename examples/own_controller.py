"""A controller of your own in the loop: a plain proportional transport stage after
tubeherd's enveloping MPC.

A stage controller has ``name``, ``outcome``, ``reset()``, ``step(obs) -> Command``,
``done(obs)`` and ``regress(obs)`` (see ``tubeherd.StageController``). This one points
both robots at the receptacle and drives forward, slower as the object nears it; the
object, enveloped behind them, is dragged along.

    python examples/own_controller.py
"""

import sys

import numpy as np

import tubeherd as th


class ProportionalTransport:
    name = "transport"
    outcome = "delivered"

    def __init__(self, scenario: th.Scenario, k_v: float = 0.6, k_w: float = 1.5):
        self.limits = scenario.robots.limits
        self.k_v, self.k_w = k_v, k_w
        self.last, self.stats = None, None

    def reset(self) -> None:
        pass

    def step(self, obs: th.Observation) -> th.Command:
        p_t = obs.object_outline.mean(axis=0)
        goal = obs.receptacle.center
        u = []
        for x, y, theta in obs.robots:
            heading = np.arctan2(goal[1] - y, goal[0] - x)
            err = np.angle(np.exp(1j * (heading - theta)))
            v = self.k_v * np.linalg.norm(goal - p_t) * max(np.cos(err), 0.0)
            u += [v, self.k_w * err]
        return th.Command(np.array(u)).clipped(self.limits)

    def done(self, obs: th.Observation) -> str | None:
        inside = obs.receptacle.contains(obs.object_outline.mean(axis=0))
        return "the object's centroid inside the receptacle" if inside else None

    def regress(self, obs: th.Observation) -> None:
        return None

    def summary(self) -> dict:
        return {}


scenario = th.load_scenario("paper/fig8b", ["simulation.time_limit=90"])
stages = [th.EnvelopingController(scenario), ProportionalTransport(scenario)]
s = th.run_mission(scenario, stages=stages).summary
print(
    f"{s['scenario']} with a proportional transport: {s['outcome']} "
    f"(enveloping {s['times']['envelop_s']:.1f} s, transport {s['times']['transport_s']:.1f} s)"
)
sys.exit(0 if s["success"] else 1)
