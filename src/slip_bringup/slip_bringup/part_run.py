"""Running one part of a fleet split over several hosts (fleet.py --part: robots on separate hosts).

The ROS side of slip_bringup.parts (which is pure): a small node in the orchestrator process of
every part that follows the fleet over DDS, and the two loops that use it:

- the world part (world + recorder + monitor) runs FleetRun.execute as on one host, with a
  WorldPartGuard: before the clock starts it says which nodes have not reported READY yet and
  gives up after --peer-timeout; once running, a node the world declares dead, or a part that
  announces it stopped, ends the run (or, with --keep-going, is reported and the rest go on);
  when the world part ends early it announces "aborted", so the other parts stop too.
- a robots part (run_robots_part) starts its robots' nodes and waits for the world: it says what
  it is still waiting for, gives up after --peer-timeout without the world, exits 0 when the
  world announces "finished" and 1 when the world's part aborted the run or vanished. On Ctrl-C
  it announces "part_stopped" and stops its nodes.

Every announcement is a JSON event on /world/events, next to the world's own (started, dead,
rejoined, finished), so the recorder keeps them in the bag and the monitor in run.json.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from typing import TYPE_CHECKING

from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String

from slip_bringup.fleet_config import NODE_KINDS
from slip_bringup.parts import Part, expected_ready, format_missing, node_label
from slip_bringup.ros_session import init_ros_catching_signals, release_ros
from slip_common.ros_util import CLOCK_QOS, CLOCK_TOPIC, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS, qos_for, to_ns
from slip_common.topics import WORLD_EVENTS
from slip_msgs.msg import StepAck

if TYPE_CHECKING:
    from slip_bringup.runtime import FleetRun

EVENTS_TOPIC = WORLD_EVENTS.name
WAIT_REPORT_PERIOD = 10.0    # wall s between "still waiting for ..." lines


class PartWatcher(Node):
    """READY reports, the world's events and /clock as seen from this host."""

    def __init__(self, part: Part, **kwargs) -> None:
        name = "fleet_part_world" if part.world else "fleet_part_robots_" + "_".join(map(str, part.robots))
        super().__init__(name, **kwargs)
        self.part = part
        self.ready: set[tuple[int, str]] = set()
        self.events: list[dict] = []
        self.new_events: list[dict] = []
        self.sim_ns = 0
        self.last_clock_wall: float | None = None
        self.started = False
        self.finished: dict | None = None
        self.aborted: dict | None = None
        self.create_subscription(StepAck, LOCKSTEP_ACK_TOPIC, self._on_ack, RELIABLE_QOS)
        self.create_subscription(String, EVENTS_TOPIC, self._on_event, qos_for(WORLD_EVENTS))
        self.create_subscription(ClockMsg, CLOCK_TOPIC, self._on_clock, CLOCK_QOS)
        self.events_pub = self.create_publisher(String, EVENTS_TOPIC, qos_for(WORLD_EVENTS))

    def _on_ack(self, msg: StepAck) -> None:
        if msg.kind == StepAck.READY:
            self.ready.add((int(msg.robot) if msg.node in NODE_KINDS else -1, str(msg.node)))

    def _on_event(self, msg: String) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(event, dict):
            return
        self.events.append(event)
        self.new_events.append(event)
        kind = event.get("event")
        if kind == "started":
            self.started = True
        elif kind == "finished":
            self.finished = event
        elif kind == "aborted":
            self.aborted = event

    def _on_clock(self, msg: ClockMsg) -> None:
        self.sim_ns = max(self.sim_ns, to_ns(msg.clock))
        self.last_clock_wall = time.monotonic()
        self.started = True          # also for a part that joins a fleet already running

    def world_seen(self) -> bool:
        """The world is on the graph (its /clock publisher), whether or not the clock runs."""
        return self.count_publishers(CLOCK_TOPIC) > 0

    def take_events(self) -> list[dict]:
        out, self.new_events = self.new_events, []
        return out

    def announce(self, event: str, **data) -> None:
        """Publish an event and wait (at most 2 s) until every matched reader has it: the
        process stops right after, and a reliable writer drops what it has not delivered."""
        self.events_pub.publish(String(data=json.dumps({"event": event, "part": self.part.spec, **data},
                                                       sort_keys=True)))
        self.events_pub.wait_for_all_acked(Duration(seconds=2.0))


