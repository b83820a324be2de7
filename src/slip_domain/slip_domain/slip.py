"""Slip from sensor signals (seed III-B, eq. 11-16) and its inverse.

Definitions (REP-103: world ENU, body x forward, y left):

- eq. 11-12: ``v_b = R(theta)^T [v_x, v_y]`` with ``R(theta) = [[c, -s], [s, c]]``
- eq. 13:    ``v_enc = r * qdot`` (sprocket radius r; the seed calls it R)
- eq. 14:    ``v_track_L = v_b,x - omega B/2``, ``v_track_R = v_b,x + omega B/2`` (B = track spacing)
- eq. 15:    ``beta = v_enc - v_track``  (m/s; > 0 when the track spins faster than it moves)
- eq. 16:    ``alpha = atan2(v_b,y, v_b,x)`` (rad)

All functions are vectorised over numpy broadcasting; scalar inputs give numpy scalars.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from slip_domain.geometry import SPROCKET_RADIUS, TRACK_SPACING

__all__ = ["slip_from_measurements", "kinematics_from_slip", "kinematic_rates", "body_velocity",
           "TRACK_SPACING", "SPROCKET_RADIUS"]


def _arrays(names: tuple[str, ...], values: tuple[Any, ...]) -> list[np.ndarray]:
    out = []
    for name, val in zip(names, values):
        arr = np.asarray(val, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite")
        out.append(arr)
    try:
        return list(np.broadcast_arrays(*out))  # every output gets the common shape
    except ValueError:
        raise ValueError("input shapes do not broadcast: "
                         + ", ".join(f"{n}{a.shape}" for n, a in zip(names, out))) from None


def _geometry(track_spacing: float, sprocket_radius: float) -> tuple[float, float]:
    B, r = float(track_spacing), float(sprocket_radius)
    if not (np.isfinite(B) and B > 0.0 and np.isfinite(r) and r > 0.0):
        raise ValueError(f"track_spacing and sprocket_radius must be > 0, got {B}, {r}")
    return B, r


def _out(a: np.ndarray) -> np.ndarray:
    return a[()] if a.ndim == 0 else a


def body_velocity(vx: Any, vy: Any, yaw: Any) -> tuple[np.ndarray, np.ndarray]:
    """Seed eq. 11-12: world velocity (vx, vy) rotated into the body frame, (v_b,x, v_b,y)."""
    vx, vy, yaw = _arrays(("vx", "vy", "yaw"), (vx, vy, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    return _out(c * vx + s * vy), _out(-s * vx + c * vy)


def slip_from_measurements(wheel_l: Any, wheel_r: Any, vx: Any, vy: Any, yaw: Any, yaw_rate: Any,
                           track_spacing: float = TRACK_SPACING,
                           sprocket_radius: float = SPROCKET_RADIUS):
    """Longitudinal slips and side-slip angle from encoders, GPS velocity and IMU (seed eq. 11-16).

    Args:
        wheel_l, wheel_r: sprocket speeds qdot_L, qdot_R (rad/s).
        vx, vy: world-frame velocity (m/s).
        yaw: heading theta (rad); yaw_rate: omega (rad/s).

    Returns:
        (beta_l, beta_r, alpha): m/s, m/s, rad.
    """
    B, r = _geometry(track_spacing, sprocket_radius)
    names = ("wheel_l", "wheel_r", "vx", "vy", "yaw", "yaw_rate")
    values = (wheel_l, wheel_r, vx, vy, yaw, yaw_rate)
    wl: np.float64 | np.ndarray
    wr: np.float64 | np.ndarray
    om: np.float64 | np.ndarray
    if all(type(v) is float for v in values):
        # one sample (the estimator node, every step): numpy scalars, without the array checks
        for name, val in zip(names, values):
            if not math.isfinite(val):
                raise ValueError(f"{name} must be finite")
        wl, wr, vx, vy, yaw, om = (np.float64(v) for v in values)
    else:
        wl, wr, vx, vy, yaw, om = _arrays(names, values)
    c, s = np.cos(yaw), np.sin(yaw)
    vbx = c * vx + s * vy  # eq. 12
    vby = -s * vx + c * vy
    v_track_l = vbx - 0.5 * B * om  # eq. 14
    v_track_r = vbx + 0.5 * B * om
    beta_l = r * wl - v_track_l  # eq. 13, 15
    beta_r = r * wr - v_track_r
    alpha = np.arctan2(vby, vbx)  # eq. 16
    return _out(beta_l), _out(beta_r), _out(alpha)


def kinematic_rates(v: Any, omega: Any, theta: Any, alpha: Any):
    """Unicycle with side slip, seed eq. 2 corrected (docs/model.md section 7).

    ``xdot = v (cos theta - sin theta tan alpha)``, ``ydot = v (sin theta + cos theta tan alpha)``,
    ``thetadot = omega``, where v is the body-x (forward) velocity. The seed's printed
    ``v/sin(alpha) sin(theta + alpha)`` for ydot is a typo (it blows up at alpha = 0);
    ``v/cos(alpha) sin(theta + alpha)`` expands to the form used here.
    """
    v, omega, theta, alpha = _arrays(("v", "omega", "theta", "alpha"), (v, omega, theta, alpha))
    t = np.tan(alpha)
    c, s = np.cos(theta), np.sin(theta)
    return _out(v * (c - s * t)), _out(v * (s + c * t)), _out(omega + 0.0 * v)


def kinematics_from_slip(wheel_l: Any, wheel_r: Any, beta_l: Any, beta_r: Any, alpha: Any, yaw: Any,
                         track_spacing: float = TRACK_SPACING,
                         sprocket_radius: float = SPROCKET_RADIUS):
    """Inverse of :func:`slip_from_measurements`: world velocity and yaw rate from slips.

    From eq. 15: ``v_track = r qdot - beta``; eq. 14 gives ``v_b,x = (v_track_L + v_track_R)/2``
    and ``omega = (v_track_R - v_track_L)/B``; then the corrected eq. 2 gives (vx, vy).

    The round trip is exact when (v_b,x, alpha) are consistent with atan2, i.e. |alpha| < pi/2
    for forward motion; at v_b,x = 0 the lateral velocity cannot be recovered from alpha.

    Returns:
        (vx, vy, yaw_rate).
    """
    B, r = _geometry(track_spacing, sprocket_radius)
    wl, wr, bl, br, al, yaw = _arrays(("wheel_l", "wheel_r", "beta_l", "beta_r", "alpha", "yaw"),
                                      (wheel_l, wheel_r, beta_l, beta_r, alpha, yaw))
    v_track_l = r * wl - bl
    v_track_r = r * wr - br
    vbx = 0.5 * (v_track_l + v_track_r)
    omega = (v_track_r - v_track_l) / B
    vx, vy, _ = kinematic_rates(vbx, omega, yaw, al)
    return _out(np.asarray(vx)), _out(np.asarray(vy)), _out(np.asarray(omega + 0.0 * yaw))
