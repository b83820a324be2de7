#!/usr/bin/env python3
"""Play a recorded bag back into a live ROS graph, like `ros2 bag play --clock`.

    ./scripts/play.py runs/irls/bag                     # at the recorded pace (bag time = sim time)
    ./scripts/play.py runs/irls/bag --rate 4 --loop     # 4x faster, over and over
    ./scripts/play.py runs/irls/bag --topics /world/terrain_markers /robot_0/actual_path
    ./scripts/play.py runs/irls/bag --recover           # salvage a bag whose recorder died, then play
    ./scripts/play.py runs/irls/bag --recover-only      # only salvage it (= ros2 bag reindex of tools/ros2)
    ./scripts/play.py runs/irls/bag --view              # and serve it to the Foxglove app on ws://localhost:8765

It publishes /clock from the bag stamps (the recorded /clock topic itself is not replayed, so
there is one clock) and every recorded topic with its recorded QoS: reliable or best effort,
transient local for latched topics, so RViz or `use_sim_time` nodes joining late see the maps.
Messages go out as the recorded CDR bytes, in stamp order, at wall time (stamp - start) / rate.
With --view, a viewer (slip_view) serves what is played to the Foxglove app, with the bag's time,
from before the first message until the end (docs/viewer.md).
On a fresh clone it runs ./scripts/setup.sh first and enters the project environment itself.
Exit status: 0 when done, 1 on a bad bag or a viewer that could not start, 2 bad arguments, 130 on Ctrl-C.
"""
from __future__ import annotations

import argparse
import heapq
import importlib
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import yaml
from mcap.reader import make_reader

CLOCK_TOPIC = "/clock"
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass
class BagTopic:
    name: str
    msgtype: str
    reliable: bool
    transient_local: bool
    depth: int
    count: int


def read_metadata(bag: Path) -> tuple[dict, list[BagTopic]]:
    meta = bag / "metadata.yaml"
    if not meta.is_file():
        raise ValueError(f"{bag}: no metadata.yaml (not a bag, or its recorder died early: try --recover)")
    info = yaml.load(meta.read_text(), Loader=_Loader)["rosbag2_bagfile_information"]
    if info.get("storage_identifier") != "mcap":
        raise ValueError(f"{bag}: storage {info.get('storage_identifier')!r} is not supported (mcap only)")
    topics = []
    for entry in info.get("topics_with_message_count") or []:
        t = entry["topic_metadata"]
        profiles = t.get("offered_qos_profiles") or []
        if isinstance(profiles, str):          # version <= 8 bags keep them as a YAML string
            profiles = yaml.load(profiles, Loader=_Loader) or []
        # as ros2 bag play: reliable / transient local only when every recorded publisher offered it
        reliable = bool(profiles) and all(str(p.get("reliability")).lower() in ("reliable", "1") for p in profiles)
        latched = bool(profiles) and all(str(p.get("durability")).lower() in ("transient_local", "1")
                                         for p in profiles)
        depths = [int(p.get("depth", 0)) for p in profiles if int(p.get("depth", 0)) > 0]
        topics.append(BagTopic(t["name"], t["type"], reliable, latched, max(depths, default=10),
                               int(entry.get("message_count", 0))))
    return info, topics


def messages(bag: Path, files: list[str], topics: list[str]) -> Iterator[tuple[int, str, bytes]]:
    """(stamp ns, topic, CDR bytes) in stamp order over every file of the bag."""
    def one(path: Path):
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=True):
                yield message.log_time, channel.topic, message.data
    return heapq.merge(*(one(bag / name) for name in files), key=lambda item: item[0])


def message_class(msgtype: str):
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


VIEWER_TIMEOUT = 30.0     # wall s for the viewer to subscribe to every played topic


def _wait_for_viewer(viewer: subprocess.Popen, pubs: dict, served: set[str]) -> None:
    """Until the viewer has subscribed to every played topic it reads without a client (so it has
    the bag's latched topics and the ring from the first message); ValueError when it exits or
    takes longer than VIEWER_TIMEOUT."""
    deadline = time.monotonic() + VIEWER_TIMEOUT
    while any(pub.get_subscription_count() == 0 for name, pub in pubs.items() if name in served):
        if viewer.poll() is not None:
            raise ValueError(f"the viewer ended (exit code {viewer.returncode}) before it served the bag")
        if time.monotonic() > deadline:
            raise ValueError(f"the viewer did not subscribe to the bag's topics within {VIEWER_TIMEOUT:g} s")
        time.sleep(0.1)


def _stop_viewer(viewer: subprocess.Popen) -> None:
    import os
    for sig in (signal.SIGINT, signal.SIGKILL):
        if viewer.poll() is not None:
            return
        try:
            os.killpg(viewer.pid, sig)
        except ProcessLookupError:
            return
        try:
            viewer.wait(10)
        except subprocess.TimeoutExpired:
            continue


