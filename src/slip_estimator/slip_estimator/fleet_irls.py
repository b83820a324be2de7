"""Distributed IRLS as the fleet runs it: one ring round per reweighting, nothing but sums.

Every robot keeps its own samples. In each round it sends, per patch, the information of its
samples (F_i, a_i, n_i) and a histogram of its absolute residuals; the ring gives every robot
every robot's contribution, so each sums them exactly (in robot-id order, so every robot gets
bit-identical floats) and solves theta = F^-1 a (seed eq. 18 reaches the same sum; docs/model.md 9).

The robust scale must be agreed too, and a median is not a sum. The fleet therefore uses the
median of the *pooled histogram* of |r| over fixed log-spaced bins (`SCALE_EDGES`), with
geometric interpolation inside a bin: counts are integers, so the pooled histogram, and the scale
from it, are exactly what a centralised computation on the pooled samples gives, however the
samples are split between robots. (`consensus.distributed_median_abs` finds the exact pooled
MAD, at the price of several extra ring rounds per reweighting; the fleet saves them.)

Rounds (lagged by one, so each round needs a single exchange):
  round 0: unit weights (OLS information), no histogram          -> theta_0
  round 1: unit weights again, histogram of r(theta_0)            -> theta_1 = theta_0, s_1
  round j: Huber weights of r(theta_{j-1}) / s_{j-1}, histogram of r(theta_{j-1})
                                                                  -> theta_j, s_j
At a fixed point this is the pooled Huber M-estimate with the scale re-estimated from its own
residuals. An update runs at most the estimator's `irls_rounds` rounds and ends after the first
robust round (j >= 2) that moved the fit by less than a tolerance on every patch
(`round_converged`: the RMS change of the prediction over the round's weighted samples, a
fraction of the residual scale; seen by the robot that solves the sum, from the sum alone).
`centralised_fleet_irls` runs the same rounds on pooled data (the reference the fleet must match
to rounding, `rounds_run` ends them as the fleet does), and `fit_irls(mode="robust")` is the
exact-MAD estimator it approximates.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterator, Optional, Sequence

import numpy as np

from slip_estimator.information import NUM_OUTPUTS, PatchInformation
from slip_estimator.irls import (
    DEFAULT_MAX_CONDITION,
    MAD_NORMAL,
    SCALE_FLOOR,
    RowBlocks,
    information,
    residuals_of,
    solve_information,
    weights_for,
)

# |r| histogram edges: 96 log-spaced bins from 1e-6 to 1 (m/s for beta, rad for alpha; slip
# residuals are 1e-3..1e-1), plus an underflow bin [0, 1e-6) and an overflow bin [1, inf).
SCALE_EDGES = np.geomspace(1e-6, 1.0, 97)
NUM_BINS = SCALE_EDGES.size + 1

# Ridge of the per-patch solve, relative to the diagonal (irls.solve_information): a robot that
# crosses a patch along one path files samples along a narrow band of (wheel_l, wheel_r), where
# a bivariate cubic is fixed by the data only along the band; off it, the unridged fit swings
# wide (up to the condition bound beyond which it is refused), and a robot that leaves its path
# a little gets that swing as feedforward (docs/model.md). 1e-6 acts only on directions the Jacobi-scaled
# information holds a millionth as firmly as its best one. The default of consensus.patch_ridge.
PATCH_RIDGE = 1e-6


# An update's rounds end once a robust round moves every patch's prediction, RMS over the round's
# weighted samples, by less than this fraction of the residual scale: the next rounds would move
# it less still (IRLS converges linearly), far below the noise. The default of
# consensus.convergence_tolerance (0: every round of estimator.irls_rounds, as the seed).
CONVERGENCE_TOLERANCE = 0.01
FIRST_ROBUST_ROUND = 2


def residual_histogram(residuals: np.ndarray) -> np.ndarray:
    """Counts (3, NUM_BINS) of |r| per output: bin 0 underflow, then SCALE_EDGES bins, last overflow."""
    r = np.abs(np.asarray(residuals, dtype=float).reshape(NUM_OUTPUTS, -1))
    if not np.all(np.isfinite(r)):
        raise ValueError("residuals must be finite")
    idx = np.searchsorted(SCALE_EDGES, r, side="right")   # 0 .. len(edges)
    return np.stack([np.bincount(idx[k], minlength=NUM_BINS) for k in range(NUM_OUTPUTS)]).astype(np.int64)


def histogram_median(counts: np.ndarray) -> np.ndarray:
    """Median of |r| per output from a (pooled) histogram, interpolated inside its bin.

    Geometric interpolation in the log bins, linear in the underflow bin; NaN for an empty row.
    """
    c = np.asarray(counts, dtype=np.int64).reshape(NUM_OUTPUTS, NUM_BINS)
    out = np.full(NUM_OUTPUTS, np.nan)
    for k in range(NUM_OUTPUTS):
        total = int(c[k].sum())
        if total == 0:
            continue
        half = 0.5 * total
        cum = np.cumsum(c[k])
        b = int(np.searchsorted(cum, half, side="left"))    # first bin where cum >= half
        before = cum[b - 1] if b > 0 else 0
        frac = (half - before) / c[k, b]
        if b == 0:
            out[k] = frac * SCALE_EDGES[0]
        elif b == NUM_BINS - 1:
            out[k] = SCALE_EDGES[-1]                       # beyond the last edge: clamp
        else:
            lo, hi = SCALE_EDGES[b - 1], SCALE_EDGES[b]
            out[k] = lo * (hi / lo) ** frac
    return out


def histogram_scale(counts: np.ndarray) -> np.ndarray:
    """Robust scale per output, median(|r|) / 0.6745 from the histogram (as irls.mad_scale)."""
    return np.maximum(histogram_median(counts) / MAD_NORMAL, SCALE_FLOOR)


@dataclass
class GlobalRound:
    """The agreed outcome of one round for one patch (identical on every robot)."""

    info: PatchInformation                     # summed information (and histogram, input range)
    theta: Optional[np.ndarray]                # (3, p) or None: under-determined / ill-conditioned
    scale: Optional[np.ndarray]                # (3,) residual scale for the next round's weights
    # the model of the instantaneous slip solved from the same sums (instantaneous.py),
    # (3, P + history terms), or None
    instantaneous: Optional[np.ndarray] = None


def robot_contribution(X: np.ndarray, Y: np.ndarray, theta: Optional[np.ndarray] = None,
                       scale: Optional[np.ndarray] = None, kind: str = "huber",
                       input_range: Optional[np.ndarray] = None,
                       blocks: Optional[RowBlocks] = None) -> PatchInformation:
    """A robot's contribution: information weighted against (theta, scale) and |r| histogram.

    theta None: OLS information, no histogram (round 0). theta without scale: OLS information and
    the histogram of r(theta) (round 1). Both: robust weights of r(theta)/scale (round j >= 2).
    A theta of fewer columns than X is a model of X's leading columns (the map inside
    the model of the instantaneous slip, slip_estimator.instantaneous): its residuals weigh all.
    blocks: X's ``irls.row_blocks``, when the caller keeps them over an update's rounds.
    """
    if theta is None:
        info = information(X, Y, blocks=blocks)
    else:
        theta = np.asarray(theta, dtype=float)
        if theta.ndim != 2 or theta.shape[1] > np.shape(X)[1]:
            raise ValueError(f"theta {theta.shape} has more columns than X {np.shape(X)}")
        r = residuals_of(np.asarray(X)[:, :theta.shape[1]], Y, theta)
        w = None if scale is None else weights_for(r, np.asarray(scale, float), kind)
        info = information(X, Y, w, blocks)
        info.histogram = residual_histogram(r)
    info.input_range = input_range
    return info


def combine_contributions(contributions: Sequence[PatchInformation],
                          max_condition: float = DEFAULT_MAX_CONDITION,
                          ridge: float = PATCH_RIDGE) -> GlobalRound:
    """Sum the robots' contributions in the given order and solve with ``ridge`` relative to the
    diagonal (``PATCH_RIDGE``): theta None where the plain solve is refused (irls.solve_information:
    under-determined, or a condition number above ``max_condition``). The caller orders by robot id."""
    if not contributions:
        raise ValueError("no contributions to combine")
    total = contributions[0]
    for c in contributions[1:]:
        total = total + c
    # refused as the plain solve refuses (an under-determined or ill-conditioned patch keeps its
    # previous model), solved with the ridge
    theta = solve_information(total, max_condition, ridge, refuse_as_plain=True) if total.num_samples > 0 else None
    hist = total.histogram
    scale = histogram_scale(hist) if hist is not None and hist.sum() > 0 else None
    return GlobalRound(total, theta, scale)


def prediction_change(info: PatchInformation, theta: np.ndarray, previous: np.ndarray,
                      scale: np.ndarray) -> float:
    """How far a round moved one patch's fit: per output k, sqrt(d_k' F_k d_k / n) / s_k with
    d = theta - previous over the round's information F (the weights it gave its samples),
    n samples and residual scale s; the largest of the three. The prediction's RMS change over
    the round's weighted samples, in units of the residual scale."""
    d = np.asarray(theta, dtype=float) - np.asarray(previous, dtype=float)
    ms = np.einsum("kp,kpq,kq->k", d, info.F, d) / max(int(info.num_samples), 1)
    return float(np.max(np.sqrt(np.maximum(ms, 0.0)) / np.asarray(scale, dtype=float)))


