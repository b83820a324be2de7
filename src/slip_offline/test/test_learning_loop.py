"""Online learning fleet without ROS: the estimator's schedule, its sample rules, the pooled fits,
the model swap after the update step, and the position-aware learner and predictor."""
import math

import numpy as np
import pytest

from slip_bringup.fleet_config import load_config, make_plan
from slip_domain.friction_field import GaussianBumpField
from slip_domain.terrain import TerrainMap
from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import centralised_fleet_irls
from slip_estimator.irls import residuals_of, weights_for
from slip_estimator.position_map import centralised_position_irls
from slip_estimator.slip_map import SlipMap
from slip_offline.learning_loop import (
    PatchFleetLearner,
    UpdateSchedule,
    fleet_kwargs,
    guard_tolerance,
    information_bytes,
    model_guards,
    plan_from_config,
    simulate_learning_fleet,
    simulate_side_by_side,
)
from slip_offline.position_learning import PositionFleetLearner, default_features


def test_schedule_is_the_estimator_nodes():
    plan = make_plan(load_config())
    sch = UpdateSchedule.from_plan(plan)
    assert (sch.first_update_time, sch.update_period) == (52.5, 25.0)
    n = int(round(plan.duration / 0.02))
    # by hand: every step k with k * 0.02 s at or after 52.5 + 25 j, the first of each
    expected = [int(math.ceil((52.5 + 25 * j) / 0.02 - 1e-9)) for j in range(20)
                if (52.5 + 25 * j) / 0.02 < n]
    assert sch.steps(n) == expected == [2625, 3875, 5125, 6375, 7625, 8875, 10125, 11375]
    # 0.05 -> step 2 (0.06 s); next 0.15 -> step 5 (0.15 s); next 0.25 -> step 9 (0.27 s)
    assert UpdateSchedule(0.05, 0.1, 0.03).steps(12) == [2, 5, 9]
    # estimator.max_updates: the first ones only, as the node's schedule holds the rest
    held = UpdateSchedule.from_plan(make_plan(load_config(None, {"estimator.max_updates": 3})))
    assert held.max_updates == 3 and held.steps(n) == expected[:3]
    for bad in (-1, 1.0, True):
        with pytest.raises(ValueError):
            UpdateSchedule(0.05, 0.1, 0.03, bad)


def test_plan_from_config_reads_fields_and_keeps_the_rest():
    cfg = load_config("smooth_field")
    plan = plan_from_config(cfg)
    assert isinstance(plan.terrain, GaussianBumpField)
    ref = make_plan(load_config())
    np.testing.assert_array_equal(plan.phases, ref.phases)
    assert plan.duration == ref.duration and plan.config["terrain"]["kind"] == "gaussian_bumps"
    kw = fleet_kwargs(plan)
    assert kw["seeds"] == [13000, 13001, 13002, 13003, 13004]
    assert (kw["control_dt"], kw["physics_dt"]) == (0.02, 0.01)
    patch = plan_from_config(load_config())
    assert isinstance(patch.terrain, TerrainMap)


def _samples(n, rng, t0=6.0):
    t = t0 + 0.02 * np.arange(n)
    wl = 5.0 + 2.0 * np.sin(1.3 * t) + 1.5 * np.sin(0.37 * t)
    wr = 6.0 + 2.0 * np.cos(0.9 * t) + 1.2 * np.sin(0.23 * t + 1.0)
    x = 4.0 * np.cos(0.05 * t)
    y = 4.0 * np.sin(0.05 * t)
    Y = np.stack([0.002 * (wl - wr), 0.003 * (wr - wl), 0.01 * (wl - wr) * (1 + 0.1 * x)], axis=1)
    Y = Y + rng.normal(0, 0.002, Y.shape)
    return t, x, y, wl, wr, Y


def test_model_guards_follow_the_plan_or_the_study_option():
    fleet = plan_from_config(load_config())                       # keep_better_model on by default
    seed = plan_from_config(load_config("seed_paper"))            # every newer model adopted
    guards = model_guards(fleet, 3, guard_tolerance(None))
    assert len(guards) == 3 and guards[0].tolerance == 0.03 and guards[0] is not guards[1]
    assert guards[0].lap_ns == round(fleet.trajectory.lap_time * 1e9)
    assert model_guards(seed, 3, guard_tolerance(None)) is None
    assert model_guards(fleet, 3, guard_tolerance("off")) is None
    assert [g.tolerance for g in model_guards(seed, 2, guard_tolerance("0.06"))] == [0.06, 0.06]


