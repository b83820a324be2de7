#!/usr/bin/env python3
"""Figures and report of recorded fleet runs (the seed's Sec. V: Fig. 4-8, Table III, consensus).

    ./scripts/analyze.py runs/irls                          # one run: figures + report.md in runs/irls/
    ./scripts/analyze.py runs/compare/none runs/compare/exponential runs/compare/irls
                                                            # comparison in the common parent, runs/compare/
    ./scripts/analyze.py RUN ... --out DIR                  # or anywhere else

Reads only each run's bag (RUN/bag, rosbag2 MCAP) plus RUN/fleet.yaml and RUN/params/; never ROS.
Writes into the output directory: fig4_trajectories.png, fig5_tracking_error.png,
fig6_slip_time_series.png, fig7_regression.png, fig8_surfaces.png, fig9_consensus.png (when a run
has consensus models), report.md, analysis.json, and caches: the ground-truth surface
(ground_truth_mu*.npz) and, when no run has a uniform friction map, the simulated uniform-mu
data set (uniform_mu*.npz). The figures are drawn by ``figures``, the report's sections
written by ``report``; this module is the command line.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.serde import SerdeError

from slip_analysis import figures
from slip_analysis import metrics as ra
from slip_analysis.report import Analysis, Options, build
from slip_analysis.run_data import bag_path, load_run


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run directories written by scripts/fleet.py")
    ap.add_argument("--out", help="output directory (default: the run itself for one run, "
                                  "the runs' common parent for several)")
    ap.add_argument("--robot", type=int, default=0, help="robot of the slip time series (Fig. 6)")
    ap.add_argument("--uniform-run", help="run at uniform friction whose samples feed the regression "
                                          "(default: one of RUNS with a uniform map, else simulate)")
    ap.add_argument("--mu", type=float, default=0.1, help="friction of the simulated uniform data set")
    ap.add_argument("--uniform-robots", type=int, default=3, help="robots of the simulated data set")
    ap.add_argument("--uniform-laps", type=float, default=3.0, help="laps of the simulated data set")
    ap.add_argument("--gt-grid", type=int, default=12, help="ground-truth grid points per wheel")
    ap.add_argument("--gt-settle", type=float, default=6.0, help="settle time per ground-truth pair (s)")
    ap.add_argument("--min-cell-samples", type=int, default=ra.MIN_CELL_SAMPLES,
                    help="samples a grid cell needs to count as covered by the data")
    ap.add_argument("--no-regression", action="store_true", help="skip Fig. 7-8 / Table III")
    ap.add_argument("--dpi", type=int, default=110, help="resolution of the PNGs")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def default_out(runs: list[Path]) -> Path:
    if len(runs) == 1:
        return runs[0]
    return Path(os.path.commonpath([str(r.resolve()) for r in runs]))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    figures.DPI = max(30, int(args.dpi))
    run_dirs = [Path(r) for r in args.runs]
    for r in run_dirs:
        if not (r / "fleet.yaml").is_file():
            print(f"analyze: {r} is not a run directory (no fleet.yaml)", file=sys.stderr)
            return 2
        if not bag_path(r).is_dir():
            print(f"analyze: {r} has no bag (was it run with --no-record, or without the recorder?)",
                  file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else default_out(run_dirs)
    out.mkdir(parents=True, exist_ok=True)
    options = Options(robot=args.robot, uniform_run=args.uniform_run, mu=args.mu, uniform_robots=args.uniform_robots,
                      uniform_laps=args.uniform_laps, gt_grid=args.gt_grid, gt_settle=args.gt_settle,
                      min_cell_samples=args.min_cell_samples, regression=not args.no_regression, quiet=args.quiet)
    runs = []
    for r in run_dirs:
        if not args.quiet:
            print(f"analyze: reading {r}", flush=True)
        try:
            runs.append(load_run(r, progress=None if args.quiet else print))
        except (OSError, ValueError, KeyError, ReaderError, AnyReaderError, SerdeError) as exc:
            print(f"analyze: cannot read {r}: {exc}", file=sys.stderr)
            return 2
        if not runs[-1].robots:
            print(f"analyze: the bag of {r} holds none of the robots' topics", file=sys.stderr)
            return 2
    labels = figures.labels_for(runs)
    colours = [figures.colour_for(lab, run.strategy, i) for i, (lab, run) in enumerate(zip(labels, runs))]
    command = f"analyze {' '.join(args.runs)}" + (f" --out {out}" if args.out else "")
    text, result = build(Analysis(runs, labels, colours, out, options), command)
    (out / "report.md").write_text(text)
    (out / "analysis.json").write_text(json.dumps(result, indent=2, default=_json_default))
    if not args.quiet:
        print(f"analyze: wrote {out / 'report.md'} and figures in {out}", flush=True)
    return 0


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
