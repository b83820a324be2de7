"""Feature maps: compared against monomials written out by hand and finite differences."""
import json

import numpy as np
import pytest

from slip_estimator.features import FeatureMap


def _speeds(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 11.0, n), rng.uniform(0.0, 11.0, n)


def test_seed_features_are_algorithm_1_columns():
    wl, wr = _speeds()
    X = FeatureMap.seed().transform(wl, wr)
    expected = np.column_stack([np.ones_like(wl), wl, wr, wl**2, wr**2, wl**3, wr**3])
    np.testing.assert_allclose(X, expected, rtol=1e-14, atol=0)
    assert FeatureMap.seed().num_features == 7


def test_full_cubic_has_cross_terms_on_fixed_scaled_inputs():
    wl, wr = _speeds()
    fm = FeatureMap.full(3, wheel_range=(0.0, 11.0))
    zl, zr = (wl - 5.5) / 5.5, (wr - 5.5) / 5.5
    expected = np.column_stack([np.ones_like(zl), zl, zr, zl**2, zl * zr, zr**2,
                                zl**3, zl**2 * zr, zl * zr**2, zr**3])
    np.testing.assert_allclose(fm.transform(wl, wr), expected, rtol=1e-13, atol=1e-15)
    assert fm.num_features == 10 and FeatureMap.full(2).num_features == 6
    assert fm.feature_names[4] == "zl*zr"


def test_scaling_is_not_data_dependent():
    wl, wr = _speeds(20)
    fm = FeatureMap.full(3)
    X_all = fm.transform(wl, wr)
    X_one = fm.transform(wl[3], wr[3])
    np.testing.assert_array_equal(X_all[3], X_one[0])


@pytest.mark.parametrize("fm", [FeatureMap.seed(), FeatureMap.full(3),
                                FeatureMap.full(4, (1.0, 9.0))])
def test_gradient_matches_central_differences(fm):
    wl, wr = _speeds(30, seed=2)
    h = 1e-5
    gl, gr = fm.gradient(wl, wr)
    fd_l = (fm.transform(wl + h, wr) - fm.transform(wl - h, wr)) / (2 * h)
    fd_r = (fm.transform(wl, wr + h) - fm.transform(wl, wr - h)) / (2 * h)
    np.testing.assert_allclose(gl, fd_l, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(gr, fd_r, rtol=1e-6, atol=1e-6)


def test_dict_round_trip_through_json():
    fm = FeatureMap.full(3, (0.5, 10.5))
    back = FeatureMap.from_dict(json.loads(json.dumps(fm.to_dict())))
    assert back == fm
    wl, wr = _speeds(5)
    np.testing.assert_array_equal(back.transform(wl, wr), fm.transform(wl, wr))
    assert FeatureMap.from_dict(FeatureMap.seed().to_dict()) == FeatureMap.seed()


def test_bad_input_raises():
    fm = FeatureMap.full(3)
    with pytest.raises(ValueError):
        fm.transform([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        fm.transform([1.0, np.nan], [1.0, 2.0])
    with pytest.raises(ValueError):
        FeatureMap("cubic", 3)
    with pytest.raises(ValueError):
        FeatureMap.full(3, (5.0, 5.0))
    bad = fm.to_dict()
    bad["num_features"] = 7
    with pytest.raises(ValueError):
        FeatureMap.from_dict(bad)
    with pytest.raises(ValueError):
        FeatureMap.from_dict({"kind": "full"})
