"""Position-aware slip map: the B-spline basis, the features, the penalty, and the fleet's global
fit equal to the centralised penalised fit on the pooled samples."""
import json

import numpy as np
import pytest

from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import next_round_inputs, robot_contribution
from slip_estimator.information import PatchInformation
from slip_estimator.position_map import (
    MODULATION_SETS,
    PositionFeatureMap,
    PositionSlipModel,
    SpatialBasis,
    centralised_position_irls,
    combine_penalised,
)

EXTENT = (-4.5, -4.5, 4.5, 4.5)


def test_basis_partition_of_unity_hats_and_clamping():
    rng = np.random.default_rng(0)
    xs, ys = rng.uniform(-6, 6, (2, 300))
    for degree in (1, 2, 3):
        b = SpatialBasis(EXTENT, 3, 4, degree)
        B = b.transform(xs, ys)
        assert B.shape == (300, (3 + degree) * (4 + degree))
        np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-12)
        assert np.all(B >= -1e-15)
    # the hat fast path is scipy's degree-1 design matrix
    from scipy.interpolate import BSpline
    h1 = SpatialBasis(EXTENT, 6, 6, 1)
    np.testing.assert_allclose(h1._axis(xs, -4.5, 4.5, 6),
                               BSpline.design_matrix(np.clip(xs, -4.5, 4.5), h1._knots(-4.5, 4.5, 6), 1).toarray(),
                               atol=1e-14)
    hats = SpatialBasis(EXTENT, 3, 3, 1)          # nodes every 3 m, 4 x 4 functions
    B = hats.transform([-4.5, -1.5, 0.0, 4.5], [-4.5, -4.5, 1.5, 4.5])
    assert B[0, 0] == pytest.approx(1.0) and B[1, 1] == pytest.approx(1.0)   # x fastest
    # (0, 1.5): halfway between x nodes 1 and 2, on y node 2 -> two halves
    assert B[2, 2 * 4 + 1] == pytest.approx(0.5) and B[2, 2 * 4 + 2] == pytest.approx(0.5)
    assert B[3, 15] == pytest.approx(1.0)
    np.testing.assert_array_equal(hats.transform([9.0], [-9.0]), hats.transform([4.5], [-4.5]))


def test_roughness_null_space_is_bilinear_and_by_hand_otherwise():
    b = SpatialBasis(EXTENT, 2, 3, 3)              # 6 x 5 coefficient grid (rows y, columns x)
    ry, rx = b.shape
    J, K = np.meshgrid(np.arange(ry), np.arange(rx), indexing="ij")
    R = b.roughness(2)
    for c in (np.ones_like(K), K, J, K * J):
        assert np.abs(R @ c.ravel().astype(float)).max() < 1e-12
    c = (K ** 2 + 3 * J ** 2).ravel().astype(float)
    # second differences: 2 along x in each row, 6 along y in each column
    expected = (rx - 2) * ry * 2 ** 2 + (ry - 2) * rx * 6 ** 2
    assert c @ R @ c == pytest.approx(expected)


def _fmap(mod="linear", smoothing=1.0, ridge=1e-6, nx=3):
    return PositionFeatureMap(FeatureMap.full(3), SpatialBasis(EXTENT, nx, nx, 3),
                              MODULATION_SETS[mod], smoothing, ridge)


