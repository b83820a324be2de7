#!/usr/bin/env python3
"""Studies of the slip strategies in the pure closed loop (no ROS).

The tracking floor, per-patch vs position-aware slip maps, on the seed's map and on a smooth
friction field.

    research/strategy_study.py OUT [--maps seed smooth] [--seeds 13 7] [--strategies ...] [--laps 5]
                         [--robots 5] [--tables-only]

Each run (map, seed, strategy) is the fleet of src/slip_bringup/config/fleet.yaml (seed map) or
src/slip_bringup/config/smooth_field.yaml (smooth field) with that seed (start phases and sensor noise), simulated
by slip_offline.closed_loop.simulate_fleet; learning strategies use
slip_offline.learning_loop (the estimator's schedule and sample rules). A run is cached as
OUT/runs/<map>_s<seed>_<strategy>.npz/.json and skipped when present, so the script resumes.
At the end it prints and writes OUT/tables.md (lap 2-5 xy / theta per strategy, r^2, wall
times; for position-aware runs also the ceiling of r^2 against the instantaneous slip that any
map of the same inputs could reach, input_ceiling) and figures OUT/*.png. It measures and
prints; it asserts nothing. Run it under ``nice -n 19``; one run of 5 robots x 5 laps takes
2-10 min depending on the machine's load.

Strategies:
  none          no compensation
  exponential   docs/model.md section 8 with the loop table; on a field its constants interpolated by the
                friction under the robot (a loop table identified at mu = 0.085..0.165)
  ss_oracle     the simulator's steady-state slip at the feedforward, mu under the robot
  replay        instantaneous true slip of the ss_oracle run fed forward (oracles.InstantaneousOracle)
  irls_patch    the fleet's per-patch IRLS, told the layout (3 x 3 grid of the extent on a field)
  irls_position the position-aware map, told only the extent (position_learning)
  irls_global   one wheel-speed model for the whole map (no position at all), for reference

Variants: irls_position:KEY=VALUE,... overrides position_learning.DEFAULT_SPATIAL (and
alpha_smoothing=L: a penalty of its own for alpha; capacity=N: samples each robot keeps, the
most recent; max_wheel_accel=A: the transient rule's threshold, rad/s^2, also for irls_patch:
irls_patch:max_wheel_accel=20 is the per-patch estimator with the former threshold, see
docs/research/transient_rule.md);
irls_position_transient fits six terms in the one-step measured wheel accelerations with the map
and controls with its quasi-static part; irls_position_history fits six terms in the wheel
speeds' history (each side's speed minus its exponential averages over 0.1, 0.5, 2 s; a model of
the instantaneous slip, scored whole) and controls with them at the reference's own wheel-speed
rates, irls_position_history_static with its quasi-static part; a learner followed by +comp is
evaluated at the compensated wheel speeds, +compbeta the same for beta only (the controller's
compensated_inputs=beta), +ff trains on the feedforward wheel speeds; irls_position_history_ff
controls with the terms of the feedforward's own history; fits=N after any learner's colon makes
no fit after N updates (learning_loop.FrozenLearner, the fleet's estimator.max_updates). A cached
run is reused by its name: one cached under the former transient threshold of 20 rad/s^2 (the
default is now slip_map.DEFAULT_MAX_WHEEL_ACCEL) is reused as it is; give a fresh OUT.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

from project_env import enter_environment  # noqa: E402  (research/project_env.py: a link to scripts/project_env.py)

if __name__ == "__main__":
    enter_environment(__file__)     # a fresh clone: ./scripts/setup.sh, then into scripts/env.sh

import numpy as np  # noqa: E402  (after entering the environment: the venv has numpy, the system python may not)

from slip_controller.predictors import ExponentialPredictor, NoCompensation  # noqa: E402
from slip_domain.friction_field import friction_image, patch_layout  # noqa: E402
from slip_domain.terrain import TerrainMap  # noqa: E402
from slip_offline.closed_loop import SteadyStateSlipTable, per_lap_mean_errors, simulate_fleet  # noqa: E402
from slip_offline.learning_loop import (  # noqa: E402
    PatchFleetLearner,
    fleet_kwargs,
    guard_tolerance,
    plan_from_config,
    simulate_learning_fleet,
)
from slip_offline.oracles import FieldOraclePredictor, FrictionSlipTable, InstantaneousOracle  # noqa: E402

# (the seed map is the shipped fleet config, src/slip_bringup/config/fleet.yaml)
MAPS = {"seed": "fleet", "smooth": "smooth_field"}     # shipped configs (slip_bringup/config/)
STRATEGIES = ("none", "exponential", "ss_oracle", "replay", "irls_patch", "irls_position", "irls_global")
FIELD_MUS = tuple(np.round(np.arange(0.085, 0.1651, 0.01), 4))   # tables for fields
FIXED_TURN = (4.4, 7.6)   # rad/s: the loop's median left turn (wl, wr), for the slip-map figure
KEEP = ("t", "x", "y", "theta", "e_xy", "e_theta", "lap", "meas_x", "meas_y", "meas_wheel_l",
        "meas_wheel_r", "true_beta_l", "true_beta_r", "true_alpha", "pred_beta_l", "pred_beta_r",
        "pred_alpha", "beta_l", "beta_r", "alpha", "cmd_wheel_l", "cmd_wheel_r")
EXTRA_STRATEGIES: dict[str, Any] = {}   # name -> callable(ctx) -> learner (variants)


class Context:
    """Everything one (map, seed) needs, built once."""

    def __init__(self, out: Path, map_name: str, seed: int, laps: float, robots: int) -> None:
        from slip_bringup.fleet_config import load_config

        self.out, self.map_name, self.seed = out, map_name, seed
        cfg = load_config(MAPS[map_name], {"seed": seed, "laps": laps, "robots": robots})
        self.plan = plan_from_config(cfg)
        self.terrain = self.plan.terrain
        self.is_patch_map = isinstance(self.terrain, TerrainMap)
        self.layout = self.terrain if self.is_patch_map else patch_layout(self.terrain, 3, 3)
        self._ss_table = None

    @property
    def ss_table(self) -> Any:
        if self._ss_table is None:
            self._ss_table = (SteadyStateSlipTable(self.terrain.distinct_frictions()) if self.is_patch_map
                              else FrictionSlipTable(FIELD_MUS))
        return self._ss_table

    def steady_state(self, wl: np.ndarray, wr: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """(3, N) steady-state slip at each point's wheel speeds and friction."""
        if isinstance(self.ss_table, FrictionSlipTable):
            return self.ss_table.evaluate(wl, wr, mu)
        out = np.empty((3, wl.size))
        for m in np.unique(mu):
            sel = mu == m
            out[:, sel] = self.ss_table(wl[sel], wr[sel], float(m))
        return out

    def exponential_table(self) -> Any:
        from slip_controller.exponential import load_constants, save_constants
        from slip_offline.identify_exponential import identify, loop_operating_point

        if self.is_patch_map:
            return load_constants("loop")
        path = self.out / "exponential_loop_field.yaml"
        if not path.exists():
            speed, radii = loop_operating_point(self.plan.trajectory)
            table, _ = identify(FIELD_MUS, progress=True, speed=speed, radii=radii)
            save_constants(path, table, {"identification": {"protocol": "loop", "speed": speed,
                                                            "radii": list(radii)}},
                           header="loop protocol (identify_exponential) at mu = 0.085..0.165, for fields")
        return load_constants(path)


def _save(path: Path, results: list, meta: dict[str, Any]) -> None:
    arrays = {f"{k}_{i}": np.asarray(getattr(r, k), dtype=np.float32 if k not in ("t", "lap") else float)
              for i, r in enumerate(results) for k in KEEP}
    np.savez_compressed(f"{path}.npz", **arrays)
    Path(f"{path}.json").write_text(json.dumps(meta, indent=1))


