"""Recorder: every fleet topic into a rosbag2 bag (MCAP storage), as raw CDR bytes.

Node "recorder" (fleet-wide). It subscribes raw (no deserialisation) to the globals and to the
thirteen topics of each of `robots` robots with the publishers' reliability and durability, so
reliable topics lose nothing (deep KEEP_LAST queues: `reliable_depth`) and latched topics
(transient local) arrive even when published before the recorder started. Each wake-up drains
the subscription's queue (see _on_message). Bag stamps are sim time: header stamps for data
messages, the sim time at receipt for the rest: the last /lockstep/tick (every step), or /clock
when no lockstep world runs (parameter `stamps`, slip_recording.bag_writer).
For the file layout and crash recovery (split files, one-second checkpoints, recover()) see
slip_recording.bag_writer; `ros2 bag reindex PATH` or `scripts/play.py --recover` run the recovery.

Lockstep: it reports READY ("recorder", robot 0) every 0.2 s until the first /clock, once each
of its subscriptions is matched with a publisher (slip_common.readiness).

On SIGINT/SIGTERM the console script does not stop at once: it keeps taking what is already
queued until the topics have been quiet for `drain_quiet` s (at most `drain_timeout` s), then
closes the bag; a second signal stops it at the next drain check (the bag is still closed).
"""
from __future__ import annotations

import importlib
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from slip_common.readiness import Readiness
from slip_common.ros_util import (
    CLOCK_TOPIC,
    LOCKSTEP_ACK_TOPIC,
    LOCKSTEP_TICK_TOPIC,
    RELIABLE_QOS,
    ParameterValidationError,
    declare_parameters,
    qos_for,
    run_node,
)
from slip_common.topics import FLEET_TOPICS, RING_INBOX, ROBOT_TOPICS
from slip_msgs.msg import StepAck
from slip_recording.bag_writer import BagWriter, TopicSpec, remove_bag
from slip_recording.recorder_params import RECORDER_PARAMS


@dataclass(frozen=True)
class FleetTopic:
    name: str
    msg_class: Any
    qos: QoSProfile            # what the fleet's publishers offer (slip_common.ros_util)
    needs_publisher: bool = True

    @property
    def msgtype(self) -> str:
        module = self.msg_class.__module__.split(".")[0]
        return f"{module}/msg/{self.msg_class.__name__}"


def message_class(msg_type: str) -> type:
    """The Python class of a ROS 2 type name such as "sensor_msgs/msg/JointState"."""
    package, _, name = msg_type.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def fleet_topics(robots: int) -> list[FleetTopic]:
    """Every topic of a fleet of `robots` robots (slip_common.topics), with the QoS its publishers use."""
    topics = [FleetTopic(t.name, message_class(t.msg_type), qos_for(t)) for t in FLEET_TOPICS]
    for i in range(robots):
        # robot i's inbox is written by the other robots' consensus nodes: none in a fleet of one
        topics += [FleetTopic(t.of_robot(i), message_class(t.msg_type), qos_for(t),
                              needs_publisher=t is not RING_INBOX or robots > 1) for t in ROBOT_TOPICS]
    return topics


def _qtime(duration) -> QosTime:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def offered_qos(profile: QoSProfile) -> Qos:
    """rclpy profile -> the rosbags record of it that goes into the bag's metadata."""
    return Qos(QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), _qtime(profile.deadline), _qtime(profile.lifespan),
               QosLiveliness(int(profile.liveliness)), _qtime(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def subscription_qos(offered: QoSProfile, reliable_depth: int, best_effort_depth: int) -> QoSProfile:
    """Match the publisher: reliable where it is reliable (nothing lost), transient local where latched."""
    reliable = offered.reliability == ReliabilityPolicy.RELIABLE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=reliable_depth if reliable else best_effort_depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL
                                  if offered.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                  else DurabilityPolicy.VOLATILE))


def _clock_ns(data: bytes) -> int | None:
    """rosgraph_msgs/Clock from CDR: int32 sec, uint32 nanosec after the 4-byte encapsulation."""
    if len(data) < 12:
        return None
    sec, nsec = int.from_bytes(data[4:8], "little" if data[1] == 1 else "big", signed=True), \
        int.from_bytes(data[8:12], "little" if data[1] == 1 else "big")
    ns = sec * 1_000_000_000 + nsec
    return ns if ns >= 0 else None


