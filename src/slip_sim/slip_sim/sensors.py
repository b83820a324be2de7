"""Sensor model: measured = true + N(0, sigma^2) (seed eq. 1, Table I).

Table I gives sigma for the encoders (0.01 rad/s), the GPS velocity (0.02 m/s per axis) and the
gyro (0.01 rad/s). The seed also uses RTK-GPS position and IMU yaw but gives no noise for them;
``gps_position_sigma = 0.002 m`` (RTK fix grade) and ``yaw_sigma = 0.001 rad`` (a good
AHRS, e.g. the XSens MTi-300 the seed names) are our defaults, not the seed's.

Every robot owns one seeded ``numpy.random.Generator``; the draws of one ``measure`` call are
taken in a fixed order (wheel_l, wheel_r, x, y, vx, vy, yaw, yaw_rate), so a run is
reproducible for a seed. With noise disabled the measurement is the ground truth exactly and
no random number is drawn.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from slip_sim.vehicle import VehicleState

__all__ = ["SensorNoise", "Measurement", "SensorModel"]


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the additive Gaussian sensor noise."""

    encoder_sigma: float = 0.01  # rad/s, seed Table I
    gps_velocity_sigma: float = 0.02  # m/s per world axis, seed Table I
    gyro_sigma: float = 0.01  # rad/s, seed Table I
    gps_position_sigma: float = 0.002  # m, not in the seed (RTK default)
    yaw_sigma: float = 0.001  # rad, not in the seed (IMU default)
    enabled: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "enabled":
                continue
            val = getattr(self, f.name)
            if not isinstance(val, (int, float)) or not math.isfinite(val) or val < 0:
                raise ValueError(f"SensorNoise.{f.name} must be a finite number >= 0, got {val!r}")

    def sigmas(self) -> np.ndarray:
        """Sigma of each drawn channel in draw order (wheel_l, wheel_r, x, y, vx, vy, yaw, yaw_rate)."""
        return np.array([self.encoder_sigma, self.encoder_sigma,
                         self.gps_position_sigma, self.gps_position_sigma,
                         self.gps_velocity_sigma, self.gps_velocity_sigma,
                         self.yaw_sigma, self.gyro_sigma])

    def covariances(self) -> dict[str, float]:
        """Diagonal variances for ROS covariance fields (0 when noise is disabled).

        Keys: ``wheel`` (rad/s)^2, ``position`` m^2 (per axis), ``velocity`` (m/s)^2 (per axis),
        ``yaw`` rad^2, ``yaw_rate`` (rad/s)^2.
        """
        k = 1.0 if self.enabled else 0.0
        return {
            "wheel": k * self.encoder_sigma ** 2,
            "position": k * self.gps_position_sigma ** 2,
            "velocity": k * self.gps_velocity_sigma ** 2,
            "yaw": k * self.yaw_sigma ** 2,
            "yaw_rate": k * self.gyro_sigma ** 2,
        }


@dataclass
class Measurement:
    """One sample of every sensor. Velocities are world-frame (GPS); yaw from the IMU.

    ``yaw`` is the simulator's heading plus noise, not wrapped (wrap it where a message needs it).
    """

    wheel_l: float
    wheel_r: float
    x: float
    y: float
    vx: float
    vy: float
    yaw: float
    yaw_rate: float
    stamp: float


class SensorModel:
    """Noisy sensors of one robot.

    Args:
        noise: sigmas and the on/off switch.
        seed: an int seed or a ``numpy.random.Generator`` (used as given, not copied).
    """

    def __init__(self, noise: SensorNoise | None = None,
                 seed: int | np.random.Generator | None = 0) -> None:
        self.noise = noise or SensorNoise()
        if isinstance(seed, np.random.Generator):
            self.rng = seed
        else:
            if seed is None:
                raise ValueError("SensorModel needs a seed or a Generator (runs must be reproducible)")
            self.rng = np.random.default_rng(int(seed))
        self._sigmas = self.noise.sigmas()

    def measure(self, state: VehicleState, stamp: float) -> Measurement:
        """Sample all sensors at the true ``state`` (seed eq. 1)."""
        truth = np.array([state.wheel_l, state.wheel_r, state.x, state.y, state.vx, state.vy,
                          state.theta, state.omega], dtype=float)
        if not np.all(np.isfinite(truth)):
            raise ValueError("cannot measure a non-finite vehicle state")
        if self.noise.enabled:
            truth = truth + self._sigmas * self.rng.standard_normal(truth.size)
        return Measurement(*(float(t) for t in truth), stamp=float(stamp))

    def covariances(self) -> dict[str, float]:
        """See :meth:`SensorNoise.covariances`."""
        return self.noise.covariances()

    @staticmethod
    def from_config(config: dict[str, Any], seed: int | np.random.Generator) -> "SensorModel":
        """Build from a mapping of SensorNoise field names (unknown keys raise ValueError)."""
        names = {f.name for f in fields(SensorNoise)}
        unknown = set(config) - names
        if unknown:
            raise ValueError(f"unknown sensor noise keys: {', '.join(sorted(unknown))}")
        return SensorModel(SensorNoise(**config), seed)
