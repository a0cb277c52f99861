"""``tubeherd bench world``: the real-time factor of the simulated world.

The baseline, timed in the same run because the machine is shared and noisy, is
bare ``mujoco.mj_step`` on the same model beside the full ``World.step`` +
``observe``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import mujoco
import numpy as np

from tubeherd.scenario import load_scenario


def run(args: argparse.Namespace) -> dict[str, Any]:
    return bench_world(args.runs, args.seconds, quiet=args.json)


def bench_world(runs: int = 5, seconds: float = 15.0, quiet: bool = False) -> dict[str, Any]:
    """Real-time factor (simulated s per wall s) of the demo scene under the scripted
    drive, on one core: the median over ``runs`` runs of ``seconds`` each."""
    from tubeherd.plants.sim import World
    from tubeherd.plants.sim.drive import scripted_command

    sc = load_scenario("demo")
    world = World(sc)
    steps = round(seconds / sc.simulation.control_period)
    rtf, rtf_raw, truth_ms = [], [], []
    for r in range(runs):
        obs = world.reset(r)
        t0 = time.perf_counter()
        for _ in range(steps):
            obs = world.step(scripted_command(obs.t))
        rtf.append(obs.t / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(20):
            dict(world.truth().clearance)  # the clearances are computed on first read
        truth_ms.append((time.perf_counter() - t0) / 20 * 1e3)
        # Baseline: the same physics with nothing of ours around it.
        world.reset(r)
        m, d = world.model, world.data
        n = steps * round(sc.simulation.control_period / sc.simulation.timestep)
        t0 = time.perf_counter()
        for k in range(n):
            if k % 30 == 0:
                d.ctrl[world._actuators] = scripted_command(d.time)
            mujoco.mj_step(m, d)
        rtf_raw.append(d.time / (time.perf_counter() - t0))
    world.close()
    result = {
        "scenario": sc.name,
        "runs": runs,
        "simulated_s_per_run": steps * sc.simulation.control_period,
        "timestep_s": sc.simulation.timestep,
        "real_time_factor": statistics.median(rtf),
        "real_time_factor_min": min(rtf),
        "real_time_factor_bare_mujoco": statistics.median(rtf_raw),
        "overhead_fraction": 1.0 - statistics.median(rtf) / statistics.median(rtf_raw),
        "truth_ms": statistics.median(truth_ms),
    }
    if not quiet:
        print(
            f"world benchmark: {sc.name}, {runs} runs x {result['simulated_s_per_run']:.1f} s "
            f"simulated, timestep {sc.simulation.timestep * 1e3:.0f} ms, one core"
        )
        print(
            f"  World.step + observe : {result['real_time_factor']:6.1f}x real time (median; "
            f"min {min(rtf):.1f}x)"
        )
        print(
            f"  bare mujoco.mj_step  : {result['real_time_factor_bare_mujoco']:6.1f}x real time "
            f"(baseline, same run)"
        )
        print(
            f"  tubeherd overhead    : {100 * result['overhead_fraction']:5.1f} % of the step time"
        )
        print(f"  World.truth()        : {result['truth_ms']:6.2f} ms a call, clearances read")
    return {k: (float(v) if isinstance(v, np.floating) else v) for k, v in result.items()}
