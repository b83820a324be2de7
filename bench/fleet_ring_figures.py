#!/usr/bin/env python3
"""Ring traffic and model-update latency of the multi-process fleet (scripts/fleet.py, lockstep, recorded).

    ./bench/fleet_ring_figures.py [--robots 5 10] [--strategies irls irls_position] [--laps 1.6]
                                  [--seed 13] [--keep DIR] [--run-timeout 1500]

Runs the fleet once per (robots, strategy) and prints per run:
- ring bytes sent per robot per model update: a robot's total bytes sent over the run (its last
  /robot_<i>/consensus_status in the bag, cumulative) divided by the number of updates; the
  fleet mean, and the min and max over robots;
- ring rounds per update: a robot's rounds completed (same message) divided by the updates, mean
  over robots;
- update latency: wall seconds from an update instant until every controller holds the update's
  final model, i.e. per update the max over robots of the estimator's update wall time (its log
  line `update N done after S s wall`); the median and the max over updates;
- the fleet's real-time factor (run.json `running_real_time_factor`: from the first clock tick on);
- the number of updates, and every update a robot's estimator timed out in or never finished,
  with what else went wrong (the world starting without a node's READY or declaring one dead, a
  robot without consensus_status: it is left out of the byte and round figures).

The ring counters are cumulative over the whole run, so they include the rounds the ring completes
between updates, not only an update's own rounds.

The updates come at the end of lap 1 and then every half lap (estimator.first_update_laps,
estimator.update_laps), so the default 1.6 laps holds two. The sim clock is held during an update,
so the latency is the whole cost of an update to the fleet.

It measures and prints; it asserts nothing. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

ROOT = Path(__file__).resolve().parents[1]
NAN = float("nan")

# The estimator's log lines (slip_estimator.estimator_node): an update starts, then finishes
# "done" (every round, and with a learned strategy the controller acked the final model) or
# "timed out" (estimator.update_timeout wall seconds passed; the clock is released).
UPDATE_START = re.compile(r"\]: update (\d+) at t = ([0-9.]+) s")
UPDATE_FINISH = re.compile(r"\]: update (\d+) (done|timed out) after ([0-9.]+) s wall \((\d+) of (\d+) rounds\)")
ESTIMATOR_LOG = re.compile(r"^robot_(\d+)_estimator\.log$")
CONSENSUS_STATUS_TOPIC = re.compile(r"^/robot_(\d+)/consensus_status$")
# The world's (slip_sim.world) start without every node, and a node it stopped waiting for.
WORLD_NO_READY = re.compile(r"starting without READY from \[(.*)\]")
WORLD_DEAD = re.compile(r"\]: (robot \d+ \w+) did not finish t = [0-9.]+ s within [0-9.]+ s; declaring it dead")
STOP_WAIT_S = 60.0     # wall s fleet.py gets to stop its nodes after SIGTERM


@dataclass
class UpdateRecord:
    """One robot's estimator log about one update."""

    started: bool = False
    how: str = ""              # "done", "timed out", or "" (never finished)
    wall_s: float = NAN
    rounds: str = ""           # "8 of 8"


@dataclass
class RunFigures:
    robots: int
    strategy: str
    run_wall_s: float
    exit_status: int | None                  # None: stopped after --run-timeout
    real_time_factor: float
    updates: dict[int, dict[int, UpdateRecord]] = field(default_factory=dict)   # update -> robot -> record
    bytes_sent: dict[int, int] = field(default_factory=dict)                    # robot -> final cumulative
    rounds_completed: dict[int, int] = field(default_factory=dict)              # robot -> final cumulative
    problems: list[str] = field(default_factory=list)

    @property
    def num_updates(self) -> int:
        return len(self.updates)

    def per_update(self, totals: dict[int, int]) -> list[float]:
        """Each robot's total divided by the number of updates (NaN for a robot with no status)."""
        n = self.num_updates
        return [totals[r] / n if r in totals and n else NAN for r in range(self.robots)]

    def latencies(self) -> list[float]:
        """Per update, the max over robots of the estimator's update wall time (NaN if a robot
        never finished it)."""
        out = []
        for _, by_robot in sorted(self.updates.items()):
            walls = [by_robot[r].wall_s if r in by_robot else NAN for r in range(self.robots)]
            out.append(NAN if any(math.isnan(w) for w in walls) else max(walls))
        return out

    def irregular_updates(self) -> list[str]:
        """Updates some robot timed out in, never finished, or never started."""
        out = []
        for update, by_robot in sorted(self.updates.items()):
            timed_out = [r for r in range(self.robots) if r in by_robot and by_robot[r].how == "timed out"]
            unfinished = [r for r in range(self.robots) if r in by_robot and by_robot[r].started
                          and not by_robot[r].how]
            absent = [r for r in range(self.robots) if r not in by_robot]
            if timed_out:
                reached = ", ".join(sorted({by_robot[r].rounds for r in timed_out}))
                out.append(f"update {update} timed out on robot(s) {','.join(map(str, timed_out))} "
                           f"(after {reached} rounds)")
            for label, robots in (("unfinished", unfinished), ("not started", absent)):
                if robots:
                    out.append(f"update {update} {label} on robot(s) {','.join(map(str, robots))}")
        return out


