#!/usr/bin/env python3
"""The fleet on three emulated hosts: network namespaces on one bridge, A = world part,
B = robots 0-1, C = robots 2-4 (netns; needs root).

    sudo ./bench/bench_multihost.py [--laps 1.5] [--realtime-laps 1]

Runs the seed's fleet (5 robots, seed 13, the 50 s loop) split over the three hosts:
1. lockstep, strategy irls, recorded, `--laps` laps (updates at the end of lap 1 and every half
   lap after), and prints
   - the time from starting the three parts to the world's READY (every node matched its peers
     across the hosts, the clock starts);
   - the ring round latency: each consensus node's wall time of its last round per update
     (ConsensusStatus.round_wall_time, from the bag on A), and the whole update's wall time per
     round (the estimators' "update k done after X s (n of n rounds)");
   - bytes per lockstep step per link and bytes per model update per link (each host's eth0
     counters, sampled every 0.1 s; an update is the window between the estimator's "update k
     at" and its end, when the clock is held and the links carry the ring's tokens), and the
     ring's own payload per update (ConsensusStatus.bytes_sent).
2. realtime, strategy none, `--realtime-laps` laps, and prints its lap-1 error next to the
   lockstep run's lap 1 (no model yet in lap 1: irls equals none there).

It measures and prints; it asserts nothing. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

ROOT = Path(__file__).resolve().parents[1]
PARTS = (("A", "world"), ("B", "robots=0,1"), ("C", "robots=2-4"))
LOG_LINE = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] \[[^\]]+\]: (.*)$")


def log_events(path: Path, pattern: str) -> list[tuple[float, re.Match]]:
    """(epoch s, match) of every line of a ROS node log whose message matches pattern."""
    out = []
    for line in path.read_text(errors="replace").splitlines():
        m = LOG_LINE.match(line)
        if m:
            found = re.search(pattern, m.group(2))
            if found:
                out.append((float(m.group(1)), found))
    return out


class LinkSampler(threading.Thread):
    """Every host's eth0 byte counters, every 0.1 s, stamped with the epoch time."""

    def __init__(self, hosts) -> None:
        super().__init__(daemon=True)
        self.hosts, self.samples, self.running = hosts, [], True

    def run(self) -> None:
        while self.running:
            now = time.time()
            self.samples.append((now, {h: self.hosts.link_bytes(h) for h in self.hosts.names}))
            time.sleep(0.1)

    def bytes_between(self, host: str, t0: float, t1: float) -> int:
        """rx + tx bytes of host's link between the samples nearest to t0 and t1."""
        def at(t):
            return min(self.samples, key=lambda s: abs(s[0] - t))[1][host]
        a, b = at(t0), at(t1)
        return (b["rx_bytes"] - a["rx_bytes"]) + (b["tx_bytes"] - a["tx_bytes"])


def run_split(hosts, out: Path, args: list[str], domain: int) -> dict:
    env = hosts.env({"ROS_DOMAIN_ID": str(domain)})
    env.pop("SLIP_FLEET_KEY", None)
    key_file = out / "fleet.key"       # one key for every host, as a user shares it
    if not key_file.exists():
        from slip_common.fleet_key import make_key_file
        make_key_file(key_file)
    args = ["--set", f"key_file={key_file}", *args]
    procs = {}
    t_launch = time.time()
    for host, part in PARTS:
        with open(out / f"{host}.out", "w") as log:
            argv = [str(ROOT / "scripts" / "fleet.py"), "--part", part, "--out", str(out / host), "--quiet", *args]
            procs[host] = hosts.popen(host, argv, stdout=log, stderr=subprocess.STDOUT, env=env)
    for p in procs.values():
        p.wait()
    codes = {h: p.returncode for h, p in procs.items()}
    started = log_events(out / "A" / "logs" / "world.log", r"starting the clock|starting without READY")
    return {"codes": codes, "t_launch": t_launch, "t_ready": started[0][0] if started else float("nan"),
            "table": json.loads((out / "A" / "tracking_errors.json").read_text())["laps"]
            if (out / "A" / "tracking_errors.json").is_file() else [],
            "run": json.loads((out / "A" / "run.json").read_text()) if (out / "A" / "run.json").is_file() else {}}


