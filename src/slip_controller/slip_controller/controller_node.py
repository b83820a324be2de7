"""Controller node (one per robot): trajectory, Lyapunov control and slip compensation.

For every GPS + IMU pair with the same stamp t it samples the robot's reference at t (with its
phase offset), computes the compensated wheel command (control_law, seed eq. 7-10 and 19) and
publishes it stamped t, with a tracking status. Strategies: `none` (unicycle baseline),
`exponential` (constants at the friction under the robot, docs/model.md 8), `irls` (the latest global
slip model from the consensus node; before the first one arrives it behaves as `none`),
`irls_position` (the same with the position-aware map: one model over wheel speeds and the
measured position), `replay` (the tracking floor: an earlier run's true slip, step by step, from
`replay_file`; slip_controller.replay). With `beta_at_commanded_speeds` (and/or
`alpha_at_commanded_speeds`) a learned model's beta_l, beta_r (alpha and its rate) are evaluated at
the wheel speeds the compensated command will turn (compensated_inputs.CompensatedInputPredictor).
With `keep_better_model` a new model is judged by how this robot tracked with the one before it,
against the same stretch of loop a lap earlier, and one that tracked worse sends the robot back to
the earlier model for good (slip_controller.model_guard).

Topics (robot namespace): gps, imu in (sensor QoS, taken raw: slip_common.cdr); slip_model in
(reliable, transient local); model_ack out (StepAck MODEL: the newest round taken, adopted or, with
keep_better_model, judged and not adopted; tracking_status says the round in use);
wheel_cmd out (JointState velocity, rad/s); tracking_status out; actual_path out (1 Hz, RViz).
"""
from __future__ import annotations

import math

from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from slip_common.cdr import ImuFields, OdometryFields, read_imu, read_odometry
from slip_common.message_auth import model_refusal, node_fleet_key
from slip_common.raw_messages import RawMessage
from slip_common.readiness import Readiness
from slip_common.ros_util import (
    LOCKSTEP_ACK_TOPIC,
    RELIABLE_QOS,
    WHEEL_JOINTS,
    ParameterValidationError,
    all_finite,
    declare_parameters,
    from_ns,
    qos_for,
    run_node,
)
from slip_common.rotations import yaw_from_quaternion
from slip_common.shared_params import terrain_from, world_terrain_from
from slip_common.stamps import RejectCounts, StampMatcher, is_stale, out_of_range
from slip_common.topics import ACTUAL_PATH, GPS, IMU, MODEL_ACK, SLIP_MODEL, TRACKING_STATUS, WHEEL_CMD
from slip_controller.compensated_inputs import CompensatedInputPredictor, components_for
from slip_controller.control_law import compute_wheel_command
from slip_controller.exponential import load_constants
from slip_controller.lyapunov import ControllerGains, wrap_angle
from slip_controller.model_guard import ModelGuard
from slip_controller.params import CONTROLLER_PARAMS, LEARNED_STRATEGIES, trajectory_from
from slip_controller.predictors import ExponentialPredictor, LearnedPredictor, NoCompensation, PositionAwarePredictor
from slip_controller.replay import ReplayPredictor, load_replay
from slip_controller.trajectory import ReferenceSampler
from slip_estimator.msg_conversions import msg_to_patch_models
from slip_estimator.position_map import PositionSlipModel
from slip_msgs.msg import SlipModel, StepAck, TrackingStatus

PATH_EVERY = 50           # steps between actual_path updates
# what changes in tracking_status from step to step, in the order _control packs it (robot,
# strategy and frame_id are in the template)
STATUS_FIELDS = ("header.stamp", "lap", "lap_fraction", "x_desired", "y_desired", "theta_desired",
                 "v_desired", "omega_desired", "error_x", "error_y", "error_xy", "error_theta",
                 "beta_l_compensation", "beta_r_compensation", "alpha_compensation", "alpha_rate_compensation",
                 "wheel_l_command", "wheel_r_command", "model_round")
