"""The model of the instantaneous slip beside the position-aware map: the wheel-history
filter, the nested information (the map is its leading block, unchanged), the fleet's sums equal
to the centralised fit, and a transient the map cannot represent and the model can."""
import json

import numpy as np
import pytest

from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import robot_contribution
from slip_estimator.instantaneous import (
    DEFAULT_HISTORY_TAUS,
    InstantaneousFeatureMap,
    InstantaneousSlipModel,
    WheelHistory,
    centralised_nested_irls,
    combine_nested,
    features_from_dict,
)
from slip_estimator.position_map import PositionFeatureMap, SpatialBasis, centralised_position_irls, combine_penalised

EXTENT = (-4.5, -4.5, 4.5, 4.5)


def _map() -> PositionFeatureMap:
    return PositionFeatureMap(FeatureMap.full(3, (0.0, 11.0)), SpatialBasis(EXTENT, 3, 3, 1), (0, 1, 2), 1.0)


def _run(n: int, rng: np.random.Generator, taus=DEFAULT_HISTORY_TAUS, dt: float = 0.02):
    """A drive whose beta_l has a transient: the slip of a wheel change decays over tau = 0.5 s,
    which no function of the present wheel speeds and position represents."""
    t = dt * np.arange(n)
    wl = 5.0 + 2.0 * np.sin(1.3 * t) + 0.6 * np.sign(np.sin(0.7 * t))        # steps: transients
    wr = 6.0 + 2.0 * np.cos(0.9 * t)
    x, y = 4.0 * np.cos(0.05 * t), 4.0 * np.sin(0.05 * t)
    lag = np.empty(n)
    lag[0] = wl[0]
    for k in range(1, n):
        lag[k] = lag[k - 1] + dt / 0.5 * (wl[k] - lag[k - 1])
    Y = np.stack([0.002 * wl + 0.02 * (wl - lag), 0.003 * wr, 0.01 * (wl - wr) * (1 + 0.1 * x)], axis=1)
    Y = Y + rng.normal(0, 0.001, Y.shape)
    H = WheelHistory(taus).steps(t, wl, wr)
    return t, x, y, wl, wr, H, Y


def test_wheel_history_is_a_causal_high_pass():
    h = WheelHistory((0.1, 1.0))
    assert h.step(0.0, 3.0, 4.0) == (0.0, 0.0, 0.0, 0.0)               # starts at the first speeds
    out = h.step(0.02, 4.0, 4.0)                                        # a step of 1 rad/s on the left
    assert out == pytest.approx((1.0 - 0.2, 1.0 - 0.02, 0.0, 0.0))
    assert all(np.isnan(h.step(0.04, float("nan"), 4.0)))              # skipped, state kept
    assert h.step(0.04, 4.0, 4.0)[0] == pytest.approx(0.8 * 0.8)        # decays by 1 - dt / tau per step
    assert h.step(0.04, 4.0, 4.0)[0] == pytest.approx(0.8 * 0.8)        # no time passed: no change
    assert h.step(10.0, 4.0, 4.0) == pytest.approx((0.0,) * 4)          # a long gap: a <= 1, settled
    many = WheelHistory((0.1, 1.0)).steps([0.0, 0.02], [3.0, 4.0], [4.0, 4.0])
    assert many.shape == (2, 4) and many[1] == pytest.approx(out)
    for bad in ((), (0.0,), (float("inf"),), (-1.0,)):
        with pytest.raises(ValueError, match="time constants"):
            WheelHistory(bad)