def play(bag: Path, *, rate: float, loop: bool, only: list[str] | None, delay: float, quiet: bool,
         view: tuple[str, int] | None = None) -> int:
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    info, topics = read_metadata(bag)
    state = (info.get("custom_data") or {}).get("slip.state")
    if state == "recording":
        print(f"play: warning: {bag} was not closed (recorder running or dead); playing its closed files "
              "only (--recover salvages the rest)", file=sys.stderr)
    wanted = [t for t in topics if t.name != CLOCK_TOPIC and (only is None or t.name in only)]
    if only:
        missing = sorted(set(only) - {t.name for t in topics})
        if missing:
            print(f"play: not in the bag: {', '.join(missing)}", file=sys.stderr)
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)   # Ctrl-C: KeyboardInterrupt, clean exit
    node = rclpy.create_node("player")
    viewer = None
    scratch = tempfile.TemporaryDirectory(prefix="slip-play-")
    try:
        pubs = {}
        for t in wanted:
            try:
                cls = message_class(t.msgtype)
            except (ImportError, AttributeError, ValueError):
                print(f"play: skipping {t.name}: message type {t.msgtype} is not available here", file=sys.stderr)
                continue
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(t.depth, 1),
                             reliability=ReliabilityPolicy.RELIABLE if t.reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if t.transient_local
                             else DurabilityPolicy.VOLATILE)
            pubs[t.name] = node.create_publisher(cls, t.name, qos)
        clock_pub = node.create_publisher(Clock, CLOCK_TOPIC,
                                          QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        files = list(info.get("relative_file_paths") or [])
        start = int(info["starting_time"]["nanoseconds_since_epoch"])
        duration = int(info["duration"]["nanoseconds"])
        count = sum(t.count for t in wanted if t.name in pubs)
        if not quiet:
            print(f"play: {bag}: {count} messages on {len(pubs)} topics, {duration * 1e-9:.2f} s of bag time "
                  f"at rate {rate:g}{' (loop)' if loop else ''}", flush=True)
        if view is not None:
            from slip_view.address import how_to_connect
            from slip_view.bag_view import bag_viewer_parameters, start_viewer
            from slip_view.channels import topic_channels, topics_to_read
            params = bag_viewer_parameters(bag, info, [t.name for t in topics], *view)
            viewer = start_viewer(params, Path(scratch.name) / "viewer.yaml")
            _wait_for_viewer(viewer, pubs, topics_to_read(topic_channels(params["robots"]), set()))
            print(f"play: {how_to_connect(*view)}" + ("" if params["slip_map"] else
                  "; no run parameters beside the bag, so no learned slip map"), flush=True)
        time.sleep(delay)                       # let subscribers discover the publishers
        played = 0
        while True:
            wall0, last_clock = time.monotonic(), -1
            for stamp, topic, data in messages(bag, files, list(pubs)):
                target = wall0 + (stamp - start) * 1e-9 / rate
                pause = target - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                if stamp > last_clock:
                    clock_pub.publish(Clock(clock=Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)))
                    last_clock = stamp
                pubs[topic].publish(data)
                played += 1
            if not loop:
                break
        if not quiet:
            print(f"play: done, {played} messages published", flush=True)
        return 0
    finally:
        if viewer is not None:
            _stop_viewer(viewer)
        scratch.cleanup()
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", help="bag directory (the one holding metadata.yaml), e.g. runs/irls/bag")
    ap.add_argument("--rate", "-r", type=float, default=1.0,
                    help="playback rate: bag seconds per wall second (default 1)")
    ap.add_argument("--loop", "-l", action="store_true", help="play again from the start when done")
    ap.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics")
    ap.add_argument("--delay", type=float, default=1.0, help="wall seconds to wait for discovery before playing")
    ap.add_argument("--recover", action="store_true",
                    help="first salvage a bag left by a dead recorder (rebuilds metadata.yaml)")
    ap.add_argument("--recover-only", action="store_true", help="salvage (as --recover) and exit without playing")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    from slip_view.address import DEFAULT_ADDRESS, VIEW_HELP, check_free, parse_view
    ap.add_argument("--view", nargs="?", const=DEFAULT_ADDRESS, metavar="[HOST:]PORT",
                    help=VIEW_HELP.replace("the fleet", "the bag") + "; the app's time is the bag's")
    args = ap.parse_args(argv)
    if not args.rate > 0:
        ap.error("--rate must be > 0")
    view = None
    if args.view is not None:
        try:
            view = parse_view(args.view)
            check_free(*view)
        except ValueError as exc:
            ap.error(str(exc))
    bag = Path(args.bag)

    def interrupted(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGINT, interrupted)    # also when started in the background (SIGINT ignored)
    signal.signal(signal.SIGTERM, interrupted)
    try:
        if args.recover or args.recover_only:
            from slip_recording.recovery import recover
            report = recover(bag)
            print(f"play: recovered {bag}: {report.message_count} messages in {len(report.files)} file(s)"
                  + "".join(f"; {name}: {n} salvaged" for name, n in report.recovered.items()), flush=True)
            if args.recover_only:
                return 0
        return play(bag, rate=args.rate, loop=args.loop, only=args.topics, delay=args.delay, quiet=args.quiet,
                    view=view)
    except KeyboardInterrupt:
        print("\nplay: interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError, KeyError) as exc:
        print(f"play: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