def _load(path: Path) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    meta = json.loads(Path(f"{path}.json").read_text())   # not with_suffix: names hold dots
    with np.load(f"{path}.npz") as z:
        runs = [{k: z[f"{k}_{i}"].astype(float) for k in KEEP} for i in range(meta["robots"])]
    return runs, meta


class _Rec:
    """A saved run as closed_loop results (what the replay oracle reads)."""

    def __init__(self, d: dict[str, np.ndarray], control_dt: float) -> None:
        self.__dict__.update(d)
        self.control_dt = control_dt


def _laps(results: list) -> np.ndarray:
    return np.array([per_lap_mean_errors(r) for r in results])          # (robots, laps, 2)


def _r2(pred: np.ndarray, truth: np.ndarray) -> list[float]:
    out = []
    for k in range(3):
        ss = np.sum((truth[k] - truth[k].mean()) ** 2)
        out.append(float(1.0 - np.sum((truth[k] - pred[k]) ** 2) / ss) if ss > 0 else float("nan"))
    return out


# options of a learner strategy, NAME:KEY=VALUE,... (module docstring), and their types
FLOAT_OPTIONS = ("smoothing", "ridge", "tolerance", "alpha_smoothing", "max_wheel_accel", "smoothing_per_sample",
                 "guard")
TEXT_OPTIONS = ("modulated", "taus", "keep")


def strategy_options(strategy: str) -> dict[str, Any]:
    """The KEY=VALUE options after the strategy's ':' (floats, text or ints by key)."""
    out: dict[str, Any] = {}
    for item in filter(None, strategy.partition(":")[2].split(",")):
        k, v = item.split("=")
        out[k] = v if k in TEXT_OPTIONS else (float(v) if k in FLOAT_OPTIONS else int(v))
    return out


def learner_for(ctx: Context, strategy: str) -> Any:
    over = strategy_options(strategy)
    over.pop("keep", None)          # each robot's rule, not the learner's: run_one
    if "guard" in over:
        # LEARNER:...,guard=G: back to the model before when a new one tracks worse by more than G
        from slip_offline.learning_loop import GuardedLearner
        guard = over.pop("guard")
        rest = ",".join(f"{k}={v}" for k, v in over.items())
        return GuardedLearner(learner_for(ctx, strategy.partition(":")[0] + (f":{rest}" if rest else "")), guard)
    if "fits" in over:
        # LEARNER:...,fits=N: no fit after N updates, the fleet's estimator.max_updates
        from slip_offline.learning_loop import FrozenLearner
        fits = over.pop("fits")
        rest = ",".join(f"{k}={v}" for k, v in over.items())
        return FrozenLearner(learner_for(ctx, strategy.partition(":")[0] + (f":{rest}" if rest else "")), fits)
    n = int(ctx.plan.config["robots"])
    name = strategy.partition(":")[0]
    if name == "irls_patch":
        # irls_patch:max_wheel_accel=A: the transient rule's threshold (rad/s^2); ridge=R: the
        # per-patch solve's ridge (consensus.patch_ridge; 0: the plain solve); rounds=N: the most
        # ring rounds per update (estimator.irls_rounds); tolerance=T: where an update's rounds end
        # (consensus.convergence_tolerance; 0: every round)
        if set(over) - {"max_wheel_accel", "ridge", "rounds", "tolerance"}:
            raise ValueError(f"{strategy}: irls_patch takes only max_wheel_accel, ridge, rounds and tolerance")
        return PatchFleetLearner(ctx.layout, n, **over)
    if strategy == "irls_global":
        x0, y0, x1 = ctx.layout.x_min, ctx.layout.y_min, ctx.layout.x_max
        return PatchFleetLearner(TerrainMap(x0, y0, x1 - x0, [[1.0]]), n)
    if name == "irls_position":
        # irls_position:nx=6,ny=6,degree=1,smoothing=0.1 overrides position_learning.DEFAULT_SPATIAL
        # (e.g. wheel_degree=4: the seed's second limitation, non-linear slip at the range's edges);
        # capacity, max_wheel_accel and tolerance (consensus.convergence_tolerance) go to the learner
        from slip_offline.position_learning import PositionFleetLearner, default_features
        alpha_smoothing = over.pop("alpha_smoothing", None)
        learner_kw = {k: over.pop(k) for k in ("capacity", "max_wheel_accel", "tolerance") if k in over}
        extent = (ctx.layout.x_min, ctx.layout.y_min, ctx.layout.x_max, ctx.layout.y_max)
        learner = PositionFleetLearner.for_extent(ctx.layout, n, features=default_features(extent, **over),
                                                  **learner_kw)
        if alpha_smoothing is not None:   # beta_l, beta_r keep the map's penalty, alpha gets its own
            alpha_prior = default_features(extent, **{**over, "smoothing": alpha_smoothing}).penalty
            map_prior = learner.penalty
            learner.penalty = lambda n: np.stack([map_prior(n), map_prior(n), alpha_prior(n)])
        return learner
    if strategy == "irls_position_transient":
        return transient_terms_learner(ctx.layout, n, float(ctx.plan.config["control_period"]))
    if name in HISTORY_CONTROLS or name == "irls_position_instantaneous":
        # irls_position_instantaneous:taus=0.05-0.1-0.25-0.5-1-2: the history's time constants (s)
        if set(over) - {"taus"}:
            raise ValueError(f"{strategy}: the history strategies take only taus")
        from slip_estimator.instantaneous import DEFAULT_HISTORY_TAUS
        default = DEFAULT_HISTORY_TAUS if name == "irls_position_instantaneous" else HISTORY_TAUS
        taus = tuple(float(v) for v in over["taus"].split("-")) if "taus" in over else default
        if name == "irls_position_instantaneous":
            return instantaneous_learner(ctx.layout, n, taus)
        return history_terms_learner(ctx.layout, n, float(ctx.plan.config["control_period"]),
                                     control=HISTORY_CONTROLS[name], taus=taus)
    if strategy in EXTRA_STRATEGIES:
        return EXTRA_STRATEGIES[strategy](ctx)
    raise ValueError(f"not a learning strategy: {strategy}")


def penalty_with_terms(map_penalty: np.ndarray, columns: int, ridge: float) -> np.ndarray:
    """The map's smoothness prior on its own columns and a ridge on the extra terms after them."""
    P = map_penalty.shape[-1]
    pen = np.zeros((columns, columns))
    pen[:P, :P] = map_penalty
    pen[P:, P:] = ridge * np.eye(columns - P)
    return pen


def fit_map_with_terms(learner: Any, terms: Any) -> dict[str, Any]:
    """Fit a position-aware learner's map jointly with extra global terms (the fleet's Huber rounds;
    the map's smoothness prior on the map, a 1e-6 ridge on the terms) from ``learner.kept``, per
    robot a list of (wl, wr, x, y, raw, Y) batches, ``terms(wl, wr, raw)`` the terms' columns.
    Sets learner.model (the map) and learner.transient (the terms' coefficients, (3, m)); returns
    the update's details, with kept = ["all"] when no fit could be made."""
    from slip_estimator.position_map import PositionSlipModel, centralised_position_irls

    parts = [[np.concatenate([b[j] for b in k]) for j in range(6)] for k in learner.kept if k]
    if not parts:
        return {"samples": 0, "kept": ["all"]}
    wl, wr, x, y, raw, Y = (np.concatenate([p[j] for p in parts]) for j in range(6))
    X = np.hstack([learner.features.transform(wl, wr, x, y), terms(wl, wr, raw)])
    P = learner.features.num_features
    pen = penalty_with_terms(learner.penalty(X.shape[0]), X.shape[1], 1e-6)
    g = centralised_position_irls(X, Y, learner.rounds, pen, max_condition=learner.max_condition)[-1]
    details = {"samples": int(Y.shape[0]), "parameters": int(X.shape[1]),
               "kept": [] if g.theta is not None else ["all"]}
    if g.theta is not None:
        rng = np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]])
        learner.model = PositionSlipModel(g.theta[:, :P], learner.features, rng, int(Y.shape[0]))
        learner.transient = g.theta[:, P:]
    return details