def test_features_are_products_and_gradients_match_finite_differences():
    fm = _fmap("quadratic")
    rng = np.random.default_rng(1)
    wl, wr = rng.uniform(1, 10, (2, 40))
    x, y = rng.uniform(-4, 4, (2, 40))
    X = fm.transform(wl, wr, x, y)
    W = FeatureMap.full(3).transform(wl, wr)
    S = fm.spatial.transform(x, y)
    m = S.shape[1]
    assert X.shape == (40, 4 + 6 * m) == (40, fm.num_features)
    np.testing.assert_array_equal(X[:, :4], W[:, 6:])            # global: the cubic terms
    np.testing.assert_allclose(X[:, 4 + 2 * m:4 + 3 * m], W[:, [2]] * S)   # term 2 (zr) x basis
    gl, gr = fm.gradient_wheels(wl, wr, x, y)
    h = 1e-6
    np.testing.assert_allclose(gl, (fm.transform(wl + h, wr, x, y) - fm.transform(wl - h, wr, x, y)) / (2 * h),
                               atol=1e-7)
    np.testing.assert_allclose(gr, (fm.transform(wl, wr + h, x, y) - fm.transform(wl, wr - h, x, y)) / (2 * h),
                               atol=1e-7)
    plain = _fmap("none")
    np.testing.assert_array_equal(plain.transform(wl, wr, x, y), W)


def _synthetic(n, rng, outliers=0.05):
    """Slip whose turn-dependent part scales with a smooth 'friction' field of position."""
    wl, wr = rng.uniform(2, 10, (2, n))
    x, y = rng.uniform(-4.5, 4.5, (2, n))
    g = 1.0 + 0.4 * np.exp(-((x - 2) ** 2 + (y + 1) ** 2) / 6.0)
    turn = (wr - wl) / 10.0
    Y = np.stack([-0.02 * turn * g + 0.001 * wl, 0.025 * turn * g, -0.08 * turn * g * (1 + 0.2 * turn)], axis=1)
    Y = Y + rng.normal(0, 0.002, Y.shape)
    bad = rng.random(n) < outliers
    Y[bad] += rng.normal(0, 0.2, (bad.sum(), 3))
    return wl, wr, x, y, Y


