"""Pluggable slip predictors for the compensating controller (seed Sec. III-D).

Every predictor is evaluated at the *feedforward* operating point, i.e. the wheel
speeds of the reference (v_d, omega_d), never at the measured slip: docs/model.md 8b
found that feeding the last measured beta straight back into the wheel command
diverges, because the compensation then chases its own effect.

alpha_dot (needed by seed eq. 9) is the derivative of the predicted alpha along
the feedforward motion: a central directional difference of the predictor's own
alpha over a short time step ``ALPHA_DOT_STEP``, moving the operating point along
its rate (wheel-speed rates for wheel-space models, (v_dot, omega_dot) for the
exponential model). We chose this over finite differences between successive
calls because it is stateless and does not spike when the robot crosses a patch
boundary (alpha jumps there, but its rate within a patch's model does not).
The rates come from the reference: v_dot by seed eq. 25 and omega_dot = 0 by seed
eq. 26 (unless the trajectory is built with exact_omega_dot=True); the caller
maps them to wheel-speed rates with lyapunov.wheel_speeds, which is linear.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np

ALPHA_DOT_STEP = 1e-3  # s, half-width of the directional difference for alpha_dot

WheelModel = Callable[[np.ndarray, np.ndarray], Any]


@dataclass(frozen=True)
class SlipPrediction:
    """Predicted slip: beta_l, beta_r (m/s, seed eq. 15), alpha (rad, eq. 16), alpha_dot (rad/s)."""

    beta_l: float = 0.0
    beta_r: float = 0.0
    alpha: float = 0.0
    alpha_dot: float = 0.0


ZERO_PREDICTION = SlipPrediction()


@runtime_checkable
class SlipPredictor(Protocol):
    """Anything that predicts slip at the feedforward operating point."""

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        ...


def _check_finite(**vals: float) -> None:
    for name, val in vals.items():
        if not math.isfinite(val):
            raise ValueError(f"slip predictor: {name} is not finite ({val!r})")


def _as_three_by_n(out: Any, n: int) -> np.ndarray:
    """Normalise a model's output (tuple of 3, (3, N) or (N, 3)) to a (3, N) float array."""
    if isinstance(out, (tuple, list)):
        if len(out) != 3:
            raise ValueError(f"slip model must return 3 outputs (beta_l, beta_r, alpha), got {len(out)}")
        arr = np.vstack([np.broadcast_to(np.asarray(o, dtype=float).reshape(-1), (n,)) for o in out])
    else:
        arr = np.asarray(out, dtype=float)
        if arr.shape == (3,) and n == 1:
            arr = arr.reshape(3, 1)
        elif arr.shape == (n, 3) and n != 3:
            arr = arr.T
        if arr.shape != (3, n):
            raise ValueError(f"slip model output has shape {arr.shape}, expected (3, {n})")
    return arr


def _call_wheel_model(model: Any, wl: np.ndarray, wr: np.ndarray) -> np.ndarray:
    fn = model.predict if hasattr(model, "predict") else model
    return _as_three_by_n(fn(wl, wr), wl.shape[0])


def _wheel_space_prediction(fn: Callable[[np.ndarray, np.ndarray], np.ndarray], wl: float, wr: float,
                            wl_rate: float, wr_rate: float) -> SlipPrediction:
    """Evaluate a (wl, wr) -> (3, N) model at the operating point and along its rate (one call)."""
    if wl_rate == 0.0 and wr_rate == 0.0:
        out = fn(np.array([wl]), np.array([wr]))
        return SlipPrediction(float(out[0, 0]), float(out[1, 0]), float(out[2, 0]), 0.0)
    h = ALPHA_DOT_STEP
    wls = np.array([wl, wl + h * wl_rate, wl - h * wl_rate])
    wrs = np.array([wr, wr + h * wr_rate, wr - h * wr_rate])
    out = fn(wls, wrs)
    alpha_dot = (out[2, 1] - out[2, 2]) / (2.0 * h)
    return SlipPrediction(float(out[0, 0]), float(out[1, 0]), float(out[2, 0]), float(alpha_dot))