PATH_MAX_POSES = 3000


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        p = declare_parameters(self, CONTROLLER_PARAMS)
        self.robot = int(p["robot"])
        self.strategy = p["strategy"]
        self.phase = float(p["phase"])
        self.B, self.r = float(p["track_spacing"]), float(p["sprocket_radius"])
        self.gains = ControllerGains(p["k_p"], p["k_theta"])
        self.max_age_ns = int(round(p["max_sensor_age"] * 1e9))
        self.trajectory = trajectory_from(p)
        # the reference on the lockstep grid, a block of steps per spline evaluation
        self.reference = ReferenceSampler(self.trajectory, self.phase, int(round(p["control_period"] * 1e9)))
        self.terrain = terrain_from(p)
        self.predictor = NoCompensation()
        # which slips of a learned model come from the commanded wheel speeds
        self.at_commanded_speeds = components_for(p["beta_at_commanded_speeds"], p["alpha_at_commanded_speeds"])
        if self.strategy == "exponential":
            try:
                table = load_constants(p["exponential_constants"])
            except (OSError, ValueError) as exc:
                raise ParameterValidationError(
                    f"{self.get_fully_qualified_name()}: parameter 'exponential_constants': {exc}") from exc
            # the friction under the robot: the patches', or a smooth field's where it drives on one
            self.predictor = ExponentialPredictor(world_terrain_from(p), table)
        self.replay: ReplayPredictor | None = None
        if self.strategy == "replay":
            try:
                table = load_replay(p["replay_file"], self.robot, float(p["control_period"]))
            except ValueError as exc:
                raise ParameterValidationError(
                    f"{self.get_fully_qualified_name()}: parameter 'replay_file': {exc}") from exc
            self.predictor = self.replay = ReplayPredictor(table, float(p["control_period"]))
        self.key = node_fleet_key(self, p, "the models it takes")
        self.model_round = 0           # the round of the model in use
        self.latest_round = 0          # the newest round taken (kept or not)
        # keep a new model only while this robot tracks better with it (slip_controller.model_guard)
        self.guard = (ModelGuard(float(p["model_guard_tolerance"]), self.trajectory.lap_time)
                      if p["keep_better_model"] and self.strategy in LEARNED_STRATEGIES else None)
        self.last_step_ns = 0
        self.patch_models: dict = {}   # patch -> PatchModel of the predictor in use
        self.rejected = RejectCounts()
        self.last_command = (0.0, 0.0)
        self.sensors = StampMatcher(("gps", "imu"))
        # the two messages of every step, serialised once and rewritten (slip_common.raw_messages)
        cmd = JointState(name=list(WHEEL_JOINTS), velocity=[0.0, 0.0])
        cmd.header.frame_id = f"robot_{self.robot}/base_link"
        self._cmd_msg = RawMessage(cmd, ("header.stamp", "velocity[0]", "velocity[1]"))
        status = TrackingStatus(robot=self.robot, strategy=self.strategy)
        status.header.frame_id = "map"
        self._status_msg = RawMessage(status, STATUS_FIELDS)
        self.steps = 0
        self.path = Path()
        self.path.header.frame_id = "map"

        self.cmd_pub = self.create_publisher(JointState, WHEEL_CMD.name, qos_for(WHEEL_CMD))
        self.status_pub = self.create_publisher(TrackingStatus, TRACKING_STATUS.name, qos_for(TRACKING_STATUS))
        self.path_pub = self.create_publisher(Path, ACTUAL_PATH.name, qos_for(ACTUAL_PATH))
        self.ack_pub = self.create_publisher(StepAck, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS)
        # MODEL acks go to this robot's estimator only: on the fleet-wide ack topic every
        # estimator would also receive every STEP ack of every robot.
        self.model_ack_pub = self.create_publisher(StepAck, MODEL_ACK.name, qos_for(MODEL_ACK))
        gps_sub = self.create_subscription(Odometry, GPS.name, lambda d: self._on_sensor("gps", d, read_odometry),
                                           qos_for(GPS), raw=True)
        imu_sub = self.create_subscription(Imu, IMU.name, lambda d: self._on_sensor("imu", d, read_imu),
                                           qos_for(IMU), raw=True)
        subs = [(gps_sub, 1), (imu_sub, 1)]
        if self.strategy in LEARNED_STRATEGIES:
            subs.append((self.create_subscription(SlipModel, SLIP_MODEL.name, self._on_model, qos_for(SLIP_MODEL)), 1))
        self.readiness = Readiness(self, self.ack_pub, self.robot, "controller",
                                   publishers=[(self.cmd_pub, 1)], subscriptions=subs)
        self.get_logger().info(f"robot {self.robot}: strategy {self.strategy}, phase {self.phase:.3f} s")

    def _reject(self, kind: str, detail: str) -> None:
        if self.rejected.count(kind):  # log once per kind; the count keeps growing
            self.get_logger().error(f"rejected {kind}: {detail} (further ones counted, not logged)")

    # ---- sensors (raw CDR: slip_common.cdr says why) -------------------------------------------
    def _on_sensor(self, topic: str, data: bytes, read) -> None:
        try:
            fields = read(data)
        except ValueError as exc:
            self._reject("malformed", f"{topic}: {exc}")
            return
        t_ns = fields.stamp_ns
        if out_of_range(t_ns, self.get_clock().now().nanoseconds):
            # the reference is defined from t = 0 on; a stamp far ahead of the clock is forged or
            # broken (and would be held by the simulator as the newest command)
            self._reject("stamp", f"sensor stamp {t_ns * 1e-9:.3f} s is negative or ahead of the clock")
            return
        pair = self.sensors.add(topic, t_ns, fields)
        if pair is None:
            return
        now_ns = self.get_clock().now().nanoseconds
        if is_stale(t_ns, now_ns, self.max_age_ns):
            # a replayed (or very late) pair for a step long gone: it must not drive the robot
            # nor add a tracking sample (slip_common.stamps)
            self._reject("stale_stamp", f"sensor pair stamped {t_ns * 1e-9:.3f} s, more than "
                                        f"{self.max_age_ns * 1e-9:g} s before the clock ({now_ns * 1e-9:.3f} s)")
            return
        self.sensors.drop_older(t_ns)
        self._control(t_ns, pair["gps"], pair["imu"])

    def _control(self, t_ns: int, gps: OdometryFields, imu: ImuFields) -> None:
        t = t_ns * 1e-9
        x, y = gps.x, gps.y
        ref = self.reference.at_ns(t_ns)
        if self.replay is not None:
            self.replay.at(t_ns)
        # tracking errors and the compensation used (zero when there is none; errors NaN when
        # the sensors were not finite)
        e_x = e_y = e_xy = e_theta = 0.0
        beta_l = beta_r = alpha = alpha_dot = 0.0
        guard_error = math.nan     # a step without a command of this model's is not the model's
        if not all_finite(x, y, imu.qx, imu.qy, imu.qz, imu.qw):
            # Keep the loop alive: hold the last command for this step, and say so.
            self._reject("non_finite_sensor", f"gps/imu at t = {t:.3f} s has non-finite values")
            wl, wr = self.last_command
            e_x = e_y = e_xy = e_theta = math.nan
        else:
            try:
                cmd = compute_wheel_command(x, y, yaw_from_quaternion(imu.qx, imu.qy, imu.qz, imu.qw), ref,
                                            self.predictor, self.gains, self.B, self.r)
                wl, wr = cmd.wheel_l, cmd.wheel_r
                if not all_finite(wl, wr):
                    raise ValueError("non-finite command")
            except ValueError as exc:
                self._reject("control", f"t = {t:.3f} s: {exc}; holding the last command")
                wl, wr = self.last_command
            else:
                e = cmd.errors
                e_x, e_y, e_xy, e_theta = float(e.e_x), float(e.e_y), float(e.e_xy), float(e.e_theta)
                pr = cmd.prediction
                beta_l, beta_r, alpha, alpha_dot = pr.beta_l, pr.beta_r, pr.alpha, pr.alpha_dot
                guard_error = e_xy
        if self.guard is not None:
            self.guard.record(t_ns, guard_error)
        self.last_step_ns = t_ns
        self.last_command = (wl, wr)
        self.cmd_pub.publish(self._cmd_msg.pack(t_ns, wl, wr))
        self.status_pub.publish(self._status_msg.pack(
            t_ns, int(ref.lap), float((ref.s / self.trajectory.length) % 1.0),
            ref.x, ref.y, float(wrap_angle(ref.theta)), ref.v, ref.omega, e_x, e_y, e_xy, e_theta,
            beta_l, beta_r, alpha, alpha_dot, wl, wr, self.model_round))
        self.steps += 1
        if self.steps % PATH_EVERY == 1 and all_finite(x, y):
            stamp = from_ns(t_ns)
            pose = PoseStamped()
            pose.header.stamp, pose.header.frame_id = stamp, "map"
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation = Quaternion(x=imu.qx, y=imu.qy, z=imu.qz, w=imu.qw)
            self.path.poses.append(pose)
            del self.path.poses[:-PATH_MAX_POSES]
            self.path.header.stamp = stamp
            self.path_pub.publish(self.path)

    # ---- global slip model ----------------------------------------------------------------------
    def _on_model(self, msg: SlipModel) -> None:
        # authentic, this robot's own consensus node's, newer than the model in use: anything else
        # (a forgery, another robot's model, a replay of an earlier one) changes nothing
        refusal = model_refusal(msg, self.key, self.robot)
        if refusal is not None:
            self._reject(*refusal)
            return
        try:
            models = msg_to_patch_models(msg)
            if msg.spatial_map:
                # the position-aware map: one model (patch 0) of the whole map; a round without a
                # valid one keeps the model in use
                if 0 not in models:
                    merged = self.patch_models
                    predictor = self.predictor
                else:
                    m = models[0]
                    merged = {0: m}
                    predictor = PositionAwarePredictor(PositionSlipModel(m.theta, m.feature_map, m.input_range,
                                                                         m.num_samples))
            else:
                # A patch the new model lacks or marks not valid (too few samples, ill-conditioned)
                # keeps the model this controller already holds for it.
                merged = {**self.patch_models, **models}
                predictor = LearnedPredictor(self.terrain, merged)
            if self.at_commanded_speeds and predictor is not self.predictor:
                predictor = CompensatedInputPredictor(predictor, self.r, 2, components=self.at_commanded_speeds)
        except ValueError as exc:
            self._reject("slip_model", f"round {msg.round}: {exc}")
            return
        if msg.round < self.latest_round:
            self._reject("stale_model", f"round {msg.round} older than {self.latest_round}")
            return
        self.latest_round = int(msg.round)
        if self.guard is not None and (self.guard.held or predictor is not self.predictor):
            chosen = self.guard.offer(self.last_step_ns, predictor, (int(msg.round), merged))   # None: held
            if chosen is not predictor:
                if chosen is not None:      # went back: the earlier model, its round and patches
                    v = self.guard.last_verdict
                    self.predictor = chosen
                    self.model_round, self.patch_models = v.tag
                    self.get_logger().warning(
                        f"went back to the slip model of round {self.model_round}: the model of the rounds "
                        f"after it tracked at {v.error:.4f} m against {v.earlier_error:.4f} m a lap earlier; "
                        f"keeping it (controller.keep_better_model)")
                # taken, not adopted: the estimator's update may end all the same
                self.model_ack_pub.publish(StepAck(kind=StepAck.MODEL, stamp=msg.header.stamp, robot=self.robot,
                                                   node="controller", model_round=int(msg.round)))
                return
        self.predictor = predictor
        self.patch_models = merged
        self.model_round = int(msg.round)
        kept = sorted(set(merged) - set(models))
        self.get_logger().info(f"adopted slip model of round {msg.round} (iteration {msg.irls_iteration}, "
                               f"{len(models)} patches" + (f", kept previous for {kept}" if kept else "")
                               + f", contributors {list(msg.contributors)})")
        self.model_ack_pub.publish(StepAck(kind=StepAck.MODEL, stamp=msg.header.stamp, robot=self.robot,
                                           node="controller", model_round=int(msg.round)))


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
