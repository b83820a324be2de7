"""Turn one completed ring round into the global per-patch models (pure, no rclpy).

The two-pass token leaves every robot with every robot's contribution (RoundResult.estimates).
`exact` sums them in robot-id order, so every robot computes bit-identical models. The seed
instead ran average consensus (eq. 17-18) on the collected set over the ring's adjacency;
`max_degree` and `metropolis` do that, to `tol`, and take this robot's own row (the sum is n
times the agreed average), so the seed's behaviour can be reproduced and compared.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from slip_consensus.consensus import make_sum_agreement, ring_adjacency
from slip_estimator.fleet_irls import NUM_BINS, GlobalRound, combine_contributions, histogram_scale
from slip_estimator.information import NUM_OUTPUTS, LocalInformation, PatchInformation
from slip_estimator.instantaneous import InstantaneousFeatureMap, combine_nested, solve_nested
from slip_estimator.irls import DEFAULT_MAX_CONDITION, solve_information
from slip_estimator.position_map import combine_penalised

WEIGHT_SCHEMES = ("exact", "max_degree", "metropolis")


def round_key(update: int, iteration: int) -> int:
    """The fit_index a contribution carries on the ring: which update and which IRLS round."""
    return int(update) * 1000 + int(iteration)


def split_key(key: int) -> tuple[int, int]:
    return int(key) // 1000, int(key) % 1000


def is_consistent(estimates: dict[int, LocalInformation], key: int) -> bool:
    """True when every contribution belongs to the same update and round."""
    return bool(estimates) and all(info.fit_index == key for info in estimates.values())


def combine_round(estimates: dict[int, LocalInformation], me: int, scheme: str = "exact",
                  ring_order: Optional[list[int]] = None, tol: float = 1e-12,
                  max_condition: float = DEFAULT_MAX_CONDITION,
                  penalty: Optional[np.ndarray] = None,
                  nested: Optional[InstantaneousFeatureMap] = None) -> tuple[dict[int, GlobalRound], int]:
    """Global round per patch from every robot's contribution; returns (rounds, consensus iterations).

    penalty: the position-aware map's smoothness prior (position_map.PositionFeatureMap.
    penalty), added ONCE to the summed information at the solve (position_map.combine_penalised),
    so the global model is the centralised penalised fit whoever contributed.
    nested: the information holds the map and the wheel-history terms
    (slip_estimator.instantaneous): each round solves the map from its leading block and the
    model of the instantaneous slip from the whole (``instantaneous.solve_nested``; no penalty)."""
    if scheme not in WEIGHT_SCHEMES:
        raise ValueError(f"weights must be one of {WEIGHT_SCHEMES}, got {scheme!r}")
    if nested is not None and penalty is not None:
        raise ValueError("nested information carries its own priors: give no penalty")
    robots = sorted(estimates)
    patches = sorted({p for info in estimates.values() for p in info.patches})
    out: dict[int, GlobalRound] = {}
    if scheme == "exact":
        for patch in patches:
            contribs = [estimates[r].patches[patch] for r in robots if patch in estimates[r].patches]
            if nested is not None:
                out[patch] = combine_nested(contribs, nested, max_condition)
            elif penalty is None:
                out[patch] = combine_contributions(contribs, max_condition)
            else:
                out[patch] = combine_penalised(contribs, penalty, max_condition)
        return out, 0
    order = [r for r in (ring_order or robots) if r in estimates]
    n = len(order)
    agree = make_sum_agreement(n, scheme, ring_adjacency(n), tol)
    mine = order.index(me) if me in order else 0
    worst = 0
    for patch in patches:
        infos = [estimates[r].patches.get(patch) for r in order]
        p = next(i.num_features for i in infos if i is not None)
        with_hist = any(i is not None and i.histogram is not None for i in infos)
        F = np.stack([i.F if i is not None else np.zeros((NUM_OUTPUTS, p, p)) for i in infos])
        a = np.stack([i.a if i is not None else np.zeros((NUM_OUTPUTS, p)) for i in infos])
        c = np.array([float(i.num_samples) if i is not None else 0.0 for i in infos])
        h = np.stack([(i.histogram if i is not None and i.histogram is not None
                       else np.zeros((NUM_OUTPUTS, NUM_BINS))).astype(float) for i in infos])
        (F, a, c, h), its = agree(F, a, c, h)
        worst = max(worst, its)
        Fm = 0.5 * (F[mine] + F[mine].transpose(0, 2, 1))
        ranges = [i.input_range for i in infos if i is not None and i.input_range is not None]
        rng = None if not ranges else np.stack([np.min([r[:, 0] for r in ranges], axis=0),
                                                np.max([r[:, 1] for r in ranges], axis=0)], axis=1)
        hist = np.rint(np.maximum(h[mine], 0)).astype(np.int64) if with_hist else None
        info = PatchInformation(Fm, a[mine], int(round(c[mine])), hist, rng)
        if nested is not None:
            out[patch] = solve_nested(info, nested, max_condition)
            continue
        solved = info if penalty is None else PatchInformation(Fm + np.asarray(penalty)[None], a[mine],
                                                                info.num_samples)
        theta = solve_information(solved, max_condition) if info.num_samples > 0 else None
        scale = histogram_scale(hist) if hist is not None and hist.sum() > 0 else None
        out[patch] = GlobalRound(info, theta, scale)
    return out, worst
