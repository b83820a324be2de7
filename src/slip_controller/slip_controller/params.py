"""Parameters of the controller node, declared once (pure: no rclpy), and the trajectory they describe.

The node declares CONTROLLER_PARAMS (slip_common.ros_util.declare_parameters); the fleet
configuration (slip_bringup.config_schema) and docs/parameters.md read the same list.
"""
from __future__ import annotations

from typing import Any

from slip_common.params import (
    COMMON,
    DERIVED,
    ROBOT_PARAM,
    SEED,
    WAIT_FOR_RECORDER_PARAM,
    Param,
    ParameterValidationError,
    finite,
    finite_array,
    non_negative,
    one_of,
    positive,
)
from slip_common.shared_params import (
    CONTROL_PERIOD_PARAM,
    SECURITY_PARAMS,
    TERRAIN_PARAMS,
    VEHICLE_GEOMETRY_PARAMS,
)
from slip_common.stamps import max_sensor_age_param
from slip_controller.exponential import DEFAULT_TABLE
from slip_controller.trajectory import DEFAULT_LAP_TIME, DEFAULT_RAMP_TIME, SEED_VIA_POINTS, Trajectory

# the slip compensation strategies of the seed's comparison (section V), in its order, and the
# position-aware map (the fleet's IRLS over wheel speeds and position, told only the map's extent)
STRATEGIES = ("none", "exponential", "irls", "irls_position")
LEARNED_STRATEGIES = ("irls", "irls_position")     # compensate with the consensus node's global model
# the tracking floor, an earlier run's true instantaneous slip replayed by step
# (slip_controller.replay); a diagnostic, not one of the compared strategies
ORACLE_STRATEGIES = ("replay",)

TRAJECTORY_PARAMS: tuple[Param, ...] = (
    Param("via_points_x", [float(p[0]) for p in SEED_VIA_POINTS],
          "x of the loop's via points, first not repeated (m)", finite_array(min_length=3), DERIVED),
    Param("via_points_y", [float(p[1]) for p in SEED_VIA_POINTS],
          "y of the loop's via points (m)", finite_array(min_length=3), DERIVED),
    Param("lap_time", float(DEFAULT_LAP_TIME), "Time for one lap of the loop, t_tot (s)", positive,
          "trajectory.lap_time", group=COMMON),
    Param("ramp_time", float(DEFAULT_RAMP_TIME), "Start-up ramp from rest (s)", non_negative, "trajectory.ramp_time"),
    Param("exact_omega_dot", True, "Feedforward d(omega_d)/dt from the spline instead of the seed's "
          "omega_dot = 0 (eq. 26)", None, "trajectory.exact_omega_dot", group=SEED),
)

CONTROLLER_PARAMS: tuple[Param, ...] = (
    ROBOT_PARAM,
    Param("strategy", "irls", "Slip compensation: " + ", ".join(STRATEGIES + ORACLE_STRATEGIES),
          one_of(*STRATEGIES, *ORACLE_STRATEGIES), "strategy", group=COMMON),
    Param("phase", 0.0, "Start phase of this robot on the loop, spline time (s)", finite, DERIVED),
    Param("k_p", 10.0, "Position gain k_p of seed eq. 9 (1/s)", positive, "controller.k_p", group=COMMON),
    Param("k_theta", 1.0, "Heading gain k_theta of seed eq. 9 (1/s)", positive, "controller.k_theta", group=COMMON),
    max_sensor_age_param("controller.max_sensor_age"),
    CONTROL_PERIOD_PARAM,
    *VEHICLE_GEOMETRY_PARAMS,
    *SECURITY_PARAMS,
    Param("beta_at_commanded_speeds", False, "Learned models: evaluate beta_l, beta_r at the wheel speeds the "
          "compensated command will turn, w = w_ff + beta(w)/r (two fixed-point steps), instead of at the "
          "feedforward speeds w_ff of seed eq. 19; alpha stays at w_ff. Lowers the position and course error, raises "
          "the body-heading error (docs/research/compensated_inputs.md)", None, "controller.beta_at_commanded_speeds",
          group=COMMON),
    Param("alpha_at_commanded_speeds", False, "Learned models: evaluate alpha and its rate at the wheel speeds the "
          "compensated command will turn (as beta_at_commanded_speeds does beta_l, beta_r; both true: all three slips "
          "there). Lowers the position error further, raises the body-heading error "
          "(docs/research/compensated_inputs.md)", None, "controller.alpha_at_commanded_speeds", group=COMMON),
    Param("keep_better_model", True, "Learned models: judge each model when the next one arrives, by this robot's "
          "mean position error over the stretch of loop it drove against the same stretch a lap earlier; one worse "
          "by more than model_guard_tolerance sends the robot back to the earlier model, which it keeps "
          "(slip_controller.model_guard); false adopts every newer model, as the seed", None,
          "controller.keep_better_model", group=SEED),
    Param("model_guard_tolerance", 0.03, "How much worse a model may track than the one a lap earlier before "
          "keep_better_model goes back (fraction of the earlier mean position error)", non_negative,
          "controller.model_guard_tolerance"),
    Param("exponential_constants", DEFAULT_TABLE, "Exponential-model constants per friction (strategy "
          "exponential): a shipped table (loop: identified at the loop's speed and turning radii; seed: "
          "docs/model.md 8's protocol) or a YAML path", None, "controller.exponential_constants", group=COMMON),
    Param("replay_file", "", "Strategy replay: the .npz of true slip per step to feed forward (slip_controller.replay; "
          "export_replay of slip_offline writes one)", None, "controller.replay_file"),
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
