"""The world node: owns /clock and advances simulation time in lockstep with the fleet.

Lockstep: the world publishes a /clock tick at time t_k; each robot's simulator publishes its
sensors at t_k, its controller answers with a wheel command stamped t_k, the simulator
integrates to t_k + dt and acks; the estimator acks once it has filed the step's sample (and,
at an update instant, only once its controller holds the new global model). The world
publishes t_{k+1} only when every expected (robot, node) pair has acked t_k, so a run is
deterministic for a seed and runs as fast as the machine allows. With `realtime` the clock is
paced to the wall clock instead and nobody waits.

A node that stays silent for `step_timeout` wall seconds is declared dead (logged once, counted
in /world/events) and no longer waited for; when it acks again it is waited for again.
Also publishes the terrain map (MarkerArray, patches coloured by friction) and the reference
path (nav_msgs/Path) latched, for RViz.
"""
from __future__ import annotations

import json
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from slip_msgs.msg import StepAck
from slip_sim.readiness import recorder_matched
from slip_sim.ros_util import (CLOCK_QOS, LATCHED_QOS, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS, Param,
                               declare_parameters, finite_array, from_ns, non_negative, positive,
                               run_node, s_to_ns, terrain_from, terrain_params, to_ns)
from slip_sim.terrain import TerrainMap

NODE_KINDS = ("simulator", "controller", "estimator", "consensus")


def friction_colour(mu: float, lo: float, hi: float) -> ColorRGBA:
    """Low friction blue (slippery), high friction brown; alpha 0.6 so the path shows through."""
    s = 0.5 if hi <= lo else min(1.0, max(0.0, (mu - lo) / (hi - lo)))
    return ColorRGBA(r=0.2 + 0.5 * s, g=0.4 + 0.1 * s - 0.2 * s * s, b=0.9 - 0.7 * s, a=0.6)


def terrain_markers(terrain: TerrainMap, frame_id: str = "map") -> MarkerArray:
    lo, hi = float(terrain.friction.min()), float(terrain.friction.max())
    out = MarkerArray()
    for i in range(terrain.num_patches):
        x0, y0, x1, y1 = terrain.patch_bounds(i)
        mu = terrain.patch_friction(i)
        cube = Marker()
        cube.header.frame_id = frame_id
        cube.ns, cube.id, cube.type, cube.action = "patches", i, Marker.CUBE, Marker.ADD
        cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = (x0 + x1) / 2, (y0 + y1) / 2, -0.01
        cube.pose.orientation.w = 1.0
        cube.scale.x, cube.scale.y, cube.scale.z = x1 - x0, y1 - y0, 0.01
        cube.color = friction_colour(mu, lo, hi)
        text = Marker()
        text.header.frame_id = frame_id
        text.ns, text.id, text.type, text.action = "friction", i, Marker.TEXT_VIEW_FACING, Marker.ADD
        text.pose.position.x, text.pose.position.y, text.pose.position.z = (x0 + x1) / 2, (y0 + y1) / 2, 0.3
        text.pose.orientation.w = 1.0
        text.scale.z = 0.35
        text.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9)
        text.text = f"patch {i}\nmu = {mu:.4g}"
        out.markers += [cube, text]
    return out


class WorldNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("world", **kwargs)
        p = declare_parameters(self, [
            Param("robots", 5, "Number of robots in the fleet (count)", lambda v: None if v >= 1 else "must be >= 1"),
            Param("control_period", 0.02, "Simulation step = control period (s)", positive),
            Param("duration", 0.0, "Stop advancing the clock at this sim time, 0 = never (s)", non_negative),
            Param("realtime", False, "Pace the clock to the wall clock instead of lockstep"),
            Param("realtime_factor", 1.0, "Sim seconds per wall second when realtime (-)", positive),
            Param("step_ackers", ["simulator", "estimator"],
                  "Node kinds per robot whose STEP ack each lockstep step waits for",
                  lambda v: None if set(v) <= set(NODE_KINDS) else f"entries must be in {NODE_KINDS}"),
            Param("ready_nodes", list(NODE_KINDS),
                  "Node kinds per robot that must report READY before the first step",
                  lambda v: None if set(v) <= set(NODE_KINDS) else f"entries must be in {NODE_KINDS}"),
            Param("extra_ready", [""], "Fleet-wide nodes (e.g. 'recorder', 'monitor') that must report READY first; '' for none"),
            Param("step_timeout", 30.0, "Wall seconds a node may stay silent before it is declared dead (s)", positive),
            Param("start_timeout", 120.0, "Wall seconds to wait for every node's READY before starting anyway (s)", positive),
            Param("reference_path", [0.0], "Reference loop as flattened x0, y0, x1, y1, ... (m); [0.0] for none",
                  finite_array()),
            *terrain_params(),
        ])
        self._p = p
        self.terrain = terrain_from(p)
        self.robots = list(range(p["robots"]))
        self.dt_ns = s_to_ns(p["control_period"])
        self.duration_ns = s_to_ns(p["duration"])
        self.realtime = bool(p["realtime"])
        self.step_ackers = [(r, k) for r in self.robots for k in p["step_ackers"]]
        self.ready_expected = {(r, k) for r in self.robots for k in p["ready_nodes"]}
        self.ready_expected |= {(-1, k) for k in p["extra_ready"] if k}
        self.ready: set[tuple[int, str]] = set()
        self.dead: set[tuple[int, str]] = set()
        self.acked: set[tuple[int, str]] = set()
        self.now_ns = 0
        self.started = False
        self.missing_at_start: list[tuple[int, str]] = []
        self.finished = False
        self.steps = 0
        self.timeouts = 0
        self._last_progress_wall = time.monotonic()
        self._start_wall = time.monotonic()
        self._rt_origin: tuple[float, int] | None = None
        self._last_seen_wall: dict[tuple[int, str], float] = {}
        self._step_wall = time.monotonic()

        self.clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
        self.events_pub = self.create_publisher(String, "/world/events", RELIABLE_QOS)
        self.create_subscription(StepAck, LOCKSTEP_ACK_TOPIC, self._on_ack, RELIABLE_QOS)
        markers_pub = self.create_publisher(MarkerArray, "/world/terrain_markers", LATCHED_QOS)
        markers_pub.publish(terrain_markers(self.terrain))
        path_pub = self.create_publisher(Path, "/world/reference_path", LATCHED_QOS)
        path_pub.publish(self._reference_path(p["reference_path"]))
        self._keep = (markers_pub, path_pub)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = 0.25 if not self.realtime else min(0.01, p["control_period"] / p["realtime_factor"])
        self.create_timer(period, self._on_timer, clock=steady)
        self.get_logger().info(
            f"world: {len(self.robots)} robots, dt = {p['control_period']} s, "
            f"{'realtime x%g' % p['realtime_factor'] if self.realtime else 'lockstep'}; waiting for "
            f"{len(self.ready_expected)} nodes to report READY")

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

    def _on_ack(self, msg: StepAck) -> None:
        # per-robot nodes are keyed by robot; fleet-wide ones (recorder, monitor) by -1
        who = (int(msg.robot) if msg.node in NODE_KINDS else -1, msg.node)
        if who in self.dead:
            self.dead.discard(who)
            self.get_logger().warning(f"robot {who[0]} {who[1]} is back; waiting for it again")
            self._event(event="rejoined", robot=who[0], node=who[1], stamp_ns=self.now_ns)
        self._last_seen_wall[who] = time.monotonic()
        if msg.kind == StepAck.READY:
            self.ready.add(who)
            if not self.started and self.ready_expected <= self.ready and self._recorder_matched():
                self._start()
        elif msg.kind == StepAck.STEP and self.started and not self.realtime:
            if to_ns(msg.stamp) == self.now_ns:
                self.acked.add(who)
                self._maybe_advance()

    def _recorder_matched(self) -> bool:
        """When a recorder is expected, it must have matched /clock and /world/events on this
        side too (a reliable writer delivers only to readers it has matched itself)."""
        if (-1, "recorder") not in self.ready_expected:
            return True
        return all(recorder_matched(self, pub) for pub in (self.clock_pub, self.events_pub))

    def _start(self) -> None:
        if self.started:
            return
        self._last_seen_wall = {k: time.monotonic() for k in self.ready_expected | set(self.step_ackers)}
        self.started = True
        missing = sorted(self.ready_expected - self.ready)
        self.missing_at_start = missing       # nodes that never reported READY (start_timeout)
        self.get_logger().info("all nodes ready; starting the clock" if not missing else
                               f"starting without READY from {missing}")
        self._event(event="started", missing=[list(m) for m in missing])
        self._rt_origin = (time.monotonic(), 0)
        self._publish_clock(0)

    def _publish_clock(self, ns: int) -> None:
        self.now_ns = ns
        self.acked = set()
        self._step_wall = time.monotonic()
        self.clock_pub.publish(ClockMsg(clock=from_ns(ns)))

    def _waiting_for(self) -> list[tuple[int, str]]:
        return [w for w in self.step_ackers if w not in self.acked and w not in self.dead]

    def _maybe_advance(self) -> None:
        if self.finished or self._waiting_for():
            return
        self._advance()

    def _advance(self) -> None:
        nxt = self.now_ns + self.dt_ns
        if self.duration_ns and nxt > self.duration_ns:
            if not self.finished:
                self.finished = True
                self.get_logger().info(f"duration reached at t = {self.now_ns * 1e-9:.3f} s after {self.steps} steps")
                self._event(event="finished", stamp_ns=self.now_ns, steps=self.steps, timeouts=self.timeouts)
            return
        self.steps += 1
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
        waiting = self._waiting_for()
        if waiting and now - self._step_wall > self._p["step_timeout"]:
            for who in waiting:
                self.dead.add(who)
                self.get_logger().error(
                    f"robot {who[0]} {who[1]} did not ack t = {self.now_ns * 1e-9:.3f} s within "
                    f"{self._p['step_timeout']} s; declaring it dead and going on without it")
                self._event(event="dead", robot=who[0], node=who[1], stamp_ns=self.now_ns)
            self.timeouts += 1
            self._maybe_advance()


def main(args: list[str] | None = None) -> int:
    return run_node(WorldNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
