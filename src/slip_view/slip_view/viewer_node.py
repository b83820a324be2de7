"""Viewer: the fleet's topics and what the fleet has learned, served to the Foxglove app.

Node "viewer" (fleet-wide). It serves every topic of the table for `robots` robots on a Foxglove
WebSocket channel as it is (slip_view.channels), taken raw (CDR bytes, no deserialisation) and
stamped with the sim time at receipt, and the server's time follows the fleet's clock (or the
bag's, under play.py). Beside them: the learned slip map, the robots and the ring's state
(slip_view.fleet_view), every `scene_period` wall seconds while a client watches them. It
subscribes to the busy per-step topics only while a client watches them or what is drawn from
them (slip_view.channels.topics_to_read, checked every 0.1 s).

It is an ordinary node that the fleet never waits for: it reports no READY, and it reads the
per-step topics best effort, so a reliable publisher never waits for its acknowledgements; the
latched topics (terrain, paths, events, models) it reads reliable and transient local, as
RViz would. A slow client loses messages in its own queue (slip_view.server), never the fleet's.
"""
from __future__ import annotations

import importlib
import sys
import time
from typing import Any, Callable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from slip_common.ros_util import ParameterValidationError, declare_parameters, qos_for, run_node
from slip_common.shared_params import world_terrain_from
from slip_view.channels import LATCHED_KINDS, RING_TOPIC, ROBOTS_TOPIC, SLIP_MAP_TOPIC, all_channels, topics_to_read
from slip_view.fleet_view import FleetView
from slip_view.params import VIEWER_PARAMS
from slip_view.server import ViewerServer

MAX_BATCH = 200          # messages taken from one subscription per wake-up (as the recorder does)
BEST_EFFORT_DEPTH = 100


def message_class(msg_type: str) -> type:
    """The Python class of a ROS 2 type name such as "nav_msgs/msg/Odometry"."""
    package, _, name = msg_type.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def viewer_qos(topic) -> QoSProfile:
    """Latched topics as their publishers offer them; every other topic best effort, volatile."""
    offered = qos_for(topic)
    if topic.qos in LATCHED_KINDS:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=offered.depth,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=BEST_EFFORT_DEPTH,
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)


class ViewerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("viewer", **kwargs)
        p = declare_parameters(self, VIEWER_PARAMS)
        terrain = world_terrain_from(p) if p["slip_map"] else None
        self.view = FleetView(int(p["robots"]), terrain, tuple(p["turn"]), float(p["map_cell"]))
        specs = all_channels(int(p["robots"]), slip_map=terrain is not None)
        try:
            self.server = ViewerServer(specs, host=str(p["host"]), port=int(p["port"]), backlog=int(p["backlog"]))
        except Exception as exc:      # the SDK raises its own error types for a port in use, a bad host
            raise ParameterValidationError(f"viewer: cannot serve on {p['host']}:{p['port']}: {exc}") from None
        self.received = 0
        self.specs = specs
        self._sources = {s.topic: s.source for s in specs if s.source is not None}
        self._subs: dict[str, Any] = {}
        self._read(topics_to_read(specs, set()))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._broadcast_ns = -1
        self.create_timer(float(p["scene_period"]), self._on_scene, clock=steady)
        self.create_timer(0.1, self._on_tick, clock=steady)
        self._wall0 = time.monotonic()
        self.get_logger().info(f"serving {len(specs)} channels of {p['robots']} robots on {self.server.url} "
                               f"(Foxglove app: open connection, Foxglove WebSocket)")

    def _read(self, topics: set[str]) -> None:
        """Subscribe to ``topics`` and to no other fleet topic (slip_view.channels.topics_to_read)."""
        for topic in sorted(set(self._subs) - topics):
            self.destroy_subscription(self._subs.pop(topic))
        for topic in sorted(topics - set(self._subs)):
            source = self._sources[topic]
            self._subs[topic] = self.create_subscription(message_class(source.msg_type), topic,
                                                         self._callback(topic), viewer_qos(source), raw=True)

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        return lambda data: self._on_message(topic, data)

    def _on_message(self, topic: str, data: bytes) -> None:
        """One message, then what else is queued on that subscription (one wake-up, many messages)."""
        self._forward(topic, data)
        sub = self._subs.get(topic)
        if sub is None:            # (no longer read)
            return
        for _ in range(MAX_BATCH - 1):
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, True)
            if taken is None:
                break
            self._forward(topic, taken[0])

    def _forward(self, topic: str, data: bytes) -> None:
        self.received += 1
        self.view.feed(topic, data)
        self.server.log(topic, data, self.view.sim_ns)

    def _on_tick(self) -> None:
        self.server.flush_subscriptions()
        self._read(topics_to_read(self.specs, {t for t in self.server.channels if self.server.wanted(t)}))
        if self.view.sim_ns != self._broadcast_ns:
            self._broadcast_ns = self.view.sim_ns
            self.server.broadcast_time(self.view.sim_ns)

    def _on_scene(self) -> None:
        stamp = self.view.sim_ns
        if SLIP_MAP_TOPIC in self.server.channels:
            data = self.view.slip_map(force=False)
            if data is not None:
                self.server.log(SLIP_MAP_TOPIC, data, stamp)
        if self.server.wanted(ROBOTS_TOPIC):
            self.server.log(ROBOTS_TOPIC, self.view.robots(), stamp)
        if self.server.wanted(RING_TOPIC):
            self.server.log_json(RING_TOPIC, self.view.ring(), stamp)

    def destroy_node(self) -> None:
        try:
            wall = time.monotonic() - self._wall0
            # (print: when the node is destroyed after a signal, rclpy's logger no longer reaches /rosout)
            print(f"viewer: {self.received} messages in {wall:.0f} s, {self.server.logged} sent to clients, "
                  f"{self.view.malformed} not understood", file=sys.stderr, flush=True)
            self.server.stop()
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(ViewerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
