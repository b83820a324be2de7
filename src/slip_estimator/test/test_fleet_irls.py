"""The fleet's one-round-per-reweighting distributed IRLS equals its centralised twin, and
approaches the exact-MAD robust fit."""
import numpy as np
import pytest

from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import (
    CONVERGENCE_TOLERANCE,
    FIRST_ROBUST_ROUND,
    SCALE_EDGES,
    centralised_fleet_irls,
    combine_contributions,
    histogram_median,
    next_round_inputs,
    prediction_change,
    residual_histogram,
    robot_contribution,
    round_converged,
    rounds_run,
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


def test_prediction_change_is_the_weighted_rms_move_of_the_prediction():
    rng = np.random.default_rng(7)
    X, Y, _ = _data(500, rng)
    w = rng.uniform(0.2, 1.0, (3, 500))
    info = information(X, Y, w)
    before = rng.normal(0, 0.02, (3, X.shape[1]))
    after = before + rng.normal(0, 1e-3, before.shape)
    scale = np.array([0.01, 0.02, 0.05])
    # sqrt(sum_i w_ki (x_i . d_k)^2 / n) / s_k, largest over the outputs, straight from the samples
    direct = np.sqrt(np.sum(w * ((after - before) @ X.T) ** 2, axis=1) / 500) / scale
    assert prediction_change(info, after, before, scale) == pytest.approx(direct.max(), rel=1e-9)
    assert prediction_change(info, before, before, scale) == 0.0


def test_rounds_end_at_the_first_robust_round_that_moved_no_patch():
    rng = np.random.default_rng(8)
    clean = centralised_fleet_irls(*_data(3000, rng, outliers=0.0)[:2], 12)
    dirty = centralised_fleet_irls(*_data(3000, rng, outliers=0.15)[:2], 12)

    def moved(rounds, j):
        g, prev = rounds[j], rounds[j - 1]
        return prediction_change(g.info, g.theta, prev.theta, g.scale)
    tol = CONVERGENCE_TOLERANCE
    for per_patch in ({0: clean}, {0: clean, 5: dirty}):
        ran = rounds_run(per_patch, tol)
        assert FIRST_ROBUST_ROUND + 1 <= ran < 12
        last = ran - 1
        assert all(moved(r, last) <= tol for r in per_patch.values())
        for j in range(FIRST_ROBUST_ROUND, last):      # every earlier robust round moved a patch
            assert any(moved(r, j) > tol for r in per_patch.values())
    # gross outliers take more rounds than clean data, and a fleet waits for its slowest patch
    assert rounds_run({0: clean}, tol) < rounds_run({0: dirty}, tol) == rounds_run({0: clean, 5: dirty}, tol)
    # round 1 repeats round 0's model (it only adds the scale): never the end
    assert moved(clean, 1) == 0.0 and not round_converged(1, {0: (clean[1].info, clean[1].theta, clean[1].scale)},
                                                          {0: clean[0].theta}, tol)
    assert rounds_run({0: clean}, 0.0) == 12                      # tolerance 0: every round
    assert rounds_run({}, tol) == 0


def test_a_patch_that_gains_or_loses_its_model_is_not_converged():
    rng = np.random.default_rng(9)
    rounds = centralised_fleet_irls(*_data(2000, rng, outliers=0.0)[:2], 6)
    g, prev = rounds[4], rounds[3]
    current = {0: (g.info, g.theta, g.scale)}
    assert round_converged(4, current, {0: prev.theta}, 1.0)
    assert not round_converged(4, current, {0: None}, 1.0)                  # gained a model
    assert not round_converged(4, {0: (g.info, None, g.scale)}, {0: prev.theta}, 1.0)   # lost it
    assert round_converged(4, {0: (g.info, None, g.scale)}, {0: None}, 1.0)  # none in either
    assert not round_converged(4, current, {0: prev.theta, 1: None}, 1.0)   # another set of patches
    with pytest.raises(ValueError, match="same number"):
        rounds_run({0: rounds, 1: rounds[:3]}, 0.01)
