"""The fleet's configuration (src/slip_fleet/config/fleet.yaml) and the parameters of every node it implies.

Pure Python (no rclpy): the orchestrator, the in-process test fixtures and the benchmarks all
build node parameters here, so a run is described in one place. Robots start at seeded,
distinct points of the loop (seed: offsets of 5 to 10 s between robots).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from slip_sim.terrain import TerrainMap

from slip_controller.exponential import DEFAULT_TABLE
from slip_controller.trajectory import Trajectory, seeded_phases

NODE_KINDS = ("simulator", "controller", "estimator", "consensus")
STRATEGIES = ("none", "exponential", "irls")


def repo_default_config() -> Path:
    """The shipped config: src/slip_fleet/config/fleet.yaml (installed as share/slip_fleet/config/)."""
    return Path(__file__).resolve().parents[1] / "config" / "fleet.yaml"


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Read the fleet YAML and apply dotted overrides such as {"estimator.irls_rounds": 4}."""
    data = yaml.safe_load(Path(path or repo_default_config()).read_text()) or {}
    for key, value in (overrides or {}).items():
        node = data
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    validate_config(data)
    return data


def validate_config(cfg: dict[str, Any]) -> None:
    def need(cond: bool, what: str) -> None:
        if not cond:
            raise ValueError(f"fleet config: {what}")
    need(int(cfg.get("robots", 0)) >= 1, "robots must be >= 1")
    need(float(cfg.get("laps", 0)) > 0, "laps must be > 0")
    need(cfg.get("strategy") in STRATEGIES, f"strategy must be one of {STRATEGIES}")
    need(float(cfg.get("control_period", 0)) > 0, "control_period must be > 0")
    need(0 < float(cfg.get("physics_dt", 0)) <= float(cfg["control_period"]), "physics_dt must be in (0, control_period]")


@dataclass
class FleetPlan:
    """Everything derived from a config: geometry, start phases, durations, node parameters."""

    config: dict[str, Any]
    trajectory: Trajectory
    terrain: TerrainMap
    phases: np.ndarray
    duration: float

    @property
    def robots(self) -> list[int]:
        return list(range(int(self.config["robots"])))


def make_plan(cfg: dict[str, Any]) -> FleetPlan:
    cfg = copy.deepcopy(cfg)
    tr = cfg["trajectory"]
    trajectory = Trajectory([tuple(p) for p in tr["via_points"]], lap_time=float(tr["lap_time"]),
                            ramp_time=float(tr["ramp_time"]),
                            exact_omega_dot=bool(tr.get("exact_omega_dot", True)))
    te = cfg["terrain"]
    terrain = TerrainMap(x_min=float(te["origin"][0]), y_min=float(te["origin"][1]),
                         patch_size=float(te["patch_size"]), friction=np.asarray(te["friction"], dtype=float))
    n = int(cfg["robots"])
    gap = start_gaps(tr.get("start_gap", "auto"), n, trajectory.lap_time)
    phases = seeded_phases(n, int(cfg["seed"]), gap[0], gap[1], lap_time=trajectory.lap_time) \
        if n > 1 else np.zeros(1)
    duration = trajectory.time_for_laps(float(cfg["laps"]))
    cp = float(cfg["control_period"])
    duration = float(np.ceil(duration / cp - 1e-9) * cp)
    return FleetPlan(cfg, trajectory, terrain, phases, duration)


SEED_START_GAP = (5.0, 10.0)   # s, model.md 6: seeded offsets of 5 to 10 s between robots


def start_gaps(spec: Any, robots: int, lap_time: float) -> tuple[float, float]:
    """(min, max) gap between robots' start points on the loop (spline time, s).

    'auto': the seed's 5-10 s while the fleet fits the lap with them, else gaps scaled to fit
    (lap_time / robots at most, half of that at least). Explicit gaps must fit: the last robot
    must not lap onto the first, (robots - 1) max + min <= lap_time.
    """
    if spec == "auto":
        lo, hi = SEED_START_GAP
        if robots > 1 and (robots - 1) * hi + lo > lap_time:
            hi = lap_time / robots
            lo = hi / 2.0
        return lo, hi
    try:
        lo, hi = (float(v) for v in spec)
    except (TypeError, ValueError):
        raise ValueError(f"trajectory.start_gap must be 'auto' or [min, max] in s, got {spec!r}") from None
    if not (0.0 < lo <= hi):
        raise ValueError(f"trajectory.start_gap must have 0 < min <= max, got {spec!r}")
    if robots > 1 and (robots - 1) * hi + lo > lap_time:
        fit = lap_time / robots
        raise ValueError(f"trajectory.start_gap {[lo, hi]}: {robots} robots need (robots - 1) max + min <= "
                         f"lap_time = {lap_time:g} s; set trajectory.start_gap=auto or at most "
                         f"[{fit / 2:g}, {fit:g}]")
    return lo, hi


def _terrain_params(terrain: TerrainMap) -> dict[str, Any]:
    return {"terrain_friction": [float(v) for v in terrain.friction.ravel()],
            "terrain_rows": int(terrain.rows), "terrain_cols": int(terrain.cols),
            "terrain_patch_size": float(terrain.patch_size),
            "terrain_origin": [float(terrain.x_min), float(terrain.y_min)]}