def _who(event: dict) -> str:
    return node_label((int(event.get("robot", -1)), str(event.get("node", "?"))))


class WorldPartGuard:
    """The extra checks of the world part (FleetRun.execute calls check() ten times a second)."""

    def __init__(self, run: "FleetRun", executor) -> None:
        self.run = run
        self.watcher = PartWatcher(run.part)
        executor.add_node(self.watcher)
        self.executor = executor
        self.t0 = time.monotonic()
        self.next_report = self.t0 + WAIT_REPORT_PERIOD
        self.expected = expected_ready(len(run.plan.robots), run.recording)
        self.ready_reported = False
        self.reason = ""              # why check() stopped the run

    def check(self) -> int:
        """0 to go on, 1 to stop the run (the reason is printed)."""
        w, run, now = self.watcher, self.run, time.monotonic()
        for event in w.take_events():
            kind = event.get("event")
            if kind == "started" and not self.ready_reported:
                self.ready_reported = True
                missing = event.get("missing") or []
                who = f"all {len(self.expected)} nodes READY" if not missing else f"starting without {missing}"
                print(f"fleet: {who} after {now - self.t0:.1f} s; the world starts the clock", flush=True)
            elif kind in ("dead", "rejoined"):
                print(f"fleet: world reported {_who(event)} {kind} at t = {event.get('stamp_ns', 0) * 1e-9:.2f} s",
                      flush=True)
                if kind == "dead" and not run.keep_going:
                    self.reason = f"{_who(event)} is dead"
                    print(f"fleet: {_who(event)} is dead (its host stopped or is unreachable); stopping the run "
                          "(--keep-going lets the other robots finish)", file=sys.stderr, flush=True)
                    return 1
            elif kind == "part_stopped":
                print(f"fleet: part {event.get('part')} stopped ({event.get('reason', '?')})", flush=True)
                if not run.keep_going:
                    self.reason = f"part {event.get('part')} stopped"
                    print("fleet: stopping the run (--keep-going lets the other robots finish; the world then "
                          "declares that part's nodes dead after world.step_timeout)", file=sys.stderr, flush=True)
                    return 1
        if not w.started and not self.ready_reported:
            missing = self.expected - w.ready
            if now - self.t0 > run.peer_timeout:
                self.reason = f"no READY from {format_missing(missing)} within {run.peer_timeout:g} s"
                print(f"fleet: gave up after {run.peer_timeout:g} s waiting for READY from {format_missing(missing)} "
                      "(are their parts started with the same config, fleet key and ROS_DOMAIN_ID, and is "
                      "the network between the hosts open?)", file=sys.stderr, flush=True)
                return 1
            if now >= self.next_report:
                self.next_report = now + WAIT_REPORT_PERIOD
                ready = len(self.expected) - len(missing)
                print(f"fleet: waiting for READY from {format_missing(missing)} "
                      f"({ready} of {len(self.expected)} ready after {now - self.t0:.0f} s)", flush=True)
        return 0

    def close(self, finished: bool, reason: str) -> None:
        if not finished:
            # the other parts stop their nodes when they hear it
            self.watcher.announce("aborted", reason=reason)
        self.executor.remove_node(self.watcher)
        self.watcher.destroy_node()