def test_patch_learner_is_the_pooled_fit_and_the_node_rules():
    rng = np.random.default_rng(0)
    terrain = TerrainMap.seed_default()
    learner = PatchFleetLearner(terrain, 2)
    data = [_samples(1500, rng), _samples(900, rng, t0=3.0)]   # robot 1 starts inside warm-up
    for i, (t, x, y, wl, wr, Y) in enumerate(data):
        learner.add_samples(i, t, x, y, wl, wr, *Y.T)
    # the estimator node's SlipMap fed one sample at a time holds the same
    for i, (t, x, y, wl, wr, Y) in enumerate(data):
        one = SlipMap(terrain, FeatureMap.full(3), "robust", max_samples_per_patch=5000, start_time=0.0)
        for k in range(t.size):
            one.add_sample(t[k], x[k], y[k], wl[k], wr[k], *Y[k])
        np.testing.assert_array_equal(one.buffer_sizes, learner.maps[i].buffer_sizes)
        assert one.rejected == learner.maps[i].rejected
    predictor, details = learner.update()
    assert len(learner.models) >= 2
    fm = FeatureMap.full(3)
    for patch, model in learner.models.items():
        Xs, Ys = [], []
        for sm in learner.maps:                                     # robot order
            _, wl, wr, Y = sm.patch_data(patch)
            Xs.append(fm.transform(wl, wr))
            Ys.append(Y)
        # the update's rounds end where the fleet's do: the first robust round that moved no patch
        ref = centralised_fleet_irls(np.vstack(Xs), np.vstack(Ys), 8)[details["rounds"] - 1]
        # equal up to BLAS rounding (the products may be blocked differently)
        np.testing.assert_allclose(model.theta, ref.theta, rtol=0, atol=1e-9 * np.abs(ref.theta).max())
        assert model.num_samples == sum(len(y) for y in Ys)
    assert details["bytes"] > 0 and details["parameters"] == 10
    assert set(details["samples"]) == set(learner.models) | set(details["kept"])   # kept: ill-conditioned
    # the stop, checked on the pooled samples: every robust round before it moved some patch's
    # prediction by more than the tolerance, the last one moved none by more
    tol = learner.tolerance
    assert 3 <= details["rounds"] < 8
    moved = []
    for j in range(2, details["rounds"]):
        most = 0.0
        for patch in learner.models:
            X = np.vstack([fm.transform(*sm.patch_data(patch)[1:3]) for sm in learner.maps])
            Y = np.vstack([sm.patch_data(patch)[3] for sm in learner.maps])
            rounds = centralised_fleet_irls(X, Y, j + 1)
            prev, cur = rounds[j - 1], rounds[j]
            w = weights_for(residuals_of(X, Y, prev.theta), prev.scale, "huber")
            change = np.sqrt(np.mean(w * ((cur.theta - prev.theta) @ X.T) ** 2, axis=1)) / cur.scale
            most = max(most, float(change.max()))
        moved.append(most)
    assert all(m > tol for m in moved[:-1]) and moved[-1] <= tol, moved
    # tolerance 0: every round
    full = PatchFleetLearner(terrain, 2, tolerance=0.0)
    for i, sm in enumerate(learner.maps):
        full.maps[i] = sm
    assert full.update()[1]["rounds"] == 8


def test_position_learner_is_the_pooled_penalised_fit():
    rng = np.random.default_rng(1)
    learner = PositionFleetLearner((-4.5, -4.5, 4.5, 4.5), 2, storage_cells=(3, 3), capacity=400)
    for i in range(2):
        t, x, y, wl, wr, Y = _samples(2000, rng, t0=6.0 + 50 * i)
        learner.add_samples(i, t, x, y, wl, wr, *Y.T)
    assert max(sm.buffer_sizes.max() for sm in learner.maps) <= 400   # bounded per cell
    predictor, details = learner.update()
    parts = [learner.robot_samples(i) for i in range(2)]
    wl, wr, x, y, Y, _ = (np.concatenate([p[j] for p in parts]) for j in range(6))
    fm = learner.features
    ref = centralised_position_irls(fm.transform(wl, wr, x, y), Y, 8, fm.penalty)[details["rounds"] - 1]
    assert 3 <= details["rounds"] <= 8
    np.testing.assert_allclose(learner.model.theta, ref.theta, rtol=0, atol=1e-9 * np.abs(ref.theta).max())
    assert details["samples"] == Y.shape[0] and details["parameters"] == fm.num_features
    # the predictor evaluates the model at the feedforward and the measured position
    out = predictor.predict(5.0, 7.0, 0.5, 0.4, 1.0, -2.0, wheel_l_rate=0.3, wheel_r_rate=-0.1)
    direct = learner.model.predict(5.0, 7.0, 1.0, -2.0)[:, 0]
    assert (out.beta_l, out.beta_r, out.alpha) == tuple(float(v) for v in direct)
    assert out.alpha_dot == pytest.approx(float(learner.model.alpha_rate(5.0, 7.0, 1.0, -2.0, 0.3, -0.1)[0]))
    with pytest.raises(ValueError, match="squares"):
        PositionFleetLearner((-4.5, -4.5, 4.5, 4.5), 1, storage_cells=(2, 3))


