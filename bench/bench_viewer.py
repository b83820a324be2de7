#!/usr/bin/env python3
"""What the viewer costs the fleet: the same run without it, with it and no client, and with a
Foxglove client subscribed to every channel.

    ./bench/bench_viewer.py [--robots 5] [--laps 1.5] [--repeat 1] [--port 8765] [--stalled]

Runs the fleet (lockstep, irls, recorded, seed 13) three times in turn per repeat: without
--view, with --view and no client, and with --view and test/foxglove_client/client.mjs (the
Foxglove app's protocol library; ./scripts/setup.sh installs it) subscribed to every channel from
the start to the end; with --stalled a fourth, with a client that subscribes to every channel and
then stops reading (its socket paused) for the whole run. Prints per run the real-time factor from
the first clock tick (run.json), the wall time, the viewer's and the whole fleet's CPU per
robot-step, the load average before and after; for the client, the bytes and messages per second
it received and the CPU it used itself (it runs on the same machine and decodes every message, as
the Foxglove app would).

It measures and prints; it asserts nothing. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / "test" / "foxglove_client" / "client.mjs"


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def one_run(mode: str, robots: int, laps: float, port: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(ROOT / "scripts" / "fleet.py"), "--robots", str(robots), "--laps", str(laps), "--strategy",
               "irls", "--seed", "13", "--quiet", "--out", tmp]
        if mode != "off":
            cmd += ["--view", str(port)]
        load0 = os.getloadavg()
        fleet = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        summary = None
        stalled = None
        if mode == "stalled":
            while not listening(port) and fleet.poll() is None:
                time.sleep(0.1)
            stalled = subprocess.Popen(["node", str(CLIENT), f"ws://127.0.0.1:{port}", "--stall", "--timeout",
                                        "100000"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if mode == "client":
            while not listening(port) and fleet.poll() is None:
                time.sleep(0.1)
            # it listens until the viewer closes at the fleet's end
            cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            done = subprocess.run(["node", str(CLIENT), f"ws://127.0.0.1:{port}", "--timeout", "100000",
                                   "--linger", "100000"], capture_output=True, text=True)
            cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            summary = json.loads(done.stdout) if done.returncode == 0 else None
            if summary is not None:
                summary["cpu_s"] = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
        fleet.wait()
        if stalled is not None:
            stalled.kill()
            stalled.wait()
        load1 = os.getloadavg()
        run = json.loads((Path(tmp) / "run.json").read_text())
    cpu = run["cpu_ms_per_robot_step"]
    out = {"mode": mode, "exit": fleet.returncode, "rtf": run["running_real_time_factor"],
           "wall_s": run["wall_time_s"], "viewer_ms": cpu.get("viewer", 0.0), "total_ms": cpu.get("total", 0.0),
           "load_before": load0[0], "load_after": load1[0]}
    if summary is not None:
        wall = max(summary["listen_wall_s"], 1e-9)
        out["client_bytes_per_s"] = summary["bytes_received"] / wall
        out["client_messages_per_s"] = sum(c["count"] for c in summary["channels"]) / wall
        out["client_channels"] = len(summary["channels"])
        out["client_cpu"] = summary["cpu_s"] / wall
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--laps", type=float, default=1.5)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--stalled", action="store_true", help="a fourth run: a client that stops reading")
    args = ap.parse_args()
    enter_environment(__file__)
    print(f"{args.robots} robots, {args.laps} laps, irls, recorded; {time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    print("| run | viewer | real-time factor | wall (s) | viewer CPU (ms/robot-step) | fleet CPU (ms/robot-step) "
          "| load avg before / after | client kB/s | client msg/s | client CPU (cores) |", flush=True)
    print("|---|---|---|---|---|---|---|---|---|---|", flush=True)
    labels = {"off": "off", "on": "on, no client", "client": "on, a client subscribed to every channel",
              "stalled": "on, a client subscribed to every channel that stops reading"}
    modes = ("off", "on", "client") + (("stalled",) if args.stalled else ())
    for i in range(args.repeat):
        for mode in modes:
            r = one_run(mode, args.robots, args.laps, args.port)
            client = (f"{r['client_bytes_per_s'] / 1e3:.0f} | {r['client_messages_per_s']:.0f} | "
                      f"{r['client_cpu']:.2f}" if "client_bytes_per_s" in r else "- | - | -")
            print(f"| {i + 1} | {labels[mode]} | {r['rtf']:.2f} | {r['wall_s']:.0f} | {r['viewer_ms']:.2f} | "
                  f"{r['total_ms']:.2f} | {r['load_before']:.2f} / {r['load_after']:.2f} | {client} |"
                  + ("" if r["exit"] == 0 else f" (exit {r['exit']})"), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
