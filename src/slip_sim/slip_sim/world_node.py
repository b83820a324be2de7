"""The world node: owns sim time and advances it in lockstep with the fleet.

Lockstep: the world publishes a tick at time t_k on /lockstep/tick; each robot's simulator
publishes its sensors at t_k, its controller answers with a wheel command stamped t_k, the
simulator integrates to t_k + dt and publishes the true state there (ground_truth stamped
t_k+1); the estimator files the step's sample and publishes it (slip_samples stamped t_k; at
an update instant only once its controller holds the new global model). Those two messages tell
the world that the robot is done with step k (STEP_SIGNALS): it publishes t_k+1 only when every
expected (robot, node) pair is, so a run is deterministic for a seed and runs as fast as the
machine allows (slip_sim.lockstep holds the bookkeeping). With `realtime` the clock is paced to
the wall clock instead and nobody waits.

/clock (rosgraph_msgs/Clock, the ROS sim time of every use_sim_time node) carries the same
times, but only every `clock_period` (default 0.1 s of sim time, i.e. every 5th step): the
nodes that run on sim time need it only to judge sensor stamps and for logs, while every /clock
message wakes each of them through rclpy's time source; measured with 5 robots, publishing /clock
to its ~17 readers was two thirds of the world's CPU and sat on every step's critical path.

A node the step waits for that stays silent for `step_timeout` wall seconds is declared dead
(logged once, event on /world/events) and no longer waited for; when it speaks again it is.
Also publishes the terrain map (MarkerArray, patches coloured by friction) and the reference
path (nav_msgs/Path) latched, for RViz.
"""
from __future__ import annotations

import json
import time
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from slip_common.cdr import CdrReader, read_step_ack
from slip_common.params import NODE_KINDS
from slip_common.readiness import recorder_matched
from slip_common.ros_util import (
    CLOCK_QOS,
    CLOCK_TOPIC,
    LOCKSTEP_ACK_TOPIC,
    LOCKSTEP_TICK_TOPIC,
    RELIABLE_QOS,
    ParameterValidationError,
    declare_parameters,
    from_ns,
    qos_for,
    run_node,
    s_to_ns,
)
from slip_common.shared_params import world_terrain_from
from slip_common.topics import GROUND_TRUTH, REFERENCE_PATH, SLIP_SAMPLES, TERRAIN_MARKERS, WORLD_EVENTS
from slip_domain.friction_field import marker_cells
from slip_msgs.msg import SlipSample, StepAck
from slip_sim.lockstep import LockstepBarrier
from slip_sim.params import WORLD_PARAMS

# What tells the world that a robot's node has finished step k: the node's own output of that
# step, so no separate ack goes out each step (every message costs its publisher and each reader
# a wake-up; the two per-step acks of each robot were a fifth of the fleet's messages). Topic,
# type, and the step it finishes relative to its header stamp (in steps):
STEP_SIGNALS = {
    # the true state at t_k+1, published as soon as step k is integrated
    "simulator": (GROUND_TRUTH, Odometry, -1),
    # the sample of step k; at an update instant held until the controller holds the new model
    "estimator": (SLIP_SAMPLES, SlipSample, 0),
}


def friction_colour(mu: float, lo: float, hi: float) -> ColorRGBA:
    """Low friction blue (slippery), high friction brown; alpha 0.6 so the path shows through."""
    s = 0.5 if hi <= lo else min(1.0, max(0.0, (mu - lo) / (hi - lo)))
    return ColorRGBA(r=0.2 + 0.5 * s, g=0.4 + 0.1 * s - 0.2 * s * s, b=0.9 - 0.7 * s, a=0.6)


def terrain_markers(terrain: Any, frame_id: str = "map") -> MarkerArray:
    """One flat cube per patch (labelled with its friction), or for a smooth field a grid of cells
    coloured by mu at their centres (friction_field.marker_cells; a field has no patches to label)."""
    cells, lo, hi = marker_cells(terrain)
    out = MarkerArray()
    for i, c in enumerate(cells):
        cube = Marker()
        cube.header.frame_id = frame_id
        cube.ns, cube.id, cube.type, cube.action = "patches", i, Marker.CUBE, Marker.ADD
        cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = c.x, c.y, -0.01
        cube.pose.orientation.w = 1.0
        cube.scale.x, cube.scale.y, cube.scale.z = c.size_x, c.size_y, 0.01
        cube.color = friction_colour(c.mu, lo, hi)
        out.markers.append(cube)
        if not c.label:
            continue
        text = Marker()
        text.header.frame_id = frame_id
        text.ns, text.id, text.type, text.action = "friction", i, Marker.TEXT_VIEW_FACING, Marker.ADD
        text.pose.position.x, text.pose.position.y, text.pose.position.z = c.x, c.y, 0.3
        text.pose.orientation.w = 1.0
        text.scale.z = 0.35
        text.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9)
        text.text = f"{c.label}\nmu = {c.mu:.4g}"
        out.markers.append(text)
    return out


class WorldNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("world", **kwargs)
        p = declare_parameters(self, WORLD_PARAMS)
        self._p = p
        self.terrain = world_terrain_from(p)
        self.robots = list(range(p["robots"]))
        self.dt_ns = s_to_ns(p["control_period"])
        every = p["clock_period"] / p["control_period"]
        if p["clock_period"] and (every < 1 - 1e-9 or abs(every - round(every)) > 1e-6):
            raise ParameterValidationError(
                f"{self.get_fully_qualified_name()}: parameter 'clock_period' = {p['clock_period']} must be 0 "
                f"or a multiple of control_period = {p['control_period']}")
        self.clock_every = max(1, int(round(every)))
        self.duration_ns = s_to_ns(p["duration"])
        self.realtime = bool(p["realtime"])
        ready = {(r, k) for r in self.robots for k in p["ready_nodes"]} | {(-1, k) for k in p["extra_ready"] if k}
        self.barrier = LockstepBarrier([(r, k) for r in self.robots for k in p["step_ackers"]], ready,
                                       float(p["step_timeout"]))
        self.missing_at_start: list[tuple[int, str]] = []
        self.finished = False
        self.steps = 0
        self.malformed = 0
        self._start_wall = time.monotonic()
        self._rt_origin: tuple[float, int] | None = None

        self.clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self.tick_pub = self.create_publisher(ClockMsg, LOCKSTEP_TICK_TOPIC, CLOCK_QOS)
        self.events_pub = self.create_publisher(String, WORLD_EVENTS.name, qos_for(WORLD_EVENTS))
        self.create_subscription(StepAck, LOCKSTEP_ACK_TOPIC, self._on_ack, RELIABLE_QOS, raw=True)
        # a step's work is done when the node's own output of that step arrives (STEP_SIGNALS)
        self._signal_subs = []
        for kind in p["step_ackers"]:
            if kind not in STEP_SIGNALS:
                continue                  # such a node kind acks with StepAck STEP (_on_ack)
            topic, msg_type, offset = STEP_SIGNALS[kind]
            for r in self.robots:
                self._signal_subs.append(self.create_subscription(
                    msg_type, topic.of_robot(r),
                    lambda data, who=(r, kind), off=offset * self.dt_ns: self._on_step_signal(who, data, off),
                    qos_for(topic), raw=True))
        markers_pub = self.create_publisher(MarkerArray, TERRAIN_MARKERS.name, qos_for(TERRAIN_MARKERS))
        markers_pub.publish(terrain_markers(self.terrain))
        path_pub = self.create_publisher(Path, REFERENCE_PATH.name, qos_for(REFERENCE_PATH))
        path_pub.publish(self._reference_path(p["reference_path"]))
        self._keep = (markers_pub, path_pub)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = 0.25 if not self.realtime else min(0.01, p["control_period"] / p["realtime_factor"])
        self.create_timer(period, self._on_timer, clock=steady)
        self.get_logger().info(
            f"world: {len(self.robots)} robots, dt = {p['control_period']} s, "
            f"{'realtime x%g' % p['realtime_factor'] if self.realtime else 'lockstep'}; waiting for "
            f"{len(self.barrier.ready_expected)} nodes to report READY")

    def _reference_path(self, flat: list[float]) -> Path:
        path = Path()
        path.header.frame_id = "map"
        for i in range(0, len(flat) - 1, 2):
            pose = PoseStamped()
            pose.header.frame_id = "map"
            pose.pose.position.x, pose.pose.position.y = float(flat[i]), float(flat[i + 1])
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        return path

    # ---- events ------------------------------------------------------------------------------
    def _event(self, **data) -> None:
        self.events_pub.publish(String(data=json.dumps(data, sort_keys=True)))

    @property
    def started(self) -> bool:
        return self.barrier.started

    @property
    def now_ns(self) -> int:
        return self.barrier.step_ns

    @property
    def dead(self) -> set[tuple[int, str]]:
        return self.barrier.dead

    def _heard(self, who: tuple[int, str]) -> None:
        if self.barrier.heard(who):
            self.get_logger().warning(f"robot {who[0]} {who[1]} is back; waiting for it again")
            self._event(event="rejoined", robot=who[0], node=who[1], stamp_ns=self.now_ns)

    def _on_ack(self, data: bytes) -> None:
        try:
            msg = read_step_ack(data)               # raw: slip_common.cdr says why
        except ValueError:
            self.malformed += 1
            return
        # per-robot nodes are keyed by robot; fleet-wide ones (recorder, monitor) by -1
        who = (msg.robot if msg.node in NODE_KINDS else -1, msg.node)
        self._heard(who)
        if msg.kind == StepAck.READY:
            if self.barrier.report_ready(who) and self._peers_matched():
                self._start()
        elif msg.kind == StepAck.STEP and not self.realtime:
            # a node kind without a STEP_SIGNALS topic may still ack on /lockstep/ack
            if self.barrier.finished_step(who, msg.stamp_ns):
                self._advance()

    def _on_step_signal(self, who: tuple[int, str], data: bytes, offset_ns: int) -> None:
        try:
            stamp_ns = CdrReader(data).stamp_ns()     # every signal message starts with its header
        except ValueError:
            self.malformed += 1
            return
        self._heard(who)
        if not self.realtime and self.barrier.finished_step(who, stamp_ns + offset_ns):
            self._advance()

    def _peers_matched(self) -> bool:
        """Our ends of the step signals are matched with every robot's publisher, and when a
        recorder is expected it has matched /clock, the tick and /world/events on this side too
        (a reliable writer delivers only to readers it has matched itself)."""
        if not all(sub.get_publisher_count() >= 1 for sub in self._signal_subs):
            return False
        if (-1, "recorder") not in self.barrier.ready_expected:
            return True
        return all(recorder_matched(self, pub) for pub in (self.clock_pub, self.tick_pub, self.events_pub))

    def _start(self) -> None:
        if self.started:
            return
        missing = self.barrier.missing_ready()
        self.missing_at_start = missing       # nodes that never reported READY (start_timeout)
        self.get_logger().info("all nodes ready; starting the clock" if not missing else
                               f"starting without READY from {missing}")
        self._event(event="started", missing=[list(m) for m in missing])
        self._rt_origin = (time.monotonic(), 0)
        self.barrier.start(time.monotonic())
        self._publish_clock(0)

    def _publish_clock(self, ns: int) -> None:
        msg = ClockMsg(clock=from_ns(ns))
        self.tick_pub.publish(msg)
        if (ns // self.dt_ns) % self.clock_every == 0:
            self.clock_pub.publish(msg)

    def _advance(self) -> None:
        if self.finished:
            return
        nxt = self.now_ns + self.dt_ns
        if self.duration_ns and nxt > self.duration_ns:
            self.finished = True
            self.get_logger().info(f"duration reached at t = {self.now_ns * 1e-9:.3f} s after {self.steps} steps")
            self._event(event="finished", stamp_ns=self.now_ns, steps=self.steps, timeouts=self.barrier.timeouts)
            return
        self.steps += 1
        self.barrier.begin_step(nxt, time.monotonic())
        self._publish_clock(nxt)

    def _on_timer(self) -> None:
        now = time.monotonic()
        if not self.started:
            if now - self._start_wall > self._p["start_timeout"]:
                self._start()
            return
        if self.realtime:
            t0_wall, t0_ns = self._rt_origin
            target = t0_ns + s_to_ns((now - t0_wall) * self._p["realtime_factor"])
            while not self.finished and self.now_ns + self.dt_ns <= target:
                self._advance()
            return
        for who in self.barrier.expire(now):
            self.get_logger().error(
                f"robot {who[0]} {who[1]} did not finish t = {self.now_ns * 1e-9:.3f} s within "
                f"{self._p['step_timeout']} s; declaring it dead and going on without it")
            self._event(event="dead", robot=who[0], node=who[1], stamp_ns=self.now_ns)
        if self.barrier.complete():
            self._advance()


def main(args: list[str] | None = None) -> int:
    return run_node(WorldNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