def read_estimator_logs(logs: Path) -> dict[int, dict[int, UpdateRecord]]:
    """update -> robot -> what that robot's estimator log says about it."""
    updates: dict[int, dict[int, UpdateRecord]] = {}
    for path in sorted(logs.glob("robot_*_estimator.log")):
        m = ESTIMATOR_LOG.match(path.name)
        if m is None:
            continue
        robot = int(m.group(1))
        for line in path.read_text(errors="replace").splitlines():
            if (start := UPDATE_START.search(line)) is not None:
                updates.setdefault(int(start.group(1)), {}).setdefault(robot, UpdateRecord()).started = True
            elif (finish := UPDATE_FINISH.search(line)) is not None:
                rec = updates.setdefault(int(finish.group(1)), {}).setdefault(robot, UpdateRecord())
                rec.how, rec.wall_s = finish.group(2), float(finish.group(3))
                rec.rounds = f"{finish.group(4)} of {finish.group(5)}"
    return updates


def read_ring_totals(bag: Path) -> tuple[dict[int, int], dict[int, int]]:
    """Each robot's last consensus_status in the bag: ({robot: bytes_sent}, {robot: rounds_completed})."""
    from slip_recording.bag_reader import iter_messages

    bytes_sent: dict[int, int] = {}
    rounds: dict[int, int] = {}
    # log-time order, so the last message of a robot is its final cumulative count
    for topic, _, msg in iter_messages(bag, lambda t: CONSENSUS_STATUS_TOPIC.match(t) is not None):
        m = CONSENSUS_STATUS_TOPIC.match(topic)
        assert m is not None               # iter_messages yields only the topics accepted above
        robot = int(m.group(1))
        bytes_sent[robot], rounds[robot] = int(msg.bytes_sent), int(msg.rounds_completed)
    return bytes_sent, rounds


