"""Write the replay file of the fleet's ``replay`` strategy: the true slip of a steady-state oracle run.

    ros2 run slip_offline export_replay --config fleet --seed 7 --out replay_s7.npz
    ros2 run slip_offline export_replay runs/irls --out replay.npz       # a run's own fleet.yaml
    ./scripts/fleet.py --strategy replay --seed 7 --set controller.replay_file=$PWD/replay_s7.npz

The ``replay`` strategy feeds each controller, step by step, the true instantaneous slip of an
earlier run with the same seeds (for the command of step k, the slip that run's command of step
k produced): the true slip fed back at its own step makes the loop diverge, so it is replayed.
The earlier run is the pure closed loop (``closed_loop.simulate_fleet``, equal to the fleet) of
the same config compensated by the simulator's steady-state slip at the friction under each
robot (``oracles.FieldOraclePredictor``); ``oracles.replay_predictions`` turns it into the table
the controller reads (``slip_controller.replay``). It runs without ROS, about a minute per
robot-lap on one core; the seed and robots of the run that replays it must be the file's.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from slip_bringup.fleet_config import load_config
from slip_controller.replay import save_replay
from slip_domain.terrain import TerrainMap
from slip_offline.closed_loop import SteadyStateSlipTable, simulate_fleet
from slip_offline.learning_loop import fleet_kwargs, plan_from_config
from slip_offline.oracles import FieldOraclePredictor, FrictionSlipTable, replay_predictions

# steady-state tables of a smooth field: mu 0.085 .. 0.165, interpolated in 1/mu in between
FIELD_FRICTIONS = tuple(float(m) for m in np.round(np.arange(0.085, 0.1651, 0.01), 4))


def steady_state_oracle(terrain: Any) -> Any:
    """slip_fn(wl, wr, mu) of the simulator's steady state on this terrain: a table per friction
    of a patch map, or tables across a smooth field's range interpolated in 1/mu."""
    if isinstance(terrain, TerrainMap):
        return SteadyStateSlipTable(terrain.distinct_frictions())
    return FrictionSlipTable(FIELD_FRICTIONS)


def replay_tables(cfg: dict[str, Any]) -> tuple[list[np.ndarray], float]:
    """Per robot the (4, K) slip the replay strategy feeds at each step (slip_controller.replay
    REPLAY_ROWS), from the steady-state oracle run of ``cfg``; and the control period."""
    plan = plan_from_config(cfg)
    kw = fleet_kwargs(plan)
    oracle = steady_state_oracle(plan.terrain)
    predictors = [FieldOraclePredictor(plan.terrain, oracle) for _ in kw["phases"]]
    results = simulate_fleet(plan.trajectory, predictors, plan.duration, **kw)
    return replay_predictions(results), float(kw["control_dt"])


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="export_replay", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    ap.add_argument("run", nargs="?", type=Path, help="a run directory: replay its fleet.yaml (seed, robots, laps)")
    ap.add_argument("--config", help="fleet YAML or a shipped preset (default: the shipped fleet.yaml)")
    ap.add_argument("--seed", type=int, help="seed of the run that will replay the file")
    ap.add_argument("--robots", type=int, help="robots of that run")
    ap.add_argument("--laps", type=float, help="laps of that run")
    ap.add_argument("--out", type=Path, required=True, help="the .npz to write")
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.run is not None and args.config is not None:
        print("export_replay: give a run directory or --config, not both", file=sys.stderr)
        return 2
    config = str(args.run / "fleet.yaml") if args.run is not None else args.config
    overrides = {k: getattr(args, k) for k in ("seed", "robots", "laps") if getattr(args, k) is not None}
    try:
        cfg = load_config(config, overrides)
        t0 = time.monotonic()
        print(f"export_replay: the steady-state oracle run of {cfg['robots']} robots, {cfg['laps']} laps, "
              f"seed {cfg['seed']} (pure closed loop)", flush=True)
        tables, control_dt = replay_tables(cfg)
        save_replay(args.out, tables, control_dt)
    except (OSError, ValueError) as exc:
        print(f"export_replay: {exc}", file=sys.stderr)
        return 2
    print(f"export_replay: wrote {args.out} ({len(tables)} robots, {tables[0].shape[1]} steps, "
          f"{time.monotonic() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