def _trajectory_params(trajectory: Trajectory) -> dict[str, Any]:
    return {"via_points_x": [float(v) for v in trajectory.via_points[:, 0]],
            "via_points_y": [float(v) for v in trajectory.via_points[:, 1]],
            "lap_time": float(trajectory.lap_time), "ramp_time": float(trajectory.ramp_time),
            "exact_omega_dot": bool(trajectory.exact_omega_dot)}


def world_parameters(plan: FleetPlan, *, extra_ready: list[str] | None = None,
                     step_ackers: list[str] | None = None, ready_nodes: list[str] | None = None) -> dict[str, Any]:
    cfg = plan.config
    path = plan.trajectory.path_points(400)
    est = cfg.get("estimator", {})
    return {
        "robots": int(cfg["robots"]), "control_period": float(cfg["control_period"]),
        "duration": float(plan.duration), "realtime": bool(cfg.get("realtime", False)),
        "clock_period": float((cfg.get("world") or {}).get("clock_period", 0.1)),
        "step_ackers": step_ackers or ["simulator", "estimator"],
        "ready_nodes": ready_nodes or list(NODE_KINDS),
        "extra_ready": extra_ready or [""],
        # a silent node is declared dead after this; by default longer than an update may take
        "step_timeout": float((cfg.get("world") or {}).get("step_timeout")
                              or float(est.get("update_timeout", 20.0)) + 15.0),
        "reference_path": [float(v) for v in np.asarray(path)[:, :2].ravel()],
        **_terrain_params(plan.terrain),
    }


def robot_parameters(plan: FleetPlan, robot: int) -> dict[str, dict[str, Any]]:
    """Parameters of the four nodes of one robot, keyed by node kind."""
    cfg = plan.config
    phase = float(plan.phases[robot])
    start = plan.trajectory.sample(0.0, phase)
    noise = cfg.get("noise", {})
    ctl = cfg.get("controller", {})
    est = cfg.get("estimator", {})
    con = cfg.get("consensus", {})
    terrain = _terrain_params(plan.terrain)
    lap = plan.trajectory.lap_time
    realtime = bool(cfg.get("realtime", False))
    strategy = cfg["strategy"]
    # Only the controller and the estimator read the node clock (sensor stamp checks) and run on
    # sim time. The simulator takes its time from its own /clock subscription (each tick starts a
    # step) and the consensus node runs on wall time (protocol timeouts; the sim clock is held
    # during updates): with use_sim_time each would also get rclpy's time-source subscription,
    # one more delivery of every tick to wake it for nothing.
    common = {"robot": int(robot)}
    sim_clock = {"use_sim_time": True}
    return {
        "simulator": {**common, "use_sim_time": False, **terrain, "seed": int(cfg["seed"]) * 1000 + int(robot),
                      "control_period": float(cfg["control_period"]), "physics_dt": float(cfg["physics_dt"]),
                      "realtime": realtime,
                      "initial_pose": [float(start.x), float(start.y), float(start.theta)],
                      "noise_enabled": bool(noise.get("enabled", True)),
                      **{k: float(v) for k, v in noise.items() if k != "enabled"}},
        "controller": {**common, **sim_clock, **terrain, **_trajectory_params(plan.trajectory),
                       "strategy": strategy, "phase": phase, "control_period": float(cfg["control_period"]),
                       "exponential_constants": str(ctl.get("exponential_constants", DEFAULT_TABLE)),
                       "k_p": float(ctl.get("k_p", 10.0)), "k_theta": float(ctl.get("k_theta", 1.0))},
        "estimator": {**common, **sim_clock, **terrain,
                      "feature_set": str(est.get("feature_set", "full")), "degree": int(est.get("degree", 3)),
                      "consensus_mode": str(est.get("consensus_mode", "distributed_irls")),
                      "local_mode": str(est.get("local_mode", "robust")),
                      "irls_rounds": int(est.get("irls_rounds", 8)),
                      "first_update_time": plan.trajectory.time_for_laps(float(est.get("first_update_laps", 1.0))),
                      "update_period": float(est.get("update_laps", 0.5)) * lap,
                      "update_timeout": float(est.get("update_timeout", 20.0)),
                      "max_samples_per_patch": int(est.get("max_samples_per_patch", 5000)),
                      "wait_for_controller": strategy == "irls", "lockstep": not realtime},
        "consensus": {**common, "use_sim_time": False, "ring": [int(r) for r in plan.robots],
                      "weights": str(con.get("weights", "exact")),
                      "ack_timeout": float(con.get("ack_timeout", 0.5)),
                      "max_retries": int(con.get("max_retries", 3)),
                      "round_timeout": float(con.get("round_timeout", 10.0)),
                      "fault_drop": float(con.get("fault_drop", 0.0)),
                      "fault_duplicate": float(con.get("fault_duplicate", 0.0)),
                      "fault_seed": int(cfg["seed"]) * 1000 + int(robot),
                      "key_file": str(con.get("key_file", ""))},
    }