def round_converged(iteration: int, current: dict[int, tuple[PatchInformation, Optional[np.ndarray],
                                                             Optional[np.ndarray]]],
                    previous: dict[int, Optional[np.ndarray]], tolerance: float) -> bool:
    """Whether an update's rounds end with round ``iteration``.

    current: per patch (summed information, theta, scale) of the round; previous: per patch the
    theta of the round before. True from the first robust round on when the two rounds have the
    same patches and every patch moved by at most ``tolerance`` (``prediction_change``), or has no
    model in either round; False for tolerance 0."""
    if tolerance <= 0 or iteration < FIRST_ROBUST_ROUND or set(current) != set(previous):
        return False
    for patch, (info, theta, scale) in current.items():
        before = previous[patch]
        if theta is None and before is None:
            continue
        if theta is None or before is None or scale is None or np.shape(theta) != np.shape(before):
            return False
        if not prediction_change(info, theta, before, scale) <= tolerance:
            return False
    return True


def run_to_convergence(per_patch: dict[int, Iterator[GlobalRound]], rounds: int,
                       tolerance: float) -> dict[int, list[GlobalRound]]:
    """The rounds an update runs, every patch's taken one round at a time from its iterator
    (``iter_fleet_irls``): at most ``rounds``, up to the first that ``round_converged``; the
    rounds after it are never computed."""
    out: dict[int, list[GlobalRound]] = {k: [] for k in per_patch}
    for j in range(int(rounds)):
        for k, it in per_patch.items():
            out[k].append(next(it))
        if j and round_converged(j, {k: (r[j].info, r[j].theta, r[j].scale) for k, r in out.items()},
                                 {k: r[j - 1].theta for k, r in out.items()}, tolerance):
            break
    return out


