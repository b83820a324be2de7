"""What the viewer draws, from the fleet's raw messages (pure: no rclpy).

`FleetView.feed(topic, data)` takes every message the viewer receives (absolute topic name, CDR
bytes); it keeps the sim time, the newest learned model and the ring's state (slip_view.ring) and
leaves the per-step topics undecoded until a scene is asked for. `slip_map()`, `robots()` and
`ring()` give the messages of the viewer's own channels (slip_view.channels). A message that does
not decode is counted (`malformed`) and skipped.
"""
from __future__ import annotations

import math
import re
from typing import Any

from rosbags.serde import SerdeError

from slip_common.cdr import read_clock, read_odometry
from slip_common.topics import CLOCK, LOCKSTEP_TICK
from slip_view.markers import marker_array_cdr
from slip_view.ring import RingView
from slip_view.scene import model_key, slip_map_markers

# what a message that does not decode raises (rosbags' serde, the CDR readers, the model's checks)
UNDECODABLE = (SerdeError, ValueError, TypeError, KeyError, IndexError, AssertionError, UnicodeDecodeError)
_ROBOT_TOPIC = re.compile(r"^/robot_(\d+)/([a-z_]+)$")


def robot_topic(name: str) -> tuple[int, str] | None:
    """(robot, relative name) of a /robot_<i>/<name> topic, None for a fleet-wide one."""
    m = _ROBOT_TOPIC.match(name)
    return (int(m.group(1)), m.group(2)) if m else None


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


class FleetView:
    """``terrain``: the run's terrain (slip_common.shared_params.world_terrain_from), None to draw no slip map."""

    def __init__(self, robots: int, terrain: Any = None, turn: tuple[float, float] = (4.4, 7.6),
                 cell: float = 0.25) -> None:
        from slip_common.typestore import fleet_typestore

        self._store = fleet_typestore()
        self.terrain, self.turn, self.cell = terrain, (float(turn[0]), float(turn[1])), float(cell)
        self.ring_view = RingView(robots)
        self.sim_ns = 0
        self.malformed = 0
        self.model: Any = None              # the newest SlipModel of any robot
        self._model_changed = False
        self._truth: dict[int, bytes] = {}
        self._tracking: dict[int, bytes] = {}

    def _decode(self, data: bytes, msg_type: str) -> Any:
        return self._store.deserialize_cdr(data, msg_type)

    def feed(self, topic: str, data: bytes) -> None:
        try:
            self._feed(topic, data)
        except UNDECODABLE:
            self.malformed += 1

    def _feed(self, topic: str, data: bytes) -> None:
        if topic in (CLOCK.name, LOCKSTEP_TICK.name):
            self.sim_ns = max(self.sim_ns, read_clock(data).stamp_ns)
            return
        found = robot_topic(topic)
        if found is None:
            return
        robot, name = found
        if name == "ground_truth":
            self._truth[robot] = data
        elif name == "tracking_status":
            self._tracking[robot] = data
        elif name == "ring_inbox":
            self.ring_view.on_ring_message(robot, self._decode(data, "std_msgs/msg/String").data)
        elif name == "consensus_status":
            self.ring_view.on_status(robot, self._decode(data, "slip_msgs/msg/ConsensusStatus"))
        elif name == "slip_model":
            msg = self._decode(data, "slip_msgs/msg/SlipModel")
            self.ring_view.on_model(robot, msg)
            if self.model is None or model_key(msg) > model_key(self.model):
                self.model, self._model_changed = msg, True

    def slip_map(self, force: bool = False) -> bytes | None:
        """The slip-map MarkerArray when the newest model changed since the last call (or ``force``
        and there is one), else None; None without a terrain."""
        if self.terrain is None or self.model is None or not (self._model_changed or force):
            return None
        self._model_changed = False
        try:
            markers = slip_map_markers(self.model, self.terrain, self.turn, self.cell)
        except ValueError:
            self.malformed += 1
            return None
        return marker_array_cdr(markers, stamp_ns=self.sim_ns)

    def _catch_up(self) -> None:
        for robot, data in self._truth.items():
            try:
                o = read_odometry(data)
                self.ring_view.on_pose(robot, o.x, o.y, yaw_of(o.qx, o.qy, o.qz, o.qw))
            except ValueError:
                self.malformed += 1
        for robot, data in self._tracking.items():
            try:
                self.ring_view.on_tracking(robot, self._decode(data, "slip_msgs/msg/TrackingStatus"))
            except UNDECODABLE:
                self.malformed += 1
        self._truth.clear()
        self._tracking.clear()

    def robots(self) -> bytes:
        """The robots' scene MarkerArray (slip_view.ring.RingView.robot_markers), up to date."""
        self._catch_up()
        return marker_array_cdr(self.ring_view.robot_markers(), stamp_ns=self.sim_ns)

    def ring(self) -> dict[str, Any]:
        """The ring's state (slip_view.channels.RING_SCHEMA), up to date."""
        self._catch_up()
        return self.ring_view.summary(self.sim_ns)
