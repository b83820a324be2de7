"""Position-aware node plumbing, pure parts: the terrain parameters of a field, the position-aware map in
messages, the penalised consensus combine."""
from __future__ import annotations

import json

import numpy as np
import pytest

from slip_bringup.fleet_config import load_config, make_plan, robot_parameters
from slip_common.params import ParameterValidationError
from slip_common.shared_params import terrain_from, terrain_parameters, world_terrain_from
from slip_consensus.fleet_round import solve_sums
from slip_consensus.token_codec import RoundSums
from slip_domain.friction_field import GaussianBumpField
from slip_domain.terrain import TerrainMap
from slip_estimator.fleet_irls import robot_contribution
from slip_estimator.information import LocalInformation
from slip_estimator.msg_conversions import (
    local_information_to_msg,
    msg_to_local_information,
    msg_to_patch_models,
    patch_models_to_msg,
)
from slip_estimator.params import ESTIMATOR_PARAMS, position_features
from slip_estimator.position_map import PositionFeatureMap, centralised_position_irls
from slip_estimator.slip_map import PatchModel

EXTENT = (-4.5, -4.5, 4.5, 4.5)
FIELD = {"terrain.kind": "gaussian_bumps", "terrain.extent": list(EXTENT), "terrain.base": 0.1,
         "terrain.bumps": [[1.0, 0.0, 1.5, 0.04]]}


def _features(nx: int = 3) -> PositionFeatureMap:
    values = {p.name: p.default for p in ESTIMATOR_PARAMS}
    values.update({"spatial_nx": nx, "spatial_ny": nx, "instantaneous_model": True})
    return position_features(values, EXTENT)


def test_a_field_config_reaches_the_nodes_and_the_patch_spelling_stays():
    plan = make_plan(load_config(None, FIELD))
    assert isinstance(plan.terrain, GaussianBumpField)
    params = robot_parameters(plan, 0)
    field = world_terrain_from(params["simulator"])
    pts = np.array([[1.0, 0.0], [-3.0, 2.0], [4.0, -4.0]])
    np.testing.assert_allclose(field.friction_at(pts[:, 0], pts[:, 1]), 0.1 + 0.04 * np.exp(
        -((pts[:, 0] - 1.0) ** 2 + pts[:, 1] ** 2) / (2 * 1.5 ** 2)), rtol=1e-12)
    layout = terrain_from(params["estimator"])              # what a per-patch estimator is told
    assert (layout.rows, layout.cols, layout.patch_size) == (3, 3, 3.0)
    assert params["estimator"]["map_model"] == "per_patch"
    seed = make_plan(load_config(None, {}))
    assert isinstance(seed.terrain, TerrainMap) and terrain_parameters(seed.terrain)["terrain_field"] == ""
    assert isinstance(world_terrain_from(robot_parameters(seed, 0)["simulator"]), TerrainMap)
    pos = robot_parameters(make_plan(load_config(None, {"strategy": "irls_position"})), 1)["estimator"]
    assert pos["map_model"] == "position" and pos["wait_for_controller"]
    with pytest.raises(ParameterValidationError, match="terrain_field"):
        world_terrain_from({**params["simulator"], "terrain_field": "{not json"})
    with pytest.raises(ValueError, match="terrain.base"):
        make_plan(load_config(None, {**FIELD, "terrain.base": None}))


def test_position_map_in_messages_round_trips_and_is_bounded():
    f = _features()
    rng = np.random.default_rng(3)
    wl, wr = rng.uniform(2, 9, 300), rng.uniform(2, 9, 300)
    x, y = rng.uniform(-4, 4, 300), rng.uniform(-4, 4, 300)
    Y = rng.normal(size=(300, 3)) * 0.01
    c = robot_contribution(f.transform(wl, wr, x, y), Y, input_range=np.array([[2, 9], [2, 9.0]]))
    msg = local_information_to_msg(LocalInformation(1, 4, {0: c}), f, 2)
    assert msg.feature_set == "full" and json.loads(msg.spatial_map)["num_features"] == f.num_features
    info, f2, it = msg_to_local_information(msg)
    assert f2 == f and it == 2
    np.testing.assert_allclose(info.patches[0].F, c.F, rtol=0, atol=1e-12 * np.abs(c.F).max())
    theta = rng.normal(size=(3, f.num_features))
    out = patch_models_to_msg({0: PatchModel(0, theta, f, np.array([[2, 9], [2, 9.0]]), 300)}, f, robot=0,
                              round_id=1, update=1, irls_iteration=0, contributors=[0], skipped=[])
    back = msg_to_patch_models(out)
    assert back[0].feature_map == f
    np.testing.assert_array_equal(back[0].theta, theta)
    msg.degree = 2                 # the wheel fields must agree with the spatial map's
    with pytest.raises(ValueError, match="differ"):
        msg_to_local_information(msg)
    msg.degree = 3
    msg.spatial_map = "[1, 2"
    with pytest.raises(ValueError, match="spatial_map"):
        msg_to_local_information(msg)


