"""Parameters several node kinds share, declared once (pure: no rclpy): the terrain, the vehicle
geometry, the control period, the realtime switch and the fleet key.

The terrain parameters are the same on every node that needs the patch grid (simulator, world,
controller, estimator), the vehicle geometry on the simulator, controller and estimator (one fleet
key sets all three). The simulator's and the world's own lists are in ``slip_sim.params``.
"""
from __future__ import annotations

import json
from typing import Any

import numpy as np

from slip_common.params import COMMON, DERIVED, Param, ParameterValidationError, at_least, finite_array, positive
from slip_domain.friction_field import patch_layout, terrain_from_config, terrain_to_config
from slip_domain.geometry import SPROCKET_RADIUS, TRACK_SPACING
from slip_domain.terrain import TerrainMap

_TERRAIN = TerrainMap.seed_default()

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
    # a smooth friction field has no patches; the patch parameters above then describe
    # the 3 x 3 layout of its extent (what a per-patch estimator is told), this one the field itself
    Param("terrain_field", "", "A smooth friction field as JSON (slip_domain.friction_field.terrain_to_config); "
          "empty: the patch map above is the terrain", None, DERIVED),
)

# ---- vehicle geometry: simulator, controller and estimator must agree ------------------------------
VEHICLE_GEOMETRY_PARAMS: tuple[Param, ...] = (
    Param("track_spacing", TRACK_SPACING, "Track spacing B, centre to centre (m)", positive,
          "vehicle.track_spacing"),
    Param("sprocket_radius", SPROCKET_RADIUS, "Sprocket radius r (m)", positive, "vehicle.sprocket_radius"),
)

CONTROL_PERIOD_PARAM = Param("control_period", 0.02, "Lockstep step = control period; the controller runs "
                             "at its inverse (s)", positive, "control_period")
REALTIME_PARAM = Param("realtime", False, "Pace the clock to the wall clock instead of lockstep (the "
                       "simulator integrates on every clock tick with the latest command)", None, "realtime",
                       group=COMMON)


# ---- the fleet key: controller, estimator and consensus sign and verify with it -------------------
KEY_FILE_PARAM = Param("key_file", "", "File holding the fleet key that signs ring tokens, models and estimates "
                       "('' = $SLIP_FLEET_KEY; a fleet on one host makes one for each run)", None, "key_file",
                       group=COMMON)
INSECURE_PARAM = Param("insecure", False, "Run without a fleet key: anything on the ROS domain can forge ring "
                       "tokens, models and estimates (every node says so at start)", None, "insecure", group=COMMON)
SECURITY_PARAMS: tuple[Param, ...] = (KEY_FILE_PARAM, INSECURE_PARAM)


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
    (``terrain_from``). The simulator, the world's markers and the exponential baseline use this one;
    nodes that need a patch layout (the per-patch estimator) use ``terrain_from``."""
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
    field = "" if isinstance(terrain, TerrainMap) else json.dumps(terrain_to_config(terrain), sort_keys=True)
    terrain = patch_layout(terrain)
    return {"terrain_field": field,
            "terrain_friction": [float(v) for v in terrain.friction.ravel()],
            "terrain_rows": int(terrain.rows), "terrain_cols": int(terrain.cols),
            "terrain_patch_size": float(terrain.patch_size),
            "terrain_origin": [float(terrain.x_min), float(terrain.y_min)]}
