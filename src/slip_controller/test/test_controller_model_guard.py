"""The controller's `keep_better_model`: each new model is judged by how this robot tracked with
the one before it, against the same stretch of loop a lap earlier; a worse one sends the robot
back to the earlier model, which it keeps (the round in use in tracking_status), while every
round is still acknowledged to the estimator. Off, every newer model is adopted."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from slip_common.cdr import ImuFields, OdometryFields
from slip_common.ros_util import parameter_overrides
from slip_controller.controller_node import ControllerNode
from slip_estimator.msg_conversions import patch_models_to_msg
from slip_estimator.slip_map import PatchModel
from slip_msgs.msg import TrackingStatus

from test_trust import FEATURES

LAP = 2.0                        # s
STEP_NS = 10_000_000             # the default control period


def _model(gain: float) -> PatchModel:
    theta = np.zeros((3, FEATURES.num_features))
    theta[:, 0] = [0.02 * gain, -0.01 * gain, 0.005 * gain]
    return PatchModel(0, theta, FEATURES, np.array([[0.0, 12.0], [0.0, 12.0]]), 500)


def _drive(ctl: ControllerNode, start_ns: int, end_ns: int, offset: float) -> None:
    """Control steps in (start_ns, end_ns] with the GPS ``offset`` m to the left of the reference."""
    for t_ns in range(start_ns + STEP_NS, end_ns + 1, STEP_NS):
        ref = ctl.reference.at_ns(t_ns)
        x, y = ref.x - offset * math.sin(ref.theta), ref.y + offset * math.cos(ref.theta)
        qz, qw = math.sin(0.5 * ref.theta), math.cos(0.5 * ref.theta)
        gps = OdometryFields(t_ns, "map", "base_link", x, y, 0.0, 0.0, 0.0, qz, qw, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        imu = ImuFields(t_ns, "imu", 0.0, 0.0, qz, qw, 0.0, 0.0, 0.0)
        ctl._control(t_ns, gps, imu)


@pytest.mark.parametrize("keep", [True, False])
def test_a_model_that_tracked_worse_sends_the_robot_back(ros_context, keep):
    ctl = ControllerNode(context=ros_context, namespace="/robot_0", parameter_overrides=parameter_overrides(
        {"robot": 0, "strategy": "irls", "lap_time": LAP, "ramp_time": 0.0, "keep_better_model": keep,
         "model_guard_tolerance": 0.03}))
    acks = []
    ctl.model_ack_pub.publish = lambda msg: acks.append(msg.model_round)
    statuses = []                                      # the tracking status as published (CDR bytes)
    ctl.status_pub.publish = statuses.append

    def published_round() -> int:
        return int(deserialize_message(statuses[-1], TrackingStatus).model_round)
    half = int(LAP * 1e9) // 2
    try:
        predictors = {}

        def offer(round_id: int) -> None:
            ctl._on_model(patch_models_to_msg({0: _model(round_id)}, FEATURES, robot=0, round_id=round_id,
                                              update=round_id, irls_iteration=0, contributors=[0], skipped=[]))
            predictors[round_id] = ctl.predictor

        _drive(ctl, -STEP_NS, 2 * half, 0.10)          # lap 1, no model
        offer(1)
        _drive(ctl, 2 * half, 3 * half, 0.050)         # round 1 drives the first half of lap 2
        offer(2)
        _drive(ctl, 3 * half, 4 * half, 0.040)
        offer(3)
        _drive(ctl, 4 * half, 5 * half, 0.052)         # round 3 on that stretch: 4 % worse than round 1
        offer(4)
        assert acks == [1, 2, 3, 4]                    # every round answered: the update may end
        assert ctl.latest_round == 4
        _drive(ctl, 5 * half, 5 * half + STEP_NS, 0.03)
        if not keep:
            assert ctl.guard is None and ctl.model_round == 4 and published_round() == 4
            return
        assert ctl.model_round == 1 and ctl.predictor is predictors[1]
        assert published_round() == 1                  # what `ros2 topic echo tracking_status` shows
        assert ctl.guard.held and ctl.guard.last_verdict.error == pytest.approx(0.052)
        _drive(ctl, 5 * half + STEP_NS, 6 * half, 0.03)
        offer(5)                                       # held: taken, answered, not adopted
        _drive(ctl, 6 * half, 6 * half + STEP_NS, 0.03)
        assert acks[-1] == 5 and ctl.model_round == 1 and ctl.predictor is predictors[1]
        assert published_round() == 1
        assert not ctl.rejected
    finally:
        ctl.destroy_node()
