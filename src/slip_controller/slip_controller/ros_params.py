"""Trajectory parameters shared by the controller node and the orchestrator (ROS side)."""
from __future__ import annotations

from typing import Any

from slip_common.ros_util import Param, ParameterValidationError, finite_array, non_negative, positive

from slip_controller.trajectory import (DEFAULT_LAP_TIME, DEFAULT_RAMP_TIME, SEED_VIA_POINTS,
                                        Trajectory)


def trajectory_params() -> list[Param]:
    return [
        Param("via_points_x", [float(p[0]) for p in SEED_VIA_POINTS],
              "x of the loop's via points, first not repeated (m)", finite_array(min_length=3)),
        Param("via_points_y", [float(p[1]) for p in SEED_VIA_POINTS],
              "y of the loop's via points (m)", finite_array(min_length=3)),
        Param("lap_time", float(DEFAULT_LAP_TIME), "Time for one lap of the loop, t_tot (s)", positive),
        Param("ramp_time", float(DEFAULT_RAMP_TIME), "Start-up ramp from rest (s)", non_negative),
        Param("exact_omega_dot", True,
              "Use the spline's exact d(omega_d)/dt instead of the seed's omega_dot = 0 (eq. 26)"),
    ]


def trajectory_from(values: dict[str, Any]) -> Trajectory:
    xs, ys = list(values["via_points_x"]), list(values["via_points_y"])
    if len(xs) != len(ys):
        raise ParameterValidationError("parameters 'via_points_x' and 'via_points_y' differ in length")
    try:
        return Trajectory(list(zip(xs, ys)), lap_time=values["lap_time"], ramp_time=values["ramp_time"],
                          exact_omega_dot=bool(values["exact_omega_dot"]))
    except ValueError as exc:
        raise ParameterValidationError(f"trajectory parameters: {exc}") from exc

