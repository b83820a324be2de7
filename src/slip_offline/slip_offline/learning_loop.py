"""Online learning in the pure closed loop: the fleet's estimator schedule without ROS.

Several robots run side by side (``closed_loop.simulate_fleet``, one VehicleBatch); every control
step each robot's measured slip sample (seed eq. 11-16 from its noisy sensors, as the estimator
node computes it) is offered to that robot's sample buffer; at the estimator node's update
instants (first at the end of lap 1, then every half lap: ``UpdateSchedule``) the fleet's global
model is fitted and every robot's predictor is swapped. The swap happens after the commands of
the update step, so the new model acts from the next step, as in the lockstep ROS fleet (there
the controller computes the command of the update step before the estimator's update finishes,
and the world holds the clock until every controller holds the new model).

A *learner* (``FleetLearner``) owns the robots' buffers and the global fit:

- ``PatchFleetLearner``: the fleet as it is (seed III-C): per robot a ``slip_map.SlipMap`` on
  the patch layout (same acceptance rules and bounded buffers as the estimator node), and per
  patch the pooled robust fit the distributed IRLS converges to: ``fleet_irls.
  centralised_fleet_irls`` on the robots' samples pooled in robot order, at most ``rounds``
  reweightings, ending where the fleet's update ends (``fleet_irls.run_to_convergence``); the ROS fleet
  sums the robots' contributions in robot order instead, so the two differ only by rounding. A
  patch whose fit is ill-conditioned keeps its previous model, as the controller node does with
  a patch marked not valid.
- ``slip_offline.position_learning.PositionFleetLearner``: the position-aware map.
- ``FrozenLearner``: either of them, no longer fitted after a given number of updates (as the
  fleet with ``estimator.max_updates``, which the plan's ``UpdateSchedule`` also follows).
- ``GuardedLearner``: either of them, whose new model is kept only while the whole fleet tracks
  better with it than with the model before (research: the fleet's controllers judge each robot
  alone, ``controller.keep_better_model``, which ``model_guards`` gives the pure loop).

Differences from the ROS fleet, all deliberate: no message passing, no wall-clock timeouts, the
pooled sums are formed once instead of in robot order (rounding), and everything runs in one
process. ``plan_from_config`` builds the fleet plan (``fleet_config.make_plan``) for any terrain
spelling of ``slip_domain.friction_field.terrain_from_config``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Optional, Protocol, Sequence

import numpy as np

from slip_controller.predictors import LearnedPredictor, NoCompensation, SlipPrediction
from slip_estimator.slip_map import DEFAULT_MAX_WHEEL_ACCEL
from slip_offline.closed_loop import ClosedLoopResult, simulate_fleet

__all__ = ["UpdateSchedule", "FleetLearner", "PatchFleetLearner", "OnlineLearningFleet",
           "FrozenLearner", "GuardedLearner", "LearningRun", "UpdateRecord", "simulate_learning_fleet",
           "plan_from_config", "fleet_kwargs", "information_bytes", "simulate_side_by_side", "model_guards",
           "guard_tolerance"]


# ------------------------------------------------------------------------------ plan
def plan_from_config(cfg: dict[str, Any]) -> Any:
    """``fleet_config.make_plan`` (which reads every terrain spelling of
    ``friction_field.terrain_from_config``); kept as the pure fleet's entry point."""
    from slip_bringup.fleet_config import make_plan

    return make_plan(cfg)


def fleet_kwargs(plan: Any) -> dict[str, Any]:
    """simulate_fleet keyword arguments that make the pure fleet the ROS fleet of ``plan``:
    phases, control and physics step, terrain, sensor noise and per-robot noise seeds
    (seed * 1000 + robot, as fleet_config.robot_parameters), gains."""
    from slip_controller.lyapunov import ControllerGains
    from slip_sim.sensors import SensorNoise

    cfg = plan.config
    noise = dict(cfg.get("noise", {}))
    enabled = bool(noise.pop("enabled", True))
    ctl = cfg.get("controller", {})
    n = int(cfg["robots"])
    return dict(phases=[float(p) for p in plan.phases], control_dt=float(cfg["control_period"]),
                physics_dt=float(cfg["physics_dt"]), terrain=plan.terrain,
                noise=SensorNoise(**{k: float(v) for k, v in noise.items()}, enabled=enabled),
                seeds=[int(cfg["seed"]) * 1000 + i for i in range(n)],
                gains=ControllerGains(float(ctl.get("k_p", 10.0)), float(ctl.get("k_theta", 1.0))))