def test_fleet_rounds_equal_the_centralised_penalised_fit():
    rng = np.random.default_rng(2)
    fm = _fmap("linear", smoothing=3.0)
    wl, wr, x, y, Y = _synthetic(6000, rng)
    X = fm.transform(wl, wr, x, y)
    pen = fm.penalty()
    cuts = [0, 400, 2500, 2600, 4100, 6000]               # five robots, very unequal shares
    parts = [(X[a:b], Y[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    central = centralised_position_irls(X, Y, 8, pen)
    prev = None
    for rnd in range(8):
        theta, scale = next_round_inputs(prev)
        contribs = [robot_contribution(Xi, Yi, theta, scale) for Xi, Yi in parts]
        prev = combine_penalised(contribs, pen)
        ref = central[rnd]
        assert prev.theta is not None and ref.theta is not None
        tol = 1e-9 * np.abs(ref.theta).max()
        np.testing.assert_allclose(prev.theta, ref.theta, rtol=0, atol=tol)
        if ref.scale is not None:
            np.testing.assert_array_equal(prev.scale, ref.scale)   # integer histograms: exact
    # the alternative of each robot adding Pen / n is the same sum when all n contribute
    theta, scale = next_round_inputs(central[6])
    shared = []
    for Xi, Yi in parts:
        c = robot_contribution(Xi, Yi, theta, scale)
        shared.append(PatchInformation(c.F + pen[None] / len(parts), c.a, c.num_samples, c.histogram))
    alt = combine_penalised(shared, np.zeros_like(pen))
    np.testing.assert_allclose(alt.theta, central[7].theta, rtol=0, atol=1e-9 * np.abs(central[7].theta).max())
    # and the penalised solve is an independent linear solve of (X'WX + Pen) theta = X'Wy
    w = np.ones(X.shape[0])
    th = np.linalg.solve(X.T @ X + pen, X.T @ Y[:, 2])
    np.testing.assert_allclose(central[0].theta[2], th, rtol=1e-8, atol=1e-10)
    assert central[0].scale is None and central[1].scale is not None and w.size


def test_penalty_makes_regions_without_data_well_posed_and_smooth():
    rng = np.random.default_rng(3)
    wl, wr, x, y, Y = _synthetic(4000, rng, outliers=0.0)
    keep = x < 0                                        # the east half of the map has no data
    for smoothing, ok in ((0.0, False), (1.0, True)):
        fm = _fmap("linear", smoothing=smoothing, ridge=0.0)
        X = fm.transform(wl[keep], wr[keep], x[keep], y[keep])
        g = centralised_position_irls(X, Y[keep], 1, fm.penalty())[0]
        assert (g.theta is not None) == ok
    # smooth continuation: the fitted field of the turn term varies little across the empty half
    fm = _fmap("linear", smoothing=1.0)
    X = fm.transform(wl[keep], wr[keep], x[keep], y[keep])
    theta = centralised_position_irls(X, Y[keep], 4, fm.penalty())[-1].theta
    model = PositionSlipModel(theta, fm, np.array([[2.0, 10.0], [2.0, 10.0]]))
    east = model.predict(4.0, 8.0, np.linspace(1, 4.5, 8), np.zeros(8))
    assert np.all(np.isfinite(east)) and np.ptp(east[2]) < 0.05


def test_recovers_a_position_dependent_slip():
    rng = np.random.default_rng(4)
    fm = _fmap("linear", smoothing=0.3, nx=4)
    wl, wr, x, y, Y = _synthetic(20000, rng)
    X = fm.transform(wl, wr, x, y)
    theta = centralised_position_irls(X, Y, 8, fm.penalty())[-1].theta
    model = PositionSlipModel(theta, fm, np.array([[2.0, 10.0], [2.0, 10.0]]))
    t_wl, t_wr, t_x, t_y, _ = _synthetic(3000, np.random.default_rng(5), outliers=0.0)
    g = 1.0 + 0.4 * np.exp(-((t_x - 2) ** 2 + (t_y + 1) ** 2) / 6.0)
    turn = (t_wr - t_wl) / 10.0
    truth = np.stack([-0.02 * turn * g + 0.001 * t_wl, 0.025 * turn * g, -0.08 * turn * g * (1 + 0.2 * turn)])
    pred = model.predict(t_wl, t_wr, t_x, t_y)
    for k in range(3):
        r2 = 1 - np.sum((pred[k] - truth[k]) ** 2) / np.sum((truth[k] - truth[k].mean()) ** 2)
        assert r2 > 0.99, (k, r2)
    # a wheel-only model cannot represent the position dependence as well
    plain = _fmap("none")
    th0 = centralised_position_irls(plain.transform(wl, wr, x, y), Y, 8, plain.penalty())[-1].theta
    p0 = (plain.transform(t_wl, t_wr, t_x, t_y) @ th0.T).T
    for k in range(3):   # its error is several times the position-aware model's
        assert np.sum((p0[k] - truth[k]) ** 2) > 4 * np.sum((pred[k] - truth[k]) ** 2), k


def test_point_prediction_equals_the_vectorised_one_on_hats_and_splines():
    """The controller's one-point call (plain floats on hats) agrees with predict / alpha_rate to
    rounding: inside and outside the input range and the extent, on grid lines and at the edges."""
    rng = np.random.default_rng(11)
    ext = EXTENT
    for degree, mod in ((1, "linear"), (1, "quadratic"), (3, "linear")):
        fm = PositionFeatureMap(FeatureMap.full(3), SpatialBasis(ext, 5, 4, degree), MODULATION_SETS[mod])
        model = PositionSlipModel(rng.normal(0, 0.05, (3, fm.num_features)), fm,
                                  np.array([[2.0, 9.0], [3.0, 8.0]]), output_limit=0.4)
        h = (ext[2] - ext[0]) / 5
        points = [(5.0, 6.0, ext[0] + 2 * h, 0.0, 1.0, -2.0), (12.0, 1.0, ext[2], ext[3], 2.0, 0.5),
                  (4.0, 4.0, ext[0] - 3.0, ext[3] + 1.0, 0.0, 0.0), (9.0, 8.0, ext[0], ext[1], 0.0, -1.5)]
        points += [tuple(v) for v in np.column_stack([rng.uniform(0, 11, (2, 200)).T,
                                                      rng.uniform(-7, 7, (2, 200)).T,
                                                      rng.normal(0, 3, (2, 200)).T])]
        for args in points:
            out, rate = model.predict_with_rate(*args)
            np.testing.assert_allclose(out, model.predict(*args[:4])[:, 0], rtol=1e-12, atol=1e-15)
            assert rate == pytest.approx(float(model.alpha_rate(*args)[0]), rel=1e-11, abs=1e-14), (degree, args)
        assert ("_point" in model.__dict__) == (degree == 1)     # hats took the plain-float path
        with pytest.raises(ValueError, match="finite"):
            model.predict_with_rate(5.0, float("nan"), 0.0, 0.0, 0.0, 0.0)


def test_model_clipping_rates_and_round_trip():
    fm = _fmap("linear")
    rng = np.random.default_rng(6)
    theta = rng.normal(0, 0.01, (3, fm.num_features))
    model = PositionSlipModel(theta, fm, np.array([[2.0, 9.0], [3.0, 8.0]]))
    a = model.predict(12.0, 1.0, 0.3, -0.2)
    b = model.predict(9.0, 3.0, 0.3, -0.2)
    np.testing.assert_array_equal(a, b)                     # wheel inputs clipped to the range
    np.testing.assert_array_equal(model.predict(5, 5, 30.0, 0.0), model.predict(5, 5, 4.5, 0.0))
    h = 1e-6
    rate = model.alpha_rate(5.0, 6.0, 1.0, 1.0, 2.0, -1.0)
    fd = (model.predict(5 + 2 * h, 6 - h, 1, 1)[2] - model.predict(5 - 2 * h, 6 + h, 1, 1)[2]) / (2 * h)
    assert rate[0] == pytest.approx(fd[0], rel=1e-5)
    assert model.alpha_rate(12.0, 6.0, 1.0, 1.0, 2.0, 0.0)[0] == 0.0   # clipped input: no rate
    for args in ((5.0, 6.0, 1.0, 1.0, 2.0, -1.0), (12.0, 6.0, -3.0, 9.0, 2.0, 0.5), (4.0, 4.0, 0.0, 0.0, 0.0, 0.0)):
        out, r = model.predict_with_rate(*args)
        np.testing.assert_allclose(out, model.predict(*args[:4])[:, 0], rtol=1e-13, atol=1e-16)
        assert r == pytest.approx(float(model.alpha_rate(*args)[0]), rel=1e-12, abs=1e-16)
    again = PositionSlipModel.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(again.predict(4, 7, -1, 2), model.predict(4, 7, -1, 2))
    with pytest.raises(ValueError, match="theta"):
        PositionSlipModel(theta[:, 1:], fm, np.array([[2.0, 9.0], [3.0, 8.0]]))
    with pytest.raises(ValueError, match="modulated"):
        PositionFeatureMap(FeatureMap.full(3), fm.spatial, (10,))


def test_a_penalty_per_output_solves_each_output_with_its_own():
    """(3, P, P): output k is solved with penalty k, the same as a shared penalty of that size."""
    rng = np.random.default_rng(5)
    wl, wr, x, y, Y = _synthetic(3000, rng)
    fm_soft, fm_stiff = _fmap("linear", smoothing=0.1), _fmap("linear", smoothing=10.0)
    X = fm_soft.transform(wl, wr, x, y)
    per_output = np.stack([fm_stiff.penalty(), fm_stiff.penalty(), fm_soft.penalty()])
    mixed = centralised_position_irls(X, Y, 1, per_output)[0].theta
    stiff = centralised_position_irls(X, Y, 1, fm_stiff.penalty())[0].theta
    soft = centralised_position_irls(X, Y, 1, fm_soft.penalty())[0].theta
    np.testing.assert_array_equal(mixed[:2], stiff[:2])
    np.testing.assert_array_equal(mixed[2], soft[2])
    assert not np.allclose(stiff[2], soft[2])          # the two penalties do differ
    with pytest.raises(ValueError, match="one per output"):
        centralised_position_irls(X, Y, 1, per_output[:2])
