"""A model of the instantaneous slip beside the position-aware map (target r^2 >= 0.95).

The position-aware map (``position_map``) learns the closed-loop slip *expected* at each wheel
speed and place: the mean transient is in it, and that is what the controller needs, because it
knows the wheel speeds it will command but not the slip their change will cause. Against the
slip of each step its r^2 stays near 0.80 / 0.83 / 0.93 (beta_l, beta_r, alpha): no function of
the wheel speeds and the position explains more than 0.91 / 0.91 / 1.00 of it
(docs/research/instantaneous_model.md). What is missing is the recent change of the wheels: the
sprocket follows its command within a step, the track's ground speed over about a second, so the
instantaneous slip is the slip of steady wheels plus what recent wheel changes have not yet passed
to the ground.

This module adds that as a high-pass of each robot's measured wheel-speed history, for each
side and each time constant tau (``WheelHistory``):

    h_tau(k) = w(k) - EMA_tau(w)(k),   EMA_tau(w)(k) = EMA(k-1) + a_k (w(k) - EMA(k-1)),
    a_k = min(1, (t_k - t_{k-1}) / tau)

and a model linear in its coefficients (``InstantaneousFeatureMap``): the map's P features, then
the 2 len(taus) history terms. Its information form is the map's with 2 len(taus) more columns,
so the map's own information is its leading block. The fleet's Huber rounds run on the map
alone; in an update's LAST round each robot sends the information with the history columns, and
the fleet sums that ONE form and solves it twice (``combine_nested``): the map from the leading
block with the map's smoothness prior (identical to the map learned alone, to rounding), the
instantaneous model from the whole form with the map's prior and a small ridge on the history
terms. Both use the map's robust weights (the residuals of the map of the round before), so the
map, and the control that uses it, do not change; only the last round's messages grow, from P
to P + 2 len(taus) columns (the history columns are dense: 40 % more bytes for P = 154 + 12).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np

from slip_estimator.fleet_irls import GlobalRound, histogram_scale, next_round_inputs, robot_contribution
from slip_estimator.information import OUTPUT_LIMIT, PatchInformation
from slip_estimator.irls import DEFAULT_MAX_CONDITION, solve_information
from slip_estimator.position_map import PositionFeatureMap, checked_model

__all__ = ["DEFAULT_HISTORY_TAUS", "WheelHistory", "InstantaneousFeatureMap", "InstantaneousSlipModel",
           "features_from_dict", "combine_nested", "centralised_nested_irls"]

# s: first-order memories spread over the ~1 s ground response (docs/research/instantaneous_model.md:
# six give r^2 0.96 / 0.97 / 0.98 where three, 0.1 / 0.5 / 2 s, give 0.95 / 0.97 / 0.97)
DEFAULT_HISTORY_TAUS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0)
HISTORY_RIDGE = 1e-6                     # on the history coefficients (the map keeps its own prior)


class WheelHistory:
    """One robot's causal high-pass of its measured wheel speeds (module docstring), one step at a
    time: ``step(t, wl, wr)`` returns the (2 len(taus),) terms, left side's taus first. The
    filter starts at the first finite wheel speeds; a non-finite step leaves it unchanged (its
    terms are NaN, and the slip map refuses such a sample); a step not later than the previous
    one is filtered with a_k = 0."""

    def __init__(self, taus: Sequence[float] = DEFAULT_HISTORY_TAUS) -> None:
        self.taus = tuple(float(v) for v in taus)
        if not self.taus or not all(math.isfinite(v) and v > 0 for v in self.taus):
            raise ValueError(f"history time constants must be finite and > 0, got {list(taus)}")
        self.inverse = tuple(1.0 / v for v in self.taus)
        self.ema_l: Optional[list[float]] = None
        self.ema_r: list[float] = []
        self.t = 0.0

    @property
    def num_terms(self) -> int:
        return 2 * len(self.taus)

    def step(self, t: float, wl: float, wr: float) -> tuple[float, ...]:
        if not (math.isfinite(t) and math.isfinite(wl) and math.isfinite(wr)):
            return (math.nan,) * self.num_terms
        if self.ema_l is None:
            self.ema_l, self.ema_r, self.t = [wl] * len(self.taus), [wr] * len(self.taus), t
        dt, self.t = t - self.t, max(t, self.t)
        out_l, out_r = [], []
        for j, inv in enumerate(self.inverse):
            a = min(1.0, dt * inv) if dt > 0 else 0.0
            self.ema_l[j] += a * (wl - self.ema_l[j])
            self.ema_r[j] += a * (wr - self.ema_r[j])
            out_l.append(wl - self.ema_l[j])
            out_r.append(wr - self.ema_r[j])
        return tuple(out_l + out_r)

    def steps(self, t: Any, wl: Any, wr: Any) -> np.ndarray:
        """``step`` over arrays in time order: (N, 2 len(taus))."""
        t, wl, wr = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (t, wl, wr))
        return np.array([self.step(*v) for v in zip(t.tolist(), wl.tolist(), wr.tolist())],
                        dtype=float).reshape(t.size, self.num_terms)


@dataclass(frozen=True)
class InstantaneousFeatureMap:
    """Features of (wl, wr, x, y, history): the map's P features, then the history terms."""

    map: PositionFeatureMap
    taus: tuple[float, ...] = DEFAULT_HISTORY_TAUS
    ridge: float = HISTORY_RIDGE

    def __post_init__(self) -> None:
        WheelHistory(self.taus)           # validates the time constants
        object.__setattr__(self, "taus", tuple(float(v) for v in self.taus))
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"history ridge must be finite and >= 0, got {self.ridge}")

    @property
    def wheel(self):
        return self.map.wheel

    @property
    def num_map_features(self) -> int:
        return self.map.num_features

    @property
    def num_history_terms(self) -> int:
        return 2 * len(self.taus)

    @property
    def num_features(self) -> int:
        return self.num_map_features + self.num_history_terms

    def transform(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any, history: Any) -> np.ndarray:
        """(N, P + 2 len(taus)) feature matrix; ``history`` (N, 2 len(taus)) from WheelHistory."""
        X = self.map.transform(wheel_l, wheel_r, xs, ys)
        H = np.asarray(history, dtype=float)
        H = H.reshape(1, -1) if H.ndim == 1 else H
        if H.ndim != 2 or H.shape[1] != self.num_history_terms:
            raise ValueError(f"history must have {self.num_history_terms} columns, got shape {H.shape}")
        if H.shape[0] != X.shape[0]:
            raise ValueError(f"history has {H.shape[0]} rows, the samples {X.shape[0]}")
        return np.hstack([X, H])

    def penalty(self, num_samples: int = 0) -> np.ndarray:
        """The map's smoothness prior (for a sum of ``num_samples``) on its block, ``ridge`` I on
        the history terms."""
        P, Q = self.num_map_features, self.num_features
        pen = np.zeros((Q, Q))
        pen[:P, :P] = self.map.penalty(num_samples)
        pen[P:, P:] = self.ridge * np.eye(Q - P)
        return pen

    def to_dict(self) -> dict[str, Any]:
        return {"map": self.map.to_dict(), "history_taus": list(self.taus), "history_ridge": float(self.ridge),
                "num_features": self.num_features}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "InstantaneousFeatureMap":
        try:
            fm = cls(PositionFeatureMap.from_dict(d["map"]), tuple(float(v) for v in d["history_taus"]),
                     float(d.get("history_ridge", HISTORY_RIDGE)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad instantaneous feature map dict: {exc}") from None
        if "num_features" in d and int(d["num_features"]) != fm.num_features:
            raise ValueError(f"dict says P = {d['num_features']}, the map gives {fm.num_features}")
        return fm


def features_from_dict(d: dict[str, Any]):
    """A PositionFeatureMap, or an InstantaneousFeatureMap when the dict has history terms."""
    if not isinstance(d, dict):
        raise ValueError(f"a feature map dict is a JSON object, got {type(d).__name__}")
    return InstantaneousFeatureMap.from_dict(d) if "history_taus" in d else PositionFeatureMap.from_dict(d)


@dataclass
class InstantaneousSlipModel:
    """The fleet's model of the instantaneous slip: theta (3, P + 2 len(taus)); inputs clipped as
    position_map.PositionSlipModel's (wheel speeds to ``input_range``, outputs to the limit)."""

    theta: np.ndarray
    features: InstantaneousFeatureMap
    input_range: np.ndarray
    num_samples: int = 0
    output_limit: float = OUTPUT_LIMIT

    def __post_init__(self) -> None:
        self.theta, self.input_range = checked_model(self.theta, self.features.num_features, self.input_range)

    def predict(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any, history: Any) -> np.ndarray:
        """(3, N) slips at wheel speeds (rad/s), positions (m) and history terms (rad/s)."""
        wl = np.clip(np.atleast_1d(np.asarray(wheel_l, dtype=float)).ravel(), *self.input_range[0])
        wr = np.clip(np.atleast_1d(np.asarray(wheel_r, dtype=float)).ravel(), *self.input_range[1])
        out = (self.features.transform(wl, wr, xs, ys, history) @ self.theta.T).T
        return np.clip(out, -self.output_limit, self.output_limit)


def combine_nested(contributions: Sequence[PatchInformation], features: InstantaneousFeatureMap,
                   max_condition: float = DEFAULT_MAX_CONDITION) -> GlobalRound:
    """Sum the robots' information (P + 2 len(taus) columns, in the given order) and solve twice:
    ``theta`` the map from the leading P x P block with the map's prior (what the controller
    uses, and whose residuals weigh the next round), ``instantaneous`` the whole model.
    ``info`` is the map's block (with the histogram and input range of the sum)."""
    if not contributions:
        raise ValueError("no contributions to combine")
    total = contributions[0]
    for c in contributions[1:]:
        total = total + c
    return solve_nested(total, features, max_condition)


def solve_nested(total: PatchInformation, features: InstantaneousFeatureMap,
                 max_condition: float = DEFAULT_MAX_CONDITION) -> GlobalRound:
    """``combine_nested``'s two solves on an already summed (or agreed) information."""
    if total.num_features != features.num_features:
        raise ValueError(f"information has {total.num_features} columns, the features {features.num_features}")
    P = features.num_map_features
    map_info = PatchInformation(total.F[:, :P, :P], total.a[:, :P], total.num_samples, total.histogram,
                                total.input_range)
    theta = inst = None
    if total.num_samples > 0:
        n = int(total.num_samples)
        theta = solve_information(PatchInformation(map_info.F + features.map.penalty(n)[None], map_info.a,
                                                   total.num_samples), max_condition)
        inst = solve_information(PatchInformation(total.F + features.penalty(n)[None], total.a,
                                                  total.num_samples), max_condition)
    hist = total.histogram
    scale = histogram_scale(hist) if hist is not None and hist.sum() > 0 else None
    return GlobalRound(map_info, theta, scale, instantaneous=inst if theta is not None else None)


def centralised_nested_irls(X: np.ndarray, Y: np.ndarray, rounds: int, features: InstantaneousFeatureMap,
                            kind: str = "huber",
                            max_condition: float = DEFAULT_MAX_CONDITION) -> list[GlobalRound]:
    """The fleet's rounds on pooled samples X (N, P + 2 len(taus)): the map's Huber rounds, as
    position_map.centralised_position_irls on X[:, :P], with the instantaneous model solved
    from the same weighted sums in every round (the fleet sends the history columns in its last
    round only, whose sums are this function's last round)."""
    out: list[GlobalRound] = []
    prev: Optional[GlobalRound] = None
    for _ in range(int(rounds)):
        theta, scale = next_round_inputs(prev)
        prev = combine_nested([robot_contribution(X, Y, theta, scale, kind)], features, max_condition)
        out.append(prev)
    return out
