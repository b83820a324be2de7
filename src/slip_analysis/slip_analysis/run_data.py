"""Read a recorded fleet run into numpy arrays: the bag (rosbag2, MCAP), fleet.yaml and params/.

Pure Python (rosbags, mcap, numpy; no rclpy), so the analysis and its tests run without ROS.

A run directory, as ``scripts/fleet.py`` writes it, holds ``fleet.yaml`` (the resolved config),
``params/<robot_i>_<node>.yaml`` (each node's ROS parameters) and ``bag/`` (rosbag2 directory).
``load_run`` rebuilds the plan (trajectory, terrain, start phases) with
``fleet_config.make_plan`` and reads, per robot, the topics the analysis needs:

- ``ground_truth`` (nav_msgs/Odometry): true pose, body twist (u, v, omega);
- ``slip_samples`` (slip_msgs/SlipSample): measured slip per step (seed eq. 11-16);
- ``tracking_status`` (slip_msgs/TrackingStatus): reference, errors, predicted slip used;
- ``slip_model`` (slip_msgs/SlipModel): the global per-patch models of every consensus round;
- ``consensus_status`` (slip_msgs/ConsensusStatus): ring statistics (bytes, messages).

Times are the message stamps (header.stamp = sim time), in seconds. Message types are decoded
with the definitions stored in the bag when it has them (rosbags AnyReader), else with the
slip_msgs definitions of this workspace; a bag whose recorder died before writing
``metadata.yaml`` is read straight from its ``.mcap`` files.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
import yaml

from slip_bringup.fleet_config import FleetPlan, make_plan, validate_config
from slip_common.rotations import yaw_from_quaternion
from slip_recording.bag_reader import FlatDecoder, Progress, iter_raw

ROBOT_TOPICS = ("ground_truth", "slip_samples", "tracking_status", "slip_model", "consensus_status")
_ROBOT_TOPIC_RE = re.compile(r"^/robot_(\d+)/([A-Za-z0-9_]+)$")


def bag_path(run_dir: str | Path) -> Path:
    """The bag of a run directory (``RUN/bag``), or ``run_dir`` itself when it is a bag."""
    run_dir = Path(run_dir)
    if (run_dir / "metadata.yaml").is_file() or any(run_dir.glob("*.mcap")):
        return run_dir
    return run_dir / "bag"


# ---------------------------------------------------------------------------------------------
# Per-robot data
# ---------------------------------------------------------------------------------------------
def stamp_s(stamp) -> float:
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


class _Columns:
    """Rows appended as tuples, turned into sorted-by-time numpy columns at the end."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.rows: list[tuple] = []

    def arrays(self) -> dict[str, np.ndarray]:
        if not self.rows:
            return {n: np.zeros(0) for n in self.names}
        cols = [np.asarray(c) for c in zip(*self.rows)]
        order = np.argsort(cols[0], kind="stable")
        return {n: c[order] for n, c in zip(self.names, cols)}


TRUTH_FIELDS = ("t", "x", "y", "theta", "u", "v", "omega")
SAMPLE_FIELDS = ("t", "wheel_l", "wheel_r", "beta_l", "beta_r", "alpha", "patch", "accepted")
STATUS_FIELDS = ("t", "lap", "x_desired", "y_desired", "theta_desired", "error_xy", "error_theta",
                 "beta_l", "beta_r", "alpha", "wheel_l_command", "wheel_r_command", "model_round")
CONSENSUS_FIELDS = ("t", "round", "irls_iteration", "rounds_completed", "messages_sent",
                    "messages_received", "bytes_sent", "bytes_received", "retransmissions",
                    "round_wall_time")


@dataclass
class ModelPatch:
    """One patch of a recorded SlipModel: theta (3, p) in block order beta_l, beta_r, alpha."""

    patch: int
    valid: bool
    theta: np.ndarray
    num_samples: int
    input_min: np.ndarray
    input_max: np.ndarray


@dataclass
class ModelMessage:
    """A recorded global slip model (slip_msgs/SlipModel) of one robot's consensus node."""

    t: float
    robot: int
    round: int
    update: int
    irls_iteration: int
    feature_set: str
    degree: int
    input_offset: tuple[float, float]
    input_scale: tuple[float, float]
    contributors: tuple[int, ...]
    skipped: tuple[int, ...]
    patches: dict[int, ModelPatch]
    spatial_map: str = ""        # PositionFeatureMap JSON of a position-aware map, else ""
    # the model of the instantaneous slip solved beside the map (InstantaneousFeatureMap
    # JSON, theta (3, P + history terms)), or "" / empty
    instantaneous_map: str = ""
    instantaneous_theta: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))

    def feature_map(self):
        """The message's features as slip_estimator.features.FeatureMap (ValueError if malformed, or
        for a position-aware map, whose features are ``position_features``)."""
        from slip_estimator.features import FeatureMap

        if self.spatial_map:
            raise ValueError("a position-aware map has no per-patch features")
        return FeatureMap(self.feature_set, int(self.degree), self.input_offset, self.input_scale)

    def position_features(self):
        """The PositionFeatureMap of a position-aware map (ValueError if malformed or per patch)."""
        import json

        from slip_estimator.position_map import PositionFeatureMap

        if not self.spatial_map:
            raise ValueError("not a position-aware map")
        return PositionFeatureMap.from_dict(json.loads(self.spatial_map))

    def instantaneous_model(self):
        """The recorded slip_estimator.instantaneous.InstantaneousSlipModel, or None (ValueError if
        malformed); its wheel inputs clipped to the map's (patch 0) range."""
        import json

        from slip_estimator.instantaneous import InstantaneousFeatureMap, InstantaneousSlipModel

        if not self.instantaneous_map or 0 not in self.patches:
            return None
        mp = self.patches[0]
        features = InstantaneousFeatureMap.from_dict(json.loads(self.instantaneous_map))
        return InstantaneousSlipModel(self.instantaneous_theta.reshape(3, -1), features,
                                      np.stack([mp.input_min, mp.input_max], axis=1), mp.num_samples)


