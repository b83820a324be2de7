"""Local IRLS: seed Algorithm 1 against a dense kron(I3, X) implementation, robust fits against
known coefficients, OLS and the Huber estimating equations written out here."""
import numpy as np
import pytest

from slip_estimator.features import FeatureMap
from slip_estimator.information import PatchInformation
from slip_estimator.irls import (
    condition_numbers,
    fit_irls,
    information,
    mad_scale,
    row_blocks,
    solve_information,
    weights_for,
)

FM = FeatureMap.full(3)


def _problem(n, seed=0, noise=0.01, outlier_frac=0.0, fm=FM):
    rng = np.random.default_rng(seed)
    wl = rng.uniform(1.0, 10.5, n)
    wr = rng.uniform(1.0, 10.5, n)
    X = fm.transform(wl, wr)
    theta = rng.normal(0.0, 0.05, (3, fm.num_features))
    Y = X @ theta.T + rng.normal(0.0, noise, (n, 3))
    bad = rng.random((n, 3)) < outlier_frac
    Y[bad] += rng.uniform(0.3, 1.0, bad.sum())       # one-sided gross errors: biases OLS
    return X, Y, theta


def _dense_algorithm_1(X, Y, iterations):
    """Seed Algorithm 1 literally: X_exp = kron(I3, X), W = blockdiag(W_l, W_r, W_alpha)."""
    n = X.shape[0]
    X_exp = np.kron(np.eye(3), X)
    y = Y.T.reshape(-1)                               # [beta_l; beta_r; alpha]
    W = np.eye(3 * n)
    for _ in range(iterations):
        F0 = X_exp.T @ W @ X_exp
        a0 = X_exp.T @ W @ y
        theta = np.linalg.solve(F0, a0)
        res = (y - X_exp @ theta).reshape(3, n)
        W = np.diag(np.concatenate([1.0 / np.abs(res[k] + 1e-10) for k in range(3)]))
    return F0, a0, theta


@pytest.mark.parametrize("iterations", [1, 2, 3, 5])
def test_seed_mode_reproduces_dense_algorithm_1(iterations):
    # Weights 1 / |r| amplify rounding each iteration (some residuals go to ~0 as the L1 fit
    # interpolates), so the problem is kept well conditioned (speeds in [-1, 1], cond ~ 200):
    # both implementations then agree far below 1e-10 for the first iterations.
    fm = FeatureMap.seed()
    rng = np.random.default_rng(4)
    wl, wr = rng.uniform(-1.0, 1.0, 40), rng.uniform(-1.0, 1.0, 40)
    X = fm.transform(wl, wr)
    Y = np.column_stack([0.01 * wl - 0.02 * wr, 0.03 * wr**2, 0.1 * np.sin(wl - wr)])
    Y += rng.normal(0, 0.05, Y.shape)
    F0, a0, theta = _dense_algorithm_1(X, Y, iterations)
    res = fit_irls(X, Y, mode="seed", iterations=iterations)
    p = fm.num_features
    assert res.iterations == iterations and res.ok
    rel = lambda got, ref: np.max(np.abs(got - ref)) / np.max(np.abs(ref))  # noqa: E731
    for k in range(3):
        blk = slice(k * p, (k + 1) * p)
        assert rel(res.info.F[k], F0[blk, blk]) < 1e-10
        assert rel(res.info.a[k], a0[blk]) < 1e-10
    assert rel(res.theta.reshape(-1), theta) < 1e-10
    if iterations > 1:   # not OLS any more: the reweighting really happened
        ols = np.linalg.lstsq(X, Y, rcond=None)[0].T
        assert rel(res.theta, ols) > 1e-3


def test_information_blocks_equal_dense_weighted_products():
    X, Y, _ = _problem(60, seed=1)
    w = np.random.default_rng(9).uniform(0.1, 2.0, (3, 60))
    info = information(X, Y, w)
    for k in range(3):
        np.testing.assert_allclose(info.F[k], X.T @ np.diag(w[k]) @ X, rtol=1e-12)
        np.testing.assert_allclose(info.a[k], X.T @ np.diag(w[k]) @ Y[:, k], rtol=1e-12)
    assert info.num_samples == 60


