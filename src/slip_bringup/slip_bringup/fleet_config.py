"""The fleet's configuration (src/slip_bringup/config/fleet.yaml) and the parameters of every node it implies.

Pure Python (no rclpy): the orchestrator, the in-process test fixtures and the benchmarks all
build node parameters here, so a run is described in one place. Robots start at seeded,
distinct points of the loop (seed: offsets of 5 to 10 s between robots).
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from slip_bringup.config_schema import NODE_PARAMS, set_dotted, validate
from slip_common.params import DERIVED, NODE_KINDS
from slip_common.share import share_path
from slip_common.shared_params import terrain_parameters
from slip_controller.params import LEARNED_STRATEGIES, trajectory_parameters
from slip_controller.trajectory import Trajectory, seeded_phases
from slip_domain.friction_field import terrain_from_config

__all__ = ["FleetPlan", "NODE_KINDS", "config_path", "default_config", "default_run_dir", "load_config", "make_plan",
           "node_parameters", "presets", "recorder_parameters", "robot_parameters", "start_gaps", "validate_config",
           "viewer_parameters", "world_parameters"]



def default_config() -> Path:
    """The shipped config, every key at its default: share/slip_bringup/config/fleet.yaml."""
    return share_path("slip_bringup", "config", "fleet.yaml")


def presets() -> list[str]:
    """Names of the shipped configs (``--config NAME``): the files of share/slip_bringup/config/."""
    return sorted(p.stem for p in share_path("slip_bringup", "config").glob("*.yaml"))


def config_path(config: str | Path | None) -> Path:
    """The fleet YAML that ``--config`` names: a path, or the name of a shipped preset
    (``seed_paper``, ``smooth_field``, ``fleet``); None: the shipped default."""
    if config is None:
        return default_config()
    path = Path(config)
    if path.exists() or path.suffix or len(path.parts) > 1:
        return path
    shipped = share_path("slip_bringup", "config", f"{config}.yaml")
    if shipped.is_file():
        return shipped
    raise ValueError(f"fleet config {config!r}: no such file, and not a shipped preset ({', '.join(presets())})")

def default_run_dir(strategy: str) -> Path:
    """``runs/<strategy>`` in the checkout the environment was entered from (scripts/env.sh sets
    SLIP_ROOT), else in the current directory."""
    return Path(os.environ.get("SLIP_ROOT") or ".") / "runs" / strategy


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Read a fleet YAML, apply dotted overrides such as {"estimator.irls_rounds": 4}, check every key.

    Returns the complete config (keys the file leaves out at their declared defaults). A file that
    cannot be read, an unknown key or a bad value raises a ValueError with one line that names it.
    """
    source = config_path(path)
    try:
        data = yaml.safe_load(source.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"fleet config {source}: {exc}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise ValueError(f"fleet config {source}: must be a mapping of keys to values")
    for key, value in (overrides or {}).items():
        set_dotted(data, key, value)
    return validate(data)


def validate_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The complete, checked config (see config_schema.validate)."""
    return validate(cfg)


@dataclass
class FleetPlan:
    """Everything derived from a config: geometry, start phases, durations, node parameters."""

    config: dict[str, Any]
    trajectory: Trajectory
    terrain: Any                 # a slip_sim TerrainMap or a smooth friction field
    phases: np.ndarray
    duration: float

    @property
    def robots(self) -> list[int]:
        return list(range(int(self.config["robots"])))


TERRAIN_KEYS = {"patches": ("origin", "patch_size", "friction"), "gaussian_bumps": ("extent", "base", "bumps"),
                "bilinear_grid": ("origin", "spacing", "friction")}


def terrain_of(cfg: dict[str, Any]) -> Any:
    """The terrain of a complete config: a TerrainMap, or a smooth field of the keys its
    kind reads (slip_domain.friction_field.terrain_from_config; the patch spelling is unchanged)."""
    te = cfg["terrain"]
    kind = te.get("kind", "patches")
    if kind not in TERRAIN_KEYS:
        raise ValueError(f"terrain.kind must be one of {sorted(TERRAIN_KEYS)}, got {kind!r}")
    missing = [k for k in TERRAIN_KEYS[kind] if te.get(k) is None]
    if missing:
        raise ValueError(f"terrain.kind {kind} needs terrain.{', terrain.'.join(missing)}")
    return terrain_from_config({"kind": kind, **{k: te[k] for k in TERRAIN_KEYS[kind]}})


def make_plan(cfg: dict[str, Any]) -> FleetPlan:
    cfg = copy.deepcopy(cfg)
    tr = cfg["trajectory"]
    trajectory = Trajectory([tuple(p) for p in tr["via_points"]], lap_time=float(tr["lap_time"]),
                            ramp_time=float(tr["ramp_time"]),
                            exact_omega_dot=bool(tr.get("exact_omega_dot", True)))
    terrain = terrain_of(cfg)
    n = int(cfg["robots"])
    gap = start_gaps(tr.get("start_gap", "auto"), n, trajectory.lap_time)
    phases = seeded_phases(n, int(cfg["seed"]), gap[0], gap[1], lap_time=trajectory.lap_time) \
        if n > 1 else np.zeros(1)
    duration = trajectory.time_for_laps(float(cfg["laps"]))
    cp = float(cfg["control_period"])
    duration = float(np.ceil(duration / cp - 1e-9) * cp)
    if cfg["strategy"] == "replay":
        # every controller would refuse the file at start-up: say it once, before anything starts
        from slip_controller.replay import load_replay
        for robot in range(n):
            try:
                load_replay(cfg["controller"]["replay_file"], robot, cp)
            except ValueError as exc:
                raise ValueError(f"strategy replay needs controller.replay_file (research/strategy_study.py "
                                 f"--export-replay writes one): {exc}") from None
    return FleetPlan(cfg, trajectory, terrain, phases, duration)


SEED_START_GAP = (5.0, 10.0)   # s, docs/model.md section 6: seeded offsets of 5 to 10 s between robots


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


def configured(kind: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """The parameters of a node kind that fleet keys set directly, from a complete config."""
    values = {}
    for p in NODE_PARAMS[kind]:
        if p.config not in (None, DERIVED):
            node: Any = cfg
            for part in p.config.split("."):
                node = node[part]
            values[p.name] = node
    return values


def _step_timeout(cfg: dict[str, Any]) -> float:
    # a silent node is declared dead after this; by default longer than an update may take
    explicit = cfg["world"]["step_timeout"]
    return float(explicit) if explicit is not None else float(cfg["estimator"]["update_timeout"]) + 15.0


def world_parameters(plan: FleetPlan, *, extra_ready: list[str] | None = None,
                     step_ackers: list[str] | None = None, ready_nodes: list[str] | None = None) -> dict[str, Any]:
    cfg = plan.config
    path = plan.trajectory.path_points(400)
    return {
        **configured("world", cfg),
        "duration": float(plan.duration),
        "step_ackers": step_ackers or ["simulator", "estimator"],
        "ready_nodes": ready_nodes or list(NODE_KINDS),
        "extra_ready": extra_ready or [""],
        "step_timeout": _step_timeout(cfg),
        "reference_path": [float(v) for v in np.asarray(path)[:, :2].ravel()],
        **terrain_parameters(plan.terrain),
    }


def recorder_parameters(plan: FleetPlan, output: str | Path) -> dict[str, Any]:
    # (it stamps with the /clock it records itself: no time-source subscription needed)
    return {**configured("recorder", plan.config), "use_sim_time": False, "output": str(output),
            "overwrite": True, "require_publishers": True}


def viewer_parameters(plan: FleetPlan, host: str = "127.0.0.1", port: int = 8765) -> dict[str, Any]:
    """The viewer's parameters (fleet.py --view [HOST:]PORT): the fleet's robots and terrain, so it
    draws the learned slip map where the robots drive. It reads the wall clock: the fleet's sim time
    reaches it in the messages themselves."""
    return {**configured("viewer", plan.config), "use_sim_time": False, "host": str(host), "port": int(port),
            "slip_map": True, **terrain_parameters(plan.terrain)}


def robot_parameters(plan: FleetPlan, robot: int) -> dict[str, dict[str, Any]]:
    """Parameters of the four nodes of one robot, keyed by node kind."""
    cfg = plan.config
    phase = float(plan.phases[robot])
    start = plan.trajectory.sample(0.0, phase)
    est = cfg["estimator"]
    terrain = terrain_parameters(plan.terrain)
    lap = plan.trajectory.lap_time
    realtime = bool(cfg["realtime"])
    strategy = cfg["strategy"]
    seed = int(cfg["seed"]) * 1000 + int(robot)
    # Only the controller and the estimator read the node clock (sensor stamp checks) and run on
    # sim time. The simulator takes its time from its own /clock subscription (each tick starts a
    # step) and the consensus node runs on wall time (protocol timeouts; the sim clock is held
    # during updates): with use_sim_time each would also get rclpy's time-source subscription,
    # one more delivery of every tick to wake it for nothing.
    derived = {"robot": int(robot), "wait_for_recorder": False}
    return {
        "simulator": {**configured("simulator", cfg), **derived, "use_sim_time": False, **terrain, "seed": seed,
                      "initial_pose": [float(start.x), float(start.y), float(start.theta)]},
        "controller": {**configured("controller", cfg), **derived, "use_sim_time": True, **terrain,
                       **trajectory_parameters(plan.trajectory), "phase": phase},
        "estimator": {**configured("estimator", cfg), **derived, "use_sim_time": True, **terrain,
                      "first_update_time": plan.trajectory.time_for_laps(float(est["first_update_laps"])),
                      "update_period": float(est["update_laps"]) * lap,
                      "wait_for_controller": strategy in LEARNED_STRATEGIES, "lockstep": not realtime,
                      "map_model": "position" if strategy == "irls_position" else "per_patch"},
        "consensus": {**configured("consensus", cfg), **derived, "use_sim_time": False,
                      "ring": [int(r) for r in plan.robots], "fault_seed": seed},
    }


def node_parameters(plan: FleetPlan, kind: str, robot: int = -1, **kw: Any) -> dict[str, Any]:
    """The parameters of one node of the plan (world, recorder (output=...) or a robot's node)."""
    if kind == "world":
        return world_parameters(plan, **kw)
    if kind == "recorder":
        return recorder_parameters(plan, **kw)
    if kind == "viewer":
        return viewer_parameters(plan, **kw)
    return robot_parameters(plan, robot)[kind]
