"""Mutation testing (``make mutation``): mutmut 3 over the fallback chain, the
supervisor, the avoidance methods, the completion tests and the draw off a wall, each
mutant run against the fast tests that reach its function; then a table of mutants
killed and surviving per group, and the diff of every survivor.

Writes ``out/mutation/report.md``. Exit status 1 when a mutant of the fallback chain or
the supervisor survives, or fewer than 80 % of the avoidance, completion or draw
mutants are killed (the floors of issue 18). Each run starts afresh (mutmut's state is ``mutants/``,
removed first).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

C = "tubeherd.control"
#: group -> (mutant name patterns, the share of mutants that must be killed)
GROUPS: dict[str, tuple[list[str], float]] = {
    "fallback chain": (
        [
            f"{C}.mpc.controller.x__usable__mutmut_*",
            f"{C}.mpc.controller.xǁMPCControllerǁ_solve_with_fallbacks__mutmut_*",
            f"{C}.mpc.controller.xǁMPCControllerǁ_count__mutmut_*",
            f"{C}.mpc.controller.xǁMPCControllerǁ_next_input__mutmut_*",
            f"{C}.mpc.controller.xǁMPCControllerǁ_stale__mutmut_*",
            f"{C}.mpc.controller.xǁMPCControllerǁ_stale_stop__mutmut_*",
            f"{C}.mpc.controller.xǁMPCControllerǁ_scripted__mutmut_*",
            f"{C}.stages.*ǁ_retry_weights__mutmut_*",
        ],
        1.0,
    ),
    "supervisor": (
        ["tubeherd.runner.xǁSupervisorǁ*", "tubeherd.runner.x_mission_end__mutmut_*"],
        1.0,
    ),
    "avoidance": (["tubeherd.avoidance.*"], 0.8),
    "completion": (
        [
            f"{C}.stages.envelop.x_enclosed__mutmut_*",
            f"{C}.stages.envelop.xǁEnvelopingControllerǁdone__mutmut_*",
            f"{C}.stages.transport.x_object_in_loop__mutmut_*",
            f"{C}.stages.transport.xǁTransportControllerǁdone__mutmut_*",
            f"{C}.stages.transport.xǁTransportControllerǁregress__mutmut_*",
        ],
        0.8,
    ),
    "draw off a wall": ([f"{C}.stages.draw.*"], 0.8),
}
#: mutmut's exit codes of a mutant's test run
KILLED, SURVIVED, NO_TESTS, TIMEOUT = 1, 0, 33, 36


def results() -> dict[str, int | None]:
    """Every mutant's exit code from mutmut's ``.meta`` files (None: not run yet)."""
    codes: dict[str, int | None] = {}
    for meta in Path("mutants").rglob("*.meta"):
        codes.update(json.loads(meta.read_text())["exit_code_by_key"])
    return codes


def tally(codes: dict[str, int | None], patterns: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {"killed": [], "survived": [], "no tests": [], "other": []}
    for name, code in sorted(codes.items()):
        if not any(fnmatch.fnmatch(name, p) for p in patterns):
            continue
        key = {KILLED: "killed", TIMEOUT: "killed", SURVIVED: "survived", NO_TESTS: "no tests"}
        out[key.get(code, "other")].append(name)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report-only", action="store_true", help="tabulate the last run")
    args = ap.parse_args(argv)
    mutmut = Path(sys.executable).with_name("mutmut")
    patterns = [p for pats, _ in GROUPS.values() for p in pats]
    t0 = time.monotonic()
    if not args.report_only:
        shutil.rmtree("mutants", ignore_errors=True)
        env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
        cmd = [str(mutmut), "run", "--max-children", str(args.jobs), *patterns]
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    minutes = (time.monotonic() - t0) / 60
    codes = results()
    lines = [
        "# Mutation testing",
        "",
        f"mutmut 3, {args.jobs} jobs, {minutes:.1f} min this run.",
        "",
        "| group | mutants | killed | survived | no test reaches it | killed share | floor |",
        "|---|---|---|---|---|---|---|",
    ]
    failed, survivors = [], []
    for group, (pats, floor) in GROUPS.items():
        t = tally(codes, pats)
        run = len(t["killed"]) + len(t["survived"]) + len(t["no tests"])
        share = len(t["killed"]) / run if run else 0.0
        lines.append(
            f"| {group} | {run} | {len(t['killed'])} | {len(t['survived'])} | "
            f"{len(t['no tests'])} | {100 * share:.0f} % | {100 * floor:.0f} % |"
        )
        if run == 0 or share < floor:
            failed.append(group)
        survivors += t["survived"] + t["no tests"]
    if survivors:
        lines += ["", "## Surviving mutants", ""]
        for name in survivors:
            diff = subprocess.run(
                [str(mutmut), "show", name], capture_output=True, text=True
            ).stdout
            body = [x for x in diff.splitlines() if x[:1] in "+-" and x[:3] not in ("+++", "---")]
            lines += [f"- `{name}`", "", "```diff", *body, "```", ""]
    report = "\n".join(lines) + "\n"
    out = Path("out/mutation")
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text(report)
    print(report)
    if failed:
        print(f"below the floor: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