class RecorderNode(Node):
    def __init__(self, drain_on_signals: bool = False, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        self._draining_since: float | None = None
        self._stop_now = False
        if drain_on_signals:       # first thing, so no signal finds rclpy's stop-at-once handler
            self._install_signal_handlers()
        p = declare_parameters(self, RECORDER_PARAMS)
        self.p = p
        output = Path(str(p["output"])).expanduser()
        if output.exists():
            if not p["overwrite"]:
                raise ParameterValidationError(f"recorder: output {output} exists and overwrite is false")
            try:
                remove_bag(output)
            except ValueError as exc:
                raise ParameterValidationError(f"recorder: {exc}") from exc
            self.get_logger().warning(f"replaced the existing bag {output}")
        self.topics = fleet_topics(int(p["robots"]))
        try:
            self.writer = BagWriter(
                output, [TopicSpec(t.name, t.msgtype, (offered_qos(t.qos),)) for t in self.topics],
                split_duration_ns=int(round(p["split_duration"] * 1e9)), compression=p["compression"],
                stamps=p["stamps"],
                custom_data={"slip.recorder.robots": str(p["robots"])})
        except (OSError, ValueError) as exc:
            raise ParameterValidationError(f"recorder: cannot create the bag {output}: {exc}") from exc
        self.output = output
        self.sim_ns = 0
        self.received = 0
        self.write_errors = 0
        self._wall0 = time.monotonic()
        self._last_msg_wall = time.monotonic()
        self.dropped_after_close = 0
        self._ticked = False
        subs = []
        self._subs = {}
        for t in self.topics:
            qos = subscription_qos(t.qos, int(p["reliable_depth"]), int(p["best_effort_depth"]))
            # /clock first: the executor serves ready subscriptions in creation order, so every
            # wake-up brings the clock up to date before the messages it stamps
            sub = self.create_subscription(t.msg_class, t.name,
                                           lambda data, name=t.name: self._on_message(name, data), qos, raw=True)
            self._subs[t.name] = sub
            subs.append((sub, 1 if (t.needs_publisher and p["require_publishers"]) else 0))
        self.ack_pub = self.create_publisher(StepAck, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS)
        self.readiness = Readiness(self, self.ack_pub, 0, "recorder", subscriptions=subs)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(float(p["flush_period"]), self._flush, clock=steady)
        if p["stats_period"] > 0:
            self.create_timer(float(p["stats_period"]), self._stats, clock=steady)
        self._drain_timer = self.create_timer(0.1, self._check_drain, clock=steady)
        self.get_logger().info(f"recording {len(self.topics)} topics of {p['robots']} robots into {output}")

    # ---- messages --------------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes) -> None:
        """One message from the executor, then what else is queued on that subscription.

        rclpy's executor takes one message per ready subscription per wait, which at fleet rates
        (~70 subscriptions, ~10 acks per step on one topic) falls behind: draining here makes a
        wake-up cost one wait for up to max_batch messages.
        """
        self._last_msg_wall = time.monotonic()
        self._record(topic, data)
        sub = self._subs[topic]
        for _ in range(int(self.p["max_batch"]) - 1):
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, True)
            if taken is None:
                break
            self._record(topic, taken[0])

    def _record(self, topic: str, data: bytes) -> None:
        self.received += 1
        own_ns = None
        if topic in (LOCKSTEP_TICK_TOPIC, CLOCK_TOPIC):
            own_ns = _clock_ns(data)              # a clock message is filed at its own time
            # sim time at receipt: the lockstep tick (every step) when there is one, else /clock
            if own_ns is not None and (topic == LOCKSTEP_TICK_TOPIC or not self._ticked):
                self.sim_ns = own_ns
                self._ticked = self._ticked or topic == LOCKSTEP_TICK_TOPIC
        if self.writer.closed:
            self.dropped_after_close += 1
            return
        try:
            self.writer.write_received(topic, self.sim_ns if own_ns is None else own_ns, data)
        except (OSError, ValueError) as exc:
            self.write_errors += 1
            if self.write_errors == 1 or self.write_errors % 1000 == 0:
                self.get_logger().error(f"cannot write {topic} ({self.write_errors} failed so far): {exc}")

    def counts(self) -> dict[str, int]:
        return self.writer.counts()

    # ---- timers ----------------------------------------------------------------------------
    def _flush(self) -> None:
        try:
            self.writer.checkpoint()
        except OSError as exc:
            self.write_errors += 1
            self.get_logger().error(f"cannot flush the bag: {exc}")

    def _stats(self) -> None:
        wall = time.monotonic() - self._wall0
        self.get_logger().info(f"{self.received} messages in {wall:.0f} s ({self.received / max(wall, 1e-9):.0f}/s), "
                               f"sim t = {self.sim_ns * 1e-9:.2f} s, write errors {self.write_errors}")

    # ---- stopping --------------------------------------------------------------------------
    def _install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM start a drain (see the module docstring) instead of stopping at once.

        The handler only sets flags: it may run in the middle of a write, so closing the bag is
        left to the drain timer.
        """
        def handler(signum, frame) -> None:
            if self._draining_since is not None:
                self._stop_now = True
            else:
                self._draining_since = time.monotonic()
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def _check_drain(self) -> None:
        if self._draining_since is None:
            return
        now = time.monotonic()
        # quiet counts from the signal at the earliest: a recorder that was busy starting up (or
        # idle) still gets drain_quiet seconds to take what is on its way
        quiet = now - max(self._last_msg_wall, self._draining_since)
        if (self._stop_now or quiet >= self.p["drain_quiet"]
                or now - self._draining_since >= self.p["drain_timeout"]):
            self.close()                  # before the shutdown, while the log still reaches /rosout
            self.context.try_shutdown()

    def close(self) -> None:
        """Finish the bag (idempotent): summary, indexes, final metadata.yaml."""
        if self.writer.closed:
            return
        self.writer.close()
        total = sum(self.counts().values())
        wall = time.monotonic() - self._wall0
        self.get_logger().info(f"bag {self.output} closed: {total} messages, {len(self.writer.closed_files)} "
                               f"file(s), {wall:.1f} s wall, write errors {self.write_errors}")
        if self.dropped_after_close:
            self.get_logger().warning(f"{self.dropped_after_close} messages arrived after the bag was closed")

    def destroy_node(self) -> None:
        try:
            self.close()
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RecorderNode(drain_on_signals=True), args)


if __name__ == "__main__":
    raise SystemExit(main())
