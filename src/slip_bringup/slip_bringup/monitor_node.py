"""Fleet monitor: the orchestrator's eyes on a run (evaluation only, not a robot node).

Follows /clock for progress, /world/events for dead or rejoining nodes, and every robot's
noise-free ground_truth to accumulate the per-lap tracking error table (tracking_table.LapErrors).
It reports READY as the fleet-wide node "monitor" so the world waits for it before step 0 and no
ground-truth sample is missed.
"""
from __future__ import annotations

import json
import math

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String

from slip_bringup.tracking_table import LapErrors, side_slip_angle
from slip_common.cdr import CdrReader, read_odometry
from slip_common.readiness import Readiness
from slip_common.ros_util import LOCKSTEP_ACK_TOPIC, RELIABLE_QOS, qos_for, to_ns
from slip_common.rotations import yaw_from_quaternion
from slip_common.topics import CLOCK, GROUND_TRUTH, TRACKING_STATUS, WORLD_EVENTS
from slip_msgs.msg import StepAck, TrackingStatus


class FleetMonitor(Node):
    def __init__(self, plan, **kwargs) -> None:
        super().__init__("monitor", **kwargs)
        self.plan = plan
        self.errors = LapErrors(plan.trajectory, plan.phases, int(math.ceil(float(plan.config["laps"]))))
        # (t, x, y, yaw, u, v) per robot: the body twist gives the true side slip (course error)
        self._poses: dict[int, list[tuple[float, ...]]] = {r: [] for r in plan.robots}
        self.until_ns = int(round(plan.duration * 1e9))
        self.sim_time = 0.0
        self.events: list[dict] = []
        self.finished = False
        self.create_subscription(ClockMsg, CLOCK.name, self._on_clock, qos_for(CLOCK))
        self.create_subscription(String, WORLD_EVENTS.name, self._on_event, qos_for(WORLD_EVENTS))
        subs = []
        for robot in plan.robots:
            subs.append(self.create_subscription(
                Odometry, GROUND_TRUTH.of_robot(robot),
                lambda data, r=robot: self._on_truth(r, data), RELIABLE_QOS, raw=True))
        # realtime: how far each controller's tracking_status trails /clock, sampled at each /clock
        self.status_lags: list[float] = []
        self._newest_status_ns: dict[int, int] = {}
        if plan.config.get("realtime"):
            for robot in plan.robots:
                self.create_subscription(TrackingStatus, TRACKING_STATUS.of_robot(robot),
                                         lambda data, r=robot: self._on_status(r, data), RELIABLE_QOS, raw=True)
        self.ack_pub = self.create_publisher(StepAck, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS)
        self.readiness = Readiness(self, self.ack_pub, 0, "monitor", subscriptions=[(s, 1) for s in subs])

    def _on_clock(self, msg: ClockMsg) -> None:
        now_ns = to_ns(msg.clock)
        self.sim_time = now_ns * 1e-9
        for newest in self._newest_status_ns.values():
            self.status_lags.append(max(0, now_ns - newest) * 1e-9)

    def _on_status(self, robot: int, data: bytes) -> None:
        try:
            stamp = CdrReader(data).stamp_ns()
        except ValueError:
            return
        self._newest_status_ns[robot] = max(stamp, self._newest_status_ns.get(robot, 0))

    def _on_event(self, msg: String) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        self.events.append(event)
        if event.get("event") == "finished":
            self.finished = True
            # /clock comes every world.clock_period: the event has the last step's time
            if isinstance(event.get("stamp_ns"), int):
                self.sim_time = max(self.sim_time, event["stamp_ns"] * 1e-9)

    def _on_truth(self, robot: int, data: bytes) -> None:
        try:
            m = read_odometry(data)                 # raw: slip_common.cdr says why
        except ValueError:
            return
        if m.stamp_ns > self.until_ns:
            return      # the state after the last step (the simulator publishes it; no step follows)
        pending = self._poses[robot]
        pending.append((m.stamp_ns * 1e-9, m.x, m.y, yaw_from_quaternion(m.qx, m.qy, m.qz, m.qw), m.vx, m.vy))
        if len(pending) >= 500:   # evaluate the reference in batches: one spline call per 500 poses
            self.flush()

    def flush(self) -> None:
        """Fold the buffered poses into the error table (call before reading it)."""
        for robot, pending in self._poses.items():
            if pending:
                t, x, y, yaw, u, v = (list(c) for c in zip(*pending))
                self.errors.add(robot, t, x, y, yaw, side_slip_angle(u, v))
                pending.clear()