def ring_figures(out: Path) -> dict:
    """Per update: round wall times and ring payload bytes from the bag's consensus_status."""
    from rosbags.highlevel import AnyReader

    from slip_common.typestore import fleet_typestore
    per_update: dict[int, dict] = {}
    with AnyReader([out / "A" / "bag"], default_typestore=fleet_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/consensus_status")]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            stamp = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
            u = per_update.setdefault(round(stamp, 3), {"round_wall": [], "bytes": {}})
            u["round_wall"].append(m.round_wall_time)
            u["bytes"][m.robot] = m.bytes_sent
    return per_update


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=float, default=1.5, help="laps of the lockstep irls run")
    ap.add_argument("--realtime-laps", type=float, default=1.0, help="laps of the realtime run")
    args = ap.parse_args()
    from netns import Hosts, namespaces_unavailable
    reason = namespaces_unavailable()
    if reason:
        print(f"bench_multihost: cannot emulate hosts: {reason}", file=sys.stderr)
        return 2
    base = ["--robots", "5", "--seed", "13"]
    with tempfile.TemporaryDirectory(prefix="bench_multihost_") as tmp, Hosts(("A", "B", "C")) as hosts:
        out = Path(tmp) / "lockstep"
        out.mkdir()
        sampler = LinkSampler(hosts)
        sampler.start()
        lock = run_split(hosts, out, [*base, "--strategy", "irls", "--laps", str(args.laps)], 31)
        sampler.running = False
        sampler.join()
        print(f"lockstep, irls, 5 robots, {args.laps:g} laps on hosts A (world), B (robots 0-1), C (robots 2-4): "
              f"exit codes {lock['codes']}")
        print(f"  start of the three parts to READY (clock starts): {lock['t_ready'] - lock['t_launch']:.1f} s")
        run = lock["run"]
        steps = int(round(run.get("sim_time_s", 0) / 0.02))
        first_tick = lock["t_ready"]
        end = sampler.samples[-1][0]
        # updates: the estimator of robot 0 (every estimator starts them at the same instants)
        starts = log_events(out / "B" / "logs" / "robot_0_estimator.log", r"^update (\d+) at t")
        dones = log_events(out / "B" / "logs" / "robot_0_estimator.log",
                           r"^update (\d+) (?:done|timed out) after ([\d.]+) s wall \((\d+) of (\d+) rounds\)")
        update_windows = [(t0, t0 + float(d.group(2)), int(d.group(3))) for (t0, _), (_, d) in zip(starts, dones)]
        held = sum(t1 - t0 for t0, t1, _ in update_windows)
        print(f"  updates: {len(update_windows)}; wall time per update / per ring round (IRLS round): " +
              ", ".join(f"{t1 - t0:.2f} s / {(t1 - t0) / max(n, 1):.3f} s" for t0, t1, n in update_windows))
        ring = ring_figures(out)
        walls = [w for u in ring.values() for w in u["round_wall"]]
        if walls:
            walls.sort()
            print(f"  ring round latency (ConsensusStatus.round_wall_time, {len(walls)} node-rounds): median "
                  f"{walls[len(walls) // 2] * 1e3:.0f} ms, max {walls[-1] * 1e3:.0f} ms")
        print("  bytes per link (rx + tx of the host's eth0):")
        for host in hosts.names:
            total = sampler.bytes_between(host, first_tick, end)
            in_updates = [sampler.bytes_between(host, t0, t1) for t0, t1, _ in update_windows]
            stepping = total - sum(in_updates)
            per_update = sum(in_updates) / len(in_updates) if in_updates else float("nan")
            print(f"    {host}: {total / 1e6:.1f} MB in the run; {stepping / max(steps, 1) / 1e3:.1f} kB per lockstep "
                  f"step (outside updates, {steps} steps); {per_update / 1e3:.0f} kB per model update "
                  f"({len(in_updates)} updates, {held:.1f} s held in all)")
        if ring:
            stamps = sorted(ring)
            totals = [sum(ring[s]["bytes"].values()) for s in stamps]
            deltas = [b - a for a, b in zip([0] + totals[:-1], totals)]
            # (cumulative counters: heartbeat rounds every round_period between updates included)
            print("  ring tokens sent by all consensus nodes up to each update's last status: " +
                  ", ".join(f"t = {s:.1f} s: {d / 1e3:.0f} kB" for s, d in zip(stamps, deltas)))
        laps = [f"lap {r['lap']}: {r['xy_error_m']:.4f} m / {r['theta_error_rad']:.4f} rad" for r in lock["table"]]
        print("  per-lap table: " + "; ".join(laps))
        rt_out = Path(tmp) / "realtime"
        rt_out.mkdir()
        rt = run_split(hosts, rt_out, [*base, "--strategy", "none", "--laps", str(args.realtime_laps), "--realtime",
                                       "--no-record"], 32)
        print(f"realtime, strategy none, 5 robots, {args.realtime_laps:g} laps on the three hosts: "
              f"exit codes {rt['codes']}")
        print(f"  start of the three parts to READY: {rt['t_ready'] - rt['t_launch']:.1f} s")
        if rt["table"] and lock["table"]:
            a, b = rt["table"][0], lock["table"][0]
            print(f"  lap 1: realtime {a['xy_error_m']:.4f} m / {a['theta_error_rad']:.4f} rad, lockstep "
                  f"{b['xy_error_m']:.4f} m / {b['theta_error_rad']:.4f} rad")
        for host in "ABC":
            for line in (rt_out / f"{host}.out").read_text().splitlines():
                if line.startswith("realtime:"):
                    print(f"  {host}: {line}")
        rtf = rt["run"].get("running_real_time_factor", float("nan"))
        print(f"  real-time factor (from the first tick): {rtf:.2f}")
    return 0


if __name__ == "__main__":
    enter_environment(__file__)
    sys.exit(main())
