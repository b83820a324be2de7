"""Parameters of the controller node, declared once (pure: no rclpy), and the trajectory they describe.

The node declares CONTROLLER_PARAMS (slip_common.ros_util.declare_parameters); the fleet
configuration (slip_fleet.config_schema) and docs/parameters.md read the same list.
"""
from __future__ import annotations

from typing import Any

from slip_common.params import (DERIVED, ROBOT_PARAM, WAIT_FOR_RECORDER_PARAM, Param, ParameterValidationError,
                                finite, finite_array, non_negative, one_of, positive)
from slip_common.stamps import max_sensor_age_param
from slip_sim.params import CONTROL_PERIOD_PARAM, TERRAIN_PARAMS, VEHICLE_GEOMETRY_PARAMS

from slip_controller.exponential import DEFAULT_TABLE
from slip_controller.slip_variants import CompensatedInputPredictor
from slip_controller.trajectory import DEFAULT_LAP_TIME, DEFAULT_RAMP_TIME, SEED_VIA_POINTS, Trajectory

# the slip compensation strategies of the seed's comparison (section V), in its order, and issue 15's
# position-aware map (the fleet's IRLS over wheel speeds and position, told only the map's extent)
STRATEGIES = ("none", "exponential", "irls", "irls_position")
LEARNED_STRATEGIES = ("irls", "irls_position")     # compensate with the consensus node's global model
# issue 15 part 1: the tracking floor, an earlier run's true instantaneous slip replayed by step
# (slip_controller.replay); a diagnostic, not one of the compared strategies
ORACLE_STRATEGIES = ("replay",)
# which slips of a learned model are evaluated at the compensated wheel speeds (slip_variants)
COMPENSATED_INPUTS = ("none", *CompensatedInputPredictor.COMPONENTS)

TRAJECTORY_PARAMS: tuple[Param, ...] = (
    Param("via_points_x", [float(p[0]) for p in SEED_VIA_POINTS],
          "x of the loop's via points, first not repeated (m)", finite_array(min_length=3), DERIVED),
    Param("via_points_y", [float(p[1]) for p in SEED_VIA_POINTS],
          "y of the loop's via points (m)", finite_array(min_length=3), DERIVED),
    Param("lap_time", float(DEFAULT_LAP_TIME), "Time for one lap of the loop, t_tot (s)", positive,
          "trajectory.lap_time"),
    Param("ramp_time", float(DEFAULT_RAMP_TIME), "Start-up ramp from rest (s)", non_negative, "trajectory.ramp_time"),
    Param("exact_omega_dot", True, "Feedforward d(omega_d)/dt from the spline instead of the seed's "
          "omega_dot = 0 (eq. 26)", None, "trajectory.exact_omega_dot"),
)

CONTROLLER_PARAMS: tuple[Param, ...] = (
    ROBOT_PARAM,
    Param("strategy", "irls", "Slip compensation: " + ", ".join(STRATEGIES + ORACLE_STRATEGIES),
          one_of(*STRATEGIES, *ORACLE_STRATEGIES), "strategy"),
    Param("phase", 0.0, "Start phase of this robot on the loop, spline time (s)", finite, DERIVED),
    Param("k_p", 10.0, "Position gain k_p of seed eq. 9 (1/s)", positive, "controller.k_p"),
    Param("k_theta", 1.0, "Heading gain k_theta of seed eq. 9 (1/s)", positive, "controller.k_theta"),
    max_sensor_age_param("controller.max_sensor_age"),
    CONTROL_PERIOD_PARAM,
    *VEHICLE_GEOMETRY_PARAMS,
    Param("compensated_inputs", "none", "Learned models: which slips are evaluated at the wheel speeds the "
          "compensated command will turn, w = w_ff + beta(w)/r (2 fixed-point steps, issue 15 part 3), instead "
          "of at the feedforward w_ff: none (the seed's), beta (beta_l and beta_r; alpha at w_ff) or all. "
          "Both lower the position and course error and raise the body-heading error; all moves both "
          "further (README, Compensated inputs for beta only)", one_of(*COMPENSATED_INPUTS),
          "controller.compensated_inputs"),
    Param("exponential_constants", DEFAULT_TABLE, "Exponential-model constants per friction (strategy "
          "exponential): a shipped table (loop: identified at the loop's speed and turning radii; seed: "
          "model.md 8's protocol) or a YAML path", None, "controller.exponential_constants"),
    Param("replay_file", "", "Strategy replay: the .npz of true slip per step to feed forward "
          "(slip_controller.replay; bench/issue15.py --export-replay writes one)", None, "controller.replay_file"),
    *TRAJECTORY_PARAMS,
    *TERRAIN_PARAMS,
    WAIT_FOR_RECORDER_PARAM,
)


def trajectory_from(values: dict[str, Any]) -> Trajectory:
    """The Trajectory the trajectory parameters describe (ParameterValidationError when they disagree)."""
    xs, ys = list(values["via_points_x"]), list(values["via_points_y"])
    if len(xs) != len(ys):
        raise ParameterValidationError("parameters 'via_points_x' and 'via_points_y' differ in length")
    try:
        return Trajectory(list(zip(xs, ys)), lap_time=values["lap_time"], ramp_time=values["ramp_time"],
                          exact_omega_dot=bool(values["exact_omega_dot"]))
    except ValueError as exc:
        raise ParameterValidationError(f"trajectory parameters: {exc}") from exc


def trajectory_parameters(trajectory: Trajectory) -> dict[str, Any]:
    """The trajectory parameters of a Trajectory (what the fleet gives the controller)."""
    return {"via_points_x": [float(v) for v in trajectory.via_points[:, 0]],
            "via_points_y": [float(v) for v in trajectory.via_points[:, 1]],
            "lap_time": float(trajectory.lap_time), "ramp_time": float(trajectory.ramp_time),
            "exact_omega_dot": bool(trajectory.exact_omega_dot)}
