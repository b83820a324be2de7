"""The numbers of the seed's results section (Sec. V) from recorded runs (pure; no rclpy).

Used by ``scripts/analyze.py`` (which draws the figures and writes the report) and its tests.

- ``lap_errors``: per-lap mean tracking error (seed Fig. 5) from the recorded ground truth, with
  the orchestrator's own ``tracking_table.LapErrors`` so both agree.
- Regression quality (seed Fig. 7-8, Table III): a data set at uniform friction (a recorded run's
  accepted slip samples, or one simulated with ``closed_loop.simulate_fleet``), fits of it, and
  r^2 against the noise-free steady-state surface of ``slip_sim.ground_truth`` restricted to the
  wheel speeds the data cover.
- Consensus: how far each robot's global model of every round is from the centralised fit of
  the pooled samples (``fleet_irls.centralised_fleet_irls``), and the bytes the ring exchanged.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from slip_analysis.run_data import ModelMessage, RunData
from slip_bringup.tracking_table import LapErrors, side_slip_angle

Progress = Optional[Callable[[str], None]]
OUTPUTS = ("beta_l", "beta_r", "alpha")
MIN_CELL_SAMPLES = 20        # a grid node counts as covered when its cell holds this many samples
SEED_ITERATIONS = 5          # Algorithm 1 iterations for the seed's fit (first one is OLS)


# ---------------------------------------------------------------------------------------------
# Tracking error (seed Fig. 4-5)
# ---------------------------------------------------------------------------------------------
def lap_errors(run: RunData) -> LapErrors:
    """Per-lap mean |e_xy|, |e_theta| and course error |e_theta + alpha| of every robot from its
    recorded ground truth (pose and body twist)."""
    errors = LapErrors(run.plan.trajectory, run.phases, run.laps)
    for robot, data in run.robots.items():
        tr = data.truth
        if tr["t"].size == 0 or robot >= run.phases.size:
            continue
        # (the simulator also publishes the state after the last step, which no step follows)
        keep = (tr["t"] >= 0.0) & (tr["t"] <= run.plan.duration + 1e-6)
        errors.add(robot, tr["t"][keep], tr["x"][keep], tr["y"][keep], tr["theta"][keep],
                   side_slip_angle(tr["u"][keep], tr["v"][keep]))
    return errors


def lap_of(run: RunData, t: np.ndarray) -> np.ndarray:
    """1-based lap of the reference at sim times t (as LapErrors counts them)."""
    t = np.asarray(t, dtype=float)
    return np.asarray(run.plan.trajectory.lap_at(np.maximum(t, 0.0)))


def live_table_difference(run: RunData, rows: list[dict]) -> Optional[float]:
    """Largest |difference| between ``rows`` and the run's live tracking_errors.json (None if absent)."""
    import json

    path = run.run_dir / "tracking_errors.json"
    if not path.is_file():
        return None
    live = json.loads(path.read_text()).get("laps", [])
    diffs = []
    for a, b in zip(rows, live):
        for key in ("xy_error_m", "theta_error_rad", "course_error_rad"):   # (course: absent in older runs)
            x, y = float(a.get(key, math.nan)), float(b.get(key, math.nan))
            if math.isfinite(x) and math.isfinite(y):
                diffs.append(abs(x - y))
    return max(diffs) if diffs else None


# ---------------------------------------------------------------------------------------------
# Regression data and fits (seed Fig. 7-8, Table III)
# ---------------------------------------------------------------------------------------------
@dataclass
class RegressionData:
    """Slip samples at uniform friction: wheel speeds (N,), targets Y (N, 3) = beta_l, beta_r, alpha.

    true_Y: the same slips from the noise-free state (only for simulated data).
    """

    wheel_l: np.ndarray
    wheel_r: np.ndarray
    Y: np.ndarray
    mu: float
    source: str
    true_Y: Optional[np.ndarray] = None
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.wheel_l.size)

    def save(self, path: str | Path) -> None:
        extra = {} if self.true_Y is None else {"true_Y": self.true_Y}
        np.savez(path, wheel_l=self.wheel_l, wheel_r=self.wheel_r, Y=self.Y, mu=self.mu,
                 source=self.source, info_keys=np.array(list(self.info), dtype=str),
                 info_values=np.array([str(v) for v in self.info.values()], dtype=str),
                 **extra)  # type: ignore[arg-type]  # numpy stubs match **kwargs against allow_pickle

    @classmethod
    def load(cls, path: str | Path) -> "RegressionData":
        with np.load(path) as d:
            info = dict(zip(d["info_keys"].tolist(), d["info_values"].tolist()))
            return cls(d["wheel_l"].copy(), d["wheel_r"].copy(), d["Y"].copy(), float(d["mu"]),
                       str(d["source"]), d["true_Y"].copy() if "true_Y" in d.files else None, info)