@dataclass
class RobotData:
    robot: int
    truth: dict[str, np.ndarray]
    samples: dict[str, np.ndarray]
    status: dict[str, np.ndarray]
    consensus: dict[str, np.ndarray]
    models: list[ModelMessage] = field(default_factory=list)


def _pair(values) -> tuple[float, float]:
    """The two entries of a float64[2] message field as floats."""
    first, second = (float(v) for v in values)
    return first, second


def _model_message(robot: int, msg) -> ModelMessage:
    patches = {}
    for m in msg.patches:
        coeff = np.asarray(m.coefficients, dtype=float)
        p = int(m.num_features)
        theta = coeff.reshape(3, p) if p > 0 and coeff.size == 3 * p else coeff
        patches[int(m.patch)] = ModelPatch(int(m.patch), bool(m.valid), theta, int(m.num_samples),
                                           np.asarray(m.input_min, dtype=float),
                                           np.asarray(m.input_max, dtype=float))
    return ModelMessage(stamp_s(msg.header.stamp), int(msg.robot), int(msg.round), int(msg.update),
                        int(msg.irls_iteration), str(msg.feature_set), int(msg.degree),
                        _pair(msg.input_offset), _pair(msg.input_scale),
                        tuple(int(c) for c in msg.contributors), tuple(int(s) for s in msg.skipped),
                        patches, str(getattr(msg, "spatial_map", "")),
                        str(getattr(msg, "instantaneous_map", "")),
                        np.asarray(getattr(msg, "instantaneous_coefficients", ()), dtype=float))


# Leaf fields read from the high-rate topics (FlatDecoder, or attribute access after full decoding)
_STAMP = ("header.stamp.sec", "header.stamp.nanosec")
_FIELDS = {
    "ground_truth": _STAMP + ("pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.x",
                              "pose.pose.orientation.y", "pose.pose.orientation.z", "pose.pose.orientation.w",
                              "twist.twist.linear.x", "twist.twist.linear.y", "twist.twist.angular.z"),
    "slip_samples": _STAMP + ("wheel_l", "wheel_r", "beta_l", "beta_r", "alpha", "patch", "accepted"),
    "tracking_status": _STAMP + ("lap", "x_desired", "y_desired", "theta_desired", "error_xy", "error_theta",
                                 "beta_l_compensation", "beta_r_compensation", "alpha_compensation",
                                 "wheel_l_command", "wheel_r_command", "model_round"),
}


def _truth_row(v: list) -> tuple:
    yaw = yaw_from_quaternion(*v[4:8])
    return (int(v[0]) + int(v[1]) * 1e-9, v[2], v[3], yaw, v[8], v[9], v[10])


def _sample_row(v: list) -> tuple:
    return (int(v[0]) + int(v[1]) * 1e-9, *v[2:7], int(v[7]), bool(v[8]))


def _status_row(v: list) -> tuple:
    return (int(v[0]) + int(v[1]) * 1e-9, int(v[2]), *v[3:13], int(v[13]))


_ROWS = {"ground_truth": ("truth", _truth_row), "slip_samples": ("samples", _sample_row),
         "tracking_status": ("status", _status_row)}


