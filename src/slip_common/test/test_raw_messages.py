"""slip_common.raw_messages: the bytes a RawMessage packs are the bytes serialising the message
with the same values gives (padding zeroed), for every template the nodes publish."""
from __future__ import annotations

import math
import random

import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from slip_common.raw_messages import RawMessage, canonical_bytes
from slip_common.ros_util import WHEEL_JOINTS, from_ns
from slip_msgs.msg import SlipSample, TrackingStatus


def _set(msg, path: str, value) -> None:
    *parents, last = path.split(".")
    for name in parents:
        msg = getattr(msg, name)
    if last.endswith("]"):
        name, index = last[:-1].split("[")
        seq = list(getattr(msg, name))
        seq[int(index)] = value
        setattr(msg, name, seq)
    elif last == "stamp":
        msg.stamp = from_ns(value)
    else:
        setattr(msg, last, value)


def _templates():
    enc = JointState(name=list(WHEEL_JOINTS), velocity=[0.0, 0.0])
    enc.header.frame_id = "robot_3/base_link"
    gps = Odometry()
    gps.header.frame_id, gps.child_frame_id = "map", "robot_3/gps_link"
    gps.pose.covariance[0] = gps.pose.covariance[7] = 0.0004
    gps.pose.pose.orientation.w = 1.0
    imu = Imu()
    imu.header.frame_id = "robot_3/base_link"
    imu.linear_acceleration_covariance[0] = -1.0
    status = TrackingStatus(robot=3, strategy="irls_position")
    status.header.frame_id = "map"
    status_fields = ("header.stamp",) + tuple(f for f in TrackingStatus.get_fields_and_field_types()
                                              if f not in ("header", "strategy"))
    return [
        (enc, ("header.stamp", "velocity[0]", "velocity[1]")),
        (gps, ("header.stamp", "pose.pose.position.x", "pose.pose.position.y", "twist.twist.linear.x",
               "twist.twist.linear.y")),
        (imu, ("header.stamp", "orientation.z", "orientation.w", "angular_velocity.z")),
        (Odometry(), ("header.stamp", "pose.pose.position.x", "pose.pose.orientation.z", "twist.twist.angular.z")),
        (status, status_fields),
    ]


@pytest.mark.parametrize("index", range(5))
def test_packed_bytes_equal_the_serialised_message(index):
    msg, fields = _templates()[index]
    raw = RawMessage(msg, fields)
    rng = random.Random(index)
    for _ in range(20):
        values = []
        for path in fields:
            kind = "stamp" if path.endswith("stamp") else None
            parent_path, _, name = path.rpartition(".")
            parent = msg
            for part in filter(None, parent_path.split(".")):
                parent = getattr(parent, part)
            ftype = parent.get_fields_and_field_types().get(name.split("[")[0], "")
            if kind == "stamp":
                values.append(rng.randrange(0, 10**12))
            elif "int" in ftype:
                values.append(rng.randrange(0, 2**31))
            else:
                values.append(rng.uniform(-1e3, 1e3))
        expected = deserialize_message(serialize_message(msg), type(msg))
        for path, value in zip(fields, values):
            _set(expected, path, value)
        packed = raw.pack(*values)
        assert packed == canonical_bytes(serialize_message(expected), expected)
        assert deserialize_message(packed, type(msg)) == expected


def test_padding_is_zeroed_the_tail_cut_and_the_message_unchanged():
    msg = JointState(name=list(WHEEL_JOINTS), velocity=[1.5, -2.0])
    msg.header.frame_id = "robot_0/base_link"
    seen = {canonical_bytes(serialize_message(msg), msg) for _ in range(200)}
    assert len(seen) == 1                      # deterministic whatever the serialiser's buffer held
    data = seen.pop()
    assert len(data) == 120 < len(serialize_message(msg))    # what a publisher sends, no more
    assert deserialize_message(data, JointState) == msg


def test_fields_that_cannot_be_rewritten_are_refused():
    with pytest.raises(ValueError, match="cannot be rewritten"):
        RawMessage(String(data="x"), ("data",))
    with pytest.raises(ValueError, match="no field"):
        RawMessage(SlipSample(), ("wheel_left",))
    raw = RawMessage(SlipSample(), ("header.stamp", "alpha"))
    with pytest.raises(TypeError, match="expected 2 values"):
        raw.pack(0)
    # NaN and infinities are packed as they are
    out = deserialize_message(raw.pack(20_000_000, math.nan), SlipSample)
    assert math.isnan(out.alpha) and out.header.stamp.nanosec == 20_000_000
