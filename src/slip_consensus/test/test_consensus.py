"""Consensus on slip information (eq. 17-18) and the seed's one-shot scheme, against pooled
(centralised) fits. The distributed IRLS the fleet runs is slip_estimator.fleet_irls (its tests)."""
import numpy as np
import pytest

from slip_consensus.consensus import (
    consensus_information,
    consensus_local_information,
    consensus_step,
    convergence_factor,
    distributed_median_abs,
    exact_average,
    global_estimate,
    is_connected,
    iterate_consensus,
    laplacian_nulling_steps,
    make_sum_agreement,
    max_consensus,
    max_degree_weights,
    metropolis_weights,
    one_shot_average,
    ring_adjacency,
)
from slip_estimator.features import FeatureMap
from slip_estimator.information import LocalInformation, PatchInformation
from slip_estimator.irls import fit_irls, information

FM = FeatureMap.full(3)
THETA = np.array([[0.01, 0.02, -0.01, 0.0, -0.05, 0.01, 0.0, 0.002, 0.0, -0.003],
                  [-0.03, 0.0, 0.015, 0.0, 0.0, 0.04, 0.001, 0.0, 0.0, 0.002],
                  [0.0, 0.1, -0.1, 0.01, 0.0, -0.01, 0.0, 0.02, -0.02, 0.0]])


def _robot(n, seed, noise=0.01, outliers=0.0, lo=1.0, hi=10.0):
    rng = np.random.default_rng(seed)
    w = rng.uniform(lo, hi, (n, 2))
    X = FM.transform(w[:, 0], w[:, 1])
    Y = X @ THETA.T + noise * rng.standard_t(4, (n, 3))
    bad = rng.random((n, 3)) < outliers
    Y[bad] += rng.uniform(0.2, 0.8, bad.sum())
    return X, Y


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# ------------------------------------------------------------------------------ weights
def test_ring_and_max_degree_weights_seed_eq_17():
    A = ring_adjacency(5)
    assert A.sum() == 10 and A[0, 1] == A[0, 4] == 1 and A[0, 2] == 0
    Q = max_degree_weights(A)
    np.testing.assert_allclose(np.diag(Q), 0.6)
    assert Q[0, 1] == Q[0, 4] == pytest.approx(0.2) and Q[0, 2] == 0
    np.testing.assert_allclose(Q.sum(axis=0), 1.0)
    np.testing.assert_allclose(Q.sum(axis=1), 1.0)
    assert ring_adjacency(2).sum() == 2 and ring_adjacency(1).sum() == 0


def test_convergence_factors_of_the_5_ring():
    A = ring_adjacency(5)
    rho_md = convergence_factor(max_degree_weights(A))
    rho_mh = convergence_factor(metropolis_weights(A))
    assert rho_md == pytest.approx(0.7236, abs=1e-4)
    assert rho_md == pytest.approx(1 - (2 - 2 * np.cos(2 * np.pi / 5)) / 5, abs=1e-12)
    assert rho_mh == pytest.approx(0.539, abs=1e-3)
    np.testing.assert_allclose(metropolis_weights(A)[A > 0], 1 / 3)


def test_metropolis_needs_fewer_iterations_and_both_keep_the_average():
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=(5, 3, 4)) * np.arange(1, 6)[:, None, None]
    A = ring_adjacency(5)
    out_md, it_md = iterate_consensus(x0, max_degree_weights(A), tol=1e-9)
    out_mh, it_mh = iterate_consensus(x0, metropolis_weights(A), tol=1e-9)
    assert it_mh < it_md
    # rho^k ~ 1e-9: about 65 iterations for 0.7236, about 34 for 0.539
    assert 50 < it_md < 80 and 25 < it_mh < 45
    mean = x0.mean(axis=0)
    for out in (out_md, out_mh):
        assert np.max(np.abs(out - mean)) <= 1e-9 * np.max(np.abs(mean))
    np.testing.assert_allclose(exact_average(x0), np.broadcast_to(mean, x0.shape))


def test_consensus_step_is_eq_18_written_out():
    rng = np.random.default_rng(1)
    A = (rng.random((6, 6)) < 0.5).astype(float)
    A = np.triu(A, 1)
    A = A + A.T
    Q = metropolis_weights(A)
    x = rng.normal(size=(6, 2, 3))
    expected = np.empty_like(x)
    for i in range(6):
        expected[i] = x[i] + sum(Q[i, j] * (x[j] - x[i]) for j in range(6))
    np.testing.assert_allclose(consensus_step(x, Q), expected, rtol=1e-13, atol=1e-15)


def test_nulling_steps_give_the_exact_average_in_two_rounds_on_the_5_ring():
    steps = laplacian_nulling_steps(ring_adjacency(5))
    assert len(steps) == 2
    P = steps[1] @ steps[0]
    np.testing.assert_allclose(P, np.full((5, 5), 0.2), atol=1e-13)


def test_max_consensus_and_connectivity():
    A = ring_adjacency(7)
    x = np.arange(7.0)[:, None] * np.array([1.0, -1.0])
    out, rounds = max_consensus(x, A)
    np.testing.assert_array_equal(out, np.broadcast_to([6.0, 0.0], (7, 2)))
    assert rounds <= 3                                   # diameter of the 7-ring
    B = np.zeros((4, 4))
    B[0, 1] = B[1, 0] = B[2, 3] = B[3, 2] = 1
    assert is_connected(A) and not is_connected(B)
    with pytest.raises(ValueError):
        make_sum_agreement(4, "max_degree", B)
    with pytest.raises(ValueError):
        max_degree_weights(np.ones((3, 3)))              # self-loops