def transient_terms_learner(layout: Any, n_robots: int, control_dt: float) -> Any:
    """The position-aware map fitted jointly with six global terms in the one-step measured wheel
    accelerations (a_l, a_r, each also times zl and zr: the transient slip the feedback puts on
    the wheels); the controller gets the map at zero acceleration (its quasi-static part), the
    r^2 score the whole model. The transient candidate in the loop (docs/research/instantaneous_model.md)."""
    from slip_offline.position_learning import PositionAwarePredictor, PositionFleetLearner

    accel_unit = 10.0   # rad/s^2 per unit of an acceleration feature (the features stay O(1))

    class TransientTermsLearner(PositionFleetLearner):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            # accepted samples with their accelerations, unbounded: a 5-lap run files 12 625 steps
            # per robot, under the SlipMap's 45 000 (which stores no acceleration to read back)
            self.kept: list[list[tuple]] = [[] for _ in self.maps]
            self.last: list[Any] = [None] * len(self.maps)             # (t, wl, wr) of the robot's last step
            self.transient = None

        def add_samples(self, robot, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha) -> np.ndarray:
            ok = np.asarray(super().add_samples(robot, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha), bool)
            t, wl, wr = (np.asarray(v, dtype=float) for v in (t, wheel_l, wheel_r))
            p = self.last[robot]
            pt, pl, pr = (np.r_[p[k] if p is not None else v[0], v[:-1]] for k, v in enumerate((t, wl, wr)))
            self.last[robot] = (t[-1], wl[-1], wr[-1])
            dt = np.where(t > pt, t - pt, np.inf)                      # the first step: no acceleration
            A = np.stack([(wl - pl) / dt, (wr - pr) / dt], axis=1) / accel_unit
            self.kept[robot].append((wl[ok], wr[ok], np.asarray(x)[ok], np.asarray(y)[ok], A[ok],
                                     np.stack([beta_l, beta_r, alpha], axis=1)[ok]))
            return ok

        def terms(self, wl: np.ndarray, wr: np.ndarray, A: np.ndarray) -> np.ndarray:
            W = self.features.wheel.transform(wl, wr)                   # columns 1, 2: zl, zr
            return np.hstack([A, A * W[:, 1:2], A * W[:, 2:3]])

        def update(self) -> tuple[Any, dict[str, Any]]:
            details = fit_map_with_terms(self, self.terms)
            return (PositionAwarePredictor(self.model) if not details.get("kept") else None), details

        def scoring_function(self) -> Any:
            model, tr = self.model, self.transient
            if model is None:
                return lambda wl, wr, x, y: np.zeros((3, np.size(wl)))

            def whole(wl, wr, x, y):   # called with one robot's consecutive steps (score())
                A = np.stack([np.diff(wl, prepend=wl[0]), np.diff(wr, prepend=wr[0])], axis=1)
                A = A / float(control_dt) / accel_unit
                return model.predict(wl, wr, x, y) + (self.terms(wl, wr, A) @ tr.T).T
            whole.quasi_static = lambda wl, wr, x, y: model.predict(wl, wr, x, y)   # score(): vs steady state
            return whole

    return TransientTermsLearner.for_extent(layout, n_robots)


HISTORY_TAUS = (0.1, 0.5, 2.0)   # s: time constants of the high-passed wheel-speed history
# the wheel-history learner's strategies and how each controls with the terms (history_terms_learner)
HISTORY_CONTROLS = {"irls_position_history": "rate", "irls_position_history_static": "static",
                    "irls_position_history_ff": "ff"}


def wheel_history_terms(wl: np.ndarray, wr: np.ndarray, dt: float, state: np.ndarray | None = None,
                        taus: tuple[float, ...] = HISTORY_TAUS) -> tuple[np.ndarray, np.ndarray]:
    """High-passed measured wheel speeds, w_k - EMA_tau(w)_k for each tau and side ((N, 2 len(taus)),
    rad/s), and the filters' state after the last step (to carry into the next batch). The EMA
    runs causally over every step offered, a_tau = dt / tau; a fresh filter starts at the first
    wheel speed. The track's ground speed lags the wheels by about a second, so the slip a wheel
    change causes decays over that time: a few first-order memories represent it."""
    w = np.stack([np.asarray(wl, float), np.asarray(wr, float)], axis=1)          # (N, 2)
    a = np.array([dt / t for t in taus])                                            # (m,)
    ema = np.repeat(w[:1], len(taus), axis=0).T.copy() if state is None else np.array(state, float)  # (2, m)
    out = np.empty((w.shape[0], 2, len(taus)))
    for k in range(w.shape[0]):
        ema += a * (w[k][:, None] - ema)
        out[k] = w[k][:, None] - ema
    return out.reshape(w.shape[0], -1), ema


def history_offline(ctx: Context, runs: list[dict[str, np.ndarray]], control_dt: float) -> dict[str, list[float]]:
    """Which extra inputs explain the instantaneous slip, offline on one run: the position-aware
    map's features plus each candidate's terms, penalised least squares (the map's smoothness
    prior) on the MEASURED slip of laps 1-3 of every robot, r^2 (beta_l, beta_r, alpha) on laps
    4-5 against the TRUE instantaneous slip. The measured wheel speed of step k is the command of
    step k-1 plus the encoder noise, so the commanded wheels are the same history without it."""
    from slip_offline.position_learning import PositionFleetLearner

    lr = PositionFleetLearner.for_extent(ctx.layout, len(runs))
    base = [lr.features.transform(r["meas_wheel_l"], r["meas_wheel_r"], r["meas_x"], r["meas_y"]) for r in runs]

    def lag(a: np.ndarray, n: int) -> np.ndarray:
        return np.r_[np.full(n, a[0]), a[:-n]]

    def terms(r: dict[str, np.ndarray], kind: str) -> np.ndarray:
        wl, wr = r["meas_wheel_l"], r["meas_wheel_r"]
        cl, cr = lag(r["cmd_wheel_l"], 1), lag(r["cmd_wheel_r"], 1)       # the wheels commanded for step k
        if kind == "none":
            return np.zeros((wl.size, 0))
        if kind == "measured one-step accelerations":
            return np.stack([wl - lag(wl, 1), wr - lag(wr, 1)], axis=1)
        if kind == "commanded, last two one-step changes":
            return np.stack([cl - lag(cl, 1), cr - lag(cr, 1), lag(cl, 1) - lag(cl, 2), lag(cr, 1) - lag(cr, 2)],
                            axis=1)
        if kind == "measured, history terms":
            return wheel_history_terms(wl, wr, control_dt)[0]
        if kind == "commanded, history terms":
            return wheel_history_terms(cl, cr, control_dt)[0]
        if kind == "commanded, history terms at six tau 0.05-2 s":
            return wheel_history_terms(cl, cr, control_dt, taus=(0.05, 0.1, 0.25, 0.5, 1.0, 2.0))[0]
        raise ValueError(kind)

    kinds = ("none", "measured one-step accelerations", "commanded, last two one-step changes",
             "measured, history terms", "commanded, history terms", "commanded, history terms at six tau 0.05-2 s")
    out = {}
    for kind in kinds:
        fit_x, fit_y, test_x, test_t = [], [], [], []
        for r, B in zip(runs, base):
            X = np.hstack([B, terms(r, kind)])
            Y = np.stack([r["beta_l"], r["beta_r"], r["alpha"]], axis=1)
            fit = (r["lap"] >= 1) & (r["lap"] <= 3) & np.all(np.isfinite(Y), axis=1) & (r["t"] > 2.0)
            test = (r["lap"] >= 4) & (r["lap"] <= 5)
            fit_x.append(X[fit])
            fit_y.append(Y[fit])
            test_x.append(X[test])
            test_t.append(np.stack([r["true_beta_l"], r["true_beta_r"], r["true_alpha"]], axis=1)[test])
        X, Y, Xt, T = (np.concatenate(a) for a in (fit_x, fit_y, test_x, test_t))
        theta = np.linalg.solve(X.T @ X + penalty_with_terms(lr.penalty(X.shape[0]), X.shape[1], 1e-9), X.T @ Y)
        out[kind] = _r2((Xt @ theta).T, T.T)
    return out