def rounds_run(per_patch: dict[int, Sequence[GlobalRound]], tolerance: float) -> int:
    """How many of the computed rounds the fleet runs: up to the first that ``round_converged``
    (all of them when none does). per_patch: every patch's rounds, as ``centralised_fleet_irls``
    gives them (the same count for every patch)."""
    counts = {len(r) for r in per_patch.values()}
    if len(counts) > 1:
        raise ValueError(f"every patch needs the same number of rounds, got {sorted(counts)}")
    total = counts.pop() if counts else 0
    ran = run_to_convergence({k: iter(r) for k, r in per_patch.items()}, total, tolerance)
    return len(next(iter(ran.values()))) if ran else 0


def next_round_inputs(previous: Optional[GlobalRound]) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    """(theta, scale) a robot weights against in the round after ``previous`` (None: round 0)."""
    if previous is None or previous.theta is None:
        return None, None
    return previous.theta, previous.scale


def iter_fleet_irls(X: np.ndarray, Y: np.ndarray, kind: str = "huber",
                    max_condition: float = DEFAULT_MAX_CONDITION,
                    ridge: float = PATCH_RIDGE) -> Iterator[GlobalRound]:
    """The fleet's rounds on the pooled samples, one at a time, without end."""
    prev: Optional[GlobalRound] = None
    while True:
        theta, scale = next_round_inputs(prev)
        prev = combine_contributions([robot_contribution(X, Y, theta, scale, kind)], max_condition, ridge)
        yield prev


def centralised_fleet_irls(X: np.ndarray, Y: np.ndarray, rounds: int, kind: str = "huber",
                           max_condition: float = DEFAULT_MAX_CONDITION,
                           ridge: float = PATCH_RIDGE) -> list[GlobalRound]:
    """The same rounds on the pooled samples, as one robot holding everything would run them."""
    return list(itertools.islice(iter_fleet_irls(X, Y, kind, max_condition, ridge), int(rounds)))
