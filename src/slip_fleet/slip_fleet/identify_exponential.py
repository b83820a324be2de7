"""Identify the exponential slip constants for a fleet config (model.md 8), from the command line.

    python -m slip_fleet.identify_exponential [--protocol loop|seed] [--config fleet.yaml]
        [--mu 0.1 ...] [--out file.yaml]

The frictions are the distinct values of the config's terrain (default config:
src/slip_fleet/config/fleet.yaml, the seed's Table II), unless --mu names others; ``--protocol
loop`` identifies at the operating point of the config's loop (slip_controller.identify_exponential
says how). Default output: the protocol's shipped table in slip_controller/data/.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from slip_controller.exponential import default_constants_path, save_constants
from slip_controller.identify_exponential import (DEFAULT_AVERAGE, DEFAULT_DT, DEFAULT_RADII, DEFAULT_SEGMENT,
                                                  DEFAULT_SPEED, identify, loop_operating_point)

from slip_fleet.fleet_config import load_config, make_plan


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slip_fleet.identify_exponential",
                                 description="Identify the exponential slip constants (model.md 8).")
    ap.add_argument("--mu", type=float, nargs="+", default=None,
                    help="friction values (default: the distinct frictions of the terrain of --config)")
    ap.add_argument("--protocol", choices=("seed", "loop"), default="seed",
                    help="seed: model.md 8 (0.2 m/s, R 0.1-0.6 m); loop: the operating point of the "
                         "loop of --config (median speed, its turning radii)")
    ap.add_argument("--config", type=Path, default=None, help="fleet config: its terrain's frictions and, "
                    "with --protocol loop, its loop (default: src/slip_fleet/config/fleet.yaml)")
    ap.add_argument("--out", type=Path, default=None, help="YAML output (default: the protocol's shipped table)")
    ap.add_argument("--speed", type=float, default=None, help="forward speed (m/s); overrides the protocol's")
    ap.add_argument("--segment-time", type=float, default=DEFAULT_SEGMENT, help="seconds per radius")
    ap.add_argument("--average-last", type=float, default=DEFAULT_AVERAGE, help="seconds averaged")
    ap.add_argument("--dt", type=float, default=DEFAULT_DT, help="physics step (s)")
    args = ap.parse_args(argv)
    out = args.out or default_constants_path(args.protocol)
    try:
        plan = make_plan(load_config(args.config))
        frictions = args.mu if args.mu else plan.terrain.distinct_frictions()
        print(f"frictions {', '.join(f'{mu:g}' for mu in frictions)}", flush=True)
        if args.protocol == "loop":
            speed, radii = loop_operating_point(plan.trajectory)
        else:
            speed, radii = DEFAULT_SPEED, DEFAULT_RADII
        speed = speed if args.speed is None else args.speed
        print(f"protocol {args.protocol}: speed {speed:g} m/s, radii {', '.join(f'{r:g}' for r in radii)} m",
              flush=True)
        table, details = identify(frictions, progress=True, speed=speed, radii=radii,
                                  segment_time=args.segment_time, average_last=args.average_last,
                                  dt=args.dt)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    meta = {
        "identification": {"protocol": args.protocol, "speed": speed, "radii": list(radii),
                           "segment_time": args.segment_time, "average_last": args.average_last,
                           "dt": args.dt, "simulator": "slip_sim.vehicle (Wong firm ground, defaults)"},
        "details": details,
    }
    header = ("Exponential slip constants per friction value (model.md section 8), identified on\n"
              f"slip_sim by: python -m slip_fleet.identify_exponential --protocol {args.protocol}\n"
              "alpha = C1 exp(C2 R) (R >= 0), -C1 exp(-C2 R) (R < 0); pairs are (a, b) of a exp(b R).\n"
              "details: fit rms per curve and the steady-state sweep the fit used.")
    save_constants(out, table, meta, header)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