def run_robots_part(run: "FleetRun") -> int:
    """A part with robots and no world: start them, wait for the world's end, stop them."""
    from slip_common.ros_util import make_executor

    part, cfg = run.part, run.plan.config
    print(f"fleet: part {part.spec}: robots {', '.join(map(str, part.robots))} of {len(run.plan.robots)}, "
          f"strategy {cfg['strategy']}, {cfg['laps']} laps, seed {cfg['seed']} -> {run.out}", flush=True)
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    print(f"fleet: ROS_DOMAIN_ID={domain}; the world, progress and the result table are on the world's host",
          flush=True)
    stop_signal, previous = init_ros_catching_signals()
    watcher = PartWatcher(part)
    executor = make_executor()
    executor.add_node(watcher)
    t0 = time.monotonic()
    next_report = t0 + WAIT_REPORT_PERIOD
    last_world = t0
    expected = expected_ready(len(run.plan.robots), run.recording)
    status, reason, announced = 0, "", False
    mine = set(part.robots)
    try:
        run.start()
        next_check = 0.0
        while True:
            if stop_signal:
                reason = "interrupted" if stop_signal[0] == signal.SIGINT else "terminated"
                break
            executor.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            if now < next_check:
                continue
            next_check = now + 0.1
            for p in run.dead_processes():
                p.reported = True
                print(f"\nfleet: node {p.name} died (exit code {p.popen.returncode}); last log lines:\n{p.tail()}",
                      file=sys.stderr, flush=True)
                if not run.keep_going:
                    status, reason = 1, f"node {p.name} died"
            if status:
                break
            if not any(p.popen.poll() is None for p in run.processes):
                status, reason = 1, "no node of this part left running"
                print(f"fleet: {reason}", file=sys.stderr, flush=True)
                break
            for event in watcher.take_events():
                if event.get("event") in ("dead", "rejoined") and event.get("robot") in mine:
                    print(f"fleet: world reported {_who(event)} {event['event']} at "
                          f"t = {event.get('stamp_ns', 0) * 1e-9:.2f} s", flush=True)
            if watcher.finished is not None:
                print(f"fleet: the world finished the run at t = {watcher.finished.get('stamp_ns', 0) * 1e-9:.2f} s; "
                      f"stopping this part", flush=True)
                break
            if watcher.aborted is not None:
                status, reason = 1, f"the world's part stopped the run ({watcher.aborted.get('reason', '?')})"
                announced = True            # nobody is left to tell
                print(f"fleet: {reason}", file=sys.stderr, flush=True)
                break
            if watcher.world_seen() or (watcher.last_clock_wall or 0) > now - 1.0:
                last_world = now
            if not watcher.started:
                missing = expected - watcher.ready
                seen = watcher.world_seen()
                if now - t0 > run.peer_timeout:
                    status = 1
                    reason = f"gave up after {run.peer_timeout:g} s waiting for {format_missing(missing, seen)}"
                    print(f"fleet: {reason} (are their parts started with the same config, fleet key and "
                          "ROS_DOMAIN_ID, and is the network between the hosts open?)", file=sys.stderr, flush=True)
                    break
                if now >= next_report:
                    next_report = now + WAIT_REPORT_PERIOD
                    print(f"fleet: waiting for the world to start the clock; not READY yet: "
                          f"{format_missing(missing, seen)} ({now - t0:.0f} s)", flush=True)
            elif now - last_world > run.peer_timeout:
                status = 1
                reason = f"lost the world: no /clock and no world on the graph for {run.peer_timeout:g} s"
                print(f"fleet: {reason}", file=sys.stderr, flush=True)
                break
    finally:
        if (stop_signal or status) and not announced:
            # the world's part stops the run, or (--keep-going) has the world declare us dead
            watcher.announce("part_stopped", reason=reason or "stopped", robots=list(part.robots))
        if stop_signal:
            print(f"\nfleet: {reason}, stopping this part's nodes", file=sys.stderr, flush=True)
        run.stop()
        if release_ros(executor, watcher, previous):
            run.remove_orphan_shm()
    summary = {"part": part.spec, "robots": list(part.robots), "exit_status": status, "reason": reason,
               "finished": watcher.finished is not None, "sim_time_s": watcher.sim_ns * 1e-9,
               "wall_time_s": time.monotonic() - t0, "events": watcher.events}
    if cfg.get("realtime"):
        rt = run.realtime_report(None)
        summary["realtime"] = rt
        print(f"realtime: {rt['late_steps']} of {rt['steps']} robot steps of this part ran on a late command",
              flush=True)
    (run.out / "run.json").write_text(json.dumps(summary, indent=2))
    if stop_signal:
        return 128 + stop_signal[0]
    return status
