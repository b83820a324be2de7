"""Turn one ring round's sum into the global per-patch models (pure, no rclpy).

The ring's first pass adds every robot's contribution into one sum per patch
(token_codec.RoundSums); ``solve_sums`` solves it once, on the robot that closes the round, and
the second pass hands that model to everyone, so every robot holds bit-identical models. The sum
is formed in ring order, which from the fleet's leader (robot 0) is robot-id order: the floats
are those of ``fleet_irls.combine_contributions`` on the same contributions.

The seed instead ran average consensus (eq. 17-18) over the ring's adjacency on the collected
set of every robot's estimate; slip_consensus.consensus keeps that scheme (maximum-degree and
Metropolis weights) for study: at a fixed point it reaches the same sums.

The solver also says whether the update's rounds end with this one
(``RoundSolution.converged``, ``fleet_irls.round_converged`` against the previous round's
model): every robot then holds the same answer with the model, and a robot that was left out
of the previous round learns it too.
"""
from __future__ import annotations

from typing import Optional

from slip_consensus.token_codec import PatchSolution, RoundSolution, RoundSums
from slip_estimator.fleet_irls import PATCH_RIDGE, combine_contributions, round_converged
from slip_estimator.instantaneous import InstantaneousFeatureMap, solve_nested
from slip_estimator.irls import DEFAULT_MAX_CONDITION
from slip_estimator.position_map import Penalty, combine_penalised


def round_key(update: int, iteration: int) -> int:
    """The fit_index a contribution carries on the ring: which update and which IRLS round."""
    return int(update) * 1000 + int(iteration)


def split_key(key: int) -> tuple[int, int]:
    return int(key) // 1000, int(key) % 1000


def solve_sums(sums: RoundSums, max_condition: float = DEFAULT_MAX_CONDITION,
               penalty: Optional[Penalty] = None,
               nested: Optional[InstantaneousFeatureMap] = None,
               ridge: float = PATCH_RIDGE, previous: Optional[RoundSolution] = None,
               tolerance: float = 0.0) -> RoundSolution:
    """The global model of a round's sum, per patch.

    ridge: of the per-patch solve (``fleet_irls.combine_contributions``); the position-aware
    map and the nested model have their own priors.

    penalty: the position-aware map's smoothness prior (position_map.PositionFeatureMap.
    penalty, or that method itself: the prior for the sum's sample count), added ONCE to the
    summed information at the solve (position_map.combine_penalised), so the global model is
    the centralised penalised fit whoever contributed.
    nested: the information holds the map and the wheel-history terms
    (slip_estimator.instantaneous): the map is solved from its leading block and the model of
    the instantaneous slip from the whole (``instantaneous.solve_nested``; no penalty).
    previous: the model of the same update's round before, if this robot holds it; the solution
    is ``converged`` when the two rounds have the same contributors and the new one moved every
    patch by at most ``tolerance`` (``fleet_irls.round_converged``; never for nested sums, which
    only an update's last round sends)."""
    if nested is not None and penalty is not None:
        raise ValueError("nested information carries its own priors: give no penalty")
    patches: dict[int, PatchSolution] = {}
    for pid, info in sums.patches.items():
        if nested is not None:
            g = solve_nested(info, nested, max_condition)
        elif penalty is None:
            g = combine_contributions([info], max_condition, ridge)
        else:
            g = combine_penalised([info], penalty, max_condition)
        patches[pid] = PatchSolution(int(g.info.num_samples), g.theta, g.scale, g.info.input_range,
                                     g.instantaneous)
    solution = RoundSolution(sums.key, sums.contributors, patches)
    if (nested is None and previous is not None and previous.key == sums.key - 1
            and sorted(previous.contributors) == sorted(sums.contributors)):
        solution.converged = round_converged(
            split_key(sums.key)[1], {k: (sums.patches[k], ps.theta, ps.scale) for k, ps in patches.items()},
            {k: ps.theta for k, ps in previous.patches.items()}, tolerance)
    return solution
