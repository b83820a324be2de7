"""The solver of a ring round's sum: the models, and whether the update's rounds end there."""
import numpy as np
import pytest

from slip_consensus.fleet_round import round_key, solve_sums
from slip_consensus.token_codec import (
    RoundSums,
    Token,
    TokenError,
    decode_token,
    encode_token,
    solution_to_wire,
    wire_to_solution,
)
from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import centralised_fleet_irls, robot_contribution, rounds_run
from slip_estimator.information import LocalInformation

UPDATE = 4


def _robots(rng, n=3, samples=600, outliers=0.1):
    fm = FeatureMap.full(3)
    theta = rng.normal(0, 0.02, (3, fm.num_features))
    out = []
    for _ in range(n):
        wl, wr = rng.uniform(1, 10, samples), rng.uniform(1, 10, samples)
        X = fm.transform(wl, wr)
        Y = X @ theta.T + rng.normal(0, 0.01, (samples, 3))
        bad = rng.random(samples) < outliers
        Y[bad] += rng.normal(0, 0.5, (bad.sum(), 3))
        out.append((X, Y))
    return out


def _ring_rounds(robots, patches, rounds, tolerance):
    """What the ring's solver gives round after round: every robot weights against the last
    solution, the sum is added in robot order, solved against the solution before."""
    solutions, previous = [], None
    for j in range(rounds):
        sums = None
        for robot, (X, Y) in enumerate(robots):
            info = LocalInformation(robot, round_key(UPDATE, j), {})
            for pid in patches:
                ps = None if previous is None else previous.patches[pid]
                theta, scale = (None, None) if ps is None else (ps.theta, ps.scale)
                info.patches[pid] = robot_contribution(X, Y, theta, scale)
            sums = RoundSums.of(info) if sums is None else sums.plus(info)
        previous = solve_sums(sums, previous=previous, tolerance=tolerance)
        solutions.append(previous)
        if previous.converged:
            break
    return solutions


def test_the_ring_solver_ends_the_rounds_where_the_centralised_rule_does():
    rng = np.random.default_rng(3)
    robots = _robots(rng)
    X = np.vstack([x for x, _ in robots])
    Y = np.vstack([y for _, y in robots])
    reference = centralised_fleet_irls(X, Y, 10)
    ran = rounds_run({0: reference, 2: reference}, 0.01)
    assert ran < 10
    solutions = _ring_rounds(robots, (0, 2), 10, 0.01)
    assert len(solutions) == ran and [s.converged for s in solutions] == [False] * (ran - 1) + [True]
    for j, s in enumerate(solutions):
        ref = reference[j].theta
        assert np.max(np.abs(s.patches[0].theta - ref)) <= 1e-9 * np.max(np.abs(ref))
    assert len(_ring_rounds(robots, (0, 2), 10, 0.0)) == 10          # tolerance 0: every round


def test_converged_only_against_the_round_before_with_the_same_robots():
    rng = np.random.default_rng(4)
    robots = _robots(rng, outliers=0.0)
    solutions = _ring_rounds(robots, (1,), 8, 0.01)
    last, before = solutions[-1], solutions[-2]
    assert last.converged
    j = len(solutions) - 1

    def sums_of(members, key):
        sums = None
        for robot in members:
            X, Y = robots[robot]
            ps = before.patches[1]
            info = LocalInformation(robot, key, {1: robot_contribution(X, Y, ps.theta, ps.scale)})
            sums = RoundSums.of(info) if sums is None else sums.plus(info)
        return sums
    assert solve_sums(sums_of([0, 1, 2], round_key(UPDATE, j)), previous=before, tolerance=0.01).converged
    # a robot left the ring: another problem, not a converged one
    assert not solve_sums(sums_of([0, 1], round_key(UPDATE, j)), previous=before, tolerance=0.01).converged
    # the model held is not of the round before (this robot was left out of it)
    assert not solve_sums(sums_of([0, 1, 2], round_key(UPDATE, j + 1)), previous=before, tolerance=0.01).converged
    assert not solve_sums(sums_of([0, 1, 2], round_key(UPDATE, j)), previous=None, tolerance=0.01).converged


def test_converged_travels_signed_and_only_as_a_boolean():
    rng = np.random.default_rng(5)
    solutions = _ring_rounds(_robots(rng, outliers=0.0), (1,), 8, 0.01)
    last = solutions[-1]
    token = Token("distribute", 9, 0, 1, 0, 1, (0, 1, 2), (), result=last)
    got = decode_token(encode_token(token, b"k" * 32), b"k" * 32, (0, 1, 2)).result
    assert got.converged is True and solutions[0].converged is False
    wire = solution_to_wire(last)
    for bad in (1, "true", None):
        with pytest.raises(TokenError, match="converged"):
            wire_to_solution({**wire, "converged": bad})
    with pytest.raises(TokenError):
        wire_to_solution({k: v for k, v in wire.items() if k != "converged"})