def _position_rows(n, seed=0):
    """The position-aware map's feature rows (19 non-zeros of 154) along a loop, and targets."""
    from slip_estimator.position_map import PositionFeatureMap, SpatialBasis
    rng = np.random.default_rng(seed)
    fm = PositionFeatureMap(FM, SpatialBasis((-4.5, -4.5, 4.5, 4.5), 6, 6, 1))
    t = rng.uniform(0.0, 2 * np.pi, n)
    X = fm.transform(6 + 3 * np.sin(t), 6 + 3 * np.cos(t), 3.5 * np.cos(t) + rng.normal(0, 0.3, n),
                     3.5 * np.sin(t))
    return X, rng.normal(0.05, 0.01, (n, 3))


def test_information_of_sparse_rows_skips_the_zeros_and_equals_the_dense_products():
    X, Y = _position_rows(3000)
    blocks = row_blocks(X)
    assert blocks is not None
    rows = np.sort(np.concatenate([r for r, _ in blocks]))
    np.testing.assert_array_equal(rows, np.arange(3000))          # every row once
    for r, cols in blocks:                                        # a block's rows are zero elsewhere
        assert not np.any(np.delete(X[r], cols, axis=1))
        assert np.all(np.any(X[r][:, cols] != 0, axis=0))
    assert max(len(c) for _, c in blocks) <= 19
    w = np.random.default_rng(3).uniform(0.1, 1.0, (3, 3000))
    info = information(X, Y, w)
    for k in range(3):
        np.testing.assert_allclose(info.F[k], (X * w[k][:, None]).T @ X, rtol=0, atol=1e-12 * np.abs(info.F[k]).max())
        np.testing.assert_allclose(info.a[k], (X * w[k][:, None]).T @ Y[:, k], rtol=1e-12)
    np.testing.assert_array_equal(info.F, info.F.transpose(0, 2, 1))
    # given blocks are the ones found: the same floats
    np.testing.assert_array_equal(information(X, Y, w, blocks).F, info.F)


def test_row_blocks_only_where_they_pay():
    X, _, _ = _problem(500)
    assert row_blocks(X) is None                                  # 10 dense features
    dense = np.random.default_rng(0).normal(size=(400, 40))
    assert row_blocks(dense) is None                              # many features, no zeros
    assert row_blocks(np.zeros((0, 154))) is None


def test_weight_functions_by_hand():
    r = np.array([[0.5, -2.69, 10.0]])
    np.testing.assert_allclose(weights_for(r, np.array([1.0]), "huber"), [[1.0, 0.5, 0.1345]])
    t = weights_for(np.array([4.685 / 2, -5.0, 0.0]), 1.0, "tukey")
    np.testing.assert_allclose(t, [0.5625, 0.0, 1.0])
    np.testing.assert_allclose(weights_for(np.array([0.1, -0.2]), None, "seed"),
                               [1 / 0.1000000001, 1 / 0.1999999999])
    with pytest.raises(ValueError):
        weights_for(r, 0.0, "huber")


def test_robust_recovers_coefficients_with_gross_outliers_where_ols_does_not():
    X, Y, theta = _problem(3000, seed=4, outlier_frac=0.10)
    ols = np.linalg.lstsq(X, Y, rcond=None)[0].T
    hub = fit_irls(X, Y)
    tuk = fit_irls(X, Y, weight="tukey")
    err = lambda th: np.max(np.abs(th - theta))  # noqa: E731
    assert hub.converged and tuk.converged
    assert err(ols) > 0.03                  # OLS is pulled by the outliers
    assert err(hub.theta) < 0.2 * err(ols)
    assert err(tuk.theta) < 0.01            # redescending: outliers get zero weight
    # the Tukey fit gives (almost) every gross outlier zero weight
    bad = Y - X @ theta.T > 0.2
    assert np.mean(tuk.weights.T[bad] == 0.0) > 0.99