def _point_prediction(point: Callable[[float, float], tuple[float, float, float]], wl: float, wr: float,
                      wl_rate: float, wr_rate: float) -> SlipPrediction:
    """``_wheel_space_prediction`` for a model with a plain-float ``predict_point(wl, wr)`` (a
    PatchModel): the same three points, without numpy's per-call cost."""
    beta_l, beta_r, alpha = point(wl, wr)
    if wl_rate == 0.0 and wr_rate == 0.0:
        return SlipPrediction(beta_l, beta_r, alpha, 0.0)
    h = ALPHA_DOT_STEP
    a_plus = point(wl + h * wl_rate, wr + h * wr_rate)[2]
    a_minus = point(wl - h * wl_rate, wr - h * wr_rate)[2]
    return SlipPrediction(beta_l, beta_r, alpha, (a_plus - a_minus) / (2.0 * h))


class NoCompensation:
    """Baseline: the vehicle is controlled as a slip-free unicycle (seed Sec. V, strategy 1)."""

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        return ZERO_PREDICTION


class ExponentialPredictor:
    """Exponential slip approximation (docs/model.md 8) with the constants at the friction under the robot.

    terrain: a patch map or a smooth friction field (``friction_at(x, y)``); constants_table:
    {mu: ExponentialConstants}, as returned by exponential.load_constants(). The constants are
    the table's, interpolated linearly in mu between the entries that bracket the friction
    (exponential.interpolate_constants): on a patch map whose frictions are the table's entries,
    each patch's own entry.
    """

    CACHE_SIZE = 4096   # frictions remembered: a patch map has a few, a field one per position

    def __init__(self, terrain: Any, constants_table: Mapping[float, Any]) -> None:
        from slip_controller.exponential import exponential_slip, interpolate_constants

        if not constants_table:
            raise ValueError("ExponentialPredictor: empty constants table")
        if not callable(getattr(terrain, "friction_at", None)):
            raise ValueError("ExponentialPredictor: terrain must have friction_at(x, y)")
        self.terrain = terrain
        self.table = dict(constants_table)
        self._slip = exponential_slip
        self._interpolate = interpolate_constants
        self._cache: dict[float, Any] = {}

    def constants_at(self, x: float, y: float) -> Any:
        mu = float(self.terrain.friction_at(x, y))
        c = self._cache.get(mu)
        if c is None:
            c = self._interpolate(self.table, mu)
            if len(self._cache) < self.CACHE_SIZE:
                self._cache[mu] = c
        return c

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        _check_finite(v_d=v_d, omega_d=omega_d, x=x, y=y, v_dot=v_dot, omega_dot=omega_dot)
        c = self.constants_at(x, y)
        beta_l, beta_r, alpha = self._slip(v_d, omega_d, c)
        alpha_dot = 0.0
        if v_dot != 0.0 or omega_dot != 0.0:
            h = ALPHA_DOT_STEP
            a_plus = self._slip(v_d + h * v_dot, omega_d + h * omega_dot, c)[2]
            a_minus = self._slip(v_d - h * v_dot, omega_d - h * omega_dot, c)[2]
            alpha_dot = (float(a_plus) - float(a_minus)) / (2.0 * h)
        return SlipPrediction(float(beta_l), float(beta_r), float(alpha), float(alpha_dot))


