"""Build a scenario in Python (no YAML file), check it, and run its enveloping.

python examples/scenario_in_python.py
"""

import sys

import tubeherd as th

scenario = th.parse_scenario(
    {
        "schema_version": 1,
        "name": "triangle",
        "robots": {"initial": [[1.00, 0.15, 1.5708], [0.80, 0.15, 1.5708]]},
        "objects": [
            {
                "name": "triangle",
                "vertices": [[-0.035, -0.03], [0.04, -0.025], [0.0, 0.04]],
                "pose": [0.90, 0.45, 0.4],
                "mass": 0.15,
                "friction": 0.4,
            }
        ],
        "obstacles": [{"type": "box", "center": [0.55, 0.30], "size": [0.10, 0.10]}],
        "receptacle": {"center": [0.15, 0.65], "size": [0.25, 0.25]},
    }
)
print(f"{scenario.name}: valid, m = {scenario.tube.markers}, solver {scenario.controller.solver}")
# A change is a copy with the new value, checked again (bad values raise ScenarioError).
scenario = th.parse_scenario(
    th.apply_overrides(scenario.model_dump(mode="json"), ["simulation.time_limit=60"])
)
s = th.run_mission(scenario, until="envelop").summary
e = s["envelop"]
print(
    f"{s['outcome']} after {s['times']['envelop_s']:.1f} s: ||p_v - p_t|| "
    f"{e['final_distance_m']:.3f} m, theta {e['final_theta_rad']:.3f} rad"
)
sys.exit(0 if s["success"] else 1)