# ------------------------------------------------------------------- fixed-weight consensus
@pytest.mark.parametrize("scheme", ["exact", "max_degree", "metropolis", "nulling"])
def test_consensus_theta_equals_pooled_fit_for_unequal_data(scheme):
    sizes = [50, 5000, 300, 12, 900]                     # very different amounts of data
    robots = [_robot(n, seed=10 + i, lo=1.0 + i, hi=6.0 + i) for i, n in enumerate(sizes)]
    infos = [information(X, Y) for X, Y in robots]
    agreed, iters = consensus_information(infos, scheme)
    Xp = np.vstack([X for X, _ in robots])
    Yp = np.vstack([Y for _, Y in robots])
    pooled = np.linalg.lstsq(Xp, Yp, rcond=None)[0].T    # centralised OLS, no normal equations
    for inf in agreed:
        assert inf.num_samples == sum(sizes)
        assert _rel(global_estimate(inf), pooled) < 1e-9
    assert _rel(global_estimate(infos), pooled) < 1e-9
    # averaging instead of summing gives the same theta
    avg = PatchInformation(agreed[0].F / 5, agreed[0].a / 5, agreed[0].num_samples)
    assert _rel(global_estimate(avg), global_estimate(agreed[0])) < 1e-12
    if scheme in ("max_degree", "metropolis"):
        assert iters > 10
    # the size-weighted truth is not the mean of local fits
    local_mean = np.mean([np.linalg.lstsq(X, Y, rcond=None)[0].T for X, Y in robots], axis=0)
    assert _rel(local_mean, pooled) > 1e-3


def test_consensus_per_patch_with_missing_patches():
    r0 = _robot(200, 1)
    r1 = _robot(300, 2)
    r2 = _robot(400, 3)
    locs = [LocalInformation(0, 1, {4: information(*r0)}),
            LocalInformation(1, 1, {4: information(*r1), 7: information(*r2)}),
            LocalInformation(2, 1, {})]
    per_robot, iters = consensus_local_information(locs, "metropolis", ring_adjacency(3))
    assert all(set(d) == {4, 7} for d in per_robot)
    pooled4 = np.linalg.lstsq(np.vstack([r0[0], r1[0]]), np.vstack([r0[1], r1[1]]), rcond=None)[0].T
    pooled7 = np.linalg.lstsq(r2[0], r2[1], rcond=None)[0].T
    for d in per_robot:
        assert _rel(global_estimate(d[4]), pooled4) < 1e-9
        assert _rel(global_estimate(d[7]), pooled7) < 1e-9
        assert d[7].num_samples == 400


def test_global_estimate_refuses_under_determined_pool():
    X, Y = _robot(4, 0)
    X2, Y2 = _robot(3, 1)
    assert global_estimate([information(X, Y), information(X2, Y2)]) is None


# ------------------------------------------------------------------------------ distributed scale
@pytest.mark.parametrize("sizes", [[31, 0, 500, 7, 62], [30, 1, 500, 7, 62]])
@pytest.mark.parametrize("scheme", ["exact", "max_degree"])
def test_distributed_median_equals_pooled_median(sizes, scheme):
    rng = np.random.default_rng(sum(sizes))
    res = [rng.standard_t(2, (3, n)) * [[1.0], [0.01], [100.0]] for n in sizes]
    res[2][:, :40] = 0.5                                 # ties straddling the median
    res[3][1, :] = 0.0
    adj = ring_adjacency(5)
    med, rounds = distributed_median_abs(res, make_sum_agreement(5, scheme, adj), adj)
    expected = np.median(np.abs(np.hstack(res)), axis=1)
    assert med.shape == (5, 3)
    np.testing.assert_allclose(med, np.broadcast_to(expected, (5, 3)), rtol=1e-10)
    assert rounds < 30


def test_distributed_median_with_massive_ties():
    res = [np.full((3, 10), 0.25), np.full((3, 11), 0.25), np.zeros((3, 4))]
    adj = ring_adjacency(3)
    med, _ = distributed_median_abs(res, make_sum_agreement(3, "exact"), adj)
    np.testing.assert_allclose(med, 0.25, rtol=1e-12)


# ------------------------------------------------------------------------------ distributed IRLS
def _robust_robots():
    # unequal data, unequal noise and outlier rates per robot: local robust fits differ
    specs = [(50, 0.03, 0.2), (5000, 0.005, 0.05), (400, 0.01, 0.0), (120, 0.02, 0.3),
             (1500, 0.008, 0.1)]
    return [_robot(n, 20 + i, noise, out, lo=1.0 + 0.8 * i, hi=7.0 + 0.8 * i)
            for i, (n, noise, out) in enumerate(specs)]


def test_one_shot_average_is_not_the_pooled_robust_fit():
    robots = _robust_robots()
    Xp = np.vstack([X for X, _ in robots])
    Yp = np.vstack([Y for _, Y in robots])
    central = fit_irls(Xp, Yp, tol=1e-10, max_iter=500)
    shot = one_shot_average(robots, tol=1e-10, max_iter=500)
    assert _rel(shot.theta, central.theta) > 1e-2         # the seed's scheme misses the pooled fit
    # and its theta is what summing the locally converged F_i, a_i gives
    local = [fit_irls(X, Y, tol=1e-10, max_iter=500).info for X, Y in robots]
    assert _rel(shot.theta, global_estimate(local)) < 1e-12
    shot_md = one_shot_average(robots, tol=1e-10, max_iter=500, consensus="max_degree")
    assert _rel(shot_md.theta, shot.theta) < 1e-9


