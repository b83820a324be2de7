"""Every slip_msgs message type round-trips through DDS between two nodes in one process."""
from __future__ import annotations

import importlib
import pathlib

import pytest
import rclpy  # noqa: F401
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ros_testing import spin_until

ROOT = pathlib.Path(__file__).resolve().parents[1]
MSG_DIR = ROOT / "src" / "slip_msgs" / "msg"
MESSAGE_NAMES = sorted(p.stem for p in MSG_DIR.glob("*.msg"))


def _fill(msg, salt: int):
    """Give every field a distinctive non-default value, recursively."""
    for i, (name, typ) in enumerate(msg.get_fields_and_field_types().items()):
        value = getattr(msg, name)
        k = salt + i + 1
        if typ in ("double", "float"):
            setattr(msg, name, k * 0.25 + 0.125)
        elif typ.startswith(("int", "uint")):
            setattr(msg, name, k)
        elif typ == "boolean":
            setattr(msg, name, True)
        elif typ == "string":
            setattr(msg, name, f"value_{k}")
        elif typ.startswith("double[") and typ.endswith("]"):
            setattr(msg, name, [k + 0.5 * j for j in range(len(value))])
        elif typ.startswith("sequence<double"):
            setattr(msg, name, [k + 0.5 * j for j in range(3)])
        elif typ.startswith(("sequence<uint", "sequence<int")):
            setattr(msg, name, [k, k + 1])
        elif typ.startswith("sequence<string"):
            setattr(msg, name, [f"a{k}", f"b{k}"])
        elif typ.startswith("sequence<"):
            inner = typ[len("sequence<"):-1]
            pkg, cls = inner.split("/")
            element_type = getattr(importlib.import_module(f"{pkg}.msg"), cls)
            setattr(msg, name, [_fill(element_type(), k * 10), _fill(element_type(), k * 20)])
        elif "/" in typ:
            setattr(msg, name, _fill(value, k * 3))
        else:  # pragma: no cover - a field kind this helper does not know
            raise AssertionError(f"unhandled field type {typ}")
    return msg


def test_message_files_exist():
    assert {"SlipSample", "PatchInformation", "LocalInformation", "PatchModel", "SlipModel",
            "TrackingStatus", "StepAck", "ConsensusStatus"} <= set(MESSAGE_NAMES)


@pytest.mark.parametrize("name", MESSAGE_NAMES)
def test_round_trip_over_dds(name, ros_context, executor):
    msg_type = getattr(importlib.import_module("slip_msgs.msg"), name)
    sent = _fill(msg_type(), 0)
    assert sent != msg_type(), "filling must change the message, or the test proves nothing"
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    talker = rclpy.create_node("talker", context=ros_context)
    listener = rclpy.create_node("listener", context=ros_context)
    executor.add_node(talker)
    executor.add_node(listener)
    received = []
    listener.create_subscription(msg_type, f"roundtrip/{name}", received.append, qos)
    pub = talker.create_publisher(msg_type, f"roundtrip/{name}", qos)
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
    pub.publish(sent)
    assert spin_until(executor, lambda: len(received) > 0, 10.0), f"{name} never arrived"
    assert received[0] == sent


def test_the_documented_topic_table_is_the_topic_table_of_the_code():
    from slip_common.topics import topic_table
    doc = (ROOT / "docs" / "architecture.md").read_text()
    assert topic_table() in doc, "docs/architecture.md's topic table differs from slip_common.topics.topic_table()"


def test_every_topic_of_the_table_has_a_message_class_and_a_qos():
    from slip_common.ros_util import QOS_PROFILES, qos_for
    from slip_common.topics import TOPICS
    from slip_recording.recorder_node import fleet_topics, message_class
    for topic in TOPICS:
        assert message_class(topic.msg_type).__name__ == topic.msg_type.rsplit("/", 1)[1]
        assert qos_for(topic) is QOS_PROFILES[topic.qos]
    names = {t.name for t in fleet_topics(2)}
    assert "/robot_1/ring_inbox" in names and "/clock" in names and len(names) == len(TOPICS) + 13