# ------------------------------------------------------------------------------ schedule
@dataclass(frozen=True)
class UpdateSchedule:
    """The estimator node's update instants: the first step at or after ``first_update_time``,
    then every ``update_period`` (s), at most ``max_updates`` of them when that is not 0. Steps
    are k * control_dt; compared in integer nanoseconds as the node does, so 52.5 s is step 2625
    at 0.02 s, not 2626 by a rounding error."""

    first_update_time: float
    update_period: float
    control_dt: float
    max_updates: int = 0        # estimator.max_updates: no update after that many; 0 = no limit

    def __post_init__(self) -> None:
        for name in ("first_update_time", "update_period", "control_dt"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        if isinstance(self.max_updates, bool) or not isinstance(self.max_updates, int) or self.max_updates < 0:
            raise ValueError(f"max_updates must be an integer >= 0, got {self.max_updates!r}")

    @classmethod
    def from_plan(cls, plan: Any) -> "UpdateSchedule":
        est = plan.config.get("estimator", {})
        return cls(plan.trajectory.time_for_laps(float(est.get("first_update_laps", 1.0))),
                   float(est.get("update_laps", 0.5)) * plan.trajectory.lap_time,
                   float(plan.config["control_period"]), int(est.get("max_updates", 0)))

    def steps(self, n_steps: int) -> list[int]:
        dt_ns = int(round(self.control_dt * 1e9))
        nxt = int(round(self.first_update_time * 1e9))
        period = int(round(self.update_period * 1e9))
        out = []
        for k in range(int(n_steps)):
            if k * dt_ns >= nxt:
                out.append(k)
                nxt += ((k * dt_ns - nxt) // period + 1) * period
        return out[:self.max_updates] if self.max_updates else out


def information_bytes(patches: dict[int, Any], fit_index: int = 1) -> int:
    """Bytes of one robot's estimate as a ring token carries it (slip_consensus.token_codec: the
    canonical JSON of a sum with one contributor; per patch the packed upper triangles of F per
    output, a, n, p, residual histogram, input range). A sum of many robots costs the same."""
    from slip_consensus.token_codec import RoundSums, canonical_json, sums_to_wire
    from slip_estimator.information import LocalInformation

    wire = sums_to_wire(RoundSums.of(LocalInformation(0, int(fit_index), dict(patches))))
    return len(canonical_json(wire).encode("ascii"))


# ------------------------------------------------------------------------------ learners
class FleetLearner(Protocol):
    """Buffers of every robot plus the fleet's global fit."""

    def add_samples(self, robot: int, t: np.ndarray, x: np.ndarray, y: np.ndarray, wheel_l: np.ndarray,
                    wheel_r: np.ndarray, beta_l: np.ndarray, beta_r: np.ndarray,
                    alpha: np.ndarray) -> np.ndarray: ...

    def update(self) -> tuple[Any, dict[str, Any]]:
        """(predictor for every robot's controller, or None to keep the current; details)."""
        ...


class PatchFleetLearner:
    """Per-patch models from the pooled samples of every robot (module docstring)."""

    def __init__(self, layout: Any, n_robots: int, *, feature_map: Any = None, rounds: int = 8,
                 max_samples_per_patch: int = 5000, warmup_time: float = 5.0,
                 max_wheel_accel: float = DEFAULT_MAX_WHEEL_ACCEL, wheel_range: tuple[float, float] = (0.0, 11.0),
                 max_condition: Optional[float] = None, ridge: Optional[float] = None,
                 tolerance: Optional[float] = None) -> None:
        from slip_estimator.features import FeatureMap
        from slip_estimator.fleet_irls import CONVERGENCE_TOLERANCE, PATCH_RIDGE
        from slip_estimator.irls import DEFAULT_MAX_CONDITION
        from slip_estimator.slip_map import SlipMap

        if int(rounds) < 1:
            raise ValueError(f"rounds must be >= 1, got {rounds}")
        self.layout = layout
        self.features = feature_map if feature_map is not None else FeatureMap.full(3, wheel_range)
        self.rounds = int(rounds)
        self.max_condition = DEFAULT_MAX_CONDITION if max_condition is None else float(max_condition)
        self.ridge = PATCH_RIDGE if ridge is None else float(ridge)     # consensus.patch_ridge
        # consensus.convergence_tolerance: the update ends early as the fleet's does
        self.tolerance = CONVERGENCE_TOLERANCE if tolerance is None else float(tolerance)
        # as the estimator node builds its SlipMap (start_time 0: warm-up counts from sim time 0)
        self.maps = [SlipMap(layout, self.features, "robust", robot=i,
                             max_samples_per_patch=max_samples_per_patch, buffer_policy="recent",
                             rng=np.random.default_rng(i), wheel_range=wheel_range,
                             warmup_time=warmup_time, start_time=0.0, max_wheel_accel=max_wheel_accel)
                     for i in range(int(n_robots))]
        self.models: dict[int, Any] = {}

    def add_samples(self, robot, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha) -> np.ndarray:
        return self.maps[robot].add_samples(t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha)

    def pooled(self, patch: int) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """(X, Y, input range) of one patch over every robot, in robot order."""
        Xs, Ys, lo, hi = [], [], [], []
        for sm in self.maps:
            _, wl, wr, Y = sm.patch_data(patch)
            if Y.shape[0]:
                Xs.append(self.features.transform(wl, wr))
                Ys.append(Y)
                lo.append([wl.min(), wr.min()])
                hi.append([wl.max(), wr.max()])
        if not Xs:
            return np.zeros((0, self.features.num_features)), np.zeros((0, 3)), None
        rng = np.stack([np.min(lo, axis=0), np.max(hi, axis=0)], axis=1)
        return np.vstack(Xs), np.vstack(Ys), rng

    def update(self) -> tuple[Any, dict[str, Any]]:
        from slip_estimator.fleet_irls import iter_fleet_irls, robot_contribution, run_to_convergence
        from slip_estimator.slip_map import PatchModel

        new, kept, counts, robot0, per_patch, pooled = {}, [], {}, {}, {}, {}
        for patch in range(int(self.layout.num_patches)):
            X, Y, rng = self.pooled(patch)
            if Y.shape[0] == 0:
                continue
            counts[patch], pooled[patch] = int(Y.shape[0]), rng
            per_patch[patch] = iter_fleet_irls(X, Y, max_condition=self.max_condition, ridge=self.ridge)
        # the update's rounds end as the fleet's do
        ran_rounds = run_to_convergence(per_patch, self.rounds, self.tolerance)
        ran = len(next(iter(ran_rounds.values()))) if ran_rounds else 0
        for patch, rounds in ran_rounds.items():
            rng = pooled[patch]
            g = rounds[-1]
            _, wl0, wr0, Y0 = self.maps[0].patch_data(patch)
            if Y0.shape[0] and len(rounds) > 1:   # robot 0's share of the last round, as sent
                prev = rounds[-2]
                robot0[patch] = robot_contribution(
                    self.features.transform(wl0, wr0), Y0, prev.theta,
                    prev.scale if prev.theta is not None else None,
                    input_range=np.array([[wl0.min(), wl0.max()], [wr0.min(), wr0.max()]]))
            if g.theta is None:
                kept.append(patch)
                continue
            new[patch] = PatchModel(patch, g.theta, self.features, rng, g.info.num_samples)
        self.models = {**self.models, **new}
        details = {"samples": counts, "kept": kept, "parameters": int(self.features.num_features),
                   "bytes": information_bytes(robot0) if robot0 else 0, "rounds": ran}
        if not self.models:
            return None, details
        return LearnedPredictor(self.layout, dict(self.models)), details

    def blob(self) -> dict[str, np.ndarray]:
        """The current global models as arrays: theta (P, 3, p) (0 without a model), valid (P,),
        input_range (P, 2, 2)."""
        P, p = int(self.layout.num_patches), self.features.num_features
        theta, valid, rng = np.zeros((P, 3, p)), np.zeros(P, dtype=bool), np.zeros((P, 2, 2))
        for k, m in self.models.items():
            theta[k], valid[k], rng[k] = m.theta, True, m.input_range
        return {"theta": theta, "valid": valid, "input_range": rng}

    def scoring_function(self) -> Any:
        """A frozen copy of the current models as f(wl, wr, x, y) -> (3, N): the patch under each
        point decides, zero where a patch has no model yet (what the controller then uses)."""
        models, layout = dict(self.models), self.layout

        def f(wheel_l: np.ndarray, wheel_r: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
            wl, wr = np.asarray(wheel_l, dtype=float), np.asarray(wheel_r, dtype=float)
            out = np.zeros((3, wl.size))
            patch = np.asarray(layout.patch_index(x, y))
            for p, model in models.items():
                sel = patch == p
                if np.any(sel):
                    out[:, sel] = np.vstack(model.predict(wl[sel], wr[sel]))
            return out
        return f


class FrozenLearner:
    """A learner that stops fitting after ``fits`` updates: it still files every sample, and the
    model of its last fit drives the robots for the rest of the run. The control for a learner's
    later laps: how much they differ with no new model, from the sensor noise and the loop alone."""

    def __init__(self, learner: Any, fits: int) -> None:
        if isinstance(fits, bool) or not isinstance(fits, int) or fits < 1:
            raise ValueError(f"fits must be an integer >= 1, got {fits!r}")
        self.learner, self.fits, self.updates = learner, fits, 0

    def add_samples(self, *args: Any) -> np.ndarray:
        return self.learner.add_samples(*args)

    def update(self) -> tuple[Any, dict[str, Any]]:
        self.updates += 1
        if self.updates > self.fits:
            return None, {"frozen": True}
        return self.learner.update()

    def __getattr__(self, name: str) -> Any:     # scoring_function, blob, ... of the wrapped learner
        if name == "learner":                    # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.learner, name)


class GuardedLearner:
    """A learner whose new model replaces the one in use only while the fleet tracks better with
    it: when the model of an update has driven the loop worse, by more than ``tolerance``
    (fraction), than the model before it drove the same stretch a lap earlier, it goes back to
    that model and keeps it (no fit after). Research: the fleet's controllers judge each robot on
    its own error (slip_controller.model_guard); this judges on every robot's together, which the
    ring does not carry.

    The hooks call ``track`` with every step's position errors of the fleet (the measured
    position against the reference, what a robot knows); a window is the time from one update
    to the next, and with the updates half a lap apart window w and window w - 2 cover the same
    stretch of every robot's path. Windows 1 and 2 (lap 2) are only the reference for 3 and 4:
    lap 1 holds the start-up ramp. ``update`` returns the model to use (the wrapped learner's
    new one, or the earlier one it goes back to) or None (keep the one in use);
    ``scoring_function`` and ``blob`` stay the wrapped learner's latest fit."""

    def __init__(self, learner: Any, tolerance: float) -> None:
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not tolerance >= 0:
            raise ValueError(f"tolerance must be a number >= 0, got {tolerance!r}")
        self.learner, self.tolerance = learner, float(tolerance)
        self.window_errors: list[float] = []     # mean position error of each finished window (m)
        self.models: list[Any] = [None]          # the model of window w (0: before the first)
        self.reverted_at: Optional[int] = None   # the window whose model was sent back
        self._sum, self._count = 0.0, 0

    def add_samples(self, *args: Any) -> np.ndarray:
        return self.learner.add_samples(*args)

    def track(self, errors: np.ndarray) -> None:
        errors = np.asarray(errors, dtype=float)
        errors = errors[np.isfinite(errors)]
        self._sum += float(errors.sum())
        self._count += int(errors.size)

    def update(self) -> tuple[Any, dict[str, Any]]:
        self.window_errors.append(self._sum / self._count if self._count else float("nan"))
        self._sum, self._count = 0.0, 0
        w = len(self.window_errors) - 1          # the window that just ended, under models[w]
        if self.reverted_at is None and w >= 3 and self.models[w - 2] is not None \
                and self.window_errors[w] > (1.0 + self.tolerance) * self.window_errors[w - 2]:
            self.reverted_at = w
            self.models.append(self.models[w - 2])
            return self.models[w - 2], {"guard": "reverted", "window": w,
                                        "error": self.window_errors[w], "earlier": self.window_errors[w - 2]}
        if self.reverted_at is not None:
            self.models.append(self.models[-1])
            return None, {"guard": "held"}
        predictor, details = self.learner.update()
        self.models.append(predictor if predictor is not None else self.models[-1])
        return predictor, details

    def __getattr__(self, name: str) -> Any:     # scoring_function, blob, ... of the wrapped learner
        if name == "learner":
            raise AttributeError(name)
        return getattr(self.learner, name)


# ------------------------------------------------------------------------------ hooks
class _Swappable:
    """A robot's predictor; the learning loop replaces ``inner`` at an update."""

    def __init__(self) -> None:
        self.inner: Any = NoCompensation()

    def predict(self, *args: Any, **kwargs: Any) -> SlipPrediction:
        return self.inner.predict(*args, **kwargs)


@dataclass
class UpdateRecord:
    step: int
    t: float
    wall_time: float            # s spent in the learner's update (fit)
    details: dict[str, Any]
    learner_state: Any = None   # what ``snapshot`` returned (models for scoring), if asked


class OnlineLearningFleet:
    """closed_loop hooks: file each step's slip samples, fit and swap at the update steps."""

    def __init__(self, learner: Any, n_robots: int, update_steps: Sequence[int], *,
                 track_spacing: float, sprocket_radius: float, snapshot: Any = None,
                 inputs: str = "measured", wrap: Any = None, guards: Optional[Sequence[Any]] = None,
                 control_dt: float = 0.01) -> None:
        if inputs not in ("measured", "feedforward"):
            raise ValueError(f"inputs must be 'measured' or 'feedforward', got {inputs!r}")
        self.inputs, self.wrap = inputs, wrap
        self._ff: list[tuple[float, float]] = []
        self.learner = learner
        self.n = int(n_robots)
        self.update_steps = set(int(k) for k in update_steps)
        self.B, self.r = float(track_spacing), float(sprocket_radius)
        self.snapshot = snapshot
        self.views = [_Swappable() for _ in range(self.n)]
        self.updates: list[UpdateRecord] = []
        self._pending: list[list[tuple]] = [[] for _ in range(self.n)]
        self.accepted = 0
        self._track = getattr(learner, "track", None)   # GuardedLearner: the fleet's position errors
        # each robot's slip_controller.model_guard.ModelGuard (controller.keep_better_model), fed as
        # the controller node feeds it: the step's measured position error at integer-ns robot time
        self.guards = list(guards) if guards is not None else None
        if self.guards is not None and len(self.guards) != self.n:
            raise ValueError(f"{len(self.guards)} model guards for {self.n} robots")
        self._step_ns = int(round(float(control_dt) * 1e9))

    def predictors(self) -> list[_Swappable]:
        return self.views

    def before_control(self, k: int, t: float, batch: Any, measurements: Sequence[Any],
                       references: Sequence[Any]) -> None:
        if self.inputs == "feedforward":   # the reference's wheel speeds at this step
            from slip_controller.lyapunov import wheel_speeds
            self._ff = [wheel_speeds(ref.v, ref.omega, self.B, self.r) for ref in references]
        if self._track is not None:
            self._track(np.array([np.hypot(m.x - ref.x, m.y - ref.y) for m, ref in zip(measurements, references)]))
        if self.guards is not None:
            for g, m, ref in zip(self.guards, measurements, references):
                g.record(k * self._step_ns, float(np.hypot(m.x - ref.x, m.y - ref.y)))

    def after_control(self, k: int, t: float, measurements: Sequence[Any], cmd_l: np.ndarray,
                      cmd_r: np.ndarray) -> None:
        for i, m in enumerate(measurements):
            # the slip is always the measured one (eq. 11-16 on the encoders); the model inputs
            # are the encoders, or the feedforward (in the last two columns)
            ffl, ffr = self._ff[i] if self.inputs == "feedforward" else (m.wheel_l, m.wheel_r)
            self._pending[i].append((t, m.x, m.y, m.wheel_l, m.wheel_r, m.vx, m.vy, m.yaw, m.yaw_rate,
                                     ffl, ffr))
        if k in self.update_steps:
            self._flush()
            t0 = time.perf_counter()
            predictor, details = self.learner.update()
            wall = time.perf_counter() - t0
            if predictor is not None:
                if self.wrap is not None:
                    predictor = self.wrap(predictor)
                for i, v in enumerate(self.views):
                    chosen = predictor if self.guards is None else self.guards[i].offer(k * self._step_ns, predictor)
                    if chosen is not None:
                        v.inner = chosen
            state = self.snapshot(self.learner) if self.snapshot is not None else None
            self.updates.append(UpdateRecord(int(k), float(t), wall, details, state))

    def _flush(self) -> None:
        """Offer the samples since the last update (vectorised; SlipMap's rules are sequential
        in time, so one call per batch equals one call per sample)."""
        from slip_domain.slip import slip_from_measurements

        for i in range(self.n):
            if not self._pending[i]:
                continue
            t, x, y, wl, wr, vx, vy, yaw, om, ffl, ffr = np.array(self._pending[i]).T
            self._pending[i] = []
            # a sample with a non-finite sensor value gets NaN slip, which the rules count as
            # non_finite (as the estimator node does); slip_from_measurements refuses NaN input
            ok = np.all(np.isfinite([wl, wr, vx, vy, yaw, om]), axis=0)
            bl, br, al = (np.full(t.shape, np.nan) for _ in range(3))
            if np.any(ok):
                bl[ok], br[ok], al[ok] = slip_from_measurements(wl[ok], wr[ok], vx[ok], vy[ok], yaw[ok],
                                                                 om[ok], self.B, self.r)
            self.accepted += int(np.count_nonzero(
                self.learner.add_samples(i, t, x, y, ffl, ffr, bl, br, al)))


PLAN = "plan"    # model_guards: the plan's controller.keep_better_model and model_guard_tolerance


def guard_tolerance(keep: Optional[str]) -> Any:
    """``model_guards``' tolerance from a study's ``keep`` option: not given -> PLAN, "off" -> None
    (every model adopted), a number -> that tolerance."""
    return PLAN if keep is None else None if keep == "off" else float(keep)


def model_guards(plan: Any, n_robots: int, tolerance: Any = PLAN) -> Optional[list[Any]]:
    """One slip_controller.model_guard.ModelGuard per robot, as the controller nodes of ``plan``
    have them (controller.keep_better_model, controller.model_guard_tolerance), or None (none).
    tolerance: PLAN (the plan's), a number (guards with it) or None (no guards)."""
    from slip_controller.model_guard import ModelGuard
    from slip_controller.params import CONTROLLER_PARAMS

    if isinstance(tolerance, str) and tolerance == PLAN:
        defaults = {p.config: p.default for p in CONTROLLER_PARAMS if p.config}
        ctl = plan.config.get("controller", {})
        on = ctl.get("keep_better_model", defaults["controller.keep_better_model"])
        tolerance = ctl.get("model_guard_tolerance", defaults["controller.model_guard_tolerance"]) if on else None
    if tolerance is None:
        return None
    return [ModelGuard(float(tolerance), plan.trajectory.lap_time) for _ in range(int(n_robots))]


@dataclass
class LearningRun:
    results: list[ClosedLoopResult]
    updates: list[UpdateRecord] = field(default_factory=list)
    wall_time: float = 0.0


def simulate_learning_fleet(plan: Any, learner: Any, *, duration: Optional[float] = None,
                            schedule: Optional[UpdateSchedule] = None, snapshot: Any = None,
                            inputs: str = "measured", wrap: Any = None, guard: Any = PLAN,
                            **overrides: Any) -> LearningRun:
    """Run the plan's fleet with online learning by ``learner`` (module docstring).

    duration: default the plan's; schedule: default the plan's estimator schedule; snapshot:
    optional callable(learner) stored with every update (e.g. the models, for scoring);
    inputs: the wheel speeds a sample is filed under, "measured" (encoders, as the estimator
    node) or "feedforward" (the reference's, compensated_inputs docstring); wrap: optional
    callable(predictor) -> predictor applied to every new global model (e.g.
    compensated_inputs.CompensatedInputPredictor); guard: each robot's rule for a new model
    (``model_guards``: the plan's, a tolerance, or None for none); overrides: simulate_fleet keyword
    arguments replacing those of ``fleet_kwargs(plan)``.
    """
    from slip_sim.vehicle import VehicleParams

    kw = {**fleet_kwargs(plan), **overrides}
    params = kw.get("params") or VehicleParams()
    duration = float(plan.duration if duration is None else duration)
    schedule = schedule or UpdateSchedule.from_plan(plan)
    n_steps = int(round(duration / kw["control_dt"]))
    n = len(kw["phases"])
    hooks = OnlineLearningFleet(learner, n, schedule.steps(n_steps), track_spacing=params.track_spacing,
                                sprocket_radius=params.sprocket_radius, snapshot=snapshot,
                                inputs=inputs, wrap=wrap, guards=model_guards(plan, n, guard),
                                control_dt=kw["control_dt"])
    t0 = time.perf_counter()
    results = simulate_fleet(plan.trajectory, hooks.predictors(), duration, hooks=hooks, **kw)
    return LearningRun(results, hooks.updates, time.perf_counter() - t0)


class _SideBySide:
    """closed_loop hooks of several strategies in one batch: robots [start, stop) are one
    strategy's, and its hooks (if any) see only theirs."""

    def __init__(self, groups: Sequence[tuple[slice, Any]]) -> None:
        self.groups = [(s, h) for s, h in groups if h is not None]

    def before_control(self, k: int, t: float, batch: Any, measurements: Sequence[Any],
                       references: Sequence[Any]) -> None:
        for s, h in self.groups:
            h.before_control(k, t, batch, measurements[s], references[s])

    def after_control(self, k: int, t: float, measurements: Sequence[Any], cmd_l: np.ndarray,
                      cmd_r: np.ndarray) -> None:
        for s, h in self.groups:
            h.after_control(k, t, measurements[s], cmd_l[s], cmd_r[s])


def simulate_side_by_side(plan: Any, strategies: dict[str, Any], *, duration: Optional[float] = None,
                          schedule: Optional[UpdateSchedule] = None, snapshot: Any = None,
                          wraps: Optional[dict[str, Any]] = None, guards: Optional[dict[str, Any]] = None,
                          **overrides: Any) -> dict[str, LearningRun]:
    """Several strategies on the same plan, all their robots in one vehicle batch.

    strategies: name -> a list of predictors, one per robot (a fixed strategy, e.g.
    NoCompensation), or a learner (online learning exactly as ``simulate_learning_fleet``). Each
    strategy's robots get the plan's phases and sensor seeds, and the vehicles of a batch do not
    interact, so every strategy's results equal its own run (test_learning_loop checks it); the
    physics is vectorised over the vehicles, so k strategies cost far less than k runs.
    duration, schedule, snapshot and overrides as ``simulate_learning_fleet``; wraps: name -> the
    ``wrap`` of that learner (``simulate_learning_fleet``); guards: name -> the ``guard`` of that
    learner (``simulate_learning_fleet``; the plan's where not given);
    ``wall_time`` of every run is the batch's. The hooks of a learner see only the measurements
    of its robots; ``before_control`` gets the whole batch, so oracles that read the true state
    from the batch are not for this runner.
    """
    from slip_sim.vehicle import VehicleParams

    kw = {**fleet_kwargs(plan), **overrides}
    params = kw.get("params") or VehicleParams()
    n = len(kw["phases"])
    duration = float(plan.duration if duration is None else duration)
    schedule = schedule or UpdateSchedule.from_plan(plan)
    n_steps = int(round(duration / kw["control_dt"]))
    predictors: list[Any] = []
    groups: list[tuple[slice, Any]] = []
    learners: dict[str, OnlineLearningFleet] = {}
    for name, what in strategies.items():
        start = len(predictors)
        if isinstance(what, (list, tuple)):
            if len(what) != n:
                raise ValueError(f"strategy {name}: {len(what)} predictors for {n} robots")
            predictors.extend(what)
            groups.append((slice(start, start + n), None))
        else:
            hooks = OnlineLearningFleet(what, n, schedule.steps(n_steps), track_spacing=params.track_spacing,
                                        sprocket_radius=params.sprocket_radius, snapshot=snapshot,
                                        wrap=(wraps or {}).get(name),
                                        guards=model_guards(plan, n, (guards or {}).get(name, PLAN)),
                                        control_dt=kw["control_dt"])
            learners[name] = hooks
            predictors.extend(hooks.predictors())
            groups.append((slice(start, start + n), hooks))
    k = len(strategies)
    batch_kw: dict[str, Any] = dict(kw, phases=list(kw["phases"]) * k, seeds=list(kw["seeds"]) * k)
    if kw.get("initial_offsets") is not None:
        batch_kw["initial_offsets"] = list(kw["initial_offsets"]) * k
    t0 = time.perf_counter()
    results = simulate_fleet(plan.trajectory, predictors, duration, hooks=_SideBySide(groups),
                             **batch_kw)
    wall = time.perf_counter() - t0
    out = {}
    for name, (s, _) in zip(strategies, groups):
        learned = learners.get(name)
        out[name] = LearningRun(results[s], learned.updates if learned is not None else [], wall)
    return out