def _ring_sum(est):
    """The ring's sum of the contributions, in robot order."""
    total = RoundSums.of(est[0])
    for r in sorted(est)[1:]:
        total = total.plus(est[r])
    return total


def test_the_round_solve_adds_the_penalty_once_and_equals_the_pooled_fit():
    f = _features()
    pen = f.penalty()
    rng = np.random.default_rng(7)
    parts = []
    for n in (400, 900, 650):
        wl, wr = rng.uniform(1, 10, n), rng.uniform(1, 10, n)
        x, y = rng.uniform(-4.5, 4.5, n), rng.uniform(-4.5, 4.5, n)
        Y = np.stack([0.02 * np.sin(x) + 0.01 * wl / 10, 0.015 * np.cos(y), 0.05 * (wr - wl) / 10], axis=1)
        Y = Y + rng.standard_t(3, size=Y.shape) * 0.002
        parts.append((f.transform(wl, wr, x, y), Y))
    X = np.vstack([p[0] for p in parts])
    Yall = np.vstack([p[1] for p in parts])
    ref = centralised_position_irls(X, Yall, 1, pen)[0].theta
    est = {r: LocalInformation(r, 1, {0: robot_contribution(Xr, Yr, input_range=np.array([[1, 10], [1, 10.0]]))})
           for r, (Xr, Yr) in enumerate(parts)}
    got = solve_sums(_ring_sum(est), penalty=pen).patches[0].theta
    assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9
    unpenalised = solve_sums(_ring_sum(est)).patches[0].theta
    assert np.max(np.abs(unpenalised - ref)) / np.max(np.abs(ref)) > 1e-4   # the prior matters


def test_a_prior_that_grows_with_the_samples_is_exact_in_the_ring():
    """smoothing_per_sample: the solver adds lambda = smoothing + c n for the n samples of the sum
    (the pooled count), so the ring's model is still the centralised fit with that prior, and a
    sum of fewer samples gets less of it."""
    from dataclasses import replace

    f = replace(_features(), smoothing_per_sample=0.01)
    rng = np.random.default_rng(8)
    parts = []
    for n in (500, 300):
        wl, wr = rng.uniform(1, 10, n), rng.uniform(1, 10, n)
        x, y = rng.uniform(-4.5, 4.5, n), rng.uniform(-4.5, 4.5, n)
        Y = np.stack([0.02 * np.sin(x), 0.015 * np.cos(y), 0.05 * (wr - wl) / 10], axis=1)
        parts.append((f.transform(wl, wr, x, y), Y + rng.normal(0, 0.002, Y.shape)))
    X, Yall = np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])
    ref = centralised_position_irls(X, Yall, 1, f.penalty)[0].theta
    fixed = replace(f, smoothing=f.smoothing + 0.01 * 800, smoothing_per_sample=0.0)
    assert np.array_equal(ref, centralised_position_irls(X, Yall, 1, fixed.penalty())[0].theta)
    est = {r: LocalInformation(r, 1, {0: robot_contribution(Xr, Yr, input_range=np.array([[1, 10], [1, 10.0]]))})
           for r, (Xr, Yr) in enumerate(parts)}
    got = solve_sums(_ring_sum(est), penalty=f.penalty).patches[0].theta
    assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9
    one = solve_sums(_ring_sum({0: est[0]}), penalty=f.penalty).patches[0].theta
    alone = centralised_position_irls(parts[0][0], parts[0][1], 1, replace(f, smoothing=f.smoothing + 5.0,
                                                                          smoothing_per_sample=0.0).penalty())
    assert np.max(np.abs(one - alone[0].theta)) / np.max(np.abs(one)) < 1e-9
    # carried in the features' dict (the consensus node solves with what the estimator sent)
    assert PositionFeatureMap.from_dict(f.to_dict()) == f
    assert "smoothing_per_sample" not in replace(f, smoothing_per_sample=0.0).to_dict()


