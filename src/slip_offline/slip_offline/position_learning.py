"""The position-aware slip map in the controller and in the pure learning fleet.

- ``PositionAwarePredictor``: a ``predictors.SlipPredictor`` around the fleet's global
  ``position_map.PositionSlipModel``: slip at the feedforward wheel speeds and the robot's
  measured position; alpha_dot along the feedforward wheel-speed rates at that position (the
  robot's own motion across the map is not differentiated: as the per-patch predictor, which
  ignores a patch boundary ahead, it stays stateless).
- ``PositionFleetLearner``: the ``learning_loop.FleetLearner`` of the position-aware map. Every
  robot keeps its samples in a ``slip_map.SlipMap`` whose "patches" are storage cells over the
  extent (the same acceptance rules as the estimator node, the positions kept with the samples;
  bounded memory: ``capacity`` per cell). At an update the pooled samples of every robot are
  fitted by the fleet's robust rounds with the smoothness prior added once
  (``position_map.centralised_position_irls``), which is what the distributed IRLS on the ring
  gives (``position_map`` docstring; tested equal to 1e-9). With ``history_taus`` it also
  learns the model of the instantaneous slip from the same sums, as the estimator node with
  ``instantaneous_model`` (``slip_estimator.instantaneous``); the map is the same either way.
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

from slip_controller.predictors import PositionAwarePredictor
from slip_estimator.params import ESTIMATOR_PARAMS
from slip_estimator.slip_map import DEFAULT_MAX_WHEEL_ACCEL
from slip_offline.learning_loop import information_bytes

__all__ = ["PositionAwarePredictor", "PositionFleetLearner", "model_from_blob",
           "DEFAULT_SPATIAL", "default_features"]

# the estimator's defaults (slip_estimator.params: the chosen spatial basis, research/
# spatial_basis_study.py; the prior, docs/research/random_scenarios.md), so the pure loop is the fleet
_ESTIMATOR = {p.name: p.default for p in ESTIMATOR_PARAMS}
DEFAULT_SPATIAL = {"nx": _ESTIMATOR["spatial_nx"], "ny": _ESTIMATOR["spatial_ny"],
                   "degree": _ESTIMATOR["spatial_degree"], "modulated": _ESTIMATOR["modulated_terms"],
                   "smoothing": _ESTIMATOR["smoothing"], "ridge": _ESTIMATOR["ridge"],
                   "smoothing_per_sample": _ESTIMATOR["smoothing_per_sample"], "wheel_degree": _ESTIMATOR["degree"]}


def default_features(extent: tuple[float, float, float, float], **overrides: Any) -> Any:
    """The PositionFeatureMap of DEFAULT_SPATIAL (full polynomial of ``wheel_degree`` in the wheel
    speeds, default the cubic) over ``extent``; ``modulated`` names a set of position_map.
    MODULATION_SETS or lists indices of the wheel terms."""
    from slip_estimator.features import FeatureMap
    from slip_estimator.position_map import MODULATION_SETS, PositionFeatureMap, SpatialBasis

    o = {**DEFAULT_SPATIAL, **overrides}
    mod = o["modulated"]
    mod = MODULATION_SETS[mod] if isinstance(mod, str) else tuple(mod)
    return PositionFeatureMap(FeatureMap.full(int(o["wheel_degree"])),
                              SpatialBasis(tuple(extent), o["nx"], o["ny"], o["degree"]),
                              mod, float(o["smoothing"]), float(o["ridge"]), float(o["smoothing_per_sample"]))


def model_from_blob(blob: dict[str, np.ndarray]) -> Any:
    """f(wl, wr, x, y) -> (3, N) of a model saved by ``PositionFleetLearner.blob``."""
    import json

    from slip_estimator.position_map import PositionSlipModel

    model = PositionSlipModel.from_dict(json.loads(str(blob["model_json"])))
    return lambda wl, wr, x, y: model.predict(wl, wr, x, y)


class PositionFleetLearner:
    """Position-aware global model from the pooled samples of every robot (module docstring).

    features: a ``position_map.PositionFeatureMap`` (default ``default_features(extent)``);
    storage_cells: (rows, cols) of the sample buffer's cells over the extent (must be square
    cells); capacity: samples kept per cell and robot ("recent"); history_taus: also learn the
    model of the instantaneous slip with these time constants (``self.instantaneous``).
    """

    def __init__(self, extent: tuple[float, float, float, float], n_robots: int, *,
                 features: Any = None, rounds: int = 8, storage_cells: tuple[int, int] = (1, 1),
                 capacity: int = 45000, warmup_time: float = 5.0, max_wheel_accel: float = DEFAULT_MAX_WHEEL_ACCEL,
                 wheel_range: tuple[float, float] = (0.0, 11.0),
                 max_condition: Optional[float] = None, measure_bytes: bool = True,
                 history_taus: Optional[tuple[float, ...]] = None, tolerance: Optional[float] = None) -> None:
        from slip_domain.terrain import TerrainMap
        from slip_estimator.fleet_irls import CONVERGENCE_TOLERANCE
        from slip_estimator.instantaneous import InstantaneousFeatureMap, WheelHistory
        from slip_estimator.irls import DEFAULT_MAX_CONDITION
        from slip_estimator.slip_map import SlipMap

        x0, y0, x1, y1 = (float(v) for v in extent)
        rows, cols = (int(v) for v in storage_cells)
        size = (x1 - x0) / cols
        if rows < 1 or cols < 1 or abs((y1 - y0) / rows - size) > 1e-9 * max(1.0, size):
            raise ValueError(f"storage cells {rows} x {cols} do not tile the extent into squares")
        if int(rounds) < 1:
            raise ValueError(f"rounds must be >= 1, got {rounds}")
        self.extent = (x0, y0, x1, y1)
        self.features = features if features is not None else default_features(self.extent)
        # the prior of the solve, as a function of the sum's sample count (a study may replace it)
        self.penalty = self.features.penalty
        # the map's information with the wheel-history terms (one filter per robot)
        self.nested = None if history_taus is None else InstantaneousFeatureMap(self.features, tuple(history_taus))
        self.histories = [WheelHistory(history_taus) for _ in range(int(n_robots))] if self.nested else []
        extra = self.nested.num_history_terms if self.nested else 0
        self.rounds = int(rounds)
        # consensus.convergence_tolerance: the update ends early as the fleet's does (not with the
        # wheel history: the fleet runs all its rounds, the last one carries the history terms)
        self.tolerance = CONVERGENCE_TOLERANCE if tolerance is None else float(tolerance)
        self.max_condition = DEFAULT_MAX_CONDITION if max_condition is None else float(max_condition)
        self.storage = TerrainMap(x0, y0, size, np.ones((rows, cols)))   # cells: geometry only
        self.maps = [SlipMap(self.storage, self.features.wheel, "robust", robot=i,
                             max_samples_per_patch=capacity, buffer_policy="recent",
                             rng=np.random.default_rng(i), wheel_range=wheel_range,
                             warmup_time=warmup_time, start_time=0.0, max_wheel_accel=max_wheel_accel,
                             extra_columns=extra)
                     for i in range(int(n_robots))]
        self.model: Any = None
        self.instantaneous: Any = None
        self.measure_bytes = bool(measure_bytes)

    @classmethod
    def for_extent(cls, terrain: Any, n_robots: int, **kwargs: Any) -> "PositionFleetLearner":
        """Told only the extent of ``terrain`` (a patch map or a field), nothing else."""
        return cls((float(terrain.x_min), float(terrain.y_min), float(terrain.x_max), float(terrain.y_max)),
                   n_robots, **kwargs)

    def add_samples(self, robot, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha) -> np.ndarray:
        extra = self.histories[robot].steps(t, wheel_l, wheel_r) if self.nested else None
        return self.maps[robot].add_samples(t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha, extra)

    def robot_samples(self, robot: int) -> tuple[np.ndarray, ...]:
        """(wl, wr, x, y, Y, history) held by one robot over all its cells (history: (N, 0)
        without history_taus)."""
        sm = self.maps[robot]
        parts = []
        for c in range(sm.num_patches):
            _, wl, wr, Y = sm.patch_data(c)
            x, y = sm.patch_positions(c)
            parts.append((wl, wr, x, y, Y, sm.patch_extra(c)))
        return tuple(np.concatenate([p[j] for p in parts]) for j in range(6))

    def _design(self, wl, wr, x, y, H) -> np.ndarray:
        return (self.nested.transform(wl, wr, x, y, H) if self.nested
                else self.features.transform(wl, wr, x, y))

    def update(self) -> tuple[Any, dict[str, Any]]:
        from slip_estimator.fleet_irls import robot_contribution, run_to_convergence
        from slip_estimator.instantaneous import InstantaneousSlipModel, centralised_nested_irls
        from slip_estimator.position_map import PositionSlipModel, iter_position_irls

        per_robot = [self.robot_samples(i) for i in range(len(self.maps))]
        per_robot = [s for s in per_robot if s[4].shape[0]]
        if not per_robot:
            return None, {"samples": 0}
        wl, wr, x, y, Y, H = (np.concatenate([s[j] for s in per_robot]) for j in range(6))
        X = self._design(wl, wr, x, y, H)
        if self.nested:
            rounds = centralised_nested_irls(X, Y, self.rounds, self.nested, max_condition=self.max_condition)
        else:
            rounds = run_to_convergence({0: iter_position_irls(X, Y, self.penalty, max_condition=self.max_condition)},
                                        self.rounds, self.tolerance)[0]
        g = rounds[-1]
        details: dict[str, Any] = {"samples": int(Y.shape[0]), "parameters": int(X.shape[1]),
                                   "kept": [] if g.theta is not None else ["all"], "rounds": len(rounds)}
        if self.measure_bytes:   # one robot's share of a robust round as it would travel
            wl0, wr0, x0, y0, Y0, H0 = per_robot[0]
            prev = rounds[-2] if len(rounds) > 1 else None
            theta, scale = (prev.theta, prev.scale) if prev is not None else (None, None)
            rng0 = np.array([[wl0.min(), wl0.max()], [wr0.min(), wr0.max()]])
            c = robot_contribution(self._design(wl0, wr0, x0, y0, H0), Y0, theta, scale, input_range=rng0)
            details["bytes"] = information_bytes({0: c})
        if g.theta is None:
            return None, details
        rng = np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]])
        self.model = PositionSlipModel(g.theta, self.features, rng, int(Y.shape[0]))
        if g.instantaneous is not None:
            self.instantaneous = InstantaneousSlipModel(g.instantaneous, self.nested, rng, int(Y.shape[0]))
        return PositionAwarePredictor(self.model), details

    def scoring_function(self) -> Any:
        model = self.model
        if model is None:
            return lambda wl, wr, x, y: np.zeros((3, np.size(wl)))
        return lambda wl, wr, x, y: model.predict(wl, wr, x, y)

    def blob(self) -> dict[str, np.ndarray]:
        import json
        return {"model_json": np.array(json.dumps(self.model.to_dict()) if self.model is not None else "")}

    def describe(self) -> dict[str, Any]:
        return {"features": self.features.to_dict(), "storage_cells": list(self.storage.friction.shape),
                "capacity_per_cell": int(self.maps[0].capacity)}
