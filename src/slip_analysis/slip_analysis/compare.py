#!/usr/bin/env python3
"""Run the seed's comparison: the same fleet under each slip strategy, then the analysis.

    ./scripts/compare.py                                   # 5 robots, 5 laps, seed 13 -> runs/compare/
    ./scripts/compare.py --robots 3 --laps 3 --seed 7 --out-root runs/small
    ./scripts/compare.py --set estimator.irls_rounds=4     # anything else goes to scripts/fleet.py
    ./scripts/compare.py --no-run                          # table + analysis of existing runs only

Runs ./scripts/fleet.py --strategy S --out OUT_ROOT/S for S in none, exponential, irls,
irls_position (the seed's three and the position-aware map; same seed and arguments),
prints the per-lap mean tracking error of all of them as one table (seed Fig. 5, from each run's
tracking_errors.json) and the course error as a second, then ./scripts/analyze.py on the run
directories, which writes the figures and report.md into OUT_ROOT. Exit status: 0 when every run
and the analysis succeeded, else 1 (the analysis still runs on the runs that produced a bag).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from slip_bringup.fleet_config import default_run_dir
from slip_bringup.tracking_table import format_course_table, format_table
from slip_controller.params import STRATEGIES


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Unknown arguments are passed to scripts/fleet.py unchanged.")
    ap.add_argument("--robots", type=int, help="number of robots (default: the fleet config's)")
    ap.add_argument("--laps", type=float, help="laps to drive (default: the fleet config's)")
    ap.add_argument("--seed", type=int, help="seed shared by the runs (default: the fleet config's)")
    ap.add_argument("--out-root", default=str(default_run_dir("compare")),
                    help="parent of the run directories and of the comparison (default: runs/compare)")
    ap.add_argument("--strategies", nargs="+", choices=STRATEGIES, default=list(STRATEGIES),
                    help="strategies to run (default: " + ", ".join(STRATEGIES) + ")")
    ap.add_argument("--no-run", action="store_true", help="do not run the fleet; use the existing run dirs")
    ap.add_argument("--no-analyze", action="store_true", help="do not call scripts/analyze.py")
    return ap


def load_rows(run_dir: Path) -> list[dict] | None:
    path = run_dir / "tracking_errors.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text()).get("laps")


def main(argv: list[str] | None = None) -> int:
    args, fleet_args = build_parser().parse_known_args(argv)
    out_root = Path(args.out_root)
    common = []
    for key in ("robots", "laps", "seed"):
        if getattr(args, key) is not None:
            common += [f"--{key}", str(getattr(args, key))]
    status = 0
    runs: dict[str, Path] = {}
    for strategy in args.strategies:
        run_dir = out_root / strategy
        runs[strategy] = run_dir
        if args.no_run:
            continue
        cmd = [sys.executable, "-m", "slip_bringup.orchestrator", "--strategy", strategy,
               "--out", str(run_dir), *common, *fleet_args]
        print(f"compare: fleet {' '.join(cmd[3:])}", flush=True)
        rc = subprocess.run(cmd).returncode
        if rc == 130:
            print("compare: interrupted", file=sys.stderr)
            return 130
        if rc != 0:
            print(f"compare: the {strategy} run failed (exit status {rc})", file=sys.stderr)
            status = 1

    results = {s: rows for s, d in runs.items() if (rows := load_rows(d))}
    missing = [s for s in runs if s not in results]
    if results:
        print("\nper-lap mean tracking error, mean over robots (seed Fig. 5):")
        print(format_table(results))
        course = format_course_table(results)
        if course:
            print("\nper-lap mean course error |e_theta + alpha| (rad): the direction of motion against the path's")
            print(course)
    for s in missing:
        print(f"compare: no tracking_errors.json in {runs[s]}", file=sys.stderr)
        status = 1

    if not args.no_analyze:
        with_bag = [d for d in runs.values() if (d / "bag").is_dir() and (d / "fleet.yaml").is_file()]
        if not with_bag:
            print("compare: no run has a bag; nothing to analyse", file=sys.stderr)
            return 1
        cmd = [sys.executable, "-m", "slip_analysis.analyze", *map(str, with_bag), "--out", str(out_root)]
        print(f"\ncompare: analyze {' '.join(cmd[3:])}", flush=True)
        if subprocess.run(cmd).returncode != 0:
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