def _nested(nx: int = 3):
    from slip_estimator.params import estimator_features
    values = {p.name: p.default for p in ESTIMATOR_PARAMS}
    values.update({"spatial_nx": nx, "spatial_ny": nx, "instantaneous_model": True})
    return estimator_features(values, EXTENT)


def test_instantaneous_model_in_messages_round_trips_and_is_checked():
    from slip_estimator.instantaneous import InstantaneousFeatureMap
    from slip_estimator.msg_conversions import msg_to_instantaneous_model

    fi = _nested()
    assert isinstance(fi, InstantaneousFeatureMap) and fi.taus == (0.05, 0.1, 0.25, 0.5, 1.0, 2.0)
    rng = np.random.default_rng(5)
    n = 300
    wl, wr = rng.uniform(2, 9, n), rng.uniform(2, 9, n)
    x, y = rng.uniform(-4, 4, n), rng.uniform(-4, 4, n)
    X = fi.transform(wl, wr, x, y, rng.normal(size=(n, fi.num_history_terms)))
    c = robot_contribution(X, rng.normal(size=(n, 3)) * 0.01, input_range=np.array([[2, 9], [2, 9.0]]))
    info, f2, _ = msg_to_local_information(local_information_to_msg(LocalInformation(1, 4, {0: c}), fi, 0))
    assert f2 == fi and info.patches[0].num_features == fi.num_features
    theta, inst = rng.normal(size=(3, fi.num_map_features)), rng.normal(size=(3, fi.num_features))
    out = patch_models_to_msg({0: PatchModel(0, theta, fi.map, np.array([[2, 9], [2, 9.0]]), n)}, fi.map,
                              robot=0, round_id=1, update=1, irls_iteration=0, contributors=[0], skipped=[],
                              instantaneous=(fi, inst))
    assert msg_to_patch_models(out)[0].feature_map == fi.map      # what the controller reads: the map
    model = msg_to_instantaneous_model(out)
    assert model.features == fi and model.num_samples == n
    np.testing.assert_array_equal(model.theta, inst)
    np.testing.assert_array_equal(model.input_range, [[2, 9], [2, 9]])
    out.instantaneous_coefficients = list(out.instantaneous_coefficients)[:-1]
    with pytest.raises(ValueError, match="instantaneous_coefficients"):
        msg_to_instantaneous_model(out)
    out.instantaneous_map = "{"
    with pytest.raises(ValueError, match="instantaneous_map"):
        msg_to_instantaneous_model(out)
    out.instantaneous_map = ""
    assert msg_to_instantaneous_model(out) is None


def test_the_round_solve_gives_the_map_and_the_instantaneous_model_from_one_sum():
    from slip_estimator.instantaneous import centralised_nested_irls

    fi = _nested()
    P = fi.num_map_features
    rng = np.random.default_rng(8)
    parts = []
    for n in (500, 800):
        wl, wr = rng.uniform(1, 10, n), rng.uniform(1, 10, n)
        x, y = rng.uniform(-4.5, 4.5, n), rng.uniform(-4.5, 4.5, n)
        H = rng.normal(size=(n, fi.num_history_terms)) * 0.3
        Y = np.stack([0.02 * np.sin(x) + 0.03 * H[:, 1], 0.015 * np.cos(y), 0.05 * (wr - wl) / 10], axis=1)
        parts.append((fi.transform(wl, wr, x, y, H), Y + rng.normal(size=Y.shape) * 0.002))
    X, Yall = np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])
    ref = centralised_nested_irls(X, Yall, 1, fi)[0]
    est = {r: LocalInformation(r, 1, {0: robot_contribution(Xr, Yr, input_range=np.array([[1, 10], [1, 10.0]]))})
           for r, (Xr, Yr) in enumerate(parts)}
    g = solve_sums(_ring_sum(est), nested=fi).patches[0]
    for got, want in ((g.theta, ref.theta), (g.instantaneous, ref.instantaneous)):
        assert np.max(np.abs(got - want)) / np.max(np.abs(want)) < 1e-9
    assert g.theta.shape == (3, P) and g.num_samples == 1300
    assert abs(g.instantaneous[0, P + 1] - 0.03) < 0.005        # the history term it was given
    with pytest.raises(ValueError, match="no penalty"):
        solve_sums(_ring_sum(est), penalty=fi.penalty(), nested=fi)