def instantaneous_learner(layout: Any, n_robots: int, taus: tuple[float, ...]) -> Any:
    """The fleet's position-aware learner with ``history_taus`` (the estimator's default
    instantaneous_model): the controller gets the map, exactly as irls_position; the r^2 score
    is the model of the instantaneous slip solved from the same sums (slip_estimator.instantaneous),
    its history terms filtered over each robot's measured wheel speeds from the run's first step."""
    from slip_estimator.instantaneous import WheelHistory
    from slip_offline.position_learning import PositionFleetLearner

    class InstantaneousScored(PositionFleetLearner):
        def scoring_function(self) -> Any:
            model = self.instantaneous
            if model is None:
                return lambda wl, wr, x, y, **_: np.zeros((3, np.size(wl)))

            def whole(wl, wr, x, y, history=None):
                return model.predict(wl, wr, x, y, history)
            whole.quasi_static = super().scoring_function()
            whole.history_terms = lambda t, wl, wr: WheelHistory(taus).steps(t, wl, wr)
            return whole

    return InstantaneousScored.for_extent(layout, n_robots, history_taus=taus)


def history_terms_learner(layout: Any, n_robots: int, control_dt: float, control: str = "rate",
                          taus: tuple[float, ...] = HISTORY_TAUS) -> Any:
    """The position-aware map fitted jointly with six global terms in the measured wheel speeds'
    history (each side's speed minus its exponential average over 0.1, 0.5 and 2 s): a model of
    the instantaneous slip, wheel speeds AND their recent change. The r^2 score is the whole model
    against the instantaneous slip (docs/research/instantaneous_model.md). What the controller gets:

    - control="static": the map at a steady history (its quasi-static part: the terms at zero);
    - control="rate": the terms at the history the REFERENCE's own wheel-speed rates give (a ramp
      of rate w' leaves w - EMA_tau(w) = w' (tau - dt) behind it): the transient slip of the
      path's accelerations, which the controller can anticipate, and none of the feedback's
      jitter, which it cannot (the slip a wheel change causes decays over about a second)."""
    from slip_controller.predictors import SlipPrediction
    from slip_offline.position_learning import PositionAwarePredictor, PositionFleetLearner

    lags = np.array(taus) - control_dt      # s: w - EMA_tau(w) per unit of rate on a ramp

    class HistoryTermsPredictor(PositionAwarePredictor):
        def __init__(self, model: Any, transient: np.ndarray, state: Any = None) -> None:
            super().__init__(model)
            self.transient, self.state = transient, state

        def predict(self, wheel_l_ff, wheel_r_ff, v_d, omega_d, x, y, *, wheel_l_rate=0.0, wheel_r_rate=0.0,
                    **kwargs) -> SlipPrediction:
            p = super().predict(wheel_l_ff, wheel_r_ff, v_d, omega_d, x, y, wheel_l_rate=wheel_l_rate,
                                wheel_r_rate=wheel_r_rate, **kwargs)
            if control == "ff":
                # the feedforward's own history, filtered as the estimator filters the measured
                # wheels; the pure loop calls the robots' predictors in order, once per step (no
                # +comp wrapper), so the call count names the robot
                i = self.state["calls"] % n_robots
                self.state["calls"] += 1
                h, self.state[i] = wheel_history_terms([wheel_l_ff], [wheel_r_ff], control_dt, self.state.get(i),
                                                        taus)
                h = h[0]
            else:
                h = np.r_[wheel_l_rate * lags, wheel_r_rate * lags]
            d = self.transient @ h
            return SlipPrediction(p.beta_l + float(d[0]), p.beta_r + float(d[1]), p.alpha + float(d[2]), p.alpha_dot)

    class HistoryTermsLearner(PositionFleetLearner):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.kept: list[list[tuple]] = [[] for _ in self.maps]     # accepted samples with their terms
            self.state: list[Any] = [None] * len(self.maps)            # each robot's filter state
            self.ff_state: dict[Any, Any] = {"calls": 0}               # control="ff": the feedforward's
            self.transient = None

        def add_samples(self, robot, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha) -> np.ndarray:
            ok = np.asarray(super().add_samples(robot, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha), bool)
            wl, wr = np.asarray(wheel_l, float), np.asarray(wheel_r, float)
            fin = np.isfinite(wl) & np.isfinite(wr)
            H = np.full((wl.size, 2 * len(taus)), np.nan)
            if np.any(fin):      # a non-finite step is skipped by the filters (and refused by the map)
                H[fin], self.state[robot] = wheel_history_terms(wl[fin], wr[fin], control_dt, self.state[robot],
                                                                 taus)
            self.kept[robot].append((wl[ok], wr[ok], np.asarray(x)[ok], np.asarray(y)[ok], H[ok],
                                     np.stack([beta_l, beta_r, alpha], axis=1)[ok]))
            return ok

        def update(self) -> tuple[Any, dict[str, Any]]:
            details = fit_map_with_terms(self, lambda wl, wr, H: H)
            if details.get("kept"):
                return None, details
            if control in ("rate", "ff"):
                return HistoryTermsPredictor(self.model, self.transient, self.ff_state), details
            return PositionAwarePredictor(self.model), details

        def scoring_function(self) -> Any:
            model, tr = self.model, self.transient
            if model is None:
                return lambda wl, wr, x, y, **_: np.zeros((3, np.size(wl)))

            def whole(wl, wr, x, y, history=None):   # history: the run's terms at these steps
                return model.predict(wl, wr, x, y) + (history @ tr.T).T
            whole.quasi_static = lambda wl, wr, x, y, **_: model.predict(wl, wr, x, y)
            whole.history_terms = lambda t, wl, wr: wheel_history_terms(wl, wr, control_dt, taus=taus)[0]
            return whole

    return HistoryTermsLearner.for_extent(layout, n_robots)