def test_features_penalty_and_dict_round_trip():
    fi = InstantaneousFeatureMap(_map(), (0.1, 0.5, 2.0))
    P = fi.num_map_features
    assert fi.num_features == P + 6 and fi.wheel is fi.map.wheel
    assert InstantaneousFeatureMap(_map()).num_history_terms == 2 * len(DEFAULT_HISTORY_TAUS)
    pen = fi.penalty()
    np.testing.assert_array_equal(pen[:P, :P], fi.map.penalty())
    np.testing.assert_array_equal(pen[P:, P:], fi.ridge * np.eye(6))
    assert not pen[:P, P:].any()
    back = features_from_dict(json.loads(json.dumps(fi.to_dict())))
    assert back == fi and isinstance(features_from_dict(fi.map.to_dict()), PositionFeatureMap)
    X = fi.transform([5.0, 6.0], [6.0, 5.0], [0.0, 1.0], [0.0, -1.0], np.ones((2, 6)))
    np.testing.assert_array_equal(X[:, :P], fi.map.transform([5.0, 6.0], [6.0, 5.0], [0.0, 1.0], [0.0, -1.0]))
    with pytest.raises(ValueError, match="rows"):
        fi.transform([5.0], [6.0], [0.0], [0.0], np.ones((2, 6)))
    with pytest.raises(ValueError, match="6 columns"):
        fi.transform([5.0, 6.0], [6.0, 5.0], [0.0, 1.0], [0.0, -1.0], np.ones((1, 12)))
    bad = fi.to_dict()
    bad["num_features"] = 3
    with pytest.raises(ValueError, match="P = 3"):
        features_from_dict(bad)
    with pytest.raises(ValueError, match="JSON object"):
        features_from_dict([1, 2])


def test_the_map_is_the_leading_block_and_the_fleet_equals_the_centralised_fit():
    rng = np.random.default_rng(3)
    fi = InstantaneousFeatureMap(_map())
    P = fi.num_map_features
    robots = [_run(1500, rng) for _ in range(3)]
    Xs = [fi.transform(wl, wr, x, y, H) for _, x, y, wl, wr, H, _ in robots]
    Ys = [r[-1] for r in robots]
    # the fleet's rounds: each robot weighs its samples against the map of the round before
    prev = None
    for _ in range(6):
        theta, scale = (None, None) if prev is None else (prev.theta, prev.scale)
        prev = combine_nested([robot_contribution(X, Y, theta, scale) for X, Y in zip(Xs, Ys)], fi)
    X, Y = np.vstack(Xs), np.vstack(Ys)
    ref = centralised_nested_irls(X, Y, 6, fi)[-1]
    np.testing.assert_allclose(prev.theta, ref.theta, rtol=0, atol=1e-9 * np.abs(ref.theta).max())
    # the history terms of different tau are nearly collinear on a smooth drive, so rounding moves
    # their coefficients along the collinear direction: compare what the model predicts
    want = X @ ref.instantaneous.T
    np.testing.assert_allclose(X @ prev.instantaneous.T, want, rtol=0, atol=1e-9 * np.abs(want).max())
    # the map is what the map's own rounds give, without the history columns
    alone = centralised_position_irls(X[:, :P], Y, 6, fi.map.penalty())[-1]
    np.testing.assert_allclose(ref.theta, alone.theta, rtol=0, atol=1e-9 * np.abs(alone.theta).max())
    np.testing.assert_array_equal(ref.scale, alone.scale)
    assert ref.info.num_features == P and ref.instantaneous.shape == (3, fi.num_features)
    one = combine_penalised([robot_contribution(X[:, :P], Y, alone.theta, alone.scale)], fi.map.penalty())
    np.testing.assert_allclose(one.info.F, combine_nested([robot_contribution(X, Y, alone.theta, alone.scale)],
                                                          fi).info.F, rtol=1e-12)
    with pytest.raises(ValueError, match="more columns"):
        robot_contribution(X[:, :5], Y, alone.theta, alone.scale)


def test_the_instantaneous_model_represents_the_transient_the_map_averages():
    rng = np.random.default_rng(4)
    fi = InstantaneousFeatureMap(_map())
    t, x, y, wl, wr, H, Y = _run(6000, rng)
    g = centralised_nested_irls(fi.transform(wl, wr, x, y, H), Y, 6, fi)[-1]
    rng_in = np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]])
    model = InstantaneousSlipModel(g.instantaneous, fi, rng_in, len(t))
    t2, x2, y2, wl2, wr2, H2, Y2 = _run(3000, np.random.default_rng(5))
    truth = Y2[:, 0]

    def r2(pred):
        return 1 - np.sum((truth - pred) ** 2) / np.sum((truth - truth.mean()) ** 2)
    inst = model.predict(wl2, wr2, x2, y2, H2)[0]
    only_map = (fi.map.transform(np.clip(wl2, *rng_in[0]), np.clip(wr2, *rng_in[1]), x2, y2) @ g.theta.T)[:, 0]
    assert r2(inst) > 0.97 > r2(only_map) + 0.1
    with pytest.raises(ValueError, match="theta must be"):
        InstantaneousSlipModel(g.theta, fi, rng_in)
