"""The estimator node's per-step output: the slip_samples a subscriber receives (the SlipSample the
sensors give, accepted or with its reject reason) and what it files for the position-aware map."""
from __future__ import annotations

import math

from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from slip_common.ros_util import SENSOR_QOS, parameter_overrides, qos_for
from slip_common.topics import SLIP_SAMPLES
from slip_domain.slip import slip_from_measurements
from slip_estimator.estimator_node import EstimatorNode
from slip_msgs.msg import SlipSample

from ros_testing import spin_until
from test_faults import WallStamps, _sensors


def _estimator_and_probe(ros_context, executor, **params):
    """An estimator (no update during the test, no warm-up) and a node that feeds it sensors and
    keeps the slip_samples it publishes: (estimator, sensor publishers, received samples)."""
    est = EstimatorNode(context=ros_context, namespace="/robot_0", parameter_overrides=parameter_overrides(
        {"robot": 0, "first_update_time": 4e9, "warmup_time": 0.0, **params}))
    probe = Node("sample_probe", context=ros_context)
    got: list[SlipSample] = []
    probe.create_subscription(SlipSample, "/robot_0/slip_samples", got.append, qos_for(SLIP_SAMPLES))
    pubs = {name: probe.create_publisher(typ, f"/robot_0/{name}", SENSOR_QOS)
            for name, typ in (("encoders", JointState), ("gps", Odometry), ("imu", Imu))}
    for n in (est, probe):
        executor.add_node(n)
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                      and est.sample_pub.get_subscription_count() >= 1, 20)
    return est, pubs, got


def test_samples_are_the_sensors_slip_accepted_or_with_the_reason(ros_context, executor):
    est, pubs, got = _estimator_and_probe(ros_context, executor)
    stamps = WallStamps()
    # (the same wheel speeds in the two accepted ones: no transient between them)
    cases = [((4.0, 6.0), (0.2, -0.3), None), ((4.0, 6.0), (1.0, 1.0), None),
             ((math.nan, 5.0), (0.0, 0.0), "non_finite"), ((5.0,), (0.0, 0.0), "encoders")]
    sent = []
    for wheels, pos, reason in cases:
        t_ns = stamps.next()
        enc, gps, imu = _sensors(t_ns, wheels=wheels if len(wheels) == 2 else (5.0, 5.0), pos=pos)
        if len(wheels) == 1:
            enc.velocity = [wheels[0]]
        for name, msg in (("encoders", enc), ("gps", gps), ("imu", imu)):
            pubs[name].publish(msg)
        n_before = len(got)
        assert spin_until(executor, lambda: len(got) > n_before, 10), f"no sample for {wheels}"
        sent.append((t_ns, wheels, pos, reason, gps))
    for msg, (t_ns, wheels, pos, reason, gps) in zip(got, sent):
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == t_ns
        assert msg.header.frame_id == "robot_0/base_link"
        assert msg.patch == est.terrain.patch_at(*pos)
        assert msg.accepted == (reason is None)
        assert msg.reject_reason == (reason or "")
        if reason == "encoders":
            assert all(math.isnan(v) for v in (msg.wheel_l, msg.wheel_r, msg.beta_l, msg.beta_r, msg.alpha))
            continue
        assert (msg.wheel_l, msg.wheel_r) == wheels or math.isnan(msg.wheel_l)
        if reason is None:
            expect = slip_from_measurements(wheels[0], wheels[1], gps.twist.twist.linear.x, gps.twist.twist.linear.y,
                                            0.0, 0.1, est.B, est.r)
            assert [msg.beta_l, msg.beta_r, msg.alpha] == [float(v) for v in expect]
        else:
            assert all(math.isnan(v) for v in (msg.beta_l, msg.beta_r, msg.alpha))
    assert est.slip_map.rejected["non_finite"] == 1


def test_position_aware_estimator_files_each_sample_with_its_measured_position(ros_context, executor):
    """The position-aware model's features need the GPS position of every sample: the node's
    one-sample path once stored (0, 0) for all of them, and the fleet's map came out flat."""
    est, pubs, got = _estimator_and_probe(ros_context, executor, map_model="position")
    stamps, positions = WallStamps(), [(0.5, -1.25), (2.0, 3.0), (-3.5, 0.75)]
    for pos in positions:
        for name, msg in zip(("encoders", "gps", "imu"), _sensors(stamps.next(), wheels=(4.0, 6.0), pos=pos)):
            pubs[name].publish(msg)
        n_before = len(got)
        assert spin_until(executor, lambda: len(got) > n_before, 10), f"no sample at {pos}"
    assert all(msg.accepted for msg in got)
    xs, ys = est.slip_map.patch_positions(0)
    assert list(zip(xs.tolist(), ys.tolist())) == positions
