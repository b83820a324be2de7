#!/usr/bin/env python3
"""Run the slip fleet: world + 4 nodes per robot, each its own OS process, without ros2 launch.

    ./scripts/fleet.py                                  # the seed's experiment into runs/irls
    ./scripts/fleet.py --strategy irls --robots 5 --laps 5 --seed 13 --out runs/irls
    ./scripts/fleet.py --set estimator.irls_rounds=4 --set consensus.weights=max_degree

On a fresh clone it runs ./scripts/setup.sh first and enters the project environment itself.
Each node's log goes to OUT/logs/, its parameters to OUT/params/; at the end the per-lap mean
tracking error table (seed Fig. 5) is printed and written to OUT/tracking_errors.{csv,json}.
Exit status: 0 on success, 1 if a node died (its name and last log lines are printed),
130 on Ctrl-C, 143 on SIGTERM (everything is stopped cleanly first).
"""
from __future__ import annotations

import argparse
import os
import sys

from slip_bringup.fleet_config import presets
from slip_bringup.parts import DEFAULT_PEER_TIMEOUT, PART_HELP, parse_part
from slip_bringup.ros_session import shutdown_hung
from slip_bringup.runtime import FleetRun, describe_security, key_environment, parse_overrides
from slip_controller.params import ORACLE_STRATEGIES, STRATEGIES
from slip_view.address import DEFAULT_ADDRESS, VIEW_HELP, check_free, how_to_connect, parse_view

PARTS_EPILOG = """\
several hosts (--part; docs/multihost.md):
  start one part per host, each with the same config, flags and fleet key, e.g.
    host A:  fleet.py --part world       world + recorder + monitor: progress and the table
    host B:  fleet.py --part robots=0,1  the four nodes of robots 0 and 1
    host C:  fleet.py --part robots=2-4
  in any order: a part waits for the others (and names the nodes it still waits for every
  10 s); one that waits longer than --peer-timeout gives up with exit status 1. Every part
  exits when the world announces the end (0). Ctrl-C on a host stops that host's nodes
  (130); the world's part then stops the run (1), or with --keep-going has the world declare
  them dead and lets the other robots finish. Discovery: multicast on the subnet by default,
  or ROS_STATIC_PEERS / ROS_DISCOVERY_SERVER (see docs/multihost.md).

exit status: 0 done, 1 a node died, a part gave up waiting or the run was stopped by
another part, 2 bad input (before any process starts), 130 Ctrl-C, 143 SIGTERM."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=PARTS_EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", metavar="FILE_OR_PRESET",
                    help="fleet YAML, or a shipped preset by name: " + ", ".join(p for p in presets() if p != "fleet")
                    + " (keys it leaves out keep their defaults; default: the shipped fleet.yaml)")
    ap.add_argument("--strategy", choices=STRATEGIES + ORACLE_STRATEGIES,
                    help="slip compensation (replay: an earlier run's true slip fed forward, a diagnostic; "
                         "needs controller.replay_file)")
    ap.add_argument("--robots", type=int, help="number of robots")
    ap.add_argument("--laps", type=float, help="laps to drive")
    ap.add_argument("--seed", type=int, help="seed of the run (noise, start points)")
    ap.add_argument("--out", help="run directory (default: runs/<strategy>)")
    ap.add_argument("--realtime", action="store_true", help="pace the clock to the wall clock (no lockstep)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override any config key, dotted (e.g. estimator.irls_rounds=4); repeatable")
    ap.add_argument("--keep-going", action="store_true",
                    help="when a robot's node dies, report it and let the rest finish the run")
    ap.add_argument("--no-record", action="store_true", help="do not record a bag")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument("--view", nargs="?", const=DEFAULT_ADDRESS, metavar="[HOST:]PORT", help=VIEW_HELP)
    ap.add_argument("--insecure", action="store_true",
                    help="run without a fleet key: anything on the ROS domain can forge ring tokens, models and "
                         "estimates (a fleet on one host otherwise makes a key for the run; --part needs one)")
    ap.add_argument("--part", metavar="PART", help=f"start only part of the fleet on this host: {PART_HELP}")
    ap.add_argument("--peer-timeout", type=float, default=DEFAULT_PEER_TIMEOUT, metavar="S",
                    help="with --part: wall seconds to wait for the other parts before giving up, and "
                         f"(robots parts) for a silent world once running (default {DEFAULT_PEER_TIMEOUT:g})")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    overrides = parse_overrides(args.set)
    for key in ("strategy", "robots", "laps", "seed"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    if args.realtime:
        overrides["realtime"] = True
    if args.insecure:
        overrides["insecure"] = True
    try:
        run = FleetRun.from_config(args.config, overrides, out=args.out,
                                   record=not args.no_record, keep_going=args.keep_going,
                                   progress=not args.quiet, peer_timeout=args.peer_timeout)
        run.part = parse_part(args.part, len(run.plan.robots))
        if not args.peer_timeout > 0:
            raise ValueError(f"--peer-timeout must be > 0, got {args.peer_timeout:g}")
        run.env = key_environment(run.plan.config, run.part.split)
        if args.view is not None:
            if not run.part.world:
                raise ValueError("--view serves the fleet from the world's part: give it to that part")
            run.view = parse_view(args.view)
            check_free(*run.view)
    except OSError as exc:              # an unreadable key file
        print(f"fleet.py: key_file {run.plan.config['key_file']}: {exc.strerror}", file=sys.stderr)
        return 2
    except ValueError as exc:           # a config that cannot work: one line, before any process starts
        print(f"fleet.py: {exc}", file=sys.stderr)
        return 2
    print(describe_security(run.plan.config, run.env), flush=True)
    if run.view is not None:
        print(f"fleet: {how_to_connect(*run.view)}", flush=True)
    status = run.execute()
    if shutdown_hung():           # the results are written; the blocked ROS shutdown is not waited for
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


if __name__ == "__main__":
    sys.exit(main())
