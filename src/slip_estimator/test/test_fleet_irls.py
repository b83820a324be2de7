"""The fleet's one-round-per-reweighting distributed IRLS equals its centralised twin, and
approaches the exact-MAD robust fit."""
import numpy as np
import pytest

from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import (
    SCALE_EDGES,
    centralised_fleet_irls,
    combine_contributions,
    histogram_median,
    next_round_inputs,
    residual_histogram,
    robot_contribution,
)
from slip_estimator.irls import fit_irls, information, solve_information


def _data(n, rng, outliers=0.1):
    fm = FeatureMap.full(3)
    wl, wr = rng.uniform(1, 10, n), rng.uniform(1, 10, n)
    X = fm.transform(wl, wr)
    theta = rng.normal(0, 0.02, (3, fm.num_features))
    Y = X @ theta.T + rng.normal(0, 0.01, (n, 3))
    bad = rng.random(n) < outliers
    Y[bad] += rng.normal(0, 0.5, (bad.sum(), 3))
    return X, Y, theta


def test_histogram_median_close_to_true_median():
    rng = np.random.default_rng(1)
    r = rng.normal(0, 0.02, (3, 20001))
    med = histogram_median(residual_histogram(r))
    true = np.median(np.abs(r), axis=1)
    ratio = SCALE_EDGES[1] / SCALE_EDGES[0]
    assert np.all(np.abs(med / true - 1) < (ratio - 1) / 4)   # well inside one bin


def test_histogram_is_additive_over_splits():
    rng = np.random.default_rng(2)
    r = rng.normal(0, 0.05, (3, 999))
    parts = residual_histogram(r[:, :100]) + residual_histogram(r[:, 100:700]) + residual_histogram(r[:, 700:])
    assert np.array_equal(parts, residual_histogram(r))


@pytest.mark.parametrize("sizes", [(40, 4000, 700), (300, 300, 300, 300, 300)])
def test_distributed_rounds_equal_centralised_rounds(sizes):
    rng = np.random.default_rng(3)
    X, Y, _ = _data(sum(sizes), rng)
    cuts = np.cumsum(sizes)[:-1]
    parts = list(zip(np.split(X, cuts), np.split(Y, cuts)))
    rounds = 8
    reference = centralised_fleet_irls(X, Y, rounds)
    prev = None
    for j in range(rounds):
        theta, scale = next_round_inputs(prev)
        prev = combine_contributions([robot_contribution(Xi, Yi, theta, scale) for Xi, Yi in parts])
        ref = reference[j]
        assert prev.theta is not None
        rel = np.max(np.abs(prev.theta - ref.theta)) / np.max(np.abs(ref.theta))
        assert rel < 1e-9, f"round {j}: relative difference {rel}"
        if ref.scale is not None:
            assert np.allclose(prev.scale, ref.scale, rtol=1e-12)


def test_converges_near_the_exact_mad_robust_fit_and_beats_ols():
    rng = np.random.default_rng(4)
    X, Y, theta_true = _data(6000, rng, outliers=0.1)
    fleet = centralised_fleet_irls(X, Y, 25)[-1].theta
    exact = fit_irls(X, Y, "robust").theta
    ols = solve_information(information(X, Y))
    err = lambda th: np.max(np.abs(X @ (th - theta_true).T))   # noqa: E731  (prediction error)
    assert err(fleet) < 0.3 * err(ols)
    assert err(fleet - exact + theta_true) < 0.1 * err(ols)  # fleet within a small margin of exact


def test_under_determined_patch_gives_no_theta():
    X = np.ones((3, 10))
    Y = np.zeros((3, 3))
    g = combine_contributions([robot_contribution(X, Y)])
    assert g.theta is None
    assert next_round_inputs(g) == (None, None)


def test_a_patch_crossed_along_one_path_keeps_a_sane_model_off_the_path():
    """Samples along a narrow band of (wl, wr), as one robot's path through a patch files them:
    the cubic is fixed by the data only along the band. The ridge of the fleet's solve keeps the
    model near the truth off the band and leaves it unchanged on the band; a band so narrow that
    the plain solve is refused (condition above 1e10) is still refused: no model."""
    fm = FeatureMap.full(3, (0.0, 11.0))
    rng = np.random.default_rng(1)
    truth = lambda wl, wr: np.stack([0.01 * wl - 0.02, 0.015 * wr, 0.02 * (wr - wl)], axis=1)   # noqa: E731
    off_l, off_r = np.array([3.0, 8.0]), np.array([8.0, 5.0])            # inside the inputs' box
    for band in (0.3, 0.05):
        wl = rng.uniform(3, 8, 600)
        wr = wl + 2 + rng.normal(0, band, 600)
        info = robot_contribution(fm.transform(wl, wr), truth(wl, wr) + rng.normal(0, 0.003, (600, 3)))
        ridged = combine_contributions([info]).theta
        plain = combine_contributions([info], ridge=0.0).theta
        off_error = lambda th: np.max(np.abs(fm.transform(off_l, off_r) @ th.T - truth(off_l, off_r)))  # noqa: E731
        if band == 0.05:
            assert plain is None and ridged is None    # condition above 1e10: no model, as before
        else:
            assert off_error(ridged) < 0.06 < off_error(plain)
            on = fm.transform(np.array([5.0]), np.array([7.0]))
            assert np.max(np.abs(on @ ridged.T - on @ plain.T)) < 1e-3
