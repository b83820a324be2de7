"""Parameters of the estimator node, declared once (pure: no rclpy).

The node declares ESTIMATOR_PARAMS (slip_common.ros_util.declare_parameters); the fleet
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
    at_least,
    finite_array,
    in_range,
    non_negative,
    one_of,
    positive,
)
from slip_common.shared_params import SECURITY_PARAMS, TERRAIN_PARAMS, VEHICLE_GEOMETRY_PARAMS
from slip_common.stamps import max_sensor_age_param
from slip_estimator.instantaneous import DEFAULT_HISTORY_TAUS
from slip_estimator.irls import DEFAULT_MAX_CONDITION
from slip_estimator.slip_map import DEFAULT_MAX_WHEEL_ACCEL

CONSENSUS_MODES = ("distributed_irls", "one_shot")
MAP_MODELS = ("per_patch", "position")     # one model per announced patch, or one position-aware map
LOCAL_MODES = ("robust", "seed", "ols")


def _wheel_range(v: Any) -> str | None:
    return finite_array(2)(v) or (None if v[1] > v[0] else "needs max > min")


def _map_extent(v: Any) -> str | None:
    bad = finite_array(4)(v)
    if bad:
        return bad
    if all(x == 0 for x in v):
        return None          # the terrain's extent
    return None if v[2] > v[0] and v[3] > v[1] and abs((v[2] - v[0]) - (v[3] - v[1])) < 1e-9 else \
        "needs x_max > x_min, y_max > y_min and a square extent (or all 0: the terrain's extent)"


def _history_taus(v: Any) -> str | None:
    bad = finite_array(min_length=1)(v)
    if bad:
        return bad
    if len(v) > 6 or min(v) <= 0:
        return "needs 1 to 6 time constants, each > 0"
    return None if len(set(v)) == len(v) else "needs distinct time constants"


def _modulated(v: Any) -> str | None:
    from slip_estimator.position_map import MODULATION_SETS
    return None if v in MODULATION_SETS else f"must be one of {', '.join(MODULATION_SETS)}"


ESTIMATOR_PARAMS: tuple[Param, ...] = (
    ROBOT_PARAM,
    *VEHICLE_GEOMETRY_PARAMS,
    *SECURITY_PARAMS,
    Param("feature_set", "full", "Regressors: full (bivariate polynomial with cross terms) or seed "
          "(Algorithm 1's set)", one_of("full", "seed"), "estimator.feature_set", group=SEED),
    Param("degree", 3, "Polynomial degree of the features", in_range(1, 6), "estimator.degree"),
    Param("wheel_range", [0.0, 11.0], "Valid wheel-speed range; also fixes the feature scaling (rad/s)",
          _wheel_range, "estimator.wheel_range"),
    Param("consensus_mode", "distributed_irls", "distributed_irls (pooled robust fit over the ring) or "
          "one_shot (seed: average of local fits)", one_of(*CONSENSUS_MODES), "estimator.consensus_mode",
          group=SEED),
    Param("local_mode", "robust", "Local fit of one_shot: robust, seed (Algorithm 1) or ols",
          one_of(*LOCAL_MODES), "estimator.local_mode", group=SEED),
    Param("seed_iterations", 1, "Algorithm 1 iterations in local_mode seed", at_least(1),
          "estimator.seed_iterations", group=SEED),
    Param("irls_rounds", 8, "Most ring rounds (reweightings) per update in distributed_irls (fewer once the "
          "fit converges: consensus.convergence_tolerance)", in_range(1, 100),
          "estimator.irls_rounds", group=COMMON),
    Param("max_samples_per_patch", 5000, "Samples kept per robot and patch (bounded memory)", at_least(10),
          "estimator.max_samples_per_patch"),
    Param("buffer_policy", "recent", "Which samples a full patch keeps: recent or reservoir",
          one_of("recent", "reservoir"), "estimator.buffer_policy"),
    max_sensor_age_param("estimator.max_sensor_age"),
    Param("warmup_time", 5.0, "Samples before this sim time since start are start-up transients (s)",
          non_negative, "estimator.warmup_time"),
    Param("max_wheel_accel", DEFAULT_MAX_WHEEL_ACCEL, "Samples whose wheel speeds change faster are kicks, "
          "not driving (rad/s^2; above the feedback's own jitter, slip_map rule 5)",
          positive, "estimator.max_wheel_accel"),
    Param("max_condition", DEFAULT_MAX_CONDITION, "Condition-number bound of a patch's scaled F blocks (-)",
          positive, "estimator.max_condition"),
    Param("first_update_time", 50.0, "Sim time of the first fit (the fleet: estimator.first_update_laps) (s)",
          positive, DERIVED),
    Param("update_period", 25.0, "Sim time between fits after the first (the fleet: estimator.update_laps) (s)",
          positive, DERIVED),
    Param("max_updates", 0, "Updates after which the model is held: later instants fit nothing and the controller "
          "keeps the last update's model, samples are still filed; 0 = no limit (count)", at_least(0),
          "estimator.max_updates"),
    Param("update_timeout", 20.0, "Wall seconds an update may take before the clock is released (s)", positive,
          "estimator.update_timeout"),
    Param("wait_for_controller", True, "Hold the clock until the controller holds the new model (the fleet: "
          "strategy irls)", None, DERIVED),
    Param("lockstep", True, "Hold the lockstep ack during updates (the fleet: false when realtime)", None, DERIVED),
    # ---- the position-aware map (slip_estimator.position_map; defaults: docs/research/position_map.md) ----
    Param("map_model", "per_patch", "per_patch (one model per announced patch) or position (one map over wheel "
          "speeds and position, told only the extent; the fleet: strategy irls_position)", one_of(*MAP_MODELS),
          DERIVED),
    Param("map_extent", [0.0, 0.0, 0.0, 0.0], "position: the map's square extent x_min, y_min, x_max, y_max; "
          "all 0 = the terrain's extent (m)", _map_extent, "estimator.map_extent"),
    Param("spatial_nx", 6, "position: spline intervals along x over the extent (count)", in_range(1, 20),
          "estimator.spatial_nx"),
    Param("spatial_ny", 6, "position: spline intervals along y (count)", in_range(1, 20), "estimator.spatial_ny"),
    Param("spatial_degree", 1, "position: B-spline degree of the spatial basis (1 = hats)", in_range(0, 3),
          "estimator.spatial_degree"),
    Param("modulated_terms", "linear", "position: wheel terms whose coefficients vary in space: none, linear "
          "(1, zl, zr), quadratic or all", _modulated, "estimator.modulated_terms"),
    Param("smoothing", 1.0, "position: lambda of the second-difference penalty, added once at the solve (-)",
          non_negative, "estimator.smoothing"),
    Param("smoothing_per_sample", 3e-4, "position: growth of that lambda per sample in the summed information, so "
          "the prior keeps its share of the fit as samples accumulate (-)", non_negative,
          "estimator.smoothing_per_sample"),
    Param("ridge", 1e-6, "position: ridge on the spatial coefficients (-)", non_negative, "estimator.ridge"),
    Param("instantaneous_model", False, "position: also learn a model of the instantaneous slip, the map's "
          "features plus the wheel-speed history terms, from the same sums and robust weights (the map and the "
          "control stay as without it; the information grows by 2 columns per time constant)", None,
          "estimator.instantaneous_model"),
    Param("history_taus", list(DEFAULT_HISTORY_TAUS), "position: time constants of the history terms, each "
          "side's wheel speed minus its exponential average (s)", _history_taus, "estimator.history_taus"),
    Param("max_samples", 45000, "position: samples kept per robot over the whole map (9 patches x 5000)",
          at_least(10), "estimator.max_samples"),
    *TERRAIN_PARAMS,
    WAIT_FOR_RECORDER_PARAM,
)


def position_features(values: dict[str, Any], extent: tuple[float, float, float, float]) -> Any:
    """The PositionFeatureMap the estimator parameters describe over ``extent`` (wheel part: the
    estimator's feature_set / degree / wheel_range)."""
    from slip_estimator.features import FeatureMap
    from slip_estimator.position_map import MODULATION_SETS, PositionFeatureMap, SpatialBasis

    lo, hi = values["wheel_range"]
    wheel = (FeatureMap.seed(values["degree"]) if values["feature_set"] == "seed"
             else FeatureMap.full(values["degree"], (lo, hi)))
    mod = tuple(j for j in MODULATION_SETS[values["modulated_terms"]] if j < wheel.num_features)
    return PositionFeatureMap(wheel, SpatialBasis(tuple(float(v) for v in extent), int(values["spatial_nx"]),
                                                  int(values["spatial_ny"]), int(values["spatial_degree"])),
                              mod, float(values["smoothing"]), float(values["ridge"]),
                              float(values["smoothing_per_sample"]))


def estimator_features(values: dict[str, Any], extent: tuple[float, float, float, float]) -> Any:
    """What a position-aware estimator's information describes: the map (``position_features``),
    or with ``instantaneous_model`` the map and the wheel-history terms (InstantaneousFeatureMap)."""
    from slip_estimator.instantaneous import InstantaneousFeatureMap

    fm = position_features(values, extent)
    if not values.get("instantaneous_model", False):
        return fm
    return InstantaneousFeatureMap(fm, tuple(float(v) for v in values["history_taus"]))
