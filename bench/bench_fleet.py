#!/usr/bin/env python3
"""Real-time factor of the fleet: multi-process (one OS process per node, scripts/fleet.py)
against all nodes in one process on one executor, for 1, 3 and 5 robots, measured in one run.

    ./bench/bench_fleet.py [--laps 0.3] [--robots 1 3 5]

Prints sim seconds per wall second (from the first clock tick to the end) and the ratio.
It measures and prints; it asserts nothing. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    sys.path.insert(0, str(ROOT / "scripts"))
    from project_env import enter_environment
    enter_environment(__file__)
    ap = argparse.ArgumentParser()
    ap.add_argument("--laps", type=float, default=0.3)
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 3, 5])
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "scripts"))
    from fleet_inprocess import InProcessFleet
    from slip_controller.fleet_config import load_config, make_plan

    rows = []
    for n in args.robots:
        cfg = load_config(None, {"robots": n, "laps": args.laps, "strategy": "none"})
        plan = make_plan(cfg)
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run([str(ROOT / "scripts" / "fleet.py"), "--robots", str(n), "--laps", str(args.laps),
                            "--strategy", "none", "--no-record", "--quiet", "--out", tmp],
                           check=True, stdout=subprocess.DEVNULL)
            multi = json.loads((Path(tmp) / "run.json").read_text())["running_real_time_factor"]
        with InProcessFleet(plan) as fleet:
            fleet.run_until(lambda: fleet.world.started, 120)
            t0 = time.monotonic()
            fleet.run_until(lambda: fleet.world.finished, 3600)
            single = fleet.sim_time / (time.monotonic() - t0)
        rows.append((n, multi, single))
        print(f"{n} robot(s): multi-process RTF {multi:.3f}, one process RTF {single:.3f}, "
              f"ratio multi/single {multi / single:.2f}", flush=True)
    print("\n| robots | multi-process RTF | single-process RTF | ratio |\n|---|---|---|---|")
    for n, m, s in rows:
        print(f"| {n} | {m:.3f} | {s:.3f} | {m / s:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