def read_bag(bag: str | Path, robots: Optional[list[int]] = None,
             progress: Progress = None) -> tuple[dict[int, RobotData], dict[str, int]]:
    """Read the per-robot analysis topics of a bag. Returns ({robot: RobotData}, {topic: count})."""
    from operator import attrgetter

    wanted_robots = None if robots is None else set(int(r) for r in robots)

    def wanted(topic: str) -> bool:
        m = _ROBOT_TOPIC_RE.match(topic)
        return m is not None and m.group(2) in ROBOT_TOPICS and (wanted_robots is None
                                                                 or int(m.group(1)) in wanted_robots)

    cols: dict[int, dict[str, _Columns]] = {}
    models: dict[int, list[ModelMessage]] = {}
    counts: dict[str, int] = {}
    decoders: dict[tuple[int, str], Optional[FlatDecoder]] = {}
    getters = {name: attrgetter(*fields) for name, fields in _FIELDS.items()}

    def of(robot: int) -> dict[str, _Columns]:
        if robot not in cols:
            cols[robot] = {"truth": _Columns(TRUTH_FIELDS), "samples": _Columns(SAMPLE_FIELDS),
                           "status": _Columns(STATUS_FIELDS), "consensus": _Columns(CONSENSUS_FIELDS)}
            models[robot] = []
        return cols[robot]

    for topic, msgtype, raw, store in iter_raw(bag, wanted, progress):
        counts[topic] = counts.get(topic, 0) + 1
        m = _ROBOT_TOPIC_RE.match(topic)
        assert m is not None                    # iter_raw yields only the topics wanted() accepts
        robot, name = int(m.group(1)), m.group(2)
        c = of(robot)
        if name in _ROWS:
            key = (id(store), msgtype)
            if key not in decoders:
                decoders[key] = FlatDecoder.compile(store, msgtype, _FIELDS[name])
            dec = decoders[key]
            values = dec.decode(raw) if dec is not None else None
            if values is None:
                values = list(getters[name](store.deserialize_cdr(raw, msgtype)))
            table, row = _ROWS[name]
            c[table].rows.append(row(values))
            continue
        msg = store.deserialize_cdr(raw, msgtype)
        if name == "consensus_status":
            c["consensus"].rows.append((stamp_s(msg.header.stamp), int(msg.round), int(msg.irls_iteration),
                                        int(msg.rounds_completed), int(msg.messages_sent),
                                        int(msg.messages_received), int(msg.bytes_sent),
                                        int(msg.bytes_received), int(msg.retransmissions),
                                        float(msg.round_wall_time)))
        elif name == "slip_model":
            models[robot].append(_model_message(robot, msg))
    out = {}
    for robot in sorted(cols):
        c = cols[robot]
        out[robot] = RobotData(robot, c["truth"].arrays(), c["samples"].arrays(), c["status"].arrays(),
                               c["consensus"].arrays(), sorted(models[robot], key=lambda m: (m.t, m.round)))
    return out, counts


# ---------------------------------------------------------------------------------------------
# Run directory
# ---------------------------------------------------------------------------------------------
def read_params(run_dir: str | Path) -> dict[str, dict[str, Any]]:
    """params/*.yaml as {file stem (e.g. "robot_0_controller"): ros__parameters}."""
    out = {}
    folder = Path(run_dir) / "params"
    for f in sorted(folder.glob("*.yaml")):
        data = yaml.safe_load(f.read_text()) or {}
        for _, node in data.items():
            if isinstance(node, dict) and "ros__parameters" in node:
                out[f.stem] = dict(node["ros__parameters"])
    return out


@dataclass
class RunData:
    run_dir: Path
    config: dict[str, Any]
    plan: FleetPlan
    phases: np.ndarray
    params: dict[str, dict[str, Any]]
    robots: dict[int, RobotData]
    topic_counts: dict[str, int]
    summary: dict[str, Any]

    @property
    def strategy(self) -> str:
        return str(self.config.get("strategy", "?"))

    @property
    def laps(self) -> int:
        return int(math.ceil(float(self.config["laps"]) - 1e-9))

    def robot_params(self, robot: int, kind: str) -> dict[str, Any]:
        return self.params.get(f"robot_{robot}_{kind}", {})

    def estimator_param(self, name: str, default: Any, robot: int = 0) -> Any:
        return self.node_param("estimator", name, default, robot)

    def node_param(self, kind: str, name: str, default: Any, robot: int = 0) -> Any:
        """A robot node's parameter as the run used it (params/, else fleet.yaml's section of that
        name, else ``default``: a run recorded before the parameter existed)."""
        values = self.robot_params(robot, kind)
        if name in values:
            return values[name]
        return self.config.get(kind, {}).get(name, default)


def load_run(run_dir: str | Path, progress: Progress = None, read: bool = True) -> RunData:
    """A run directory's config, plan, parameters and (``read``) bag data."""
    run_dir = Path(run_dir)
    cfg_path = run_dir / "fleet.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a fleet run directory (no fleet.yaml)")
    config = yaml.safe_load(cfg_path.read_text()) or {}
    try:
        validate_config(config)
    except ValueError as exc:
        raise ValueError(f"{cfg_path}: {exc}") from None
    plan = make_plan(config)
    params = read_params(run_dir)
    phases = np.array(plan.phases, dtype=float)
    for r in plan.robots:                       # the phases the controllers really used
        ph = params.get(f"robot_{r}_controller", {}).get("phase")
        if ph is not None:
            phases[r] = float(ph)
    robots: dict[int, RobotData] = {}
    counts: dict[str, int] = {}
    if read:
        robots, counts = read_bag(bag_path(run_dir), plan.robots, progress)
    summary = {}
    if (run_dir / "run.json").is_file():
        import json

        summary = json.loads((run_dir / "run.json").read_text())
    return RunData(run_dir, config, plan, phases, params, robots, counts, summary)
