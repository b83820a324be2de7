"""READY handshake of the lockstep: a node reports READY once its topics are matched.

Best-effort sensor messages sent before a subscriber is matched are lost, so the world starts
the clock only when every node has seen its peers: each publisher has at least the expected
number of subscribers and each subscription at least the expected number of publishers.
READY is repeated on a wall timer until the first /clock tick arrives (stop()).
"""
from __future__ import annotations

from typing import Sequence

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from slip_msgs.msg import StepAck


class Readiness:
    def __init__(self, node: Node, ack_pub, robot: int, kind: str,
                 publishers: Sequence[tuple[object, int]] = (),
                 subscriptions: Sequence[tuple[object, int]] = (), period: float = 0.2) -> None:
        self.node, self.ack_pub, self.robot, self.kind = node, ack_pub, robot, kind
        self.publishers, self.subscriptions = list(publishers), list(subscriptions)
        self.timer = node.create_timer(period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.ready = False

    def matched(self) -> bool:
        return (all(pub.get_subscription_count() >= n for pub, n in self.publishers)
                and all(self.node.count_publishers(sub.topic_name) >= n for sub, n in self.subscriptions))

    def _tick(self) -> None:
        if self.matched():
            self.ready = True
            self.ack_pub.publish(StepAck(kind=StepAck.READY, robot=self.robot, node=self.kind))

    def stop(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.node.destroy_timer(self.timer)
            self.timer = None
