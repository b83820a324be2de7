"""Parameters of the simulator and world nodes, declared once (pure: no rclpy).

The nodes declare these lists (slip_common.ros_util.declare_parameters); the fleet configuration
(slip_fleet.config_schema) and docs/parameters.md read them. The terrain parameters are the same on
every node that needs the patch grid (simulator, world, controller, estimator), the vehicle
geometry on the simulator, controller and estimator (one fleet key sets all three).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from slip_common.params import (DERIVED, NODE_KINDS, ROBOT_PARAM, WAIT_FOR_RECORDER_PARAM, Param,
                                ParameterValidationError, at_least, finite_array, non_negative, positive)
from slip_sim.sensors import SensorNoise
from slip_sim.terrain import TerrainMap
from slip_sim.vehicle import VehicleParams

_TERRAIN = TerrainMap.seed_default()
_VEHICLE = VehicleParams()
_NOISE = SensorNoise()

# ---- terrain: the same names on every node (the fleet derives them from its terrain: section) ------
TERRAIN_PARAMS: tuple[Param, ...] = (
    Param("terrain_friction", [float(v) for v in _TERRAIN.friction.ravel()],
          "Friction coefficient of each patch, row-major, row 0 = southmost band (-)",
          finite_array(min_length=1), DERIVED),
    Param("terrain_rows", int(_TERRAIN.rows), "Patch rows of the terrain map (count)", at_least(1), DERIVED),
    Param("terrain_cols", int(_TERRAIN.cols), "Patch columns of the terrain map (count)", at_least(1), DERIVED),
    Param("terrain_patch_size", float(_TERRAIN.patch_size), "Side of a square patch (m)", positive, DERIVED),
    Param("terrain_origin", [float(_TERRAIN.x_min), float(_TERRAIN.y_min)],
          "South-west corner (x_min, y_min) of the map in the map frame (m)", finite_array(2), DERIVED),
    # issue 15: a smooth friction field has no patches; the patch parameters above then describe
    # the 3 x 3 layout of its extent (what a per-patch estimator is told), this one the field itself
    Param("terrain_field", "", "A smooth friction field as JSON (slip_sim.friction_field.terrain_to_config); "
          "empty: the patch map above is the terrain", None, DERIVED),
)

# ---- vehicle geometry: simulator, controller and estimator must agree ------------------------------
VEHICLE_GEOMETRY_PARAMS: tuple[Param, ...] = (
    Param("track_spacing", _VEHICLE.track_spacing, "Track spacing B, centre to centre (m)", positive,
          "vehicle.track_spacing"),
    Param("sprocket_radius", _VEHICLE.sprocket_radius, "Sprocket radius r (m)", positive, "vehicle.sprocket_radius"),
)

CONTROL_PERIOD_PARAM = Param("control_period", 0.02, "Lockstep step = control period; the controller runs "
                             "at its inverse (s)", positive, "control_period")
REALTIME_PARAM = Param("realtime", False, "Pace the clock to the wall clock instead of lockstep (the "
                       "simulator integrates on every clock tick with the latest command)", None, "realtime")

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
    Param("robots", 5, "Number of robots in the fleet (count)", at_least(1), "robots"),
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


def terrain_from(values: dict[str, Any]) -> TerrainMap:
    """The TerrainMap the terrain parameters describe (ParameterValidationError when they disagree)."""
    rows, cols = int(values["terrain_rows"]), int(values["terrain_cols"])
    friction = np.asarray(values["terrain_friction"], dtype=float)
    if friction.size != rows * cols:
        raise ParameterValidationError(
            f"parameter 'terrain_friction' has {friction.size} entries but terrain_rows x terrain_cols = {rows * cols}")
    try:
        return TerrainMap(x_min=float(values["terrain_origin"][0]), y_min=float(values["terrain_origin"][1]),
                          patch_size=float(values["terrain_patch_size"]),
                          friction=friction.reshape(rows, cols))
    except ValueError as exc:
        raise ParameterValidationError(f"terrain parameters: {exc}") from exc


def world_terrain_from(values: dict[str, Any]) -> Any:
    """The terrain the robots drive on: the field of ``terrain_field`` if set, else the patch map
    (``terrain_from``). The simulator and the world's markers use this one; nodes that need a patch
    layout (per-patch estimator, exponential constants) use ``terrain_from``."""
    import json

    from slip_sim.friction_field import terrain_from_config

    spec = str(values.get("terrain_field", "") or "")
    if not spec:
        return terrain_from(values)
    try:
        return terrain_from_config(json.loads(spec))
    except (ValueError, TypeError) as exc:   # json.JSONDecodeError is a ValueError
        raise ParameterValidationError(f"parameter 'terrain_field': {exc}".splitlines()[0]) from exc


def terrain_parameters(terrain: Any) -> dict[str, Any]:
    """The terrain parameters of a TerrainMap or a smooth field (what the fleet gives every node that
    needs them): a field's patch parameters are its 3 x 3 layout (friction_field.patch_layout)."""
    import json

    from slip_sim.friction_field import patch_layout, terrain_to_config

    field = "" if isinstance(terrain, TerrainMap) else json.dumps(terrain_to_config(terrain), sort_keys=True)
    terrain = patch_layout(terrain)
    return {"terrain_field": field,
            "terrain_friction": [float(v) for v in terrain.friction.ravel()],
            "terrain_rows": int(terrain.rows), "terrain_cols": int(terrain.cols),
            "terrain_patch_size": float(terrain.patch_size),
            "terrain_origin": [float(terrain.x_min), float(terrain.y_min)]}
