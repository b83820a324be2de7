"""Compensated-input candidates: evaluation at the compensated wheel speeds, samples filed under the
feedforward wheel speeds."""
import math

import numpy as np
import pytest

from slip_bringup.fleet_config import load_config
from slip_controller.compensated_inputs import CompensatedInputPredictor
from slip_controller.predictors import SlipPrediction
from slip_offline.learning_loop import PatchFleetLearner, UpdateSchedule, plan_from_config, simulate_learning_fleet

R = 0.0856


class _Linear:
    """beta = c (w - 5) per wheel, clipped to [-limit, limit] as a learned model's output (no clip
    by default), alpha = 0.01 (wr - wl)."""

    def __init__(self, c, limit=math.inf):
        self.c, self.limit = c, limit

    def predict(self, wl, wr, v_d, omega_d, x, y, **kw):
        lim = self.limit
        return SlipPrediction(min(max(self.c * (wl - 5.0), -lim), lim), min(max(self.c * (wr - 5.0), -lim), lim),
                              0.01 * (wr - wl), 0.0)


def test_compensated_inputs_reach_the_fixed_point():
    c = 0.02                                  # m/s per rad/s: |d beta / d w| = c << r
    p = CompensatedInputPredictor(_Linear(c), R, iterations=30)
    out = p.predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    # by hand: w = w_ff + c (w - 5) / r  ->  w = (w_ff - 5 c / r) / (1 - c / r)
    k = c / R
    wl, wr = (3.0 - 5 * k) / (1 - k), (8.0 - 5 * k) / (1 - k)
    assert out.beta_l == pytest.approx(c * (wl - 5.0), rel=1e-9)
    assert out.beta_r == pytest.approx(c * (wr - 5.0), rel=1e-9)
    assert out.alpha == pytest.approx(0.01 * (wr - wl), rel=1e-9)
    # zero iterations: the plain feedforward prediction; two: close to the fixed point already
    assert CompensatedInputPredictor(_Linear(c), R, 0).predict(3.0, 8.0, 0, 0, 0, 0) == \
        _Linear(c).predict(3.0, 8.0, 0, 0, 0, 0)
    two = CompensatedInputPredictor(_Linear(c), R, 2).predict(3.0, 8.0, 0, 0, 0, 0)
    assert abs(two.beta_r - out.beta_r) < k ** 3 * abs(out.beta_r) * 2
    with pytest.raises(ValueError):
        CompensatedInputPredictor(_Linear(c), 0.0)


def test_compensated_inputs_fall_back_to_the_feedforward_where_the_iteration_does_not_contract():
    # |d beta / d w| = c: each step moves c / r of the one before; above half of it, w_ff is used
    for c, contracts in ((0.45 * R, True), (0.55 * R, False), (1.5 * R, False)):
        at_ff = _Linear(c).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
        got = CompensatedInputPredictor(_Linear(c), R, 2).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
        assert (got == at_ff) is not contracts, c / R
    # one step takes no second look: it is the plain first step
    one = CompensatedInputPredictor(_Linear(1.5 * R), R, 1).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    at_ff = _Linear(1.5 * R).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    assert one == _Linear(1.5 * R).predict(3.0 + at_ff.beta_l / R, 8.0 + at_ff.beta_r / R, 0.5, 0.3, 0.0, 0.0)


def test_compensated_inputs_fall_back_to_the_feedforward_where_the_iteration_ends_at_the_clip():
    # a slope beyond r runs the iteration out to the clip, where the steps stop growing: the
    # contraction test alone passes it (0.41 moved after a first step of 1.08)
    model = _Linear(0.3, limit=1.0)
    at_ff = model.predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    assert (at_ff.beta_l, at_ff.beta_r) == pytest.approx((-0.6, 0.9))
    assert CompensatedInputPredictor(model, R, 2).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0) == at_ff
    # told a wider limit than the model's clip, it takes the clipped fixed point
    wide = CompensatedInputPredictor(model, R, 2, output_limit=2.0).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    assert (wide.beta_l, wide.beta_r) == (-1.0, 1.0)
    # below the clip nothing changes: the fixed point of a gentle slope
    gentle = _Linear(0.02, limit=1.0)
    assert CompensatedInputPredictor(gentle, R, 2).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0) == \
        CompensatedInputPredictor(_Linear(0.02), R, 2).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    with pytest.raises(ValueError, match="output_limit"):
        CompensatedInputPredictor(model, R, 2, output_limit=0.0)


def test_compensated_inputs_for_one_kind_keep_the_other_at_the_feedforward():
    c = 0.02
    full = CompensatedInputPredictor(_Linear(c), R, 2).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    beta = CompensatedInputPredictor(_Linear(c), R, 2, components="beta").predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    at_ff = _Linear(c).predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    assert (beta.beta_l, beta.beta_r) == (full.beta_l, full.beta_r)
    assert (beta.alpha, beta.alpha_dot) == (at_ff.alpha, at_ff.alpha_dot) and beta.alpha != full.alpha
    alpha = CompensatedInputPredictor(_Linear(c), R, 2, components="alpha").predict(3.0, 8.0, 0.5, 0.3, 0.0, 0.0)
    assert (alpha.beta_l, alpha.beta_r) == (at_ff.beta_l, at_ff.beta_r)
    assert (alpha.alpha, alpha.alpha_dot) == (full.alpha, full.alpha_dot)
    with pytest.raises(ValueError, match="components"):
        CompensatedInputPredictor(_Linear(c), R, 2, components="theta")


def test_feedforward_inputs_file_samples_under_the_reference_wheel_speeds():
    plan = plan_from_config(load_config(None, {"robots": 1}))
    learner = PatchFleetLearner(plan.terrain, 1)
    run = simulate_learning_fleet(plan, learner, duration=12.0, schedule=UpdateSchedule(11.0, 50.0, 0.02),
                                  inputs="feedforward")
    r = run.results[0]
    held = {}
    for p in range(plan.terrain.num_patches):
        t, wl, wr, Y = learner.maps[0].patch_data(p)
        for k in np.rint(t / 0.02).astype(int):
            held[k] = p
        k = np.rint(t / 0.02).astype(int)
        np.testing.assert_allclose(wl, r.ff_wheel_l[k], rtol=1e-12)
        np.testing.assert_allclose(wr, r.ff_wheel_r[k], rtol=1e-12)
        np.testing.assert_allclose(Y[:, 2], r.alpha[k], rtol=1e-12)   # the slip stays measured
    assert len(held) > 200
    with pytest.raises(ValueError, match="inputs"):
        simulate_learning_fleet(plan, learner, duration=1.0, inputs="commanded")
