"""Estimator node (one per robot): slip samples from the sensors, per-patch fits, local information.

It time-aligns encoders, GPS and IMU by stamp, computes a slip sample (seed eq. 11-16) and files
it under the patch the robot is on (SlipMap: bounded buffers, documented rejection rules). At the
end of lap 1 and then every half lap (seed schedule, parameters) it starts an update:

- `distributed_irls` (default): at most `irls_rounds` rounds of slip_estimator.fleet_irls, fewer
  when the ring marks a round's model converged (consensus `convergence_tolerance`). Each round it
  publishes its per-patch information (and residual histogram) on `local_information`; its
  consensus node agrees on the sums with the ring and answers with the global model on
  `slip_model`; the estimator re-weights its samples against it for the next round (against a
  later round's model, when the ring concluded rounds without this robot).
- `one_shot`: the seed's scheme, one round carrying the locally converged IRLS information.

Every step's sample goes out on `slip_samples` (accepted or why not); in lockstep that message
also tells the world this node is done with the step. At an update instant it is held until the
controller reports (MODEL ack) that it holds the final global model, or `update_timeout` wall
seconds pass (UpdateSchedule says when); the world keeps the clock there meanwhile, so results
do not depend on machine speed.
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from slip_common.cdr import ImuFields, JointStateFields, OdometryFields, read_imu, read_joint_state, read_odometry
from slip_common.message_auth import model_refusal, node_fleet_key, sign
from slip_common.raw_messages import RawMessage
from slip_common.readiness import Readiness
from slip_common.ros_util import (
    LOCKSTEP_ACK_TOPIC,
    RELIABLE_QOS,
    WHEEL_JOINTS,
    ParameterValidationError,
    declare_parameters,
    from_ns,
    qos_for,
    run_node,
)
from slip_common.rotations import yaw_from_quaternion
from slip_common.shared_params import terrain_from
from slip_common.stamps import RejectCounts, StampMatcher, is_stale, out_of_range
from slip_common.topics import ENCODERS, GPS, IMU, LOCAL_INFORMATION, MODEL_ACK, SLIP_MODEL, SLIP_SAMPLES
from slip_domain.slip import slip_from_measurements
from slip_domain.terrain import TerrainMap
from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import robot_contribution
from slip_estimator.information import LocalInformation
from slip_estimator.instantaneous import InstantaneousFeatureMap, WheelHistory
from slip_estimator.irls import RowBlocks, row_blocks
from slip_estimator.msg_conversions import local_information_to_msg, msg_to_patch_models, msg_to_scales
from slip_estimator.params import ESTIMATOR_PARAMS, estimator_features
from slip_estimator.schedule import UpdateSchedule
from slip_estimator.slip_map import REJECT_REASONS, SlipMap
from slip_msgs.msg import LocalInformation as LocalInformationMsg
from slip_msgs.msg import SlipModel, SlipSample, StepAck

# what changes in slip_samples from step to step, in the order _file_sample returns it; accepted
# and reject_reason pick the template (a string cannot be rewritten in place)
SAMPLE_FIELDS = ("header.stamp", "wheel_l", "wheel_r", "beta_l", "beta_r", "alpha", "patch")


class EstimatorNode(Node):
    @property
    def _wheel_features(self) -> FeatureMap:
        return self.features.wheel if self.position else self.features

    def __init__(self, **kwargs) -> None:
        super().__init__("estimator", **kwargs)
        p = declare_parameters(self, ESTIMATOR_PARAMS)
        self.robot = int(p["robot"])
        self.B, self.r = p["track_spacing"], p["sprocket_radius"]
        self.terrain = terrain_from(p)
        lo, hi = p["wheel_range"]
        self.features = (FeatureMap.seed(p["degree"]) if p["feature_set"] == "seed"
                         else FeatureMap.full(p["degree"], (lo, hi)))
        self.position = p["map_model"] == "position"
        self.history: Optional[WheelHistory] = None   # the wheel-speed history terms
        storage, capacity, extra = self.terrain, p["max_samples_per_patch"], 0
        try:
            if self.position:
                # told the map's extent, not its patches; the samples (with their
                # positions) go into one storage cell over the extent, the fit is one model
                if p["consensus_mode"] == "one_shot":
                    raise ValueError("map_model position needs consensus_mode distributed_irls")
                ext = [float(v) for v in p["map_extent"]]
                if all(v == 0.0 for v in ext):
                    t = self.terrain
                    ext = [float(t.x_min), float(t.y_min), float(t.x_max), float(t.y_max)]
                self.features = estimator_features(p, tuple(ext))
                if isinstance(self.features, InstantaneousFeatureMap):
                    # each sample keeps the history terms of its step: the information carries
                    # the map and the model of the instantaneous slip (slip_estimator.instantaneous)
                    self.history = WheelHistory(self.features.taus)
                    extra = self.history.num_terms
                storage = TerrainMap(ext[0], ext[1], ext[2] - ext[0], [[1.0]])
                capacity = p["max_samples"]
            self.slip_map = SlipMap(storage, self._wheel_features, p["local_mode"], robot=self.robot,
                                    max_samples_per_patch=capacity,
                                    buffer_policy=p["buffer_policy"], rng=np.random.default_rng(self.robot),
                                    wheel_range=(lo, hi), warmup_time=p["warmup_time"], start_time=0.0,
                                    max_wheel_accel=p["max_wheel_accel"],
                                    seed_iterations=p["seed_iterations"], max_condition=p["max_condition"],
                                    extra_columns=extra)
        except ValueError as exc:
            raise ParameterValidationError(f"{self.get_fully_qualified_name()}: {exc}") from exc
        self.p = p
        self.key = node_fleet_key(self, p, "the local information it sends and the models it takes")
        self.rounds = 1 if p["consensus_mode"] == "one_shot" else int(p["irls_rounds"])
        # lockstep: an instant passed by more than a second is a clock jump (we were declared dead
        # and the fleet ran that update without us): skip it (UpdateSchedule says why)
        self.schedule = UpdateSchedule(int(round(p["first_update_time"] * 1e9)), int(round(p["update_period"] * 1e9)),
                                       skip_after_ns=1_000_000_000 if p["lockstep"] else None,
                                       last_index=int(p["max_updates"]) or None)
        self.update = 0                  # updates started
        self.updating = False
        self.held_sample: Optional[bytes] = None
        self.round_in_update = 0
        self.final_round_id: Optional[int] = None
        self.controller_round = 0        # latest model round the controller reported holding
        self.snapshot: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.snapshot_blocks: dict[tuple[int, bool], Optional[RowBlocks]] = {}
        self.update_started_wall = 0.0
        self.update_timeouts = 0
        self.rejected_inputs = RejectCounts()
        self.max_age_ns = int(round(p["max_sensor_age"] * 1e9))
        self.sensors = StampMatcher(("encoders", "gps", "imu"))
        # slip_samples as prebuilt CDR (slip_common.raw_messages): one template per outcome
        self._sample_templates: dict[str, RawMessage] = {}

        self.sample_pub = self.create_publisher(SlipSample, SLIP_SAMPLES.name, qos_for(SLIP_SAMPLES))
        self.info_pub = self.create_publisher(LocalInformationMsg, LOCAL_INFORMATION.name,
                                               qos_for(LOCAL_INFORMATION))
        self.ack_pub = self.create_publisher(StepAck, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS)
        subs = [self.create_subscription(msg_type, topic.name, lambda d, t=topic.name, r=read: self._on_sensor(t, d, r),
                                         qos_for(topic), raw=True)
                for topic, msg_type, read in ((ENCODERS, JointState, read_joint_state),
                                              (GPS, Odometry, read_odometry), (IMU, Imu, read_imu))]
        self.create_subscription(SlipModel, SLIP_MODEL.name, self._on_model, qos_for(SLIP_MODEL))
        self.create_subscription(StepAck, MODEL_ACK.name, self._on_ack, qos_for(MODEL_ACK))
        self.create_timer(0.2, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.readiness = Readiness(self, self.ack_pub, self.robot, "estimator",
                                   publishers=[(self.info_pub, 1), (self.sample_pub, 1)],
                                   subscriptions=[(s, 1) for s in subs])

    def _reject_input(self, kind: str, detail: str) -> None:
        if self.rejected_inputs.count(kind):
            self.get_logger().error(f"rejected {kind}: {detail} (further ones counted, not logged)")

    # ---- samples (sensors taken raw: slip_common.cdr) ----------------------------------------
    def _on_sensor(self, topic: str, data: bytes, read) -> None:
        try:
            fields = read(data)
        except ValueError as exc:
            self._reject_input("malformed", f"{topic}: {exc}")
            return
        t_ns = fields.stamp_ns
        if out_of_range(t_ns, self.get_clock().now().nanoseconds):
            self._reject_input("stamp", f"sensor stamp {t_ns * 1e-9:.3f} s is negative or ahead of the clock")
            return
        triple = self.sensors.add(topic, t_ns, fields)
        if triple is None:
            return
        now_ns = self.get_clock().now().nanoseconds
        if is_stale(t_ns, now_ns, self.max_age_ns):
            # a replayed (or very late) triple for a step long gone: no sample, no ack
            # (slip_common.stamps)
            self._reject_input("stale_stamp", f"sensor triple stamped {t_ns * 1e-9:.3f} s, more than "
                                              f"{self.max_age_ns * 1e-9:g} s before the clock ({now_ns * 1e-9:.3f} s)")
            return
        self.sensors.drop_older(t_ns)
        held = self.schedule.held
        starts_update = self.schedule.due(t_ns, busy=self.updating)
        if self.schedule.held == 1 and held == 0:
            self.get_logger().info(f"model of update {self.schedule.last_index} held: no update after it "
                                   "(estimator.max_updates)")
        sample = self._sample_bytes(t_ns, *self._file_sample(t_ns, triple["encoders"], triple["gps"], triple["imu"]))
        if starts_update:
            self._start_update(t_ns)
            if self.p["lockstep"]:
                # the sample message is the world's sign that this node is done with the step:
                # at an update instant in lockstep it waits for the new model
                self.held_sample = sample
                return
        self.sample_pub.publish(sample)

    def _sample_bytes(self, t_ns: int, wl: float, wr: float, bl: float, br: float, al: float, patch: int,
                      reason: str) -> bytes:
        """The step's slip_samples message, serialised: reason "" means accepted."""
        template = self._sample_templates.get(reason)
        if template is None:
            msg = SlipSample(accepted=not reason, reject_reason=reason)
            msg.header.frame_id = f"robot_{self.robot}/base_link"
            template = self._sample_templates[reason] = RawMessage(msg, SAMPLE_FIELDS)
        return template.pack(t_ns, wl, wr, bl, br, al, patch)

    def _file_sample(self, t_ns: int, enc: JointStateFields, gps: OdometryFields,
                     imu: ImuFields) -> tuple[float, float, float, float, float, int, str]:
        """Slip from the step's sensors (seed eq. 11-16) into the slip map; returns the sample's
        record (wheel_l, wheel_r, beta_l, beta_r, alpha, patch, reject reason or "")."""
        t = t_ns * 1e-9
        x, y = gps.x, gps.y
        # (position-aware: the one storage cell, 0 inside the extent; no patch is known)
        patch = self.slip_map.terrain.patch_at(x, y) if math.isfinite(x) and math.isfinite(y) else -1
        if len(enc.velocity) != 2:
            self._reject_input("encoders", f"expected 2 velocities, got {len(enc.velocity)}")
            nan = float("nan")
            return nan, nan, nan, nan, nan, patch, "encoders"
        wl, wr = enc.velocity
        if enc.name == (WHEEL_JOINTS[1], WHEEL_JOINTS[0]):
            wl, wr = wr, wl
        vx, vy = gps.vx, gps.vy
        yaw, yaw_rate = yaw_from_quaternion(imu.qx, imu.qy, imu.qz, imu.qw), imu.wz
        if all(math.isfinite(v) for v in (wl, wr, vx, vy, yaw, yaw_rate)):
            bl, br, al = (float(v) for v in slip_from_measurements(wl, wr, vx, vy, yaw, yaw_rate, self.B, self.r))
        else:
            bl = br = al = float("nan")   # the slip map counts it as non_finite
        before = dict(self.slip_map.rejected)
        # the history filter runs over every step with wheel speeds, whatever the map keeps
        extra = self.history.step(t, float(wl), float(wr)) if self.history is not None else ()
        accepted = self.slip_map.add_sample(t, x, y, wl, wr, bl, br, al, extra)
        reason = "" if accepted else next(
            (k for k in REJECT_REASONS if self.slip_map.rejected[k] != before[k]), "unknown")
        return float(wl), float(wr), bl, br, al, int(patch), reason

    # ---- updates ------------------------------------------------------------------------------
    def _start_update(self, t_ns: int) -> None:
        self.update = self.schedule.index     # the instant's number: the same on every robot
        self.updating = True
        self.round_in_update = 0
        self.final_round_id = None
        self.update_started_wall = time.monotonic()
        self.update_stamp = from_ns(t_ns)
        self.snapshot = {}
        self.snapshot_blocks = {}
        for patch in range(self.slip_map.num_patches):
            _, wl, wr, Y = self.slip_map.patch_data(patch)
            if Y.shape[0]:
                rng = np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]])
                if self.history is not None:
                    X = self.features.transform(wl, wr, *self.slip_map.patch_positions(patch),
                                                self.slip_map.patch_extra(patch))
                elif self.position:
                    X = self.features.transform(wl, wr, *self.slip_map.patch_positions(patch))
                else:
                    X = self.features.transform(wl, wr)
                self.snapshot[patch] = (X, Y, rng)
        counts = {k: v[1].shape[0] for k, v in self.snapshot.items()}
        self.get_logger().info(f"update {self.update} at t = {t_ns * 1e-9:.2f} s: samples per patch {counts}")
        if self.p["consensus_mode"] == "one_shot":
            self.slip_map.fit()
            info = self.slip_map.local_information()
            for patch, pi in info.patches.items():
                pi.input_range = self.snapshot[patch][2] if patch in self.snapshot else None
            self._publish_round(info.patches)
        else:
            self._publish_round({k: self._contribution(k, X, Y, None, None, rng)
                                 for k, (X, Y, rng) in self.snapshot.items()})

    @property
    def _nested_round(self) -> bool:
        """This round's information carries the wheel-history terms: only the update's last round,
        whose sums give the published models (the map's earlier rounds need only the map's
        columns, and a token with the dense history columns is 40 % larger)."""
        return self.history is not None and self.round_in_update + 1 >= self.rounds

    def _contribution(self, patch: int, X: np.ndarray, Y: np.ndarray, theta: Optional[np.ndarray],
                      scale: Optional[np.ndarray], rng: np.ndarray):
        all_columns = self.history is None or self._nested_round
        if not all_columns:
            X = X[:, :self.features.num_map_features]
        # the sparse rows' blocks, found once per update (the snapshot does not change)
        key = (patch, all_columns)
        if key not in self.snapshot_blocks:
            self.snapshot_blocks[key] = row_blocks(X)
        return robot_contribution(X, Y, theta, scale, input_range=rng, blocks=self.snapshot_blocks[key])

    def _publish_round(self, patches) -> None:
        info = LocalInformation(self.robot, self.update, dict(patches))
        features = self.features if self.history is None or self._nested_round else self.features.map
        msg = local_information_to_msg(info, features, self.round_in_update)
        msg.header.stamp = self.update_stamp
        self.info_pub.publish(sign(msg, self.key))

    def _on_model(self, msg: SlipModel) -> None:
        refusal = model_refusal(msg, self.key, self.robot)
        if refusal is not None:
            self._reject_input(*refusal)
            return
        if not self.updating or msg.update != self.update or msg.irls_iteration < self.round_in_update:
            return  # a model of another update or of a round before ours (e.g. replayed by transient local)
        if msg.irls_iteration >= self.rounds:
            return
        # A later round's model: the ring concluded rounds without us (we were cut off). Each round
        # weights against the previous round's global model only, so we go on from this one.
        self.round_in_update = int(msg.irls_iteration)
        # the update's last round: by count, or the ring found the fit converged (not with the
        # wheel history, whose terms only the count's last round carries)
        if self.round_in_update + 1 >= self.rounds or (msg.converged and self.history is None):
            self.final_round_id = int(msg.round)
            if not self.p["wait_for_controller"] or self.controller_round >= self.final_round_id:
                self._finish_update("done")
            return
        try:
            models, scales = msg_to_patch_models(msg), msg_to_scales(msg)
        except ValueError as exc:
            self._reject_input("slip_model", str(exc))
            return
        self.round_in_update += 1
        patches = {}
        for k, (X, Y, rng) in self.snapshot.items():
            theta = models[k].theta if k in models else None
            patches[k] = self._contribution(k, X, Y, theta, scales.get(k) if theta is not None else None, rng)
        self._publish_round(patches)

    def _on_ack(self, msg: StepAck) -> None:
        if msg.kind != StepAck.MODEL or msg.robot != self.robot or msg.node != "controller":
            return
        # The controller may ack the final model before this node has seen it: remember the round.
        self.controller_round = max(self.controller_round, int(msg.model_round))
        if self.updating and self.final_round_id is not None and self.controller_round >= self.final_round_id:
            self._finish_update("done")

    def _finish_update(self, how: str) -> None:
        elapsed = time.monotonic() - self.update_started_wall
        self.get_logger().info(f"update {self.update} {how} after {elapsed:.2f} s wall "
                               f"({self.round_in_update + 1} of {self.rounds} rounds)")
        self.updating = False
        self.snapshot, self.snapshot_blocks = {}, {}
        if self.held_sample is not None:
            self.sample_pub.publish(self.held_sample)
            self.held_sample = None

    def _on_timer(self) -> None:
        if self.updating and time.monotonic() - self.update_started_wall > self.p["update_timeout"]:
            self.update_timeouts += 1
            self.get_logger().error(f"update {self.update} timed out after {self.p['update_timeout']} s "
                                    f"in round {self.round_in_update}; releasing the clock, models unchanged")
            self._finish_update("timed out")


def main(args: list[str] | None = None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
