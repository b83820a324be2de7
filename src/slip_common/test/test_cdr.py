"""slip_common.cdr against rclpy's own serialization: every field the fleet reads, both byte orders
where we can make them, and malformed input."""
from __future__ import annotations

import math

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from slip_common.cdr import read_clock, read_imu, read_joint_state, read_odometry, read_step_ack
from slip_msgs.msg import StepAck

RNG = np.random.default_rng(7)


def _stamp(msg, sec: int, nsec: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec


@pytest.mark.parametrize("frame", ["", "map", "robot_12/base_link", "é"])
def test_odometry_fields(frame):
    for _ in range(20):
        m = Odometry()
        _stamp(m, int(RNG.integers(-2**31, 2**31)), int(RNG.integers(0, 10**9)))
        m.header.frame_id, m.child_frame_id = frame, frame + "/child" * int(RNG.integers(0, 3))
        p, o, t = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(v) for v in RNG.normal(size=7))
        t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = (
            float(v) for v in RNG.normal(size=6))
        m.pose.covariance = RNG.normal(size=36)
        m.twist.covariance = RNG.normal(size=36)
        f = read_odometry(bytes(serialize_message(m)))
        assert f.stamp_ns == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert (f.frame_id, f.child_frame_id) == (m.header.frame_id, m.child_frame_id)
        assert (f.x, f.y, f.z, f.qx, f.qy, f.qz, f.qw) == (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
        assert (f.vx, f.vy, f.vz, f.wx, f.wy, f.wz) == (t.linear.x, t.linear.y, t.linear.z,
                                                        t.angular.x, t.angular.y, t.angular.z)


def test_imu_joint_state_clock_and_step_ack_fields():
    for k in range(20):
        imu = Imu()
        _stamp(imu, k, 7 * k)
        imu.header.frame_id = "b" * k
        imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = (
            float(v) for v in RNG.normal(size=4))
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = (float(v) for v in RNG.normal(size=3))
        imu.orientation_covariance = RNG.normal(size=9)
        f = read_imu(bytes(serialize_message(imu)))
        assert (f.stamp_ns, f.frame_id) == (k * 10**9 + 7 * k, "b" * k)
        assert (f.qx, f.qy, f.qz, f.qw) == (imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w)
        assert (f.wx, f.wy, f.wz) == (imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z)

        # names of every length, so the empty position sequence starts at every alignment
        js = JointState(name=[f"j{i}" * (i + 1 + k % 5) for i in range(k % 4)],
                        position=[float(v) for v in RNG.normal(size=k % 3)],
                        velocity=[math.nan, math.inf][: k % 3] + [float(v) for v in RNG.normal(size=k % 2)])
        _stamp(js, 3, k)
        f = read_joint_state(bytes(serialize_message(js)))
        assert f.stamp_ns == 3 * 10**9 + k and f.name == tuple(js.name)
        assert f.position == tuple(js.position)
        assert len(f.velocity) == len(js.velocity) and all(
            a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(f.velocity, js.velocity))

        assert read_clock(bytes(serialize_message(Clock(clock=imu.header.stamp)))).stamp_ns == k * 10**9 + 7 * k
        ack = StepAck(kind=StepAck.MODEL, robot=k, node="estimator" * (k % 3), model_round=2**32 - 1 - k)
        ack.stamp.sec, ack.stamp.nanosec = k, 999_999_999
        a = read_step_ack(bytes(serialize_message(ack)))
        assert a == (StepAck.MODEL, k * 10**9 + 999_999_999, k, "estimator" * (k % 3), 2**32 - 1 - k)


def test_joint_state_as_the_controller_sends_it():
    """Two names, no positions, two velocities: the empty sequence must not be aligned."""
    for frame in ("", "robot_0/base_link", "robot_12/base_link"):
        js = JointState(name=["left_sprocket_joint", "right_sprocket_joint"], velocity=[1.5, -2.25])
        js.header.frame_id = frame
        f = read_joint_state(bytes(serialize_message(js)))
        assert (f.name, f.position, f.velocity) == (tuple(js.name), (), (1.5, -2.25))


def test_malformed_input_raises_value_error():
    good = bytes(serialize_message(Odometry()))
    for bad in (b"", b"\x00", b"\x01\x00\x00\x00" + good[4:], good[: len(good) // 2], good[:40]):
        with pytest.raises(ValueError):
            read_odometry(bad)
    js = bytearray(serialize_message(JointState(name=["a"])))
    js[20:24] = (2**31).to_bytes(4, "little")        # the name sequence claims 2^31 entries
    with pytest.raises(ValueError):
        read_joint_state(bytes(js))


def test_big_endian_encapsulation_is_read_too():
    """rmw_fastrtps writes little endian; a big-endian writer (another DDS) is read as well."""
    import struct
    body = struct.pack(">iI", -5, 42)
    assert read_clock(b"\x00\x00\x00\x00" + body).stamp_ns == -5 * 10**9 + 42
