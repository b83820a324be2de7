"""Parameters of the simulator and world nodes, declared once (pure: no rclpy).

The nodes declare these lists (slip_common.ros_util.declare_parameters); the fleet configuration
(slip_bringup.config_schema) and docs/parameters.md read them. The terrain parameters are the same on
every node that needs the patch grid (simulator, world, controller, estimator), the vehicle
geometry on the simulator, controller and estimator (one fleet key sets all three).
"""
from __future__ import annotations

from typing import Any

from slip_common.params import (
    COMMON,
    DERIVED,
    NODE_KINDS,
    ROBOT_PARAM,
    WAIT_FOR_RECORDER_PARAM,
    Param,
    at_least,
    finite_array,
    non_negative,
    positive,
)
from slip_common.shared_params import CONTROL_PERIOD_PARAM, REALTIME_PARAM, TERRAIN_PARAMS, VEHICLE_GEOMETRY_PARAMS
from slip_sim.sensors import SensorNoise
from slip_sim.vehicle import VehicleParams

_VEHICLE = VehicleParams()
_NOISE = SensorNoise()

SIMULATOR_PARAMS: tuple[Param, ...] = (
    ROBOT_PARAM,
    Param("seed", 0, "Seed of this robot's sensor noise generator (the fleet: seed x 1000 + robot)", None, DERIVED),
    CONTROL_PERIOD_PARAM,
    Param("physics_dt", 0.01, "Physics sub-step inside a control period (s)", positive, "physics_dt"),
    REALTIME_PARAM,
    Param("initial_pose", [0.0, 0.0, 0.0], "Start pose x (m), y (m), yaw (rad) in the map frame",
          finite_array(3), DERIVED),
    Param("mass", _VEHICLE.mass, "Vehicle mass (kg)", positive, "vehicle.mass"),
    *VEHICLE_GEOMETRY_PARAMS,
    Param("motor_time_constant", _VEHICLE.motor_time_constant,
          "First-order lag of the sprocket speed, 0 = ideal motors (s)", non_negative, "vehicle.motor_time_constant"),
    Param("noise_enabled", _NOISE.enabled, "Add the Gaussian sensor noise (false: sensors report the truth)",
          None, "noise.enabled"),
    Param("encoder_sigma", _NOISE.encoder_sigma, "Encoder noise sigma (rad/s, seed Table I)", non_negative,
          "noise.encoder_sigma"),
    Param("gps_velocity_sigma", _NOISE.gps_velocity_sigma, "GPS velocity noise sigma per axis (m/s, seed Table I)",
          non_negative, "noise.gps_velocity_sigma"),
    Param("gyro_sigma", _NOISE.gyro_sigma, "Gyro yaw-rate noise sigma (rad/s, seed Table I)", non_negative,
          "noise.gyro_sigma"),
    Param("gps_position_sigma", _NOISE.gps_position_sigma,
          "GPS position noise sigma per axis (m; not in Table I: an RTK-grade default)", non_negative,
          "noise.gps_position_sigma"),
    Param("yaw_sigma", _NOISE.yaw_sigma, "IMU yaw noise sigma (rad; not in Table I: an IMU-grade default)",
          non_negative, "noise.yaw_sigma"),
    *TERRAIN_PARAMS,
    WAIT_FOR_RECORDER_PARAM,
)


def _node_kinds(v: Any) -> str | None:
    return None if set(v) <= set(NODE_KINDS) else f"entries must be in {', '.join(NODE_KINDS)}"


WORLD_PARAMS: tuple[Param, ...] = (
    Param("robots", 5, "Number of robots in the fleet (count)", at_least(1), "robots", group=COMMON),
    CONTROL_PERIOD_PARAM,
    Param("duration", 0.0, "Stop advancing the clock at this sim time, 0 = never (the fleet: its laps) (s)",
          non_negative, DERIVED),
    REALTIME_PARAM,
    Param("realtime_factor", 1.0, "Sim seconds per wall second when realtime (-)", positive, "world.realtime_factor"),
    Param("clock_period", 0.1, "Sim seconds between /clock messages, a multiple of control_period "
          "(every step goes out on /lockstep/tick); 0 = every step (s)", non_negative, "world.clock_period"),
    Param("step_ackers", ["simulator", "estimator"],
          "Node kinds per robot each lockstep step waits for (simulator: its ground_truth of the "
          "next step; estimator: its slip sample; other kinds: a StepAck STEP)", _node_kinds, DERIVED),
    Param("ready_nodes", list(NODE_KINDS), "Node kinds per robot that must report READY before the first step",
          _node_kinds, DERIVED),
    Param("extra_ready", [""], "Fleet-wide nodes (e.g. 'recorder', 'monitor') that must report READY first; "
          "'' for none", None, DERIVED),
    Param("step_timeout", 30.0, "Wall seconds a node may stay silent before it is declared dead (the fleet: "
          "world.step_timeout, or estimator.update_timeout + 15) (s)", positive, DERIVED),
    Param("start_timeout", 120.0, "Wall seconds to wait for every node's READY before starting anyway (s)",
          positive, "world.start_timeout"),
    Param("reference_path", [0.0], "Reference loop as flattened x0, y0, x1, y1, ... (m); [0.0] for none",
          finite_array(), DERIVED),
    *TERRAIN_PARAMS,
)