def uniform_mu(run: RunData) -> Optional[float]:
    """The friction of a run whose terrain is uniform, else None."""
    terrain = run.plan.terrain
    return float(terrain.friction.flat[0]) if terrain.is_uniform else None


def regression_data_from_run(run: RunData) -> RegressionData:
    """Accepted slip samples of every robot of a uniform-friction run, pooled (seed: "aggregated")."""
    mu = uniform_mu(run)
    if mu is None:
        raise ValueError(f"{run.run_dir}: terrain is not uniform")
    wl, wr, ys = [], [], []
    for data in run.robots.values():
        s = data.samples
        if s["t"].size == 0:
            continue
        acc = s["accepted"].astype(bool)
        wl.append(s["wheel_l"][acc])
        wr.append(s["wheel_r"][acc])
        ys.append(np.column_stack([s[k][acc] for k in OUTPUTS]))
    if not wl:
        raise ValueError(f"{run.run_dir}: no slip samples in the bag")
    return RegressionData(np.concatenate(wl), np.concatenate(wr), np.vstack(ys), mu,
                          f"run {run.run_dir} (accepted slip_samples of {len(wl)} robots)",
                          info={"robots": len(wl), "laps": run.config.get("laps")})


def generate_regression_data(config: dict[str, Any], mu: float, robots: int, laps: float,
                             progress: Progress = None) -> RegressionData:
    """Simulate ``robots`` robots for ``laps`` laps on uniform friction ``mu`` without compensation
    (``closed_loop.simulate_fleet``; the run's trajectory, control period, physics step and
    sensor noise), and keep the samples the estimator would accept (``SlipMap`` rules)."""
    from slip_bringup.fleet_config import make_plan
    from slip_controller.predictors import NoCompensation
    from slip_domain.terrain import TerrainMap
    from slip_estimator.slip_map import DEFAULT_MAX_WHEEL_ACCEL, SlipMap
    from slip_offline.closed_loop import simulate_fleet
    from slip_sim.sensors import SensorNoise

    cfg = dict(config)
    cfg["robots"] = int(robots)
    plan = make_plan(cfg)
    terrain = TerrainMap.uniform(mu, plan.terrain.rows, plan.terrain.cols, plan.terrain.patch_size)
    noise_cfg = dict(config.get("noise", {}))
    enabled = bool(noise_cfg.pop("enabled", True))
    noise = SensorNoise(enabled=enabled, **{k: float(v) for k, v in noise_cfg.items()})
    duration = plan.trajectory.time_for_laps(float(laps))
    seed = int(config.get("seed", 0))
    if progress:
        progress(f"  simulating {robots} robots x {laps:g} laps ({duration:.0f} s sim) at uniform mu = {mu:g} ...")
    results = simulate_fleet(plan.trajectory, [NoCompensation() for _ in range(int(robots))], duration,
                             phases=list(plan.phases), control_dt=float(config["control_period"]),
                             terrain=terrain, noise=noise,
                             seeds=[seed * 1000 + 500 + i for i in range(int(robots))],
                             physics_dt=float(config.get("physics_dt", 0.01)))
    est = config.get("estimator", {})
    wl, wr, ys, ts = [], [], [], []
    rejected = 0
    for i, res in enumerate(results):
        s = res.training_samples()
        sm = SlipMap(terrain, start_time=0.0, robot=i, warmup_time=float(est.get("warmup_time", 5.0)),
                     max_wheel_accel=float(est.get("max_wheel_accel", DEFAULT_MAX_WHEEL_ACCEL)))
        acc = sm.add_samples(s["t"], s["x"], s["y"], s["wheel_l"], s["wheel_r"], s["beta_l"], s["beta_r"],
                             s["alpha"])
        rejected += int(np.count_nonzero(~acc))
        wl.append(s["wheel_l"][acc])
        wr.append(s["wheel_r"][acc])
        ys.append(np.column_stack([s[k][acc] for k in OUTPUTS]))
        ts.append(np.column_stack([res.true_beta_l[acc], res.true_beta_r[acc], res.true_alpha[acc]]))
    return RegressionData(np.concatenate(wl), np.concatenate(wr), np.vstack(ys), float(mu),
                          f"simulated (slip_offline.closed_loop, {robots} robots x {laps:g} laps, "
                          f"no compensation, run's sensor noise, seed {seed})",
                          np.vstack(ts), {"robots": int(robots), "laps": float(laps), "rejected": rejected})