def run_one(ctx: Context, strategy: str, runs_dir: Path) -> dict[str, Any]:
    path = runs_dir / f"{ctx.map_name}_s{ctx.seed}_{strategy}"
    if Path(f"{path}.json").exists():
        return _load(path)[1]
    plan, kw = ctx.plan, fleet_kwargs(ctx.plan)
    n = len(kw["phases"])
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    meta: dict[str, Any] = {"map": ctx.map_name, "seed": ctx.seed, "strategy": strategy, "robots": n}
    base, *mods = strategy.split("+")
    if base in ("none", "exponential", "ss_oracle", "replay"):
        hooks = None
        if base == "none":
            preds = [NoCompensation() for _ in range(n)]
        elif base == "exponential":
            preds = [ExponentialPredictor(ctx.terrain, ctx.exponential_table()) for _ in range(n)]
        elif base == "ss_oracle":
            preds = [FieldOraclePredictor(ctx.terrain, ctx.ss_table) for _ in range(n)]
            if "comp" in mods:   # the steady state where the compensated wheels will turn
                from slip_controller.compensated_inputs import CompensatedInputPredictor
                from slip_sim.vehicle import VehicleParams
                preds = [CompensatedInputPredictor(p, VehicleParams().sprocket_radius, 2) for p in preds]
        else:
            run_one(ctx, "ss_oracle", runs_dir)
            recs, _ = _load(runs_dir / f"{ctx.map_name}_s{ctx.seed}_ss_oracle")
            hooks = InstantaneousOracle(n, "replay", recorded=[_Rec(r, kw["control_dt"]) for r in recs])
            preds = hooks.predictors()
        results = simulate_fleet(plan.trajectory, preds, plan.duration, hooks=hooks, **kw)
        updates = []
    else:
        # variants: <learner>+comp, <learner>+ff
        learner = learner_for(ctx, base)
        wrap = None
        if "comp" in mods or "compbeta" in mods:
            from slip_controller.compensated_inputs import CompensatedInputPredictor
            from slip_sim.vehicle import VehicleParams
            r = (kw.get("params") or VehicleParams()).sprocket_radius
            which = "beta" if "compbeta" in mods else "all"
            wrap = lambda p: CompensatedInputPredictor(p, r, 2, components=which)  # noqa: E731
        inputs = "feedforward" if "ff" in mods else "measured"
        meta["inputs"] = inputs
        # LEARNER:...,keep=T: each robot's controller.keep_better_model with tolerance T (keep=off: none)
        guard = guard_tolerance(strategy_options(base).get("keep"))
        run = simulate_learning_fleet(plan, learner, snapshot=lambda lr: lr.scoring_function(),
                                      inputs=inputs, wrap=wrap, guard=guard)
        results, updates = run.results, run.updates
        meta["updates"] = [{"step": u.step, "t": u.t, "fit_wall_s": round(u.wall_time, 3),
                            **{k: v for k, v in u.details.items() if k in ("samples", "kept", "bytes",
                                                                         "parameters")}}
                           for u in updates]
        meta.update(getattr(learner, "describe", lambda: {})())
        np.savez_compressed(path.parent / (path.name + ".final.npz"), **learner.blob())
    meta["wall_s"] = round(time.perf_counter() - t_wall, 1)
    meta["cpu_s"] = round(time.process_time() - t_cpu, 1)
    laps = _laps(results)
    meta["laps_per_robot"] = laps.tolist()
    meta["laps"] = laps.mean(axis=0).tolist()
    # closed-loop true slip: mean |alpha| per lap (the heading error any position-tracking
    # controller must keep: its velocity, not its body, follows the path)
    meta["mean_abs_alpha"] = [float(np.mean([np.abs(r.true_alpha[r.lap == k]).mean() for r in results]))
                              for k in range(1, laps.shape[1] + 1)]
    if updates:
        meta["r2"] = score(ctx, results, updates, meta.get("inputs", "measured"))
    _save(path, results, meta)
    return meta


def score(ctx: Context, results: list, updates: list, inputs: str = "measured") -> dict[str, Any]:
    """r^2 of the model in use at each step of laps 3-5, at the step's inputs as the model was
    trained on them (measured wheel speeds, or the feedforward ones for +ff) and the measured
    position, against (a) the true instantaneous slip of that step and (b) the steady-state
    slip at those wheel speeds and the friction under the robot. A model with transient terms
    (``quasi_static`` on its score function) is scored whole against (a) and by its quasi-static
    part against (b)."""
    preds, quasi, inst, ss_in, mus = [], [], [], [], []
    steps = np.array([u.step for u in updates])
    for r in results:
        sel = np.flatnonzero((r.lap >= 3) & (r.lap <= 5))
        which = np.searchsorted(steps, sel, side="left") - 1     # last update strictly before
        wl, wr, x, y = r.meas_wheel_l, r.meas_wheel_r, r.meas_x, r.meas_y
        if inputs == "feedforward":
            wl, wr = r.ff_wheel_l, r.ff_wheel_r
        p, q = np.zeros((3, sel.size)), np.zeros((3, sel.size))
        history = None
        for u in np.unique(which[which >= 0]):
            m = sel[which == u]
            f = updates[u].learner_state
            kw = {}
            if hasattr(f, "history_terms"):    # terms of the run's history from its first step
                history = f.history_terms(r.t, wl, wr) if history is None else history
                kw = {"history": history[m]}
            p[:, which == u] = f(wl[m], wr[m], x[m], y[m], **kw)
            q[:, which == u] = getattr(f, "quasi_static", f)(wl[m], wr[m], x[m], y[m])
        preds.append(p)
        quasi.append(q)
        inst.append(np.vstack([r.true_beta_l[sel], r.true_beta_r[sel], r.true_alpha[sel]]))
        mu = np.asarray(ctx.terrain.friction_at(r.x[sel], r.y[sel]), dtype=float)
        ss_in.append(ctx.steady_state(wl[sel], wr[sel], mu))
        mus.append(mu)
    P, Q, Inst, S = (np.concatenate(a, axis=1) for a in (preds, quasi, inst, ss_in))
    return {"vs_instantaneous": _r2(P, Inst), "vs_steady_state": _r2(Q, S),
            "steady_state_vs_instantaneous": _r2(S, Inst), "samples": int(P.shape[1])}


