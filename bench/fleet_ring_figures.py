#!/usr/bin/env python3
"""Ring traffic and model-update latency of the multi-process fleet (scripts/fleet.py, lockstep, recorded).

    ./bench/fleet_ring_figures.py [--robots 5 10] [--strategies irls irls_position] [--laps 1.6]
                                  [--seed 13] [--keep DIR] [--run-timeout 1500] [--discovery-server]
                                  [--set KEY=VALUE ...]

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
- CPU per update: the CPU seconds the fleet's processes spent from an update instant until its
  last robot finished (their /proc times, sampled every CPU_SAMPLE_S and interpolated at the
  update's wall-clock ends, from the estimator logs' stamps), the median over updates, in total
  and by node (consensus, estimator, controller, recorder, simulator, world, the rest); with the
  sim clock held, an update on a machine of c cores cannot take less than that total / c;
- the number of updates, and every update a robot's estimator timed out in or never finished,
  with what else went wrong (the world starting without a node's READY or declaring one dead, a
  robot without consensus_status: it is left out of the byte and round figures).

The ring counters are cumulative over the whole run, so they include the rounds the ring completes
between updates, not only an update's own rounds.

With --discovery-server the fleet finds itself through a Fast DDS discovery server started on
127.0.0.1 for the runs (`fastdds discovery`, ROS_DISCOVERY_SERVER) instead of multicast discovery:
on a 2-core host the simple discovery of ten robots' 42 processes does not finish before the
world stops waiting for READY, and a run without it measures a broken ring.

The updates come at the end of lap 1 and then every half lap (estimator.first_update_laps,
estimator.update_laps), so the default 1.6 laps holds two. The sim clock is held during an update,
so the latency is the whole cost of an update to the fleet.

It measures and prints; it asserts nothing. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import math
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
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
CPU_SAMPLE_S = 0.04    # wall s between two reads of the fleet's /proc CPU times
# a log line's stamp (wall clock, s since the epoch): "[INFO] [1798112691.683384251] [robot_0...]"
LOG_STAMP = re.compile(r"^\[\w+\] \[([0-9.]+)\]")
# the node kinds CPU per update is split into: the executable's name under install/<pkg>/lib/<pkg>/
NODE_KINDS = ("consensus", "estimator", "controller", "recorder", "simulator", "world")
NODE_EXECUTABLE = re.compile(r"/lib/slip_\w+/(\w+)")
SERVER_START_S = 30.0  # wall s a discovery server gets to say it is running


@dataclass
class UpdateRecord:
    """One robot's estimator log about one update."""

    started: bool = False
    how: str = ""              # "done", "timed out", or "" (never finished)
    wall_s: float = NAN
    rounds: str = ""           # "8 of 8"
    started_at: float = NAN    # wall clock (s since the epoch) of the log lines
    finished_at: float = NAN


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
    cpu: "CpuSampler | None" = None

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

    def cpu_per_update(self) -> dict[str, float]:
        """Node kind -> CPU seconds per update (the median over the updates every robot finished
        of the fleet's total, and each kind's share of that update); {} without samples."""
        if self.cpu is None:
            return {}
        per_update = []
        for _, by_robot in sorted(self.updates.items()):
            recs = [by_robot.get(r) for r in range(self.robots)]
            if any(rec is None or math.isnan(rec.started_at) or math.isnan(rec.finished_at) for rec in recs):
                continue
            spent = self.cpu.between(min(rec.started_at for rec in recs), max(rec.finished_at for rec in recs))
            if spent:
                per_update.append(spent)
        if not per_update:
            return {}
        mid = sorted(per_update, key=lambda d: sum(d.values()))[(len(per_update) - 1) // 2]
        return {"total": sum(mid.values()), **mid}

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
            stamp = LOG_STAMP.match(line)
            at = float(stamp.group(1)) if stamp is not None else NAN
            if (start := UPDATE_START.search(line)) is not None:
                rec = updates.setdefault(int(start.group(1)), {}).setdefault(robot, UpdateRecord())
                rec.started, rec.started_at = True, at
            elif (finish := UPDATE_FINISH.search(line)) is not None:
                rec = updates.setdefault(int(finish.group(1)), {}).setdefault(robot, UpdateRecord())
                rec.how, rec.wall_s, rec.finished_at = finish.group(2), float(finish.group(3)), at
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


class CpuSampler(threading.Thread):
    """Reads the CPU times (utime + stime) of fleet.py's child processes from /proc every
    CPU_SAMPLE_S until stopped; ``between`` gives each node kind's CPU seconds in a wall interval."""

    def __init__(self, parent: int) -> None:
        super().__init__(daemon=True)
        self.parent = parent
        self.kinds: dict[int, str] = {}
        self.samples: list[tuple[float, dict[int, int]]] = []
        self.ticks = os.sysconf("SC_CLK_TCK")
        self.done = threading.Event()

    def _kind(self, pid: int) -> str:
        if pid not in self.kinds:
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                return "other"
            m = NODE_EXECUTABLE.search(cmd)
            if m is None and "fleet.py" in cmd:
                return "other"       # a child not yet past its exec: ask again next time
            self.kinds[pid] = m.group(1) if m is not None and m.group(1) in NODE_KINDS else "other"
        return self.kinds[pid]

    def _children(self) -> list[int]:
        # the kernel's lists of the children of the parent's threads (cheaper than scanning /proc)
        try:
            tasks = list(Path(f"/proc/{self.parent}/task").iterdir())
            return [int(c) for t in tasks for c in (t / "children").read_text().split()]
        except OSError:
            return child_pids(self.parent)

    def run(self) -> None:
        while not self.done.wait(CPU_SAMPLE_S):
            now, times = time.time(), {}
            for pid in self._children():
                try:
                    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                except (OSError, IndexError):
                    continue
                self._kind(pid)
                times[pid] = int(fields[11]) + int(fields[12])
            self.samples.append((now, times))

    def stop(self) -> None:
        self.done.set()
        self.join()

    def _at(self, t: float) -> dict[int, float] | None:
        """Each process's CPU ticks at wall time t, interpolated between the samples around it
        (a process not there yet has spent none); None outside the samples."""
        stamps = [s[0] for s in self.samples]
        i = bisect.bisect_left(stamps, t)
        if i == 0 or i == len(stamps):
            return None
        (t0, a), (t1, b) = self.samples[i - 1], self.samples[i]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return {pid: a.get(pid, 0) + f * (b[pid] - a.get(pid, 0)) for pid in b}

    def between(self, start: float, end: float) -> dict[str, float]:
        """Node kind -> CPU seconds its processes spent between two wall times; {} outside the
        samples (a process that ended inside the interval is not counted)."""
        a, b = self._at(start), self._at(end)
        if a is None or b is None:
            return {}
        out = dict.fromkeys(NODE_KINDS + ("other",), 0.0)
        for pid, ticks in b.items():
            out[self.kinds.get(pid, "other")] += (ticks - a.get(pid, 0)) / self.ticks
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


class DiscoveryServer:
    """A Fast DDS discovery server on 127.0.0.1 (the `fastdds` tool the Python wheels ship) for
    the runs inside the `with`; `env` is what a fleet needs to use it."""

    def __init__(self, log: Path) -> None:
        self.log = log
        self.proc: subprocess.Popen | None = None
        self.env: dict[str, str] = {}

    def __enter__(self) -> "DiscoveryServer":
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:   # a free UDP port
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(["fastdds", "discovery", "--server-id", "0", "--udp-address",
                                          "127.0.0.1", "--udp-port", str(port)], stdout=log,
                                         stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + SERVER_START_S
        while "Server is running" not in self.log.read_text(errors="replace"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.__exit__()
                raise RuntimeError(f"the discovery server did not start: {self.log.read_text(errors='replace')}")
            time.sleep(0.1)
        self.env = {"ROS_DISCOVERY_SERVER": f"127.0.0.1:{port}"}
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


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


def run_fleet(robots: int, strategy: str, laps: float, seed: int, out: Path, timeout_s: float,
              env: dict[str, str] | None = None, overrides: tuple[str, ...] = ()) -> RunFigures:
    """One fleet run into `out` (env: variables added to the fleet's; overrides: KEY=VALUE for
    fleet.py's --set), then its figures from run.json, the estimator logs and the bag."""
    cmd = [str(ROOT / "scripts" / "fleet.py"), "--robots", str(robots), "--laps", str(laps),
           "--strategy", strategy, "--seed", str(seed), "--quiet", "--out", str(out)]
    for item in overrides:
        cmd += ["--set", item]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env={**os.environ, **(env or {})})
    cpu = CpuSampler(proc.pid)
    cpu.start()
    try:
        exit_status: int | None = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        stop_fleet(proc)
        exit_status = None
    finally:
        cpu.stop()
    wall = time.monotonic() - t0
    summary_path = out / "run.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    fig = RunFigures(robots, strategy, wall, exit_status, float(summary.get("running_real_time_factor", NAN)),
                     cpu=cpu)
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


def run_all(args: argparse.Namespace, env: dict[str, str]) -> list[RunFigures]:
    """Every (robots, strategy) run of the command line, with its progress line."""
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
                fig = run_fleet(n, strategy, args.laps, args.seed, out, args.run_timeout, env, tuple(args.set))
            latencies = finite(fig.latencies())
            print(f" {fig.run_wall_s:.0f} s wall, {fig.num_updates} updates, real-time factor "
                  f"{fmt(fig.real_time_factor, '.2f')}, slowest update {fmt(max(latencies, default=NAN), '.2f')} s"
                  + "".join(f"; {p}" for p in fig.irregular_updates() + fig.problems), flush=True)
            figures.append(fig)
    return figures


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
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a fleet configuration override for every run (scripts/fleet.py --set), repeatable; "
                         "e.g. consensus.convergence_tolerance=0 runs every IRLS round")
    ap.add_argument("--discovery-server", action="store_true",
                    help="discover through a Fast DDS discovery server on 127.0.0.1 started for the runs "
                         "(needed for ten robots on a 2-core host: the module docstring)")
    args = ap.parse_args()

    with contextlib.ExitStack() as stack:
        env = {}
        if args.discovery_server:
            log = Path(stack.enter_context(tempfile.TemporaryDirectory())) / "discovery_server.log"
            env = stack.enter_context(DiscoveryServer(log)).env
        figures = run_all(args, env)

    print("\nbytes: ring bytes sent per robot per update (mean, min, max over robots); rounds: ring rounds "
          "completed per robot per update (mean over robots); latency: per update the slowest robot's "
          "update wall time (median, max over updates)")
    print("| robots | strategy | updates | bytes mean | bytes min | bytes max | rounds | latency median s | "
          "latency max s | real-time factor | run wall s | timed out / irregular |")
    print("|---" * 12 + "|")
    for fig in figures:
        print(table_row(fig))

    print(f"\nCPU per update: CPU seconds of the fleet's processes from an update instant until its last "
          f"robot finished (median update), by node; the latency cannot go below total / cores "
          f"({os.cpu_count()} here)")
    print("| robots | strategy | CPU s / update | " + " | ".join(NODE_KINDS) + " | other | total / cores, s | "
          "latency median s |")
    print("|---" * (len(NODE_KINDS) + 6) + "|")
    for fig in figures:
        cpu = fig.cpu_per_update()
        latencies = finite(fig.latencies())
        if not cpu:
            print(f"| {fig.robots} | {fig.strategy} | - |" + " - |" * (len(NODE_KINDS) + 3))
            continue
        shares = " | ".join(f"{cpu[k]:.2f} ({100 * cpu[k] / cpu['total']:.0f} %)" for k in NODE_KINDS + ("other",))
        print(f"| {fig.robots} | {fig.strategy} | {cpu['total']:.2f} | {shares} | "
              f"{cpu['total'] / (os.cpu_count() or 1):.2f} | "
              f"{fmt(statistics.median(latencies) if latencies else NAN, '.2f')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