def scheduled_updates(robots: int, laps: float, seed: int) -> int:
    """Update instants of the plan's estimator schedule that fall inside the run."""
    from slip_bringup.fleet_config import load_config, make_plan, robot_parameters

    plan = make_plan(load_config(None, {"robots": robots, "laps": laps, "seed": seed}))
    est = robot_parameters(plan, 0)["estimator"]
    first, period = float(est["first_update_time"]), float(est["update_period"])
    return 0 if plan.duration < first else int((plan.duration - first) // period) + 1


def child_pids(pid: int) -> list[int]:
    """The processes whose parent is `pid` (the orchestrator starts each node in a session of its own)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def stop_fleet(proc: subprocess.Popen) -> None:
    """SIGTERM to fleet.py, which stops every node cleanly; if it hangs itself (a blocked DDS call
    does not return to its signal check), SIGINT, SIGTERM, SIGKILL to each of its nodes, then to it."""
    nodes = child_pids(proc.pid)
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=STOP_WAIT_S)
        return
    except subprocess.TimeoutExpired:
        pass
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        for pid in nodes:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        time.sleep(5.0)
    proc.kill()
    proc.wait()


def world_events(log: Path) -> list[str]:
    """What the world's log says went wrong at the start or with a node (a run that started without
    a node's READY, or declared a node dead, does not measure the healthy ring)."""
    if not log.is_file():
        return []
    text = log.read_text(errors="replace")
    out = []
    if (start := WORLD_NO_READY.search(text)) is not None:
        out.append(f"world started without READY from {start.group(1).count('(')} node(s)")
    if dead := WORLD_DEAD.findall(text):
        out.append(f"world declared a node dead {len(dead)} time(s) ({', '.join(sorted(set(dead)))})")
    return out


def run_fleet(robots: int, strategy: str, laps: float, seed: int, out: Path, timeout_s: float) -> RunFigures:
    """One fleet run into `out`, then its figures from run.json, the estimator logs and the bag."""
    cmd = [str(ROOT / "scripts" / "fleet.py"), "--robots", str(robots), "--laps", str(laps),
           "--strategy", strategy, "--seed", str(seed), "--quiet", "--out", str(out)]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    try:
        exit_status: int | None = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        stop_fleet(proc)
        exit_status = None
    wall = time.monotonic() - t0
    summary_path = out / "run.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    fig = RunFigures(robots, strategy, wall, exit_status, float(summary.get("running_real_time_factor", NAN)))
    if exit_status is None:
        fig.problems.append(f"stopped after {timeout_s:.0f} s wall")
    elif exit_status != 0:
        fig.problems.append(f"fleet.py exit status {exit_status}")
    if not summary:
        fig.problems.append("no run.json")
    fig.problems += world_events(out / "logs" / "world.log")
    fig.updates = read_estimator_logs(out / "logs")
    try:
        fig.bytes_sent, fig.rounds_completed = read_ring_totals(out / "bag")
    except (FileNotFoundError, ValueError) as exc:
        fig.problems.append(f"bag unreadable: {exc}")
    else:
        missing = [r for r in range(robots) if r not in fig.bytes_sent]
        if len(missing) == robots:
            fig.problems.append("no consensus_status in the bag")
        elif missing:
            fig.problems.append(f"no consensus_status from robot(s) {','.join(map(str, missing))}")
    return fig


def fmt(value: float, spec: str) -> str:
    return "-" if math.isnan(value) else format(value, spec)


def finite(values: list[float]) -> list[float]:
    return [v for v in values if not math.isnan(v)]


def table_row(fig: RunFigures) -> str:
    per_robot_bytes = finite(fig.per_update(fig.bytes_sent))
    rounds = finite(fig.per_update(fig.rounds_completed))
    latencies = finite(fig.latencies())
    irregular = "; ".join(fig.irregular_updates() + fig.problems) or "none"
    mean_bytes = statistics.fmean(per_robot_bytes) if per_robot_bytes else NAN
    return (f"| {fig.robots} | {fig.strategy} | {fig.num_updates} | {fmt(mean_bytes, ',.0f')} | "
            f"{fmt(min(per_robot_bytes, default=NAN), ',.0f')} | {fmt(max(per_robot_bytes, default=NAN), ',.0f')} | "
            f"{fmt(statistics.fmean(rounds) if rounds else NAN, '.2f')} | "
            f"{fmt(statistics.median(latencies) if latencies else NAN, '.2f')} | "
            f"{fmt(max(latencies, default=NAN), '.2f')} | {fmt(fig.real_time_factor, '.2f')} | "
            f"{fig.run_wall_s:.0f} | {irregular} |")


def main() -> int:
    enter_environment(__file__)
    from slip_controller.params import LEARNED_STRATEGIES

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--strategies", nargs="+", default=list(LEARNED_STRATEGIES), choices=LEARNED_STRATEGIES,
                    help="irls: a model per patch; irls_position: the position-aware map")
    ap.add_argument("--laps", type=float, default=1.6,
                    help="laps per run (default 1.6: updates at the end of lap 1 and after lap 1.5)")
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--keep", metavar="DIR",
                    help="keep the run directories as DIR/robots_<n>_<strategy> (replaced if present)")
    ap.add_argument("--run-timeout", type=float, default=1500.0, metavar="S",
                    help="stop a run after this many wall seconds and report what it left (default 1500)")
    args = ap.parse_args()

    keep = Path(args.keep).resolve() if args.keep else None
    figures = []
    for n in args.robots:
        scheduled = scheduled_updates(n, args.laps, args.seed)
        for strategy in args.strategies:
            print(f"{n} robots, {strategy}: fleet ({args.laps} laps, seed {args.seed}, {scheduled} updates "
                  f"scheduled) ...", end="", flush=True)
            with tempfile.TemporaryDirectory() as tmp:
                out = keep / f"robots_{n}_{strategy}" if keep else Path(tmp) / "run"
                if out.exists():
                    shutil.rmtree(out)   # a stale run.json or log would pass for this run's
                fig = run_fleet(n, strategy, args.laps, args.seed, out, args.run_timeout)
            latencies = finite(fig.latencies())
            print(f" {fig.run_wall_s:.0f} s wall, {fig.num_updates} updates, real-time factor "
                  f"{fmt(fig.real_time_factor, '.2f')}, slowest update {fmt(max(latencies, default=NAN), '.2f')} s"
                  + "".join(f"; {p}" for p in fig.irregular_updates() + fig.problems), flush=True)
            figures.append(fig)

    print("\nbytes: ring bytes sent per robot per update (mean, min, max over robots); rounds: ring rounds "
          "completed per robot per update (mean over robots); latency: per update the slowest robot's "
          "update wall time (median, max over updates)")
    print("| robots | strategy | updates | bytes mean | bytes min | bytes max | rounds | latency median s | "
          "latency max s | real-time factor | run wall s | timed out / irregular |")
    print("|---" * 12 + "|")
    for fig in figures:
        print(table_row(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
