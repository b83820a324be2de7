"""Lyapunov tracking controller with slip (seed eq. 3-10) and wheel compensation (seed eq. 19).

Model (docs/model.md 7, seed eq. 2 corrected): xdot = v (cos th - sin th tan a),
ydot = v (sin th + cos th tan a), thdot = omega, with side-slip angle a = alpha.

Heading arithmetic (docs/model.md 7): e_theta is wrapped to [-pi, pi) and
Delta = 2 theta_d + e_theta rather than theta + theta_d with raw angles; a 2 pi
offset between an unwrapped heading and theta_d would otherwise flip the sign of
sin(psi - (alpha + Delta)/2) and the loop diverges.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

ArrayLike = float | np.ndarray

# (e_theta + alpha)/2 -> +-pi/2 (robot facing backwards) makes eq. 9 singular;
# the cosine is held away from 0 with its sign kept, so the command stays finite.
COS_FLOOR = 1e-2


def wrap_angle(a: ArrayLike) -> ArrayLike:
    """Wrap to [-pi, pi)."""
    if type(a) is float:
        # Python's float % is numpy's mod for doubles (fmod, then the divisor's sign): same bits
        return (a + math.pi) % (2.0 * math.pi) - math.pi
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return float(w) if np.ndim(w) == 0 else w


@dataclass
class ControllerGains:
    """Gains of seed eq. 9: k_p (1/s) on position, k_theta (1/s) on heading.

    Defaults are Locosim's (k_p = 10, k_theta = 1); the seed's authors used k_theta = 3.
    """

    k_p: float = 10.0
    k_theta: float = 1.0

    def __post_init__(self) -> None:
        for name in ("k_p", "k_theta"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float, np.floating, np.integer)) and np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive finite number, got {val!r}")
        self.k_p = float(self.k_p)
        self.k_theta = float(self.k_theta)


@dataclass
class TrackingErrors:
    """Seed eq. 3-6: e_x, e_y (m), e_theta (rad, wrapped), e_xy (m), psi (rad), delta (rad, eq. 5)."""

    e_x: ArrayLike
    e_y: ArrayLike
    e_theta: ArrayLike
    e_xy: ArrayLike
    psi: ArrayLike
    delta: ArrayLike


def tracking_errors(x: ArrayLike, y: ArrayLike, theta: ArrayLike,
                    x_d: ArrayLike, y_d: ArrayLike, theta_d: ArrayLike) -> TrackingErrors:
    """Errors of seed eq. 3-6 with the docs/model.md 7 heading arithmetic."""
    if _all_floats(x, y, theta, x_d, y_d, theta_d):
        # one robot, one step (the controller node): the same operations on Python floats; the
        # transcendental ones stay numpy's (math.atan2 and math.hypot may differ in the last bit)
        e_x, e_y = x - x_d, y - y_d
        e_theta = wrap_angle(theta - theta_d)
        return TrackingErrors(e_x, e_y, e_theta, float(np.hypot(e_x, e_y)), float(np.arctan2(e_y, e_x)),
                              2.0 * theta_d + e_theta)
    e_x = np.subtract(x, x_d)
    e_y = np.subtract(y, y_d)
    e_theta = wrap_angle(np.subtract(theta, theta_d))             # seed eq. 3, wrapped
    e_xy = np.hypot(e_x, e_y)                                     # seed eq. 6
    psi = np.arctan2(e_y, e_x)                                    # seed eq. 4
    delta = 2.0 * np.asarray(theta_d, dtype=float) + e_theta      # seed eq. 5, docs/model.md 7
    return TrackingErrors(e_x, e_y, e_theta, e_xy, psi, delta)


def _all_floats(*vals) -> bool:
    return all(type(v) is float for v in vals)


def _guarded_cos(h: ArrayLike) -> ArrayLike:
    c = np.cos(h)
    return np.where(c >= 0.0, np.maximum(c, COS_FLOOR), np.minimum(c, -COS_FLOOR))


def lyapunov_control(state_xy_theta: Sequence[float], reference, alpha: ArrayLike,
                     alpha_dot: ArrayLike, gains: ControllerGains | None = None
                     ) -> tuple[ArrayLike, ArrayLike, TrackingErrors]:
    """Body speed and yaw rate commands (seed eq. 8-9).

    state_xy_theta: (x, y, theta) of the robot (theta any branch);
    reference: anything with x, y, theta, v, omega (e.g. trajectory.ReferenceSample);
    alpha, alpha_dot: predicted side-slip angle (rad) and its rate (rad/s), 0 for none.
    Returns (v, omega, errors).
    """
    gains = gains if gains is not None else ControllerGains()
    x, y, theta = state_xy_theta
    vals = (x, y, theta, alpha, alpha_dot, reference.x, reference.y, reference.theta,
            reference.v, reference.omega)
    if not all(math.isfinite(v) if isinstance(v, (float, int)) else np.all(np.isfinite(v)) for v in vals):
        raise ValueError("lyapunov_control: non-finite state, reference or slip input")
    err = tracking_errors(x, y, theta, reference.x, reference.y, reference.theta)
    v_d, omega_d = reference.v, reference.omega
    if _all_floats(theta, alpha, alpha_dot, v_d, omega_d, err.e_xy):
        return _control_of_floats(theta, alpha, alpha_dot, v_d, omega_d, err, gains)
    # seed eq. 9
    dv = -gains.k_p * err.e_xy * np.cos(err.psi - (np.asarray(theta, float) + alpha))
    half = 0.5 * (err.e_theta + alpha)
    domega = (-v_d * err.e_xy * np.sin(err.psi - 0.5 * (alpha + err.delta)) / _guarded_cos(half)
              - gains.k_theta * np.sin(err.e_theta + alpha) - alpha_dot)
    # seed eq. 8
    v = (v_d + dv) * np.cos(alpha)
    omega = omega_d + domega
    if np.ndim(v) == 0:
        v, omega = float(v), float(omega)
    return v, omega, err


def _control_of_floats(theta: float, alpha: float, alpha_dot: float, v_d: float, omega_d: float,
                       err: TrackingErrors, gains: ControllerGains) -> tuple[float, float, TrackingErrors]:
    """lyapunov_control's seed eq. 8-9 for one robot in Python floats: the same operations in the
    same order, numpy's cos and sin (bit for bit the array path's)."""
    cos, sin = np.cos, np.sin
    dv = -gains.k_p * err.e_xy * float(cos(err.psi - (theta + alpha)))
    c = float(cos(0.5 * (err.e_theta + alpha)))
    c = max(c, COS_FLOOR) if c >= 0.0 else min(c, -COS_FLOOR)          # _guarded_cos
    domega = (-v_d * err.e_xy * float(sin(err.psi - 0.5 * (alpha + err.delta))) / c
              - gains.k_theta * float(sin(err.e_theta + alpha)) - alpha_dot)
    return (v_d + dv) * float(cos(alpha)), omega_d + domega, err


def lyapunov_value(e_xy: ArrayLike, e_theta: ArrayLike, alpha: ArrayLike = 0.0) -> ArrayLike:
    """Seed eq. 7: V = e_xy^2 / 2 + 1 - cos(e_theta + alpha)."""
    return 0.5 * np.square(e_xy) + 1.0 - np.cos(np.add(e_theta, alpha))


def lyapunov_derivative(e_xy: ArrayLike, psi: ArrayLike, theta: ArrayLike, e_theta: ArrayLike,
                        alpha: ArrayLike, gains: ControllerGains | None = None) -> ArrayLike:
    """Seed eq. 10: Vdot = -k_p e_xy^2 cos^2(psi - theta - alpha) - k_theta sin^2(e_theta + alpha).

    Holds along the closed loop of the side-slip kinematic model when the
    guarded cosine is inactive (|e_theta + alpha| away from pi).
    """
    gains = gains if gains is not None else ControllerGains()
    return (-gains.k_p * np.square(e_xy) * np.cos(np.subtract(psi, np.add(theta, alpha))) ** 2
            - gains.k_theta * np.sin(np.add(e_theta, alpha)) ** 2)


def wheel_speeds(v: ArrayLike, omega: ArrayLike, track_spacing: float,
                 sprocket_radius: float) -> tuple[ArrayLike, ArrayLike]:
    """Sprocket speeds (rad/s) of a skid-steer unicycle: qdot_{L,R} = (v -/+ omega B/2) / r (docs/model.md 7)."""
    if not (track_spacing > 0 and sprocket_radius > 0):
        raise ValueError("track_spacing and sprocket_radius must be positive")
    if _all_floats(v, omega):
        half = 0.5 * track_spacing * omega
        return (v - half) / sprocket_radius, (v + half) / sprocket_radius
    half = 0.5 * track_spacing * np.asarray(omega, dtype=float)
    ql = (np.asarray(v, dtype=float) - half) / sprocket_radius
    qr = (np.asarray(v, dtype=float) + half) / sprocket_radius
    if np.ndim(ql) == 0:
        return float(ql), float(qr)
    return ql, qr


def compensate(qdot_l_des: ArrayLike, qdot_r_des: ArrayLike, beta_l: ArrayLike, beta_r: ArrayLike,
               sprocket_radius: float) -> tuple[ArrayLike, ArrayLike]:
    """Seed eq. 19: qdot = (r qdot_des + beta) / r, so the track's ground speed matches r qdot_des."""
    if not sprocket_radius > 0:
        raise ValueError("sprocket_radius must be positive")
    if _all_floats(qdot_l_des, qdot_r_des, beta_l, beta_r):
        return ((sprocket_radius * qdot_l_des + beta_l) / sprocket_radius,
                (sprocket_radius * qdot_r_des + beta_r) / sprocket_radius)
    ql = (sprocket_radius * np.asarray(qdot_l_des, float) + beta_l) / sprocket_radius
    qr = (sprocket_radius * np.asarray(qdot_r_des, float) + beta_r) / sprocket_radius
    if np.ndim(ql) == 0:
        return float(ql), float(qr)
    return ql, qr
