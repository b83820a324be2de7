"""Parameters of the simulator and world nodes, declared once (pure: no rclpy).

The nodes declare these lists (slip_common.ros_util.declare_parameters); the fleet configuration
(slip_fleet.fleet_config) and the docs read them. The terrain parameters are the same on every
node that needs the patch grid (simulator, world, controller, estimator).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from slip_common.params import Param, ParameterValidationError, finite_array, positive
from slip_sim.terrain import TerrainMap


# ---- terrain parameters (the same names on every node) -------------------------

def terrain_params() -> list[Param]:
    default = TerrainMap.seed_default()
    return [
        Param("terrain_friction", [float(v) for v in default.friction.ravel()],
              "Friction coefficient of each patch, row-major, row 0 = southmost band (-)",
              finite_array(min_length=1)),
        Param("terrain_rows", int(default.rows), "Patch rows of the terrain map (count)",
              lambda v: None if v >= 1 else "must be >= 1"),
        Param("terrain_cols", int(default.cols), "Patch columns of the terrain map (count)",
              lambda v: None if v >= 1 else "must be >= 1"),
        Param("terrain_patch_size", float(default.patch_size), "Side of a square patch (m)", positive),
        Param("terrain_origin", [float(default.x_min), float(default.y_min)],
              "South-west corner (x_min, y_min) of the map in the map frame (m)", finite_array(2)),
    ]


def terrain_from(values: dict[str, Any]) -> TerrainMap:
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
