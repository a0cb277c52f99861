"""Run the default mission from Python and read its summary.

python examples/run_mission.py [OUT_DIR]
"""

import sys
from pathlib import Path

import tubeherd as th

out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/examples/run_mission")
scenario = th.load_scenario("demo")  # a shipped scenario by name, or a path to a YAML file
result = th.run_mission(scenario, seed=0, out_dir=out)
s = result.summary
print(f"{s['scenario']}: {s['outcome']} in {s['times']['total_s']:.1f} s simulated")
print(f"  enveloping {s['times']['envelop_s']:.1f} s, transport {s['times']['transport_s']:.1f} s")
print(f"  closest obstacle {s['clearance']['min_obstacle_m']:.3f} m")
for path in th.make_figures(result.log_path, out):
    print(f"wrote {path}")
sys.exit(0 if s["success"] else 1)
