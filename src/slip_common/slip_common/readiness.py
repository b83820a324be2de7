"""READY handshake of the lockstep: a node reports READY once its topics are matched.

Best-effort sensor messages sent before a subscriber is matched are lost, and so are reliable
volatile ones, so the world starts the clock only when every node has seen its peers: each
publisher has at least the expected number of matched subscriptions and each subscription at
least the expected number of matched publishers. Both counts are the middleware's own matched
counts (rmw_*_count_matched_*), not the graph cache: the graph can list a publisher before the
data reader has matched it, which used to cost the recorder the first step of a topic.
Discovery matches the two ends of a topic independently, so the condition must also hold for
`settle` seconds (consecutive ticks) before READY goes out; READY is then repeated on a wall
timer until the first /clock tick arrives: Readiness watches /clock itself and stops there.
It must not stop on the first data message: a stray or malicious publisher (the chaos test) can
send sensors before the clock starts, and a node that stopped then never reported READY (the
world started 120 s later, on its start_timeout, without it).

When the fleet is recorded (parameter `wait_for_recorder`, declared here for every node that
uses it), the recorder's reader-side match is not enough: a reliable volatile writer delivers
only to readers it has matched itself, and the two ends match independently. So each of the
node's fleet publishers must also list the "recorder" node among its topic's subscriptions in
this node's own discovery data and have one matched subscription more than the node asks for.
"""
from __future__ import annotations

import math
from typing import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from slip_common.ros_util import CLOCK_QOS
from slip_msgs.msg import StepAck

RECORDER_NODE = "recorder"
# rclpy's own publishers, never part of the fleet's data
_INFRASTRUCTURE_TOPICS = {"/parameter_events", "/rosout"}


def recorder_matched(node: Node, pub, needed: int = 1) -> bool:
    """pub has `needed` matched subscriptions and, in node's own discovery data, one of its topic's
    subscriptions is the recorder's (the writer end of the match, which the recorder cannot see)."""
    return pub.get_subscription_count() >= needed and any(
        info.node_name == RECORDER_NODE for info in node.get_subscriptions_info_by_topic(pub.topic_name))


class Readiness:
    def __init__(self, node: Node, ack_pub, robot: int, kind: str,
                 publishers: Sequence[tuple[object, int]] = (),
                 subscriptions: Sequence[tuple[object, int]] = (), period: float = 0.2,
                 settle: float = 0.4) -> None:
        self.node, self.ack_pub, self.robot, self.kind = node, ack_pub, robot, kind
        self.publishers, self.subscriptions = list(publishers), list(subscriptions)
        if not node.has_parameter("wait_for_recorder"):
            node.declare_parameter("wait_for_recorder", False, ParameterDescriptor(
                description="Report READY only once the fleet's recorder has matched every topic this node "
                            "publishes (true when the orchestrator records the run)"))
        self.wait_for_recorder = node.get_parameter("wait_for_recorder").value is True
        self.settle_ticks = max(1, math.ceil(settle / period - 1e-9)) if settle > 0 else 1
        self.matched_ticks = 0
        self.ticks = 0        # checks made, and READY acks sent (tests wait on these, not on time)
        self.reports = 0
        self.timer = node.create_timer(period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.clock_sub = node.create_subscription(ClockMsg, "/clock", lambda _msg: self.stop(), CLOCK_QOS)
        self.ready = False

    def _recorded_publishers(self) -> list[tuple[object, int]]:
        """Every fleet publisher of the node, with the matched subscriptions it needs."""
        asked = {id(pub): n for pub, n in self.publishers}
        return [(pub, asked.get(id(pub), 0) + 1) for pub in self.node.publishers
                if pub.topic_name not in _INFRASTRUCTURE_TOPICS]

    def matched(self) -> bool:
        if not all(sub.get_publisher_count() >= n for sub, n in self.subscriptions):
            return False
        if not self.wait_for_recorder:
            return all(pub.get_subscription_count() >= n for pub, n in self.publishers)
        return all(recorder_matched(self.node, pub, n) for pub, n in self._recorded_publishers())

    def _tick(self) -> None:
        self.ticks += 1
        self.matched_ticks = self.matched_ticks + 1 if self.matched() else 0
        if self.matched_ticks >= self.settle_ticks:
            self.ready = True
            self.reports += 1
            self.ack_pub.publish(StepAck(kind=StepAck.READY, robot=self.robot, node=self.kind))

    def stop(self) -> None:
        """The clock runs: no more READY (idempotent)."""
        if self.timer is not None:
            self.timer.cancel()
            self.node.destroy_timer(self.timer)
            self.timer = None
        if self.clock_sub is not None:
            self.node.destroy_subscription(self.clock_sub)
            self.clock_sub = None