def test_robust_matches_ols_on_clean_gaussian_data():
    X, Y, theta = _problem(3000, seed=5)
    ols = np.linalg.lstsq(X, Y, rcond=None)[0].T
    res = fit_irls(X, Y)
    # Huber at k = 1.345 is 95 % efficient: differences are a fraction of the OLS error
    np.testing.assert_allclose(res.theta, ols, atol=0.25 * np.max(np.abs(ols - theta)) + 1e-4)
    assert np.max(np.abs(res.theta - ols)) < 3e-3


def test_huber_fixed_point_solves_the_estimating_equations():
    X, Y, _ = _problem(2000, seed=6, outlier_frac=0.05)
    res = fit_irls(X, Y, tol=1e-12, max_iter=500)
    r = Y - X @ res.theta.T
    s = np.median(np.abs(r), axis=0) / 0.6744897501960817
    u = r / s
    psi = np.clip(u, -1.345, 1.345)                  # Huber psi written out
    g = X.T @ psi                                    # (p, 3): sum psi(r/s) x = 0
    assert np.max(np.abs(g)) < 1e-6 * np.max(np.abs(X.T @ np.abs(psi)))
    np.testing.assert_allclose(res.scale, s, rtol=1e-8)


def test_fit_info_and_theta_are_consistent():
    X, Y, _ = _problem(500, seed=7, outlier_frac=0.05)
    res = fit_irls(X, Y)
    for k in range(3):
        np.testing.assert_allclose(res.info.F[k] @ res.theta[k], res.info.a[k], rtol=1e-9,
                                   atol=1e-12 * np.abs(res.info.a[k]).max())


def test_under_determined_rank_deficient_and_ill_conditioned_give_none():
    X, Y, _ = _problem(5, seed=8)                    # 5 samples < p = 10
    assert solve_information(information(X, Y)) is None
    res = fit_irls(X, Y)
    assert not res.ok and res.theta is None
    assert solve_information(PatchInformation.zeros(10)) is None          # empty
    # every sample at the same wheel speeds: rank one
    Xs = FM.transform(np.full(100, 4.0), np.full(100, 6.0))
    info = information(Xs, np.zeros((100, 3)))
    assert solve_information(info) is None and np.isinf(condition_numbers(info)).all()
    # wl == wr up to 1e-6 rad/s: full rank in exact arithmetic, hopeless in practice
    rng = np.random.default_rng(1)
    wl = rng.uniform(1, 10, 500)
    Xc = FM.transform(wl, wl + 1e-6 * rng.normal(size=500))
    info = information(Xc, np.zeros((500, 3)))
    assert np.all(condition_numbers(info) > 1e10)
    assert solve_information(info) is None
    # ridge relative to the diagonal makes the rank-one problem solvable
    assert solve_information(information(Xs, np.ones((100, 3))), ridge=1e-3) is not None


def test_condition_number_is_independent_of_feature_scaling():
    X, Y, _ = _problem(300, seed=10)
    D = np.diag(10.0 ** np.arange(10))
    c1 = condition_numbers(information(X, Y))
    c2 = condition_numbers(information(X @ D, Y))
    np.testing.assert_allclose(c1, c2, rtol=1e-6)
    # and it is the 2-norm condition number of D^-1/2 F D^-1/2 computed independently
    F = X.T @ X
    d = np.sqrt(np.diag(F))
    np.testing.assert_allclose(c1[0], np.linalg.cond(F / np.outer(d, d)), rtol=1e-6)


def test_mad_scale_of_gaussian():
    r = np.random.default_rng(11).normal(0, 0.02, (3, 100001))
    np.testing.assert_allclose(mad_scale(r), 0.02, rtol=0.02)


def test_bad_input_raises():
    X, Y, _ = _problem(20)
    with pytest.raises(ValueError):
        fit_irls(X, Y[:, :2])
    Y[0, 0] = np.nan
    with pytest.raises(ValueError):
        fit_irls(X, Y)
    with pytest.raises(ValueError):
        fit_irls(X, np.zeros((20, 3)), mode="lasso")
