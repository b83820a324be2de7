"""Planar rotations as the fleet's messages carry them: a yaw about z as a unit quaternion
(REP-103: z up, yaw counter-clockwise from +x)."""
from __future__ import annotations

import math


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad, in (-pi, pi]) of a quaternion; for a pure yaw rotation exactly its angle."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by yaw about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)
