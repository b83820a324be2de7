"""Simulator node (one per robot): integrates the terramechanics model, publishes noisy sensors.

Per step at sim time t_k (lockstep): on the world's tick (/lockstep/tick) it publishes the
sensors measured at the state of t_k (encoders, gps, imu, all stamped t_k); when the wheel
command stamped t_k arrives it integrates the vehicle to t_k + dt and publishes the noise-free
ground truth there (stamped t_k+1), which also tells the world the step is done (world_node).
In realtime mode it integrates on every tick with the latest command instead, and publishes the
ground truth of the tick with the sensors.

Topics (in the robot's namespace):
  wheel_cmd     sensor_msgs/JointState in   sprocket speed commands (velocity, rad/s)
  encoders      sensor_msgs/JointState out  measured sprocket speeds (velocity, rad/s)
  gps           nav_msgs/Odometry      out  position (pose) and ENU world velocity (twist, in the
                                            header frame "map": a GPS measures velocity in ENU)
  imu           sensor_msgs/Imu        out  yaw (orientation) and yaw rate (angular_velocity.z)
  ground_truth  nav_msgs/Odometry      out  true pose and body-frame twist: evaluation (and the
                                            world's step signal); no robot node subscribes
"""
from __future__ import annotations

import math

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState

from slip_common.cdr import read_clock, read_joint_state
from slip_common.raw_messages import RawMessage
from slip_common.readiness import Readiness
from slip_common.ros_util import (
    CLOCK_QOS,
    LOCKSTEP_ACK_TOPIC,
    LOCKSTEP_TICK_TOPIC,
    RELIABLE_QOS,
    WHEEL_JOINTS,
    ParameterValidationError,
    all_finite,
    declare_parameters,
    qos_for,
    run_node,
    s_to_ns,
)
from slip_common.shared_params import world_terrain_from
from slip_common.topics import ENCODERS, GPS, GROUND_TRUTH, IMU, WHEEL_CMD
from slip_msgs.msg import StepAck
from slip_sim.lockstep import LATE_STEPS_LOG
from slip_sim.params import SIMULATOR_PARAMS
from slip_sim.sensors import SensorModel, SensorNoise
from slip_sim.vehicle import TrackedVehicle, VehicleParams, VehicleState


class SimulatorNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("simulator", **kwargs)
        p = declare_parameters(self, SIMULATOR_PARAMS)
        if p["physics_dt"] > p["control_period"] + 1e-12:
            raise ParameterValidationError(
                f"{self.get_fully_qualified_name()}: parameter 'physics_dt' = {p['physics_dt']} exceeds "
                f"control_period = {p['control_period']}")
        self.robot = int(p["robot"])
        self.dt = float(p["control_period"])
        self.realtime = bool(p["realtime"])
        try:
            params = VehicleParams(mass=p["mass"], track_spacing=p["track_spacing"],
                                   sprocket_radius=p["sprocket_radius"],
                                   motor_time_constant=p["motor_time_constant"])
            self.noise = SensorNoise(encoder_sigma=p["encoder_sigma"], gps_velocity_sigma=p["gps_velocity_sigma"],
                                     gyro_sigma=p["gyro_sigma"], gps_position_sigma=p["gps_position_sigma"],
                                     yaw_sigma=p["yaw_sigma"], enabled=p["noise_enabled"])
        except (TypeError, ValueError) as exc:
            raise ParameterValidationError(f"{self.get_fully_qualified_name()}: {exc}") from exc
        x0, y0, th0 = p["initial_pose"]
        self.vehicle = TrackedVehicle(params, world_terrain_from(p), dt=p["physics_dt"],
                                      state=VehicleState(x=x0, y=y0, theta=th0))
        self.sensors = SensorModel(self.noise, int(p["seed"]))
        self.cov = self.noise.covariances()
        self.base_frame = f"robot_{self.robot}/base_link"

        self.state_ns = 0            # sim time of self.vehicle.state
        self.published_ns = -1       # last tick whose sensors went out
        self.truth_ns = -1           # stamp of the last ground truth that went out
        self.realtime_steps = 0      # realtime: steps integrated, and those on a late command
        self.late_steps = 0
        self.command = (0.0, 0.0)
        self.rejected_commands = 0
        self.command_ns = -1          # stamp of the command held
        self.stale_commands = 0
        self._build_messages()
        self.encoders_pub = self.create_publisher(JointState, ENCODERS.name, qos_for(ENCODERS))
        self.gps_pub = self.create_publisher(Odometry, GPS.name, qos_for(GPS))
        self.imu_pub = self.create_publisher(Imu, IMU.name, qos_for(IMU))
        # evaluation data, not a sensor: reliable, so recordings and the monitor miss nothing
        self.truth_pub = self.create_publisher(Odometry, GROUND_TRUTH.name, qos_for(GROUND_TRUTH))
        self.ack_pub = self.create_publisher(StepAck, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS)
        cmd_sub = self.create_subscription(JointState, WHEEL_CMD.name, self._on_command, qos_for(WHEEL_CMD),
                                           raw=True)
        # in READY's list too: a tick missed at the start would leave step 0 without sensors
        tick_sub = self.create_subscription(ClockMsg, LOCKSTEP_TICK_TOPIC, self._on_clock, CLOCK_QOS, raw=True)
        self.readiness = Readiness(self, self.ack_pub, self.robot, "simulator",
                                   publishers=[(self.gps_pub, 2), (self.imu_pub, 2), (self.encoders_pub, 1),
                                               (self.truth_pub, 1)],
                                   subscriptions=[(cmd_sub, 1), (tick_sub, 1)])

    # ---- clock: publish sensors at t_k ----------------------------------------------------------
    def _on_clock(self, data: bytes) -> None:
        t_ns = read_clock(data).stamp_ns
        if self.realtime:
            if t_ns > self.state_ns:
                if self.published_ns >= 0:
                    self.realtime_steps += 1
                    if self.command_ns < self.published_ns:
                        # the controller's answer to the last sensors is not here yet: the step
                        # runs on an older command (the fleet could not keep up with the clock)
                        self.late_steps += 1
                self.vehicle.step(*self.command, (t_ns - self.state_ns) * 1e-9)
                self.state_ns = t_ns
            self._publish_sensors(t_ns)
            return
        if t_ns < self.state_ns:
            return  # an old tick delivered late: nothing to do
        if t_ns > self.state_ns:
            # The world went on without us (we were declared dead): catch up holding the command.
            self.get_logger().warning(
                f"clock jumped from {self.state_ns * 1e-9:.3f} to {t_ns * 1e-9:.3f} s; catching up")
            self.vehicle.step(*self.command, (t_ns - self.state_ns) * 1e-9)
            self.state_ns = t_ns
        if self.published_ns != t_ns:
            self._publish_sensors(t_ns)

    def _build_messages(self) -> None:
        """The four messages of a step, built and serialised once: each step only writes stamps and
        values into their bytes (constructing nested messages such as Odometry costs more than
        publishing them, and converting a message for rclpy about a third of a publish)."""
        pc, vc = self.cov["position"], self.cov["velocity"]
        enc = JointState()
        enc.header.frame_id = self.base_frame
        enc.name = list(WHEEL_JOINTS)
        enc.velocity = [0.0, 0.0]
        gps = Odometry()
        gps.header.frame_id = "map"
        gps.child_frame_id = f"robot_{self.robot}/gps_link"
        gps.pose.pose.orientation.w = 1.0
        gps.pose.covariance[0] = gps.pose.covariance[7] = pc
        gps.pose.covariance[14] = 1e6       # no altitude
        gps.pose.covariance[21] = gps.pose.covariance[28] = gps.pose.covariance[35] = 1e6  # no orientation
        gps.twist.covariance[0] = gps.twist.covariance[7] = vc
        gps.twist.covariance[14] = 1e6
        gps.twist.covariance[21] = gps.twist.covariance[28] = gps.twist.covariance[35] = 1e6
        imu = Imu()
        imu.header.frame_id = self.base_frame
        imu.orientation_covariance[0] = imu.orientation_covariance[4] = 1e6   # roll, pitch unknown
        imu.orientation_covariance[8] = self.cov["yaw"]
        imu.angular_velocity_covariance[0] = imu.angular_velocity_covariance[4] = 1e6
        imu.angular_velocity_covariance[8] = self.cov["yaw_rate"]
        imu.linear_acceleration_covariance[0] = -1.0   # not provided (REP-145 convention)
        truth = Odometry()
        truth.header.frame_id = "map"
        truth.child_frame_id = self.base_frame
        # published as CDR bytes with only these fields rewritten (slip_common.raw_messages)
        self._encoders = RawMessage(enc, ("header.stamp", "velocity[0]", "velocity[1]"))
        self._gps = RawMessage(gps, ("header.stamp", "pose.pose.position.x", "pose.pose.position.y",
                                     "twist.twist.linear.x", "twist.twist.linear.y"))
        self._imu = RawMessage(imu, ("header.stamp", "orientation.z", "orientation.w", "angular_velocity.z"))
        self._truth = RawMessage(truth, ("header.stamp", "pose.pose.position.x", "pose.pose.position.y",
                                         "pose.pose.orientation.z", "pose.pose.orientation.w",
                                         "twist.twist.linear.x", "twist.twist.linear.y", "twist.twist.angular.z"))

    def _publish_sensors(self, t_ns: int) -> None:
        st = self.vehicle.state
        m = self.sensors.measure(st, t_ns * 1e-9)
        self.encoders_pub.publish(self._encoders.pack(t_ns, m.wheel_l, m.wheel_r))
        self.gps_pub.publish(self._gps.pack(t_ns, m.x, m.y, m.vx, m.vy))
        self.imu_pub.publish(self._imu.pack(t_ns, math.sin(m.yaw / 2.0), math.cos(m.yaw / 2.0), m.yaw_rate))
        self.published_ns = t_ns
        if self.truth_ns != t_ns:     # the first step, or after catching up (else sent after integrating)
            self._publish_truth(t_ns, st)

    def _publish_truth(self, t_ns: int, st: VehicleState) -> None:
        """The true state at t_ns. In lockstep this goes out as soon as a step is integrated, and
        tells the world that the simulator is done with the step before t_ns (world_node)."""
        self.truth_pub.publish(self._truth.pack(t_ns, st.x, st.y, math.sin(st.theta / 2.0), math.cos(st.theta / 2.0),
                                                st.u, st.v, st.omega))
        self.truth_ns = t_ns

    def destroy_node(self) -> None:
        if self.realtime and self.realtime_steps:
            self.get_logger().info(LATE_STEPS_LOG.format(late=self.late_steps, steps=self.realtime_steps))
        super().destroy_node()

    # ---- command: integrate to t_k + dt -----------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        try:
            msg = read_joint_state(data)             # raw: slip_common.cdr says why
        except ValueError as exc:
            msg, problem = None, str(exc)
        else:
            problem = None if len(msg.velocity) == 2 and all_finite(*msg.velocity) else f"{list(msg.velocity)}"
        if problem is not None:
            self.rejected_commands += 1
            if self.rejected_commands == 1:
                self.get_logger().error(f"rejecting malformed/non-finite wheel command {problem}; holding the last one")
            return
        wl, wr = msg.velocity
        if msg.name == (WHEEL_JOINTS[1], WHEEL_JOINTS[0]):
            wl, wr = wr, wl
        t_ns = msg.stamp_ns
        if self.realtime:
            self.command, self.command_ns = (wl, wr), t_ns   # the latest received drives the robot
            return
        if t_ns != self.state_ns or self.published_ns != t_ns:
            # a command for another step (late, duplicate, replayed or forged) never moves the
            # robot; a newer one is held as the latest (used only to catch up after a clock jump)
            if t_ns > self.command_ns:
                self.command, self.command_ns = (wl, wr), t_ns
            else:
                self.stale_commands += 1
                if self.stale_commands == 1:
                    self.get_logger().warning(f"ignoring a wheel command stamped {t_ns * 1e-9:.3f} s, not newer than "
                                              f"the one held ({self.command_ns * 1e-9:.3f} s); further ones counted")
            return
        self.command, self.command_ns = (wl, wr), t_ns
        self.vehicle.step(wl, wr, self.dt)
        self.state_ns = t_ns + s_to_ns(self.dt)
        self._publish_truth(self.state_ns, self.vehicle.state)


def main(args: list[str] | None = None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