def test_position_learner_with_a_prior_per_sample_solves_with_the_pooled_count():
    from dataclasses import replace

    from slip_offline.position_learning import default_features

    rng = np.random.default_rng(2)
    extent = (-4.5, -4.5, 4.5, 4.5)
    fm = default_features(extent, smoothing_per_sample=0.01)
    assert fm == replace(default_features(extent), smoothing_per_sample=0.01)
    learner = PositionFleetLearner(extent, 2, storage_cells=(3, 3), capacity=400, features=fm)
    for i in range(2):
        t, x, y, wl, wr, Y = _samples(1500, rng, t0=6.0 + 50 * i)
        learner.add_samples(i, t, x, y, wl, wr, *Y.T)
    ran = learner.update()[1]["rounds"]
    parts = [learner.robot_samples(i) for i in range(2)]
    wl, wr, x, y, Y, _ = (np.concatenate([p[j] for p in parts]) for j in range(6))
    X = fm.transform(wl, wr, x, y)
    grown = replace(fm, smoothing=fm.smoothing + 0.01 * Y.shape[0], smoothing_per_sample=0.0)
    ref = centralised_position_irls(X, Y, 8, grown.penalty())[ran - 1]
    np.testing.assert_allclose(learner.model.theta, ref.theta, rtol=0, atol=1e-9 * np.abs(ref.theta).max())
    fixed = centralised_position_irls(X, Y, 8, fm.penalty())[ran - 1]     # the fixed part alone differs
    assert np.abs(learner.model.theta - fixed.theta).max() > 1e-6 * np.abs(ref.theta).max()


def test_information_bytes_by_hand():
    import base64
    import struct

    from slip_estimator.information import PatchInformation
    info = PatchInformation(np.stack([np.eye(2)] * 3), np.zeros((3, 2)), 5)
    # F's upper triangles [1, 0, 1] x 3: mask 101101101 (two bytes), six doubles 1.0; a: all zero
    F = base64.b64encode(bytes([0b10110110, 0b10000000])).decode() + "." \
        + base64.b64encode(struct.pack("<6d", *[1.0] * 6)).decode()
    text = '{"contributors":[0],"key":1,"patches":{"3":{"F":"' + F + '","a":"AA==.","n":5,"p":2}}}'
    assert information_bytes({3: info}) == len(text)


def test_learning_fleet_swaps_after_the_update_step():
    cfg = load_config(None, {"robots": 2})
    plan = plan_from_config(cfg)
    sch = UpdateSchedule(14.0, 6.0, 0.02)                    # updates at steps 700 and 1000
    learner = PatchFleetLearner(plan.terrain, 2)
    seen = []

    def snap(lr):
        seen.append(sum(int(sm.buffer_sizes.sum()) for sm in lr.maps))
        return lr.scoring_function()
    run = simulate_learning_fleet(plan, learner, duration=22.0, schedule=sch, snapshot=snap)
    assert [u.step for u in run.updates] == [700, 1000]
    for r in run.results:
        assert np.all(r.pred_beta_l[:701] == 0.0) and np.any(r.pred_beta_l[701:] != 0.0)
    # the fit at step 700 used the samples of steps 0..700 the node's rules accept: a SlipMap fed
    # the recorded measured slip (seed eq. 11-16 of the same sensors) of those steps holds as many
    held = 0
    for r in run.results:
        sm = SlipMap(plan.terrain, FeatureMap.full(3), "robust", start_time=0.0)
        k = slice(0, 701)
        sm.add_samples(r.t[k], r.meas_x[k], r.meas_y[k], r.meas_wheel_l[k], r.meas_wheel_r[k],
                       r.beta_l[k], r.beta_r[k], r.alpha[k])
        held += int(sm.buffer_sizes.sum())
    assert seen[0] == held and 500 < held < 2 * 701
    # the prediction at step 701 is the step-700 model at the feedforward speeds
    r = run.results[0]
    model = run.updates[0].learner_state
    mx, my = r.meas_x[701], r.meas_y[701]
    want = model(np.array([r.ff_wheel_l[701]]), np.array([r.ff_wheel_r[701]]), np.array([mx]), np.array([my]))
    assert r.pred_beta_l[701] == pytest.approx(want[0, 0], abs=1e-15)


