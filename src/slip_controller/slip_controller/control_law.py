"""One control period of the compensating tracking controller (seed Sec. III-A and III-D).

Shared by the controller node and the pure closed-loop simulation so both run the same law:
the slip predictor is evaluated at the feedforward wheel speeds of the reference (v_d, omega_d)
(docs/model.md 8b: feeding measured slip back diverges), alpha and its rate enter the Lyapunov law
(seed eq. 8-9), and beta compensates the wheel command (seed eq. 19).
"""
from __future__ import annotations

from dataclasses import dataclass

from slip_controller.lyapunov import ControllerGains, TrackingErrors, compensate, lyapunov_control, wheel_speeds
from slip_controller.predictors import SlipPrediction, SlipPredictor
from slip_controller.trajectory import ReferenceSample


@dataclass(frozen=True)
class WheelCommand:
    wheel_l: float                # commanded left sprocket speed (rad/s)
    wheel_r: float                # commanded right sprocket speed (rad/s)
    prediction: SlipPrediction    # slip used for compensation
    errors: TrackingErrors        # seed eq. 3-6 at this period
    wheel_l_ff: float             # feedforward sprocket speeds from (v_d, omega_d) (rad/s)
    wheel_r_ff: float


def compute_wheel_command(x: float, y: float, theta: float, reference: ReferenceSample,
                          predictor: SlipPredictor, gains: ControllerGains,
                          track_spacing: float, sprocket_radius: float) -> WheelCommand:
    """Wheel command for a measured pose (x, y, theta) and the reference at the same time."""
    B, r = track_spacing, sprocket_radius
    ff_l, ff_r = wheel_speeds(reference.v, reference.omega, B, r)
    rate_l, rate_r = wheel_speeds(reference.v_dot, reference.omega_dot, B, r)  # linear map
    pred = predictor.predict(ff_l, ff_r, reference.v, reference.omega, x, y,
                             wheel_l_rate=rate_l, wheel_r_rate=rate_r,
                             v_dot=reference.v_dot, omega_dot=reference.omega_dot)
    v_cmd, w_cmd, errors = lyapunov_control((x, y, theta), reference, pred.alpha, pred.alpha_dot, gains)
    q_l, q_r = compensate(*wheel_speeds(v_cmd, w_cmd, B, r), pred.beta_l, pred.beta_r, r)
    return WheelCommand(float(q_l), float(q_r), pred, errors, float(ff_l), float(ff_r))
