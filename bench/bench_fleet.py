#!/usr/bin/env python3
"""Speed of the fleet: one OS process per node (scripts/fleet.py, lockstep), for 1, 5 and 10 robots.

    ./bench/bench_fleet.py [--laps 0.6] [--robots 1 5 10] [--no-record] [--strategy irls] [--repeat 1]

Prints per robot count:
- the real-time factor of the multi-process fleet (sim seconds per wall second from the first
  clock tick to the end, fleet.py's run.json);
- the same robots and sim time run by the pure one-process closed loop
  (slip_offline.closed_loop.simulate_fleet: the same physics, controller and sensors, no
  ROS, no estimator), measured in the same run, and the ratio of the two: the ratio does not
  depend on how fast the machine is, only on what the fleet pays around the physics;
- CPU ms per robot per 20 ms step of each node kind and in all (from /proc, fleet.py's run.json:
  per-robot kinds are the mean over robots, fleet-wide processes are shared over the robots).

With --repeat N each robot count runs N times (fleet, then closed loop, in turn) and the table
shows the median of every figure, with the range of the real-time factor and the CPU: a shared
machine's speed can drift by a quarter within the hour, so one run says little about a change of
a few per cent.

It measures and prints; it asserts nothing. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("simulator", "controller", "estimator", "consensus", "world", "recorder", "orchestrator")


def closed_loop_rtf(robots: int, laps: float, strategy_seed: int) -> float:
    from slip_bringup.fleet_config import load_config, make_plan
    from slip_controller.predictors import NoCompensation
    from slip_offline.closed_loop import simulate_fleet

    plan = make_plan(load_config(None, {"robots": robots, "laps": laps, "seed": strategy_seed}))
    cfg = plan.config
    t0 = time.monotonic()
    simulate_fleet(plan.trajectory, [NoCompensation() for _ in plan.robots], plan.duration, phases=plan.phases,
                   control_dt=float(cfg["control_period"]), terrain=plan.terrain,
                   seeds=[int(cfg["seed"]) * 1000 + r for r in plan.robots], physics_dt=float(cfg["physics_dt"]))
    return plan.duration / (time.monotonic() - t0)


def fleet_run(robots: int, laps: float, strategy: str, seed: int, record: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(ROOT / "scripts" / "fleet.py"), "--robots", str(robots), "--laps", str(laps),
               "--strategy", strategy, "--seed", str(seed), "--quiet", "--out", tmp]
        if not record:
            cmd.append("--no-record")
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        return json.loads((Path(tmp) / "run.json").read_text())


def spread(values: list[float], fmt: str) -> str:
    """The median of values, with their range when there are several."""
    text = format(statistics.median(values), fmt)
    return text + f" ({min(values):{fmt}}-{max(values):{fmt}})" if len(values) > 1 else text


def main() -> int:
    enter_environment(__file__)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=float, default=0.6, help="laps per run (default 0.6: 30 s of sim time)")
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 5, 10])
    from slip_controller.params import STRATEGIES
    ap.add_argument("--strategy", default="irls", choices=STRATEGIES)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--no-record", action="store_true", help="run the fleet without its recorder")
    ap.add_argument("--repeat", type=int, default=1, help="runs per robot count; the table shows medians")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")

    rows = []
    for n in args.robots:
        runs = []
        for k in range(args.repeat):
            print(f"{n} robot(s): fleet ({args.strategy}, {args.laps} laps, recording "
                  f"{'off' if args.no_record else 'on'})"
                  + (f", run {k + 1}/{args.repeat}" if args.repeat > 1 else "") + " ...", flush=True)
            run = fleet_run(n, args.laps, args.strategy, args.seed, not args.no_record)
            pure = closed_loop_rtf(n, args.laps, args.seed)
            multi = run["running_real_time_factor"]
            cpu = run.get("cpu_ms_per_robot_step", {})
            runs.append((multi, pure, multi / pure, cpu))
            print(f"  real-time factor {multi:.3f}, pure closed loop {pure:.3f}, ratio {multi / pure:.3f}; "
                  f"CPU per robot per step {cpu.get('total', float('nan')):.2f} ms", flush=True)
        rows.append((n, runs))
    kinds = [k for k in KINDS if any(k in run[3] for _, runs in rows for run in runs)]
    median, nan = statistics.median, float("nan")
    print(f"\nmedians of {args.repeat} runs; real-time factor and CPU: median (min-max)" if args.repeat > 1 else "")
    print("| robots | real-time factor | pure closed loop | ratio | CPU ms/robot/step | "
          + " | ".join(kinds) + " |")
    print("|---" * (5 + len(kinds)) + "|")
    for n, runs in rows:
        multis = [r[0] for r in runs]
        totals = [r[3].get("total", nan) for r in runs]
        print(f"| {n} | {spread(multis, '.2f')} | {median(r[1] for r in runs):.2f} | "
              f"{median(r[2] for r in runs):.3f} | {spread(totals, '.2f')} | "
              + " | ".join(f"{median(r[3].get(k, nan) for r in runs):.2f}" for k in kinds) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