def _smooth(a: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples (edges use the samples there are)."""
    k = np.ones(n)
    return np.convolve(a, k, "same") / np.convolve(np.ones_like(a), k, "same")


def compensation_r2(runs: list[dict[str, np.ndarray]], window: int = 25) -> dict[str, list[float]]:
    """r^2 over laps 3-5 of the slip the controller compensated (its prediction at step k) against
    the true slip that followed (beta of the state k + 1, the one command k produced; alpha at k),
    raw and both smoothed by a centred ``window``-step mean (0.5 s at 0.02 s): the quasi-static
    part a wheel-speed model can represent, without the jitter the feedback adds to the noise."""
    raw_p, raw_t, sm_p, sm_t = [], [], [], []
    for r in runs:
        sel = np.flatnonzero((r["lap"] >= 3) & (r["lap"] <= 5))
        sel = sel[sel < r["t"].size - 1]
        pred = np.stack([r["pred_beta_l"], r["pred_beta_r"], r["pred_alpha"]])
        true = np.stack([np.r_[r["true_beta_l"][1:], r["true_beta_l"][-1]],
                         np.r_[r["true_beta_r"][1:], r["true_beta_r"][-1]], r["true_alpha"]])
        raw_p.append(pred[:, sel])
        raw_t.append(true[:, sel])
        sm_p.append(np.stack([_smooth(v, window) for v in pred])[:, sel])
        sm_t.append(np.stack([_smooth(v, window) for v in true])[:, sel])
    cat = lambda a: np.concatenate(a, axis=1)  # noqa: E731
    return {"raw": _r2(cat(raw_p), cat(raw_t)), "smoothed": _r2(cat(sm_p), cat(sm_t))}


def course_laps(ctx: Context, runs: list[dict[str, np.ndarray]]) -> list[float]:
    """Per-lap fleet mean of the course error |e_theta + alpha| (rad) with the true side slip:
    the direction of motion against the path's (tracking_table.LapErrors, as the fleet's table)."""
    from slip_bringup.tracking_table import LapErrors

    errors = LapErrors(ctx.plan.trajectory, ctx.plan.phases, int(max(r["lap"].max() for r in runs)))
    for i, r in enumerate(runs):
        errors.add(i, r["t"], r["x"], r["y"], r["theta"], r["true_alpha"])
    return [float(v) for v in errors.fleet_course()]


def wheel_accelerations(runs: list[dict[str, np.ndarray]], control_dt: float) -> dict[str, float]:
    """The one-step changes of the measured wheel speeds over laps 3-5, max(|d wl|, |d wr|) / dt
    as the estimator's transient rule (slip_map rule 5) computes them (rad/s^2): median, 99.9th
    percentile, maximum and the share above 20 (the former threshold) and 100 (the default)."""
    a = np.concatenate([np.maximum(np.abs(np.diff(r["meas_wheel_l"])), np.abs(np.diff(r["meas_wheel_r"])))
                        [np.flatnonzero((r["lap"][1:] >= 3) & (r["lap"][1:] <= 5))] / control_dt for r in runs])
    return {"median": float(np.median(a)), "p99_9": float(np.percentile(a, 99.9)), "max": float(a.max()),
            "above_20": float(np.mean(a > 20.0)), "above_100": float(np.mean(a > 100.0))}


def r2_budget(ctx: Context, strategy: str, runs: list[dict[str, np.ndarray]]) -> dict[str, list[float]]:
    """Where the r^2 shortfall of a position-aware map against the true instantaneous slip of laps
    3-5 goes. A map of the same kind (the strategy's learner: features, penalty, sample rules, 8
    Huber rounds) is fitted after the run, scored like the model in use (laps 3-5, measured wheel
    speeds and position, against the true slip):

    - all_laps: on every measured sample of the run (laps 1-5), the data of the final model;
    - same_laps: on the measured samples of laps 3-5 only, each robot predicted from a fit on the
      other robots' samples (as ``input_ceiling`` predicts), so the map has seen the slip of the
      closed loop it is scored on and nothing older;
    - same_laps_every_sample: the same without the transient rule (max_wheel_accel), which keeps
      the samples of fast wheel-speed changes out of the fit (a quarter of them at the former
      20 rad/s^2, almost none at the default 100).

    Between the model in use and same_laps lies what the map loses by having been fitted on
    earlier laps, under other compensation; between same_laps and same_laps_every_sample what the
    transient rule costs; between that and the ceiling what the map's features and smoothness
    cannot follow."""
    base = strategy.split("+")[0]
    n = len(runs)
    sel = [np.flatnonzero((r["lap"] >= 3) & (r["lap"] <= 5)) for r in runs]
    truth = np.concatenate([np.stack([r["true_beta_l"][s], r["true_beta_r"][s], r["true_alpha"][s]])
                            for r, s in zip(runs, sel)], axis=1)

    def fit(robots: list[int], laps_from: int, transient_rule: bool = True) -> Any:
        # the rule off: a threshold no wheel reaches (strategy options: learner_for)
        learner = learner_for(ctx, base if transient_rule else
                              base + ("," if ":" in base else ":") + "max_wheel_accel=1e12")
        for i in robots:
            r = runs[i]
            k = np.flatnonzero((r["lap"] >= laps_from) & (r["lap"] <= 5))
            learner.add_samples(i, r["t"][k], r["meas_x"][k], r["meas_y"][k], r["meas_wheel_l"][k],
                                r["meas_wheel_r"][k], r["beta_l"][k], r["beta_r"][k], r["alpha"][k])
        learner.update()
        return learner.scoring_function()

    def at(f: Any, i: int) -> np.ndarray:
        r, s = runs[i], sel[i]
        return f(r["meas_wheel_l"][s], r["meas_wheel_r"][s], r["meas_x"][s], r["meas_y"][s])

    final = fit(list(range(n)), 1)
    out = {"all_laps": _r2(np.concatenate([at(final, i) for i in range(n)], axis=1), truth)}
    for name, rule in (("same_laps", True), ("same_laps_every_sample", False)):
        pred = [at(fit([j for j in range(n) if j != i], 3, rule), i) for i in range(n)]
        out[name] = _r2(np.concatenate(pred, axis=1), truth)
    return out


def input_ceiling(runs: list[dict[str, np.ndarray]], ks: tuple[int, ...] = (5, 10, 20),
                  wheel_scales: tuple[float, ...] = (0.5, 1.0, 2.0),
                  position_scales: tuple[float, ...] = (0.1, 0.2, 0.4),
                  acceleration_scales: tuple[float, ...] = ()) -> list[float]:
    """How much of the true instantaneous slip of laps 3-5 ANY function of the position-aware
    model's inputs (measured wheel speeds, measured position) can explain: r^2 per slip (beta_l,
    beta_r, alpha) of a k-nearest-neighbour mean of the true slip, each robot predicted from the
    other robots' steps (so a step never predicts itself), the best over k and over the scales
    (rad/s, m) the inputs are divided by, per slip. A ceiling for r^2 against the instantaneous
    slip, estimated: what the inputs leave unexplained (the slip's transients, the encoders' noise)
    no wheel-speed-and-position map can learn. With ``acceleration_scales`` (rad/s per step) the
    one-step changes of the measured wheel speeds are inputs too: the ceiling of a map that also
    knows the wheels' accelerations."""
    from scipy.spatial import cKDTree

    steps = []
    for r in runs:
        sel = np.flatnonzero((r["lap"] >= 3) & (r["lap"] <= 5))
        wl, wr = r["meas_wheel_l"], r["meas_wheel_r"]
        cols = [wl[sel], wr[sel], r["meas_x"][sel], r["meas_y"][sel]]
        if acceleration_scales:      # (lap 3 starts long after step 0: sel - 1 is a step)
            cols += [wl[sel] - wl[sel - 1], wr[sel] - wr[sel - 1]]
        steps.append((np.stack(cols, axis=1),
                      np.stack([r["true_beta_l"][sel], r["true_beta_r"][sel], r["true_alpha"][sel]])))
    truth = np.concatenate([t for _, t in steps], axis=1)
    best = [-np.inf] * 3
    for ws, ps, acs in itertools.product(wheel_scales, position_scales, acceleration_scales or (None,)):
        scale = np.array([ws, ws, ps, ps] + ([acs, acs] if acs is not None else []))
        trees = []
        for i in range(len(steps)):
            others = [j for j in range(len(steps)) if j != i]
            trees.append((cKDTree(np.concatenate([steps[j][0] for j in others]) / scale),
                          np.concatenate([steps[j][1] for j in others], axis=1)))
        for k in ks:
            pred = np.concatenate([y[:, tree.query(steps[i][0] / scale, k=k)[1]].mean(axis=2)
                                   for i, (tree, y) in enumerate(trees)], axis=1)
            best = [max(b, v) for b, v in zip(best, _r2(pred, truth))]
    return best


# ------------------------------------------------------------------------------ output
def tables(metas: dict[tuple[str, int, str], dict[str, Any]], maps, seeds, strategies) -> str:
    lines = []
    for m in maps:
        for s in seeds:
            rows = [(st, metas[(m, s, st)]) for st in strategies if (m, s, st) in metas]
            if not rows:
                continue
            lines += [f"\n### {m} map, seed {s} (mean over robots of the per-lap mean true error)\n",
                      "| strategy | " + " | ".join(f"lap {k} xy (m)" for k in range(2, 6)) + " | "
                      + " | ".join(f"lap {k} theta (rad)" for k in range(2, 6))
                      + " | lap 3-5 xy | lap 3-5 theta | lap 3-5 course | wall (s) |",
                      "|---" * 13 + "|"]
            for st, me in rows:
                L = np.full((5, 2), np.nan)
                got = np.array(me["laps"])[:5]
                L[:got.shape[0]] = got
                lines.append(f"| {st} | " + " | ".join(f"{L[k - 1, 0]:.4f}" for k in range(2, 6)) + " | "
                             + " | ".join(f"{L[k - 1, 1]:.4f}" for k in range(2, 6))
                             + f" | {np.mean(L[2:5, 0]):.4f} | {np.mean(L[2:5, 1]):.4f} | "
                             + (f"{np.mean(me['course'][2:5]):.4f}" if me.get("course") else "-")
                             + f" | {me['wall_s']:.0f} |")
            alpha = rows[0][1].get("mean_abs_alpha")
            lines.append("\nmean |true alpha| per lap (lap 2-5), per strategy: "
                         + "; ".join(f"{st} " + " ".join(f"{a:.4f}" for a in me["mean_abs_alpha"][1:5])
                                     for st, me in rows if "mean_abs_alpha" in me) if alpha else "")
            lines.append("\none-step measured wheel accelerations, laps 3-5 (rad/s^2: median, 99.9th percentile, "
                         "max; share above 20 and 100, the transient rule's former and default threshold): "
                         + "; ".join(f"{st} {w['median']:.1f} {w['p99_9']:.1f} {w['max']:.1f}; "
                                     f"{100 * w['above_20']:.1f} % {100 * w['above_100']:.2f} %"
                                     for st, me in rows if (w := me.get("wheel_accelerations"))))
            f3 = lambda v: ", ".join(f"{x:.3f}" for x in v)  # noqa: E731
            lines += ["\n| strategy | r2 of the compensated slip vs the slip that followed (bl, br, alpha) | "
                      "same, 0.5 s means |", "|---|---|---|"]
            for st, me in rows:
                c = me.get("compensation_r2")
                if c:
                    lines.append(f"| {st} | {f3(c['raw'])} | {f3(c['smoothed'])} |")
            r2rows = [(st, me) for st, me in rows if "r2" in me]
            if r2rows:
                lines += ["\n| strategy | r2 vs instantaneous (beta_l, beta_r, alpha) | r2 vs steady state | "
                          "steady state vs instantaneous | ceiling vs instantaneous (any map of the inputs) | "
                          "ceiling, the inputs and the wheel accelerations |",
                          "|---|---|---|---|---|---|"]
                for st, me in r2rows:
                    r = me["r2"]
                    f = lambda v: ", ".join(f"{x:.3f}" for x in v)  # noqa: E731
                    ceiling = f(me["input_ceiling"]) if me.get("input_ceiling") else "-"
                    accel = f(me["acceleration_ceiling"]) if me.get("acceleration_ceiling") else "-"
                    lines.append(f"| {st} | {f(r['vs_instantaneous'])} | {f(r['vs_steady_state'])} | "
                                 f"{f(r['steady_state_vs_instantaneous'])} | {ceiling} | {accel} |")
            budget = [(st, me) for st, me in r2rows if me.get("r2_budget")]
            if budget:
                lines += ["\n| strategy | r2 vs instantaneous, laps 3-5: model in use | same map fitted after "
                          "the run on laps 1-5 | on laps 3-5 (other robots) | on laps 3-5, no transient rule "
                          "(other robots) | ceiling |", "|---|---|---|---|---|---|"]
                for st, me in budget:
                    b = me["r2_budget"]
                    lines.append(f"| {st} | {f3(me['r2']['vs_instantaneous'])} | {f3(b['all_laps'])} | "
                                 f"{f3(b['same_laps'])} | {f3(b['same_laps_every_sample'])} | "
                                 + (f3(me["input_ceiling"]) if me.get("input_ceiling") else "-") + " |")
            for st, me in r2rows:
                if me.get("history_offline"):
                    lines += [f"\n{st}: offline, the map plus extra terms fitted on laps 1-3 (measured slip), r^2 "
                              "on laps 4-5 against the instantaneous slip (history_offline)\n",
                              "| extra terms | beta_l, beta_r, alpha |", "|---|---|"]
                    lines += [f"| {kind} | {f3(v)} |" for kind, v in me["history_offline"].items()]
    return "\n".join(lines)


