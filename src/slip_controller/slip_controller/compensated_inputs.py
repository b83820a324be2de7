"""Candidate changes for closing the gap to the tracking floor (docs/research/compensated_inputs.md).

A learned slip model is fitted on samples whose inputs are the *measured* wheel speeds, which
carry the compensation itself (seed eq. 19: qdot = qdot_des + beta / r) and the feedback; the
controller evaluates it at the *feedforward* wheel speeds of (v_d, omega_d) (docs/model.md section 8b). Two
ways to make the two consistent, each kept only if it improves the fleet's tracking
(research/strategy_study.py, both maps, two seeds):

- ``CompensatedInputPredictor`` (evaluate where the wheels will turn): the prediction at the
  wheel speeds the compensated command will have, w = w_ff + beta(w) / r, by fixed-point
  iteration from w_ff (the map w -> w_ff + beta(w)/r contracts when |d beta / d w| < r, true of
  any slip that grows slower than the track speed); alpha and its rate at the same point. Where
  the iteration does not contract (a model fitted along a narrow band of wheel speeds can be
  steep off it), the commanded speeds are not a point the model can be trusted at, and the
  prediction at w_ff is used; it is used as well where the iteration ends at the models' output
  clip (a clipped value is not a fitted one, and the clip makes any iteration look contracting).
- training on the feedforward (``learning_loop.OnlineLearningFleet(inputs="feedforward")``):
  the samples' inputs are the reference's feedforward wheel speeds at the sample time (which
  the estimator can compute from the controller's TrackingStatus v_desired, omega_desired) and
  the model is evaluated at the same kind of input, so it learns "the slip that occurs when this
  reference is followed", including what the closed loop does, instead of slip as a function
  of the wheel speeds it happened at.
"""
from __future__ import annotations

import math
from typing import Any, Optional

from slip_controller.predictors import SlipPrediction
from slip_estimator.information import OUTPUT_LIMIT

__all__ = ["CompensatedInputPredictor", "components_for"]


def components_for(beta_at_commanded: bool, alpha_at_commanded: bool) -> Optional[str]:
    """The ``components`` of the controller's two switches, None when both are off."""
    return {(True, True): "all", (True, False): "beta", (False, True): "alpha"}.get(
        (bool(beta_at_commanded), bool(alpha_at_commanded)))


class CompensatedInputPredictor:
    """Wraps a wheel-speed predictor: evaluate it at w = w_ff + beta(w)/r (``iterations`` fixed-
    point steps from w_ff), with the rates as given (the offset beta/r changes slowly).

    components: which slips come from the compensated speeds, the rest from w_ff: "all", "beta"
    (beta_l, beta_r; the controller's `beta_at_commanded_speeds`) or "alpha" (alpha and its rate;
    `alpha_at_commanded_speeds`). The body heading rises with the better position either way
    (docs/research/heading_or_course.md)."""

    COMPONENTS = ("beta", "alpha", "all")

    # the fixed point is used only where each step moves at most this share of the step before
    # (|d beta / d w| below half the sprocket radius; docs/research/compensated_inputs.md)
    MAX_CONTRACTION = 0.5

    def __init__(self, inner: Any, sprocket_radius: float, iterations: int = 2,
                 components: str = "all", output_limit: float = OUTPUT_LIMIT) -> None:
        if not sprocket_radius > 0:
            raise ValueError(f"sprocket_radius must be > 0, got {sprocket_radius}")
        if not output_limit > 0:
            raise ValueError(f"output_limit must be > 0, got {output_limit}")
        if int(iterations) < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}")
        if components not in self.COMPONENTS:
            raise ValueError(f"components must be one of {self.COMPONENTS}, got {components!r}")
        self.inner, self.r, self.iterations = inner, float(sprocket_radius), int(iterations)
        self.components = components
        self.output_limit = float(output_limit)       # the inner models' clip of every slip

    def _at_clip(self, pred: SlipPrediction) -> bool:
        """Whether a slip this wrapper returns from the iteration is at the output clip."""
        lim = self.output_limit
        beta = abs(pred.beta_l) >= lim or abs(pred.beta_r) >= lim
        if self.components == "beta":
            return beta
        alpha = abs(pred.alpha) >= lim
        return alpha if self.components == "alpha" else beta or alpha

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, **kwargs: Any) -> SlipPrediction:
        at_ff = pred = self.inner.predict(wheel_l_ff, wheel_r_ff, v_d, omega_d, x, y, **kwargs)
        step = math.hypot(pred.beta_l, pred.beta_r)     # the first step's length times r
        for k in range(self.iterations):
            nxt = self.inner.predict(wheel_l_ff + pred.beta_l / self.r, wheel_r_ff + pred.beta_r / self.r,
                                     v_d, omega_d, x, y, **kwargs)
            if k + 1 < self.iterations:
                moved = math.hypot(nxt.beta_l - pred.beta_l, nxt.beta_r - pred.beta_r)
                if moved > self.MAX_CONTRACTION * step:
                    return at_ff
                step = moved
            pred = nxt
        if self.iterations and self._at_clip(pred):
            # a cubic off the band it was fitted on can run the iteration into the clip, where
            # every step "contracts": the clip is no fitted value (docs/research/compensated_inputs.md)
            return at_ff
        if self.components == "beta":
            return SlipPrediction(pred.beta_l, pred.beta_r, at_ff.alpha, at_ff.alpha_dot)
        if self.components == "alpha":
            return SlipPrediction(at_ff.beta_l, at_ff.beta_r, pred.alpha, pred.alpha_dot)
        return pred
