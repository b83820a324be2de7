#!/usr/bin/env python3
"""Soak: a long run with memory and buffer sizes sampled every lap. Prints, asserts nothing.

    ./bench/soak.py                          # in-process: 2 robots, 20 laps of the 18 s ellipse
    ./bench/soak.py --laps 5 --tracemalloc   # + Python allocations per package (slower)
    ./bench/soak.py --fleet --laps 20        # scripts/fleet.py, resident memory of every node process

In-process (slip_bringup.inprocess, one executor): every lap it prints the process's resident
memory (VmRSS), optionally tracemalloc's live Python allocations grouped by package, and the
sizes of every buffer that could grow: samples held by each SlipMap (bounded by
max_samples_per_patch), the estimator's and controller's unmatched-sensor buffers, the ring
protocol's round and pending-send tables, the consensus node's finished keys, the controller's
path, the monitor's pending poses. "Backlog" is the lockstep steps the world has published minus
the tracking_status messages a probe has received: a topic falling behind would make it grow.

--fleet runs the real orchestrator on the same loop (one OS process per node) and prints VmRSS
of every node process at the end of each lap ("lap N done" lines of fleet.py).

Flat memory means: after the buffers fill (the first laps), the figures stop growing.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

ROOT = Path(__file__).resolve().parents[1]
# the small loop of test/test_fleet_inprocess.py: a 2.0 x 1.2 m ellipse in the middle row of patches;
# its speed varies, so (quadratic) patch fits are well conditioned and the models are real
ELLIPSE = [[round(2.0 * math.cos(2 * math.pi * k / 8), 4), round(1.2 * math.sin(2 * math.pi * k / 8), 4)]
           for k in range(8)]


def vm_rss_kb(pid: int | str = "self") -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def config_overrides(args) -> dict:
    return {"robots": args.robots, "laps": args.laps, "seed": args.seed, "strategy": "irls",
            "trajectory.via_points": ELLIPSE, "trajectory.lap_time": args.lap_time,
            "trajectory.ramp_time": 2.0, "trajectory.start_gap": [3.0, 4.0], "estimator.degree": 2,
            "estimator.irls_rounds": args.irls_rounds}


# ---- in-process ---------------------------------------------------------------------------------
def buffer_sizes(fleet) -> dict[str, int]:
    """Largest value over robots of every growable structure."""
    out: dict[str, int] = {}

    def put(name: str, value: int) -> None:
        out[name] = max(out.get(name, 0), int(value))
    for (robot, kind), node in fleet.nodes.items():
        if kind == "estimator":
            put("slip_map samples", node.slip_map.buffer_sizes.sum())
            put("estimator sensor buffers", len(node.sensors))
        elif kind == "controller":
            put("controller sensor buffers", len(node.sensors))
            put("controller path poses", len(node.path.poses))
            put("controller patch models", len(node.patch_models))
        elif kind == "consensus":
            put("ring rounds", len(node.ring._rounds))
            put("ring pending sends", len(node.ring._pending))
            put("ring results queued", len(node.ring._results))
            put("consensus done keys", len(node.done_keys))
    if fleet.monitor is not None:
        put("monitor pending poses", sum(len(v) for v in fleet.monitor._poses.values()))
    return out


def python_allocations() -> dict[str, float]:
    """Live Python allocations (MB) grouped by package (tracemalloc)."""
    import tracemalloc
    groups: dict[str, float] = {}
    for stat in tracemalloc.take_snapshot().statistics("filename"):
        name = stat.traceback[0].filename
        m = re.search(r"(slip_\w+|rclpy|numpy|scipy)", name)
        key = m.group(1) if m else "other"
        groups[key] = groups.get(key, 0.0) + stat.size / 1e6
    return groups


def run_inprocess(args) -> int:
    from slip_bringup.fleet_config import load_config, make_plan
    from slip_bringup.inprocess import InProcessFleet
    from slip_msgs.msg import ConsensusStatus, TrackingStatus

    if args.tracemalloc:
        import tracemalloc
        tracemalloc.start()
    plan = make_plan(load_config(None, config_overrides(args)))
    overrides = {"estimator": {"max_samples_per_patch": args.max_samples}}
    print(f"soak (in-process): {args.robots} robots, {args.laps} laps of {args.lap_time} s "
          f"({plan.duration:.0f} s sim), max_samples_per_patch {args.max_samples}, "
          f"{args.irls_rounds} IRLS rounds per update", flush=True)
    with InProcessFleet(plan, robot_overrides=overrides) as fleet:
        received = {r: 0 for r in plan.robots}
        status: dict[int, ConsensusStatus] = {}
        for r in plan.robots:
            fleet.world.create_subscription(TrackingStatus, f"/robot_{r}/tracking_status",
                                            lambda m, r=r: received.__setitem__(r, received[r] + 1), 1000)
            fleet.world.create_subscription(ConsensusStatus, f"/robot_{r}/consensus_status",
                                            lambda m, r=r: status.__setitem__(r, m), 100)
        if not fleet.run_until(lambda: fleet.world.started, 300):
            print("the fleet never became READY")
            return 1
        rows = []
        wall0 = time.monotonic()
        lap_wall = wall0
        lap = 0
        lap_ns = int(args.lap_time * 1e9)
        while not fleet.world.finished or lap < math.ceil(args.laps - 1e-9):
            fleet.executor.spin_once(timeout_sec=0.05)
            if fleet.world.now_ns < (lap + 1) * lap_ns and not fleet.world.finished:
                continue
            if lap >= math.ceil(args.laps - 1e-9):
                break            # the ramp makes the run a little longer than laps x lap_time
            lap += 1
            now = time.monotonic()
            row = {"lap": lap, "sim_s": fleet.sim_time, "wall_s": now - lap_wall,
                   "rss_mb": vm_rss_kb() / 1024.0,
                   "backlog": max(fleet.world.steps + 1 - received[r] for r in plan.robots),
                   **buffer_sizes(fleet)}
            if status:
                row["ring rounds completed"] = min(int(s.rounds_completed) for s in status.values())
                row["retransmissions"] = sum(int(s.retransmissions) for s in status.values())
            if args.tracemalloc:
                row["python_mb"] = python_allocations()
            lap_wall = now
            rows.append(row)
            extra = {k: v for k, v in row.items() if k not in ("lap", "sim_s", "wall_s", "rss_mb", "python_mb")}
            print(f"lap {lap:3d}: t = {row['sim_s']:6.1f} s, wall {row['wall_s']:6.1f} s, RSS {row['rss_mb']:7.1f} MB"
                  + (f", python {sum(row['python_mb'].values()):6.1f} MB "
                     + str({k: round(v, 1) for k, v in sorted(row['python_mb'].items())}) if args.tracemalloc else "")
                  + f", {extra}", flush=True)
    summarise(rows, "rss_mb")
    return 0


def summarise(rows: list[dict], key: str) -> None:
    if len(rows) < 3:
        return
    later = rows[2:]            # the buffers fill during the first laps
    first, last = later[0][key], later[-1][key]
    slope = (last - first) / max(len(later) - 1, 1)
    print(f"\n{key} from lap {later[0]['lap']} to lap {later[-1]['lap']}: {first:.1f} -> {last:.1f} MB "
          f"({slope:+.2f} MB per lap); peak {max(r[key] for r in rows):.1f} MB")


# ---- multi-process ------------------------------------------------------------------------------
def node_processes(out: Path) -> dict[str, int]:
    res = subprocess.run(["pgrep", "-af", str(out / "params")], capture_output=True, text=True)
    procs = {}
    for line in res.stdout.splitlines():
        pid, cmd = line.split(" ", 1)
        m = re.search(r"params/(\S+)\.yaml", cmd)
        if m and "pgrep" not in cmd:
            procs[m.group(1)] = int(pid)
    return procs


class Probe:
    """A subscriber in this process (its own thread): the latest lockstep tick (/lockstep/tick,
    every step) and, per robot, the tracking_status messages received and the stamp of the newest.
    A topic falling behind shows
    as a growing lag (clock step - newest status step)."""

    def __init__(self, robots: int) -> None:
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock as ClockMsg

        from slip_common.ros_util import CLOCK_QOS, RELIABLE_QOS
        from slip_msgs.msg import TrackingStatus

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("soak_probe", context=self.context)
        self.clock_ns = 0
        self.received = {r: 0 for r in range(robots)}
        self.newest_ns = {r: 0 for r in range(robots)}
        self.node.create_subscription(ClockMsg, "/lockstep/tick", self._on_clock, CLOCK_QOS)
        for r in range(robots):
            self.node.create_subscription(TrackingStatus, f"/robot_{r}/tracking_status",
                                          lambda m, r=r: self._on_status(r, m), RELIABLE_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:       # shutting down
                return

    def _on_clock(self, msg) -> None:
        self.clock_ns = max(self.clock_ns, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _on_status(self, robot: int, msg) -> None:
        self.received[robot] += 1
        st = msg.header.stamp
        self.newest_ns[robot] = max(self.newest_ns[robot], st.sec * 1_000_000_000 + st.nanosec)

    def lag_steps(self, dt_ns: int) -> int:
        return max((self.clock_ns - t) // dt_ns for t in self.newest_ns.values())

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=2.0)


def run_fleet(args) -> int:
    import random
    if "ROS_DOMAIN_ID" not in os.environ:
        # never the default domain: another fleet there would drive these robots
        os.environ["ROS_DOMAIN_ID"] = str(random.randint(100, 199))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    dt_ns = 20_000_000
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [str(ROOT / "scripts" / "fleet.py"), "--out", str(out), "--quiet"]
        if not args.record:
            cmd.append("--no-record")
        overrides = {**config_overrides(args), "estimator.max_samples_per_patch": args.max_samples,
                     "control_period": dt_ns * 1e-9}
        for key, value in overrides.items():
            cmd += ["--set", f"{key}={value}"]
        print(f"soak (multi-process, ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}): {' '.join(cmd[1:])}", flush=True)
        probe = Probe(args.robots)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        table: list[dict] = []
        lap_wall = time.monotonic()
        try:
            for line in proc.stdout:
                m = re.match(r"\s*lap (\d+) done", line)
                if not m:
                    if "died" in line or line.startswith("fleet:"):
                        print(line.rstrip())
                    continue
                rss = {name: vm_rss_kb(pid) / 1024.0 for name, pid in node_processes(out).items()}
                now = time.monotonic()
                steps = probe.clock_ns // dt_ns + 1
                row = {"lap": int(m.group(1)), "rss_mb": sum(rss.values()), "wall_s": now - lap_wall,
                       "lag_steps": probe.lag_steps(dt_ns),
                       "missing_status": max(steps - n for n in probe.received.values()), **rss}
                lap_wall = now
                table.append(row)
                print(f"lap {row['lap']:>3}: wall {row['wall_s']:6.1f} s, total RSS {row['rss_mb']:7.1f} MB over "
                      f"{len(rss)} processes, tracking_status lag {row['lag_steps']} steps "
                      f"(not received: {row['missing_status']}); MB per node: "
                      + ", ".join(f"{k} {v:.1f}" for k, v in sorted(rss.items())), flush=True)
            proc.wait()
        finally:
            if proc.poll() is None:
                proc.send_signal(2)
                proc.wait()
            probe.close()
        summarise(table, "rss_mb")
        if len(table) >= 3:
            names = sorted(k for k in table[0] if k not in ("lap", "rss_mb", "wall_s", "lag_steps", "missing_status"))
            later = table[2:]
            slopes = {k: (later[-1].get(k, 0) - later[0].get(k, 0)) / max(len(later) - 1, 1) for k in names}
            print("per node, MB per lap from lap 3 on: "
                  + ", ".join(f"{k} {v:+.3f}" for k, v in sorted(slopes.items(), key=lambda kv: -kv[1])))
            print(f"tracking_status lag (steps) per lap: {[r['lag_steps'] for r in table]}")
        return proc.returncode


def main() -> int:
    enter_environment(__file__)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=float, default=20)
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--lap-time", type=float, default=18.0, help="s per lap of the ellipse")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--irls-rounds", type=int, default=2)
    ap.add_argument("--max-samples", type=int, default=500, help="estimator max_samples_per_patch")
    ap.add_argument("--record", action="store_true", help="--fleet: record a bag too (the recorder is measured)")
    ap.add_argument("--tracemalloc", action="store_true", help="also Python allocations per package (slower)")
    ap.add_argument("--fleet", action="store_true", help="run scripts/fleet.py (one process per node)")
    args = ap.parse_args()
    return run_fleet(args) if args.fleet else run_inprocess(args)


if __name__ == "__main__":
    sys.exit(main())