def figures(out: Path, ctxs: dict[tuple[str, int], Context], metas, maps, seeds) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for (m, s), ctx in ctxs.items():
        funcs = {}
        for st in ("irls_patch", "irls_position"):
            f = _final_model(ctx, st)
            if f is not None:
                funcs[st] = f
        if not funcs:
            continue
        xs, ys, mu = friction_image(ctx.terrain, 91)
        X, Y = np.meshgrid(xs, ys)
        wl = np.full(X.size, FIXED_TURN[0])
        wr = np.full(X.size, FIXED_TURN[1])
        truth = ctx.steady_state(wl, wr, np.asarray(ctx.terrain.friction_at(X.ravel(), Y.ravel())))
        ncol = 2 + len(funcs)
        fig, axes = plt.subplots(3, ncol, figsize=(3.6 * ncol, 10), squeeze=False)
        ref = ctx.plan.trajectory.path_points(400)
        ext = (xs[0], xs[-1], ys[0], ys[-1])
        # models are only informed near the loop: grey out what is more than 1 m from it
        far = (np.min(np.hypot(X.ravel()[:, None] - ref[None, :, 0], Y.ravel()[:, None] - ref[None, :, 1]),
                      axis=1) > 1.0).reshape(X.shape)
        for row, (k, name) in enumerate(((2, "alpha (rad)"), (0, "beta_l (m/s)"), (1, "beta_r (m/s)"))):
            ax = axes[row, 0]
            im = ax.imshow(mu, origin="lower", extent=ext, cmap="viridis")
            fig.colorbar(im, ax=ax, shrink=0.8)
            ax.set_title("true friction mu")
            panels = [("steady state at true mu", truth[k].reshape(X.shape))]
            panels += [(st, f(wl, wr, X.ravel(), Y.ravel())[k].reshape(X.shape)) for st, f in funcs.items()]
            panels = [(t, np.ma.masked_where(far, img)) for t, img in panels]
            lo = min(np.min(p) for _, p in panels)
            hi = max(np.max(p) for _, p in panels)
            for j, (title, img) in enumerate(panels):
                ax = axes[row, 1 + j]
                im = ax.imshow(img, origin="lower", extent=ext, cmap="coolwarm", vmin=lo, vmax=hi)
                fig.colorbar(im, ax=ax, shrink=0.8)
                ax.set_title(f"{name}\n{title}", fontsize=9)
            for ax in axes[row]:
                ax.plot(ref[:, 0], ref[:, 1], "k-", lw=0.6, alpha=0.6)
        fig.suptitle(f"{m} map, seed {s}: slip at wheel speeds {FIXED_TURN} rad/s (left turn) "
                     f"as a map over x, y; final models (grey: more than 1 m from the loop)")
        fig.tight_layout()
        fig.savefig(out / f"slip_map_{m}_s{s}.png", dpi=90)
        plt.close(fig)
        # the same along the loop, against the friction under it
        tr = ctx.plan.trajectory
        tt = np.linspace(0.0, tr.lap_time, 500, endpoint=False)
        pts = tr.path_points(tt.size)[:, :2]       # the same spline times as tt
        arc = tr.arc_position(tt)
        mu_l = np.asarray(ctx.terrain.friction_at(pts[:, 0], pts[:, 1]), dtype=float)
        w1, w2 = np.full(tt.size, FIXED_TURN[0]), np.full(tt.size, FIXED_TURN[1])
        ss_l = ctx.steady_state(w1, w2, mu_l)
        fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
        for row, (k, name) in enumerate(((2, "alpha (rad)"), (0, "beta_l (m/s)"), (1, "beta_r (m/s)"))):
            ax = axes[row]
            ax.plot(arc, ss_l[k], "k-", lw=2, label="steady state at the true mu")
            for st, f in funcs.items():
                v = f(w1, w2, pts[:, 0], pts[:, 1])[k]
                c = np.corrcoef(v, ss_l[k])[0, 1]
                ax.plot(arc, v, label=f"{st} (corr with steady state {c:.2f})")
            ax.set_ylabel(name)
            ax.legend(fontsize=7, loc="upper left")
            ax2 = ax.twinx()
            ax2.plot(arc, mu_l, color="tab:green", lw=0.8, alpha=0.5)
            ax2.set_ylabel("mu", color="tab:green")
        axes[-1].set_xlabel("arc length along the loop (m)")
        fig.suptitle(f"{m} map, seed {s}: slip at {FIXED_TURN} rad/s along the loop (green: true mu)")
        fig.tight_layout()
        fig.savefig(out / f"slip_along_loop_{m}_s{s}.png", dpi=90)
        plt.close(fig)
    # per-lap errors
    for m in maps:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for (mm, s, st), me in sorted(metas.items()):
            if mm != m:
                continue
            L = np.array(me["laps"])
            ls = "-" if s == seeds[0] else "--"
            axes[0].plot(range(1, L.shape[0] + 1), L[:, 0], ls, marker="o", label=f"{st} s{s}")
            axes[1].plot(range(1, L.shape[0] + 1), L[:, 1], ls, marker="o", label=f"{st} s{s}")
        axes[0].set_ylabel("mean xy error (m)")
        axes[1].set_ylabel("mean heading error (rad)")
        for ax in axes:
            ax.set_xlabel("lap")
            ax.set_yscale("log")
        axes[1].legend(fontsize=7, ncol=2)
        fig.suptitle(f"{m} map")
        fig.tight_layout()
        fig.savefig(out / f"laps_{m}.png", dpi=90)
        plt.close(fig)
        # position against heading: a robot exactly on its path has |e_theta| = |alpha|
        # (docs/research/heading_or_course.md), so the two cannot both fall far
        fig, ax = plt.subplots(figsize=(7, 5.5))
        floors = []
        for (mm, s, st), me in sorted(metas.items()):
            if mm != m:
                continue
            xy, heading = np.array(me["laps"])[2:5].mean(axis=0)
            first = s == seeds[0]
            ax.plot(xy, heading, "o" if first else "s", color="k" if first else "grey", ms=5 if first else 4)
            if first:     # the other seeds' points (grey) sit next to these
                ax.annotate(st, (xy, heading), fontsize=6, xytext=(4, 2), textcoords="offset points")
            if me.get("mean_abs_alpha"):
                floors.append(np.mean(me["mean_abs_alpha"][2:5]))
        if floors:
            ax.axhline(float(np.mean(floors)), ls="--", color="tab:red",
                       label=f"mean |alpha|, laps 3-5 ({np.mean(floors):.4f} rad): the heading error on the path")
            ax.legend(fontsize=7, loc="center right")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("laps 3-5 mean xy error (m)")
        ax.set_ylabel("laps 3-5 mean heading error |e_theta| (rad)")
        ax.set_title(f"{m} map: position against body heading per strategy (black: seed {seeds[0]}, "
                     "grey: the other seeds)", fontsize=9)
        fig.tight_layout()
        fig.savefig(out / f"position_heading_{m}.png", dpi=90)
        plt.close(fig)


