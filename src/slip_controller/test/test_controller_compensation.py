"""The controller's `beta_at_commanded_speeds` and `alpha_at_commanded_speeds`: a learned model
arriving on slip_model is used at the feedforward wheel speeds (both false, the default), or with
beta_l, beta_r (alpha and its rate; both: all three) at the wheel speeds the compensated command
turns; the keys' former name is refused with the new one."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.node import Node

from slip_bringup.fleet_config import load_config
from slip_common.ros_util import parameter_overrides, qos_for
from slip_common.topics import SLIP_MODEL
from slip_controller.compensated_inputs import CompensatedInputPredictor
from slip_controller.controller_node import ControllerNode
from slip_controller.predictors import LearnedPredictor
from slip_estimator.msg_conversions import patch_models_to_msg
from slip_estimator.slip_map import PatchModel
from slip_msgs.msg import SlipModel

from ros_testing import spin_until
from test_trust import FEATURES


def _model() -> PatchModel:
    """One patch's model whose slips all grow with the wheel speeds (so where they are evaluated shows)."""
    theta = np.zeros((3, FEATURES.num_features))
    theta[:, 0] = [0.02, -0.01, 0.005]
    theta[:, 1] = [0.01, 0.0, 0.004]     # d/d zl
    theta[:, 2] = [0.0, 0.015, -0.003]   # d/d zr
    return PatchModel(0, theta, FEATURES, np.array([[0.0, 12.0], [0.0, 12.0]]), 500)


@pytest.mark.parametrize("beta_at, alpha_at", [(False, False), (True, False), (False, True), (True, True)])
def test_at_commanded_speeds_chooses_where_the_adopted_model_is_evaluated(ros_context, executor,
                                                                          beta_at, alpha_at):
    ctl = ControllerNode(context=ros_context, namespace="/robot_0", parameter_overrides=parameter_overrides(
        {"robot": 0, "strategy": "irls", "beta_at_commanded_speeds": beta_at,
         "alpha_at_commanded_speeds": alpha_at}))
    probe = Node("compensation_probe", context=ros_context)
    pub = probe.create_publisher(SlipModel, "/robot_0/slip_model", qos_for(SLIP_MODEL))
    for n in (ctl, probe):
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() >= 1, 20)
        pub.publish(patch_models_to_msg({0: _model()}, FEATURES, robot=0, round_id=3, update=1,
                                        irls_iteration=0, contributors=[0], skipped=[]))
        assert spin_until(executor, lambda: ctl.model_round == 3, 20), ctl.rejected
        wl, wr = 4.4, 7.6
        x, y = ctl.terrain.patch_center(0)
        plain = LearnedPredictor(ctl.terrain, {0: _model()})
        at_ff = plain.predict(wl, wr, 0.5, 0.3, x, y)
        got = ctl.predictor.predict(wl, wr, 0.5, 0.3, x, y)
        if not (beta_at or alpha_at):
            assert isinstance(ctl.predictor, LearnedPredictor)
            assert got == at_ff
            return
        assert isinstance(ctl.predictor, CompensatedInputPredictor)
        p = at_ff       # two fixed-point steps from w_ff: w = w_ff + beta(w)/r
        for _ in range(2):
            p = plain.predict(wl + p.beta_l / ctl.r, wr + p.beta_r / ctl.r, 0.5, 0.3, x, y)
        assert p.beta_l != at_ff.beta_l and p.beta_r != at_ff.beta_r and p.alpha != at_ff.alpha
        want_beta = p if beta_at else at_ff
        want_alpha = p if alpha_at else at_ff
        assert (got.beta_l, got.beta_r) == (want_beta.beta_l, want_beta.beta_r)
        assert (got.alpha, got.alpha_dot) == (want_alpha.alpha, want_alpha.alpha_dot)
    finally:
        for n in (ctl, probe):
            executor.remove_node(n)
            n.destroy_node()


def test_at_commanded_speeds_are_booleans_and_the_former_key_is_refused():
    for key in ("beta_at_commanded_speeds", "alpha_at_commanded_speeds"):
        assert load_config(None, {f"controller.{key}": True})["controller"][key] is True
        with pytest.raises(ValueError, match=key):
            load_config(None, {f"controller.{key}": "sometimes"})
    # the former key chose none / beta / all: refused, naming the key that replaced it
    for value in ("beta", "none"):
        with pytest.raises(ValueError, match="compensated_inputs' was renamed: use controller.beta_at_commanded"):
            load_config(None, {"controller.compensated_inputs": value})
