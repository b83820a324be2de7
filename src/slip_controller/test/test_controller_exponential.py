"""The controller's `exponential` strategy takes its constants at the friction under the robot:
on the shipped smooth field, the field's, interpolated between the table's frictions (what the
pure loop's baseline does), not those of the field's patch layout."""
from __future__ import annotations

import numpy as np

from slip_bringup.fleet_config import load_config, make_plan, robot_parameters
from slip_common.ros_util import parameter_overrides
from slip_controller.controller_node import ControllerNode
from slip_controller.exponential import interpolate_constants, load_constants
from slip_controller.predictors import ExponentialPredictor


def test_exponential_on_a_field_uses_the_friction_under_the_robot(ros_context):
    plan = make_plan(load_config("smooth_field", {"strategy": "exponential", "robots": 1}))
    ctl = ControllerNode(context=ros_context, namespace="/robot_0",
                         parameter_overrides=parameter_overrides(robot_parameters(plan, 0)["controller"]))
    try:
        assert isinstance(ctl.predictor, ExponentialPredictor)
        table = load_constants("loop")
        rng = np.random.default_rng(3)
        layout_constants = set()
        for x, y in rng.uniform(-4.0, 4.0, size=(40, 2)):
            mu = float(plan.terrain.friction_at(x, y))
            assert float(ctl.predictor.terrain.friction_at(x, y)) == mu
            assert ctl.predictor.constants_at(x, y) == interpolate_constants(table, mu)
            layout_constants.add(ctl.predictor.constants_at(x, y))
        # one set per position, not one per cell of the 3 x 3 layout
        assert len(layout_constants) > 9
    finally:
        ctl.destroy_node()