def _final_model(ctx: Context, strategy: str) -> Any:
    """The final global model of a cached learning run, rebuilt by refitting (deterministic)."""
    path = ctx.out / "runs" / f"{ctx.map_name}_s{ctx.seed}_{strategy}.final.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        blob = {k: z[k] for k in z.files}
    return rebuild_model(ctx, strategy, blob)


def rebuild_model(ctx: Context, strategy: str, blob: dict[str, np.ndarray]) -> Any:
    if strategy == "irls_patch":
        from slip_estimator.features import FeatureMap
        fm = FeatureMap.full(3)
        thetas, valid = blob["theta"], blob["valid"]
        layout = ctx.layout

        def f(wl, wr, x, y):
            out = np.zeros((3, np.size(wl)))
            patch = np.asarray(layout.patch_index(x, y))
            for p in range(layout.num_patches):
                sel = (patch == p)
                if valid[p] and np.any(sel):
                    rng = blob["input_range"][p]
                    X = fm.transform(np.clip(wl[sel], *rng[0]), np.clip(wr[sel], *rng[1]))
                    out[:, sel] = np.clip(X @ thetas[p].T, -1, 1).T
            return out
        return f
    from slip_offline.position_learning import model_from_blob
    return model_from_blob(blob)


def write_replay(ctx: Context, runs_dir: Path, path: Path) -> None:
    """The replay oracle's slip per robot and step (oracles.replay_predictions) as a file for the
    ROS controller's replay strategy (slip_controller.replay): the same feed as strategy replay here."""
    from slip_controller.replay import save_replay
    from slip_offline.oracles import replay_predictions

    run_one(ctx, "ss_oracle", runs_dir)
    control_dt = fleet_kwargs(ctx.plan)["control_dt"]
    recs, _ = _load(runs_dir / f"{ctx.map_name}_s{ctx.seed}_ss_oracle")
    save_replay(path, replay_predictions([_Rec(r, control_dt) for r in recs]), control_dt)
    print(f"wrote {path} ({len(recs)} robots, {len(recs[0]['t'])} steps)", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--maps", nargs="+", default=["seed", "smooth"], choices=sorted(MAPS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[13, 7])
    ap.add_argument("--strategies", nargs="+", default=list(STRATEGIES[:6]))
    ap.add_argument("--laps", type=float, default=5.0)
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--tables-only", action="store_true", help="use cached runs only")
    ap.add_argument("--acceleration-ceiling", action="store_true",
                    help="also estimate, for position-aware runs, the r^2 ceiling of a map that knows the "
                         "one-step wheel accelerations too (input_ceiling; about a minute per run)")
    ap.add_argument("--r2-budget", action="store_true",
                    help="also fit, for position-aware runs, the same map after the run on laps 1-5 and on laps "
                         "3-5 alone (r2_budget: where the r^2 shortfall goes; a minute or two per run)")
    ap.add_argument("--history-offline", action="store_true",
                    help="also fit, offline on each position-aware run, the map with candidate terms in the wheel "
                         "speeds' history on laps 1-3 and score them on laps 4-5 (history_offline; "
                         "docs/research/instantaneous_model.md)")
    ap.add_argument("--export-replay", action="store_true",
                    help="only write OUT/replay_<map>_s<seed>.npz per map and seed (running the steady-state "
                         "oracle if it is not cached): the ROS fleet's replay strategy, --strategy replay --set "
                         "controller.replay_file=...")
    args = ap.parse_args(argv)
    out = args.out
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if args.export_replay:
        for m in args.maps:
            for s in args.seeds:
                ctx = Context(out, m, s, args.laps, args.robots)
                write_replay(ctx, out / "runs", out / f"replay_{m}_s{s}.npz")
        return 0
    metas, ctxs = {}, {}
    for m in args.maps:
        for s in args.seeds:
            ctx = Context(out, m, s, args.laps, args.robots)
            ctxs[(m, s)] = ctx
            for st in args.strategies:
                path = out / "runs" / f"{m}_s{s}_{st}.json"
                if args.tables_only and not path.exists():
                    continue
                t0 = time.perf_counter()
                me = run_one(ctx, st, out / "runs")
                metas[(m, s, st)] = me
                L = np.array(me["laps"])
                print(f"{m} s{s} {st:14s} lap 2-5 xy " + " ".join(f"{v:.4f}" for v in L[1:5, 0])
                      + "  theta " + " ".join(f"{v:.4f}" for v in L[1:5, 1])
                      + f"  ({me['wall_s']:.0f} s wall, {me['cpu_s']:.0f} s cpu; "
                        f"{time.perf_counter() - t0:.0f} s now)", flush=True)
    for (m, s, st), me in metas.items():   # measures added after a run was cached: computed once, saved
        needs_ceiling = "r2" in me and "input_ceiling" not in me and st.startswith("irls_position")
        needs_accel = (args.acceleration_ceiling and "r2" in me and st.startswith("irls_position")
                       and "acceleration_ceiling" not in me)
        needs_budget = (args.r2_budget and "r2" in me and st.startswith("irls_position")
                        and not st.startswith(("irls_position_transient", "irls_position_history"))
                        and "+ff" not in st
                        and "same_laps_every_sample" not in me.get("r2_budget", {}))
        needs_history = (args.history_offline and "r2" in me and st.startswith("irls_position")
                         and "history_offline" not in me)
        if ("compensation_r2" not in me or "course" not in me or "wheel_accelerations" not in me
                or needs_ceiling or needs_accel or needs_budget or needs_history):
            path = out / "runs" / f"{m}_s{s}_{st}"
            runs = _load(path)[0]
            if "compensation_r2" not in me:
                me["compensation_r2"] = compensation_r2(runs)
            if "course" not in me:
                me["course"] = course_laps(ctxs[(m, s)], runs)
            if "wheel_accelerations" not in me:
                me["wheel_accelerations"] = wheel_accelerations(
                    runs, fleet_kwargs(ctxs[(m, s)].plan)["control_dt"])
            if needs_ceiling:
                me["input_ceiling"] = input_ceiling(runs)
            if needs_accel:
                me["acceleration_ceiling"] = input_ceiling(runs, acceleration_scales=(0.05, 0.2, 1.0))
            if needs_budget:
                me["r2_budget"] = r2_budget(ctxs[(m, s)], st, runs)
            if needs_history:
                me["history_offline"] = history_offline(ctxs[(m, s)], runs,
                                                        fleet_kwargs(ctxs[(m, s)].plan)["control_dt"])
            Path(f"{path}.json").write_text(json.dumps(me, indent=1))
    text = tables(metas, args.maps, args.seeds, args.strategies)
    (out / "tables.md").write_text(text + "\n")
    print(text)
    figures(out, ctxs, metas, args.maps, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
