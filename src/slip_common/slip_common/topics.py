"""The fleet's topic table: name, type, QoS and who talks to whom (pure: no rclpy).

The nodes create their publishers and subscriptions from these entries (QoS by kind:
slip_common.ros_util.qos_for), the recorder records exactly these topics, and the topic table of
docs/architecture.md is rendered from them (test/test_messages.py checks it). Names without a leading '/' are
relative to a robot's namespace (/robot_<i>/...).
"""
from __future__ import annotations

from dataclasses import dataclass

# QoS kinds (house style: sensor topics sensor-data QoS; estimates and maps reliable + transient local)
QOS_KINDS = {"sensor": "sensor data", "reliable": "reliable", "latched": "reliable, transient local",
             "estimate": "reliable, transient local", "clock": "reliable", "events": "reliable, transient local"}


@dataclass(frozen=True)
class Topic:
    name: str          # absolute ("/clock") or relative to /robot_<i>/ ("encoders")
    msg_type: str      # ROS 2 type name, e.g. "sensor_msgs/msg/JointState"
    qos: str           # a key of QOS_KINDS
    flow: str          # "publisher -> readers (what it carries)"

    @property
    def per_robot(self) -> bool:
        return not self.name.startswith("/")

    def of_robot(self, robot: int) -> str:
        """The absolute name of this topic of one robot."""
        return f"/robot_{robot}/{self.name}" if self.per_robot else self.name


CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", "clock",
              "world -> all `use_sim_time` nodes (every `world.clock_period`, 0.1 s)")
LOCKSTEP_TICK = Topic("/lockstep/tick", "rosgraph_msgs/msg/Clock", "clock",
                      "world -> simulators, recorder (every step)")
LOCKSTEP_ACK = Topic("/lockstep/ack", "slip_msgs/msg/StepAck", "reliable", "nodes -> world (READY)")
TERRAIN_MARKERS = Topic("/world/terrain_markers", "visualization_msgs/msg/MarkerArray", "latched",
                        "world -> RViz (patches coloured by friction)")
REFERENCE_PATH = Topic("/world/reference_path", "nav_msgs/msg/Path", "latched", "world -> RViz")
# transient local: a part's watcher that matches the world late still gets "started"
WORLD_EVENTS = Topic("/world/events", "std_msgs/msg/String", "events",
                     "world -> orchestrator (JSON: started, dead, rejoined, finished; between the parts of a "
                     "split fleet also part_stopped, aborted)")
ENCODERS = Topic("encoders", "sensor_msgs/msg/JointState", "sensor",
                 "simulator -> estimator (sprocket speeds, rad/s)")
GPS = Topic("gps", "nav_msgs/msg/Odometry", "sensor",
            "simulator -> controller, estimator (position; twist = ENU world velocity in frame `map`)")
IMU = Topic("imu", "sensor_msgs/msg/Imu", "sensor", "simulator -> controller, estimator (yaw, yaw rate)")
GROUND_TRUTH = Topic("ground_truth", "nav_msgs/msg/Odometry", "reliable",
                     "simulator -> evaluation (true pose, body twist), world (step done); no robot node subscribes")
WHEEL_CMD = Topic("wheel_cmd", "sensor_msgs/msg/JointState", "reliable",
                  "controller -> simulator (velocity, rad/s)")
TRACKING_STATUS = Topic("tracking_status", "slip_msgs/msg/TrackingStatus", "reliable",
                        "controller -> (errors, lap, compensation used)")
ACTUAL_PATH = Topic("actual_path", "nav_msgs/msg/Path", "latched", "controller -> RViz")
MODEL_ACK = Topic("model_ack", "slip_msgs/msg/StepAck", "reliable", "controller -> estimator (model round in use)")
SLIP_SAMPLES = Topic("slip_samples", "slip_msgs/msg/SlipSample", "reliable",
                     "estimator -> evaluation (slip per step, eq. 11-16, accepted or why not), world (step done)")
LOCAL_INFORMATION = Topic("local_information", "slip_msgs/msg/LocalInformation", "estimate",
                          "estimator -> consensus (F, a, residual histogram per patch)")
RING_INBOX = Topic("ring_inbox", "std_msgs/msg/String", "reliable",
                   "consensus of the ring -> consensus i (JSON token)")
SLIP_MODEL = Topic("slip_model", "slip_msgs/msg/SlipModel", "estimate",
                   "consensus -> controller, estimator (global per-patch model)")
CONSENSUS_STATUS = Topic("consensus_status", "slip_msgs/msg/ConsensusStatus", "reliable",
                         "consensus -> (rounds, bytes, retransmissions, rejections)")

FLEET_TOPICS = (CLOCK, LOCKSTEP_TICK, LOCKSTEP_ACK, TERRAIN_MARKERS, REFERENCE_PATH, WORLD_EVENTS)
ROBOT_TOPICS = (ENCODERS, GPS, IMU, GROUND_TRUTH, WHEEL_CMD, TRACKING_STATUS, ACTUAL_PATH, MODEL_ACK,
                SLIP_SAMPLES, LOCAL_INFORMATION, RING_INBOX, SLIP_MODEL, CONSENSUS_STATUS)
TOPICS = FLEET_TOPICS + ROBOT_TOPICS


def topic_table() -> str:
    """The topic table of docs/architecture.md, as Markdown."""
    rows = ["| topic | type | QoS | from -> to |", "|---|---|---|---|"]
    for t in TOPICS:
        package, _, name = t.msg_type.split("/")
        shown = t.name if not t.per_robot else f"/robot_i/{t.name}"
        rows.append(f"| `{shown}` | `{package}/{name}` | {QOS_KINDS[t.qos]} | {t.flow} |")
    return "\n".join(rows)
