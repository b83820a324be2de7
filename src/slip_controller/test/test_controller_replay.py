"""The controller's replay strategy (the tracking floor in the ROS fleet): it compensates with the
replay file's slip of the step its sensors are stamped with, and refuses a file it cannot use."""
from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu

from slip_common.params import ParameterValidationError
from slip_common.ros_util import SENSOR_QOS, parameter_overrides, qos_for
from slip_common.topics import TRACKING_STATUS
from slip_controller.controller_node import ControllerNode
from slip_controller.replay import REPLAY_ROWS, save_replay
from slip_msgs.msg import TrackingStatus

from ros_testing import spin_until
from test_faults import DT_NS, _sensors


def test_replay_compensates_with_the_slip_of_the_stamped_step(ros_context, executor, tmp_path):
    rng = np.random.default_rng(3)
    table = rng.normal(scale=0.02, size=(len(REPLAY_ROWS), 8))
    path = tmp_path / "replay.npz"
    # the node runs on the wall clock (no /clock): the sensors are stamped at steps 1..7 from t = 0,
    # long past but not stale with this max_sensor_age
    save_replay(path, [np.zeros_like(table), table], 0.02)
    ctl = ControllerNode(context=ros_context, namespace="/robot_1", parameter_overrides=parameter_overrides(
        {"robot": 1, "strategy": "replay", "replay_file": str(path), "max_sensor_age": 1e10}))
    probe = Node("replay_probe", context=ros_context)
    got: list[TrackingStatus] = []
    probe.create_subscription(TrackingStatus, "/robot_1/tracking_status", got.append, qos_for(TRACKING_STATUS))
    pubs = {name: probe.create_publisher(typ, f"/robot_1/{name}", SENSOR_QOS) for name, typ in (("gps", Odometry),
                                                                                                 ("imu", Imu))}
    for n in (ctl, probe):
        executor.add_node(n)
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                      and ctl.status_pub.get_subscription_count() >= 1, 20)
    for k in (1, 5, 3, 7):
        _, gps, imu = _sensors(k * DT_NS, pos=(0.5, -0.5))
        pubs["gps"].publish(gps)
        pubs["imu"].publish(imu)
        n_before = len(got)
        assert spin_until(executor, lambda: len(got) > n_before, 10), f"no command for step {k}: {ctl.rejected}"
        st = got[-1]
        assert st.header.stamp.nanosec == k * DT_NS
        assert (st.beta_l_compensation, st.beta_r_compensation, st.alpha_compensation,
                st.alpha_rate_compensation) == tuple(table[:, k])


@pytest.mark.parametrize("file_kind", ["missing", "other_period"])
def test_replay_refuses_a_file_it_cannot_use(ros_context, tmp_path, file_kind):
    path = tmp_path / "replay.npz"
    if file_kind == "other_period":
        save_replay(path, [np.zeros((len(REPLAY_ROWS), 4))], 0.01)
    with pytest.raises(ParameterValidationError, match="replay_file"):
        ControllerNode(context=ros_context, namespace="/robot_0", parameter_overrides=parameter_overrides(
            {"robot": 0, "strategy": "replay", "replay_file": str(path)}))