def coverage_grid(wheel_l: np.ndarray, wheel_r: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n x n grid over the wheel speeds the data span (rad/s)."""
    if n < 2:
        raise ValueError(f"grid needs n >= 2, got {n}")
    return (np.linspace(float(np.min(wheel_l)), float(np.max(wheel_l)), n),
            np.linspace(float(np.min(wheel_r)), float(np.max(wheel_r)), n))


def covered_nodes(wheel_l: np.ndarray, wheel_r: np.ndarray, gl: np.ndarray, gr: np.ndarray,
                  min_count: int = MIN_CELL_SAMPLES) -> np.ndarray:
    """(len(gl), len(gr)) mask: the cell around each grid node holds at least ``min_count`` samples.

    A node's cell reaches half a grid step either side, so the cells tile the grid's box. The
    closed-loop data lie on a curved band: a bounding box or convex hull would score the
    polynomial where it extrapolates, not where it was fitted.
    """
    def edges(g: np.ndarray) -> np.ndarray:
        mid = 0.5 * (g[1:] + g[:-1])
        return np.concatenate([[-np.inf], mid, [np.inf]])
    counts, _, _ = np.histogram2d(wheel_l, wheel_r, bins=[edges(gl), edges(gr)])
    return counts >= int(min_count)


def r2_score(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot (NaN with fewer than 2 points)."""
    y = np.asarray(y_true, dtype=float).ravel()
    p = np.asarray(y_pred, dtype=float).ravel()
    if y.size < 2:
        return float("nan")
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    ss_res = float(np.sum((y - p) ** 2))
    if ss_tot == 0.0:
        return 1.0 if ss_res == 0.0 else float("-inf")
    return 1.0 - ss_res / ss_tot


@dataclass
class FitSpec:
    name: str
    features: Any                 # slip_estimator.features.FeatureMap
    mode: str                     # fit_irls mode, or "fleet" (centralised_fleet_irls)
    iterations: int = 1           # seed mode: Algorithm 1 iterations; fleet: rounds


def default_fit_specs(fleet_rounds: int = 8) -> list[FitSpec]:
    """Ours (robust IRLS, full cubic; and the fleet's distributed-IRLS rounds) vs the seed's fit."""
    from slip_estimator.features import FeatureMap

    return [FitSpec("full cubic, robust IRLS (ours)", FeatureMap.full(3), "robust"),
            FitSpec(f"full cubic, fleet IRLS ({fleet_rounds} rounds)", FeatureMap.full(3), "fleet", fleet_rounds),
            FitSpec(f"seed features, Algorithm 1 ({SEED_ITERATIONS} it.)", FeatureMap.seed(3), "seed", SEED_ITERATIONS),
            FitSpec("seed features, robust IRLS", FeatureMap.seed(3), "robust")]


def fit_theta(data: RegressionData, spec: FitSpec) -> np.ndarray:
    """theta (3, p) of one fit of the pooled data; ValueError when the fit is ill-posed."""
    from slip_estimator.fleet_irls import centralised_fleet_irls
    from slip_estimator.irls import fit_irls

    X = spec.features.transform(data.wheel_l, data.wheel_r)
    if spec.mode == "fleet":
        rounds = centralised_fleet_irls(X, data.Y, max(1, int(spec.iterations)))
        theta = rounds[-1].theta
    else:
        res = fit_irls(X, data.Y, spec.mode, iterations=max(1, int(spec.iterations)))
        theta = res.theta
    if theta is None:
        raise ValueError(f"{spec.name}: ill-posed fit ({len(data)} samples)")
    return np.asarray(theta)


def predict(features: Any, theta: np.ndarray, wheel_l: np.ndarray, wheel_r: np.ndarray) -> np.ndarray:
    """(N, 3) model outputs at wheel speeds (no clipping: the comparison stays inside the data)."""
    wl = np.asarray(wheel_l, dtype=float).ravel()
    wr = np.asarray(wheel_r, dtype=float).ravel()
    return features.transform(wl, wr) @ np.asarray(theta).T


def surface_truth(surface: dict[str, Any]) -> np.ndarray:
    """(n_l, n_r, 3) ground-truth slips of a slip_sim.ground_truth surface."""
    return np.stack([np.asarray(surface[k]) for k in OUTPUTS], axis=-1)


def surface_at(surface: dict[str, Any], wheel_l: np.ndarray, wheel_r: np.ndarray) -> np.ndarray:
    """(N, 3) ground truth interpolated (bicubic, or lower order on small grids) at wheel speeds."""
    from scipy.interpolate import RectBivariateSpline

    gl = np.asarray(surface["wheel_l"])[:, 0]
    gr = np.asarray(surface["wheel_r"])[0, :]
    kx, ky = min(3, gl.size - 1), min(3, gr.size - 1)
    return np.column_stack([RectBivariateSpline(gl, gr, np.asarray(surface[k]), kx=kx, ky=ky)
                            .ev(wheel_l, wheel_r) for k in OUTPUTS])


@dataclass
class FitScore:
    spec: FitSpec
    theta: np.ndarray
    r2_grid: np.ndarray          # (3,) on the covered grid nodes
    r2_data: np.ndarray          # (3,) at the samples (ground truth interpolated there)
    grid_truth: np.ndarray       # (M, 3) at the covered nodes
    grid_pred: np.ndarray        # (M, 3)


def score_fit(data: RegressionData, spec: FitSpec, surface: dict[str, Any], covered: np.ndarray,
              theta: Optional[np.ndarray] = None) -> FitScore:
    """r^2 per output of a fit (or of a given theta) against the ground-truth surface."""
    theta = fit_theta(data, spec) if theta is None else np.asarray(theta)
    WL, WR = np.asarray(surface["wheel_l"]), np.asarray(surface["wheel_r"])
    truth = surface_truth(surface)[covered]
    pred = predict(spec.features, theta, WL[covered], WR[covered])
    gl, gr = WL[:, 0], WR[0, :]
    inside = ((data.wheel_l >= gl.min()) & (data.wheel_l <= gl.max())
              & (data.wheel_r >= gr.min()) & (data.wheel_r <= gr.max()))
    d_truth = surface_at(surface, data.wheel_l[inside], data.wheel_r[inside])
    d_pred = predict(spec.features, theta, data.wheel_l[inside], data.wheel_r[inside])
    r2g = np.array([r2_score(truth[:, k], pred[:, k]) for k in range(3)])
    r2d = np.array([r2_score(d_truth[:, k], d_pred[:, k]) for k in range(3)])
    return FitScore(spec, theta, r2g, r2d, truth, pred)


def noise_free_data(data: RegressionData) -> Optional[RegressionData]:
    """The same samples with their noise-free slips as targets (simulated data only): fitting them
    separates what sensor noise costs from what the closed-loop dynamics cost (slip measured in
    transients is not the steady-state slip of the instantaneous wheel speeds)."""
    if data.true_Y is None:
        return None
    return RegressionData(data.wheel_l, data.wheel_r, data.true_Y, data.mu,
                          data.source + ", noise-free slips", info=dict(data.info))


def ground_truth_surface(cache_dir: str | Path, mu: float, gl: np.ndarray, gr: np.ndarray,
                         settle_time: float = 6.0, progress: Progress = None) -> tuple[dict[str, Any], Path, bool]:
    """The noise-free surface on the grid, cached as an .npz in ``cache_dir``.

    Returns (surface, path, from_cache). A cache whose grid, mu or settle time differ is redone.
    """
    from slip_sim.ground_truth import load_surface, save_surface, slip_surface

    path = Path(cache_dir) / f"ground_truth_mu{mu:g}_{gl.size}x{gr.size}.npz"
    if path.is_file():
        try:
            s = load_surface(path)
            if (abs(float(s["mu"]) - mu) < 1e-12 and abs(float(s["settle_time"]) - settle_time) < 1e-9
                    and s["wheel_l"].shape == (gl.size, gr.size)
                    and np.allclose(s["wheel_l"][:, 0], gl) and np.allclose(s["wheel_r"][0, :], gr)):
                return s, path, True
        except (ValueError, KeyError, OSError):
            pass
    if progress:
        progress(f"  ground-truth sweep: {gl.size} x {gr.size} wheel-speed pairs at mu = {mu:g} "
                 f"({settle_time:g} s each) ...")
    s = slip_surface(mu, gl, gr, settle_time=settle_time, progress=progress is not None)
    save_surface(path, s)
    return s, path, False


# ---------------------------------------------------------------------------------------------
# Consensus against the centralised fit
# ---------------------------------------------------------------------------------------------
def snapshot(run: RunData, robot: int, t_update: float,
             capacity: int) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A robot's estimator buffers at an update (stamp t_update): per patch (wl, wr, Y) of the
    accepted samples stamped at or before it, the most recent ``capacity`` ones (buffer "recent")."""
    s = run.robots[robot].samples if robot in run.robots else None
    if s is None or s["t"].size == 0:
        return {}
    sel = s["accepted"].astype(bool) & (s["t"] <= t_update + 1e-6)
    out = {}
    for patch in np.unique(s["patch"][sel]):
        idx = np.flatnonzero(sel & (s["patch"] == patch))[-int(capacity):]
        out[int(patch)] = (s["wheel_l"][idx], s["wheel_r"][idx],
                           np.column_stack([s[k][idx] for k in OUTPUTS]))
    return out


@dataclass
class ConsensusRow:
    """One recorded global model against the centralised reference of the same round."""

    robot: int
    update: int
    irls_iteration: int
    round: int
    t: float
    distance: float              # max over patches of ||theta - theta_c|| / ||theta_c||
    patch_distance: dict[int, float]
    validity_mismatch: list[int]  # patches valid in one and not the other
    count_mismatch: list[int]     # patches whose num_samples differ from the pooled count
    contributors: tuple[int, ...] = ()   # robots the model says it holds


def centralised_reference(run: RunData, msg: ModelMessage, cache: dict) -> dict[int, list]:
    """Per patch, the list of centralised rounds (thetas) for the update and contributors of msg."""
    from slip_estimator.fleet_irls import centralised_fleet_irls
    from slip_estimator.irls import DEFAULT_MAX_CONDITION, fit_irls, solve_information

    contributors = tuple(sorted(msg.contributors)) or tuple(sorted(run.robots))
    key = (msg.update, round(msg.t, 6), contributors, msg.feature_set, msg.degree,
           msg.input_offset, msg.input_scale)
    if key in cache:
        return cache[key]
    features = msg.feature_map()
    capacity = int(run.estimator_param("max_samples_per_patch", 5000))
    rounds = int(run.estimator_param("irls_rounds", 8))
    mode = str(run.estimator_param("consensus_mode", "distributed_irls"))
    max_cond = float(run.estimator_param("max_condition", DEFAULT_MAX_CONDITION))
    # the decider's per-patch ridge (0 in runs recorded before it had one)
    ridge = float(run.node_param("consensus", "patch_ridge", 0.0))
    pooled: dict[int, list] = {}
    per_robot: dict[int, list] = {}
    for robot in contributors:
        for patch, (wl, wr, Y) in snapshot(run, robot, msg.t, capacity).items():
            pooled.setdefault(patch, []).append((wl, wr, Y))
            per_robot.setdefault(patch, []).append((robot, wl, wr, Y))
    out: dict[int, list] = {}
    for patch, parts in pooled.items():
        wl = np.concatenate([p[0] for p in parts])
        wr = np.concatenate([p[1] for p in parts])
        Y = np.vstack([p[2] for p in parts])
        X = features.transform(wl, wr)
        if mode == "one_shot":
            # seed scheme: the sum of every robot's locally converged IRLS information, solved once
            local_mode = str(run.estimator_param("local_mode", "robust"))
            its = int(run.estimator_param("seed_iterations", 1))
            total = None
            for _, rwl, rwr, rY in sorted(per_robot[patch], key=lambda p: p[0]):
                info = fit_irls(features.transform(rwl, rwr), rY, local_mode, iterations=its,
                                max_condition=max_cond).info
                total = info if total is None else total + info
            out[patch] = [(solve_information(total, max_cond, ridge), int(Y.shape[0]))]
        else:
            out[patch] = [(g.theta, int(Y.shape[0]))
                          for g in centralised_fleet_irls(X, Y, rounds, max_condition=max_cond, ridge=ridge)]
    cache[key] = out
    return out


def consensus_rows(run: RunData, progress: Progress = None) -> list[ConsensusRow]:
    """Distance of every recorded global model to the centralised fit of its round."""
    cache: dict = {}
    rows = []
    msgs = [m for d in run.robots.values() for m in d.models]
    for i, msg in enumerate(sorted(msgs, key=lambda m: (m.update, m.irls_iteration, m.robot, m.t))):
        try:
            ref = centralised_reference(run, msg, cache)
        except ValueError:
            continue                 # malformed feature description: nothing to compare
        dist: dict[int, float] = {}
        validity, counts = [], []
        for patch in sorted(set(ref) | set(msg.patches)):
            rounds = ref.get(patch)
            j = min(msg.irls_iteration, len(rounds) - 1) if rounds else 0
            theta_c, n_c = rounds[j] if rounds else (None, 0)
            mp = msg.patches.get(patch)
            valid_m = mp is not None and mp.valid and mp.theta.ndim == 2
            if valid_m != (theta_c is not None):
                validity.append(int(patch))
                continue
            if not valid_m:
                continue
            assert mp is not None and theta_c is not None    # valid_m, and theta_c agrees with it
            if mp.num_samples != n_c:
                counts.append(int(patch))
            diff = np.linalg.norm(mp.theta - theta_c) if mp.theta.shape == theta_c.shape else np.inf
            dist[int(patch)] = float(diff / max(float(np.linalg.norm(theta_c)), 1e-300))
        rows.append(ConsensusRow(msg.robot, msg.update, msg.irls_iteration, msg.round, msg.t,
                                 max(dist.values()) if dist else float("nan"), dist, validity, counts,
                                 tuple(sorted(msg.contributors))))
        if progress and (i + 1) % 50 == 0:
            progress(f"  consensus check: {i + 1}/{len(msgs)} models")
    return rows


def bytes_summary(run: RunData) -> dict[int, dict[str, float]]:
    """Per robot: totals of the ring statistics (last consensus_status of the run)."""
    out = {}
    for robot, data in sorted(run.robots.items()):
        c = data.consensus
        if c["t"].size == 0:
            continue
        out[robot] = {"rounds_completed": int(c["rounds_completed"].max()),
                      "messages_sent": int(c["messages_sent"].max()),
                      "messages_received": int(c["messages_received"].max()),
                      "bytes_sent": int(c["bytes_sent"].max()),
                      "bytes_received": int(c["bytes_received"].max()),
                      "retransmissions": int(c["retransmissions"].max()),
                      "mean_round_wall_s": float(np.mean(c["round_wall_time"]))}
    return out


# ---------------------------------------------------------------------------------------------
# the fleet's models against the instantaneous slip
# ---------------------------------------------------------------------------------------------
@dataclass
class InstantaneousScore:
    """r^2 (beta_l, beta_r, alpha) of the models in use against the instantaneous slip."""

    r2_map: np.ndarray             # the position-aware map, what the controller uses
    r2_instantaneous: np.ndarray   # the model of the instantaneous slip solved beside it
    samples: int
    laps: tuple[int, int]
    # the first robot's scored steps: t (N,), truth, map and model (3, N) each, for a figure
    series: dict[str, np.ndarray] = field(default_factory=dict)


def instantaneous_r2(run: RunData, laps: tuple[int, int] = (3, 5)) -> Optional[InstantaneousScore]:
    """Score every step of ``laps`` (reference laps, inclusive) with the models each robot's
    consensus had published before it (the last round of the latest update): at the step's
    encoder wheel speeds, its true position (the estimator's were the GPS's) and its wheel-history
    terms (filtered as the estimator filters them, over every step's encoder speeds), against the
    slip of the recorded ground-truth motion at those wheel speeds (seed eq. 11-16; the encoders'
    noise, 0.01 rad/s, stays in it). None when the run has no model of the instantaneous slip."""
    from slip_domain.slip import slip_from_measurements
    from slip_estimator.instantaneous import WheelHistory
    from slip_estimator.position_map import PositionSlipModel

    B = float(run.estimator_param("track_spacing", 0.0))
    r = float(run.estimator_param("sprocket_radius", 0.0))
    preds_map: list[np.ndarray] = []
    preds_inst: list[np.ndarray] = []
    truths: list[np.ndarray] = []
    series: dict[str, np.ndarray] = {}
    for robot, data in sorted(run.robots.items()):
        finals = sorted((m for m in data.models if m.instantaneous_map and 0 in m.patches and m.patches[0].valid),
                        key=lambda m: (m.update, m.irls_iteration))
        last: dict[int, ModelMessage] = {}
        for m in finals:                       # the last round of each update
            last[m.update] = m
        models = sorted(last.values(), key=lambda m: m.t)
        s, tr = data.samples, data.truth
        if not models or s["t"].size == 0 or tr["t"].size == 0:
            continue
        inst0 = models[0].instantaneous_model()
        history = WheelHistory(inst0.features.taus).steps(s["t"], s["wheel_l"], s["wheel_r"])
        _, i_s, i_t = np.intersect1d(np.round(s["t"], 6), np.round(tr["t"], 6), return_indices=True)
        lap = lap_of(run, s["t"][i_s])
        keep = (lap >= laps[0]) & (lap <= laps[1]) & np.all(np.isfinite(history[i_s]), axis=1)
        i_s, i_t = i_s[keep], i_t[keep]
        t = s["t"][i_s]
        stamps = np.array([m.t for m in models])
        which = np.searchsorted(stamps, t - 1e-9, side="right") - 1     # published strictly before
        wl, wr = s["wheel_l"][i_s], s["wheel_r"][i_s]
        x, y, th = tr["x"][i_t], tr["y"][i_t], tr["theta"][i_t]
        vx = tr["u"][i_t] * np.cos(th) - tr["v"][i_t] * np.sin(th)
        vy = tr["u"][i_t] * np.sin(th) + tr["v"][i_t] * np.cos(th)
        truth = np.vstack(slip_from_measurements(wl, wr, vx, vy, th, tr["omega"][i_t], B, r))
        n_before = len(truths)
        for u in np.unique(which[which >= 0]):
            sel = which == u
            m = models[u]
            mp = m.patches[0]
            pmap = PositionSlipModel(mp.theta, m.position_features(), np.stack([mp.input_min, mp.input_max], axis=1))
            preds_map.append(pmap.predict(wl[sel], wr[sel], x[sel], y[sel]))
            preds_inst.append(m.instantaneous_model().predict(wl[sel], wr[sel], x[sel], y[sel], history[i_s][sel]))
            truths.append(truth[:, sel])
        if not series and len(truths) > n_before:
            used = which >= 0
            series = {"robot": np.array(robot), "t": t[used],
                      **{k: np.concatenate(v[n_before:], axis=1)
                         for k, v in (("truth", truths), ("map", preds_map), ("model", preds_inst))}}
    if not truths:
        return None
    T, PM, PI = (np.concatenate(a, axis=1) for a in (truths, preds_map, preds_inst))
    return InstantaneousScore(np.array([r2_score(T[k], PM[k]) for k in range(3)]),
                              np.array([r2_score(T[k], PI[k]) for k in range(3)]), int(T.shape[1]), laps, series)