def test_a_frozen_learner_keeps_its_last_fit_and_files_every_sample():
    from slip_offline.learning_loop import FrozenLearner

    cfg = load_config(None, {"robots": 2})
    plan = plan_from_config(cfg)
    sch = UpdateSchedule(14.0, 6.0, 0.02)                    # updates at steps 700 and 1000
    learning = simulate_learning_fleet(plan, PatchFleetLearner(plan.terrain, 2), duration=22.0, schedule=sch)
    frozen_learner = FrozenLearner(PatchFleetLearner(plan.terrain, 2), 1)
    frozen = simulate_learning_fleet(plan, frozen_learner, duration=22.0, schedule=sch,
                                     snapshot=lambda lr: lr.scoring_function())
    assert [u.step for u in frozen.updates] == [700, 1000] and frozen.updates[1].details == {"frozen": True}
    for a, b in zip(learning.results, frozen.results, strict=True):
        assert np.array_equal(a.pred_beta_l[:1001], b.pred_beta_l[:1001])     # the same run to the second fit
        assert not np.array_equal(a.pred_beta_l[1001:], b.pred_beta_l[1001:])
    # after step 1000 the step-700 model still drives the robot, at the feedforward speeds
    r, model = frozen.results[0], frozen.updates[0].learner_state
    k = np.arange(1001, len(r))
    want = model(r.ff_wheel_l[k], r.ff_wheel_r[k], r.meas_x[k], r.meas_y[k])
    np.testing.assert_allclose(r.pred_beta_l[k], want[0], rtol=0, atol=1e-12)
    # the samples after the last fit are filed all the same
    assert sum(int(sm.buffer_sizes.sum()) for sm in frozen_learner.maps) > 1001
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="fits must be an integer >= 1"):
            FrozenLearner(PatchFleetLearner(plan.terrain, 2), bad)


def test_default_features_size():
    fm = default_features((-4.5, -4.5, 4.5, 4.5))
    assert fm.num_features == len(fm.global_terms) + len(fm.modulated) * fm.spatial.num_functions


def test_a_non_finite_sensor_value_is_a_non_finite_sample_only():
    from types import SimpleNamespace as M

    from slip_offline.learning_loop import OnlineLearningFleet
    learner = PatchFleetLearner(TerrainMap.seed_default(), 1, warmup_time=0.0)
    hooks = OnlineLearningFleet(learner, 1, [2], track_spacing=0.606, sprocket_radius=0.0856)
    for k, wl in enumerate((4.0, float("nan"), 4.1)):
        m = M(x=0.5, y=0.5, wheel_l=wl, wheel_r=6.0, vx=0.4, vy=0.01, yaw=0.0, yaw_rate=0.3)
        hooks.after_control(k, 1.0 + 0.02 * k, [m], None, None)
    assert learner.maps[0].rejected["non_finite"] == 1 and learner.maps[0].accepted == 2


def test_strategies_side_by_side_equal_their_own_runs():
    from slip_controller.predictors import NoCompensation
    from slip_offline.closed_loop import simulate_fleet

    plan = plan_from_config(load_config(None, {"robots": 2}))
    sch = UpdateSchedule(14.0, 6.0, 0.02)
    both = simulate_side_by_side(plan, {"none": [NoCompensation(), NoCompensation()],
                                        "irls": PatchFleetLearner(plan.terrain, 2),
                                        "position": PositionFleetLearner.for_extent(plan.terrain, 2)},
                                 duration=22.0, schedule=sch)
    alone = {"none": simulate_fleet(plan.trajectory, [NoCompensation(), NoCompensation()], 22.0,
                                    **fleet_kwargs(plan)),
             "irls": simulate_learning_fleet(plan, PatchFleetLearner(plan.terrain, 2), duration=22.0,
                                             schedule=sch).results,
             "position": simulate_learning_fleet(plan, PositionFleetLearner.for_extent(plan.terrain, 2),
                                                 duration=22.0, schedule=sch).results}
    assert [u.step for u in both["irls"].updates] == [700, 1000] and not both["none"].updates
    for name, runs in alone.items():
        for a, b in zip(runs, both[name].results, strict=True):
            for key in ("x", "y", "theta", "e_xy", "pred_beta_l", "pred_alpha", "cmd_wheel_r", "beta_l"):
                assert np.array_equal(getattr(a, key), getattr(b, key)), (name, key)
    assert np.any(both["position"].results[0].pred_alpha != 0.0)
    with pytest.raises(ValueError, match="3 predictors for 2 robots"):
        simulate_side_by_side(plan, {"none": [NoCompensation()] * 3})