class LearnedPredictor:
    """Per-patch wheel-speed models (the hook for the IRLS fits, seed Sec. III-C/D).

    models: {patch index: model}; a model is a callable (wl, wr) -> (beta_l, beta_r, alpha)
    or an object with such a ``predict`` method, taking arrays and returning a tuple of
    three arrays or a (3, N) array. Patches without a model predict zero slip (seed:
    no compensation before the first fit). Optional clipping as in the seed's code:
    input_clip=(0, 11) rad/s on wheel speeds, output_clip=1.0 on |outputs|.
    """

    def __init__(self, terrain: Any, models: Mapping[int, Any] | None = None,
                 input_clip: tuple[float, float] | None = None, output_clip: float | None = None) -> None:
        self.terrain = terrain
        self.models: dict[int, Any] = {}
        for patch, model in (models or {}).items():
            self.set_model(patch, model)
        if input_clip is not None and not input_clip[0] < input_clip[1]:
            raise ValueError(f"input_clip must be (lo, hi) with lo < hi, got {input_clip}")
        if output_clip is not None and not output_clip > 0:
            raise ValueError(f"output_clip must be positive, got {output_clip}")
        self.input_clip = input_clip
        self.output_clip = output_clip

    def set_model(self, patch: int, model: Any) -> None:
        """Install or replace the model of one patch (e.g. after an IRLS refit)."""
        if not 0 <= int(patch) < self.terrain.num_patches:
            raise ValueError(f"patch {patch} outside 0..{self.terrain.num_patches - 1}")
        if not (callable(model) or callable(getattr(model, "predict", None))):
            raise ValueError("model must be callable or have a predict(wl, wr) method")
        self.models[int(patch)] = model

    def clear_model(self, patch: int) -> None:
        self.models.pop(int(patch), None)

    def _evaluate(self, model: Any, wl: np.ndarray, wr: np.ndarray) -> np.ndarray:
        if self.input_clip is not None:
            wl = np.clip(wl, *self.input_clip)
            wr = np.clip(wr, *self.input_clip)
        out = _call_wheel_model(model, wl, wr)
        if self.output_clip is not None:
            out = np.clip(out, -self.output_clip, self.output_clip)
        return out

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        _check_finite(wheel_l_ff=wheel_l_ff, wheel_r_ff=wheel_r_ff, x=x, y=y,
                      wheel_l_rate=wheel_l_rate, wheel_r_rate=wheel_r_rate)
        model = self.models.get(self.terrain.patch_at(x, y))
        if model is None:
            return ZERO_PREDICTION
        point = getattr(model, "predict_point", None)
        if point is not None and self.input_clip is None and self.output_clip is None:
            return _point_prediction(point, wheel_l_ff, wheel_r_ff, wheel_l_rate, wheel_r_rate)
        return _wheel_space_prediction(lambda a, b: self._evaluate(model, a, b),
                                       wheel_l_ff, wheel_r_ff, wheel_l_rate, wheel_r_rate)


class OraclePredictor:
    """Test/analysis oracle: slip_fn(wl, wr, mu) -> (beta_l, beta_r, alpha), e.g. the simulator's
    true steady-state slip, with mu of the patch under the robot's centre."""

    def __init__(self, terrain: Any, slip_fn: Callable[[np.ndarray, np.ndarray, float], Any]) -> None:
        if not callable(slip_fn):
            raise ValueError("slip_fn must be callable")
        self.terrain = terrain
        self.slip_fn = slip_fn

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        _check_finite(wheel_l_ff=wheel_l_ff, wheel_r_ff=wheel_r_ff, x=x, y=y,
                      wheel_l_rate=wheel_l_rate, wheel_r_rate=wheel_r_rate)
        mu = float(self.terrain.patch_friction(self.terrain.patch_at(x, y)))
        return _wheel_space_prediction(
            lambda a, b: _as_three_by_n(self.slip_fn(a, b, mu), a.shape[0]),
            wheel_l_ff, wheel_r_ff, wheel_l_rate, wheel_r_rate)


class PositionAwarePredictor:
    """Slip from the fleet's global position-aware model (slip_estimator.position_map.PositionSlipModel)
    at (feedforward wheel speeds, measured x, y); alpha_dot along the feedforward
    wheel-speed rates at that position (the robot's own motion across the map is not
    differentiated: like the per-patch predictor, which ignores a patch boundary ahead, it stays
    stateless)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        _check_finite(wheel_l_ff=wheel_l_ff, wheel_r_ff=wheel_r_ff, x=x, y=y,
                      wheel_l_rate=wheel_l_rate, wheel_r_rate=wheel_r_rate)
        out, rate = self.model.predict_with_rate(wheel_l_ff, wheel_r_ff, x, y, wheel_l_rate, wheel_r_rate)
        return SlipPrediction(float(out[0]), float(out[1]), float(out[2]), float(rate))
