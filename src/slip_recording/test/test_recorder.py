"""The recorder (slip_recording.recorder_node) against small in-process publishers, read back with
rosbags' AnyReader and the mcap library: topics, types, counts, definitions, QoS, stamps, the
READY handshake, a bag left by a dead recorder, and the console script stopped by SIGTERM."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
from pathlib import Path

import yaml  # noqa: E402
from ament_index_python.packages import get_package_prefix
from builtin_interfaces.msg import Time  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from slip_common.ros_util import parameter_overrides  # noqa: E402
from slip_common.typestore import fleet_typestore  # noqa: E402
from slip_msgs.msg import ConsensusStatus, LocalInformation, SlipModel, SlipSample, StepAck, TrackingStatus  # noqa: E402
from slip_recording.recorder_node import RecorderNode  # noqa: E402
from slip_recording.recovery import bag_state, recover  # noqa: E402

from ros_testing import spin_until  # noqa: E402

# The fleet's topics for one robot, typed and with QoS as docs/architecture.md's topic table
# lists them (independent of recorder_node.fleet_topics): (name, class, reliable, transient_local)
REL, BE = True, False
TOPICS = [
    ("/clock", Clock, REL, False), ("/lockstep/tick", Clock, REL, False), ("/lockstep/ack", StepAck, REL, False),
    ("/world/events", String, REL, True),
    ("/world/terrain_markers", MarkerArray, REL, True), ("/world/reference_path", PathMsg, REL, True),
    ("/robot_0/encoders", JointState, BE, False), ("/robot_0/gps", Odometry, BE, False),
    ("/robot_0/imu", Imu, BE, False), ("/robot_0/ground_truth", Odometry, REL, False),
    ("/robot_0/wheel_cmd", JointState, REL, False), ("/robot_0/tracking_status", TrackingStatus, REL, False),
    ("/robot_0/model_ack", StepAck, REL, False),
    ("/robot_0/actual_path", PathMsg, REL, True), ("/robot_0/slip_samples", SlipSample, REL, False),
    ("/robot_0/local_information", LocalInformation, REL, True), ("/robot_0/slip_model", SlipModel, REL, True),
    ("/robot_0/ring_inbox", String, REL, False), ("/robot_0/consensus_status", ConsensusStatus, REL, False),
]
# transient local topics keep only their last message, except the world's events: every one is kept
# for late joiners (slip_common.ros_util.EVENTS_QOS), so a burst of events is never overwritten
LATCHED_DEPTH = {"/world/events": 1000}
TYPE = {name: f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}" for name, cls, _, _ in TOPICS}
STEP_NS = 20_000_000


def _qos(reliable: bool, latched: bool, name: str = "") -> QoSProfile:
    if not reliable:
        return qos_profile_sensor_data
    return QoSProfile(depth=LATCHED_DEPTH.get(name, 1) if latched else 1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class FakeFleet:
    """One publisher per fleet topic (robots = 1) and a listener for the recorder's READY."""

    def __init__(self, context, executor, names=None) -> None:
        self.node = Node("fake_fleet", context=context)
        executor.add_node(self.node)
        self.pubs = {name: self.node.create_publisher(cls, name, _qos(rel, latched, name))
                     for name, cls, rel, latched in TOPICS if names is None or name in names}
        self.sent = {name: 0 for name in self.pubs}
        self.ready_acks = 0
        self.node.create_subscription(StepAck, "/lockstep/ack", self._on_ack, _qos(True, False))

    def _on_ack(self, msg: StepAck) -> None:
        if msg.kind == StepAck.READY and msg.node == "recorder":
            self.ready_acks += 1

    def publish(self, name: str, msg) -> None:
        self.pubs[name].publish(msg)
        self.sent[name] += 1

    def step(self, k: int) -> None:
        """Sim step k: the clock, then what the robot's nodes publish at t_k."""
        ns = k * STEP_NS
        self.publish("/lockstep/tick", Clock(clock=_stamp(ns)))
        if k % 5 == 0:                              # /clock goes out every world.clock_period
            self.publish("/clock", Clock(clock=_stamp(ns)))
        truth = Odometry()
        truth.header.stamp, truth.header.frame_id = _stamp(ns), "map"
        truth.pose.pose.position.x = float(k)
        self.publish("/robot_0/ground_truth", truth)
        self.publish("/robot_0/gps", truth)
        enc = JointState(name=["l", "r"], velocity=[1.0, float(k)])
        enc.header.stamp = _stamp(ns)
        self.publish("/robot_0/encoders", enc)
        self.publish("/robot_0/imu", Imu())
        self.publish("/robot_0/wheel_cmd", enc)
        self.publish("/robot_0/tracking_status", TrackingStatus(robot=0, lap=1, error_xy=0.01 * k))
        self.publish("/robot_0/slip_samples", SlipSample(patch=k % 9, accepted=True))
        self.publish("/lockstep/ack", StepAck(kind=StepAck.STEP, stamp=_stamp(ns), robot=0, node="simulator"))
        if k % 10 == 0:
            self.publish("/robot_0/model_ack", StepAck(kind=StepAck.MODEL, stamp=_stamp(ns), robot=0,
                                                       node="controller", model_round=k))
            self.publish("/world/events", String(data=f'{{"k": {k}}}'))
            self.publish("/robot_0/ring_inbox", String(data="token"))
            self.publish("/robot_0/consensus_status", ConsensusStatus(robot=0, round=k))


def _recorder(context, out: Path, **params) -> RecorderNode:
    values = {"output": str(out), "robots": 1, "stats_period": 0.0, **params}
    return RecorderNode(context=context, parameter_overrides=parameter_overrides(values))


def _run_steps(executor, fleet: FakeFleet, recorder: RecorderNode, steps: int) -> None:
    for k in range(steps):
        fleet.step(k)
        for _ in range(3):
            executor.spin_once(timeout_sec=0)
    reliable = [n for n, _, rel, _ in TOPICS if rel and n in fleet.sent and n != "/lockstep/ack"]
    assert spin_until(executor, lambda: all(recorder.counts()[n] >= fleet.sent[n] for n in reliable), 15.0), \
        {n: (recorder.counts()[n], fleet.sent[n]) for n in reliable}


def test_recorder_records_every_reliable_message(ros_context, executor, tmp_path):
    bag = tmp_path / "bag"
    # a latched message published before the recorder exists must still be in the bag
    early = Node("early_world", context=ros_context)
    executor.add_node(early)
    markers = early.create_publisher(MarkerArray, "/world/terrain_markers", _qos(True, True))
    markers.publish(MarkerArray(markers=[Marker(id=7, text="patch 7")]))

    readies = []
    early.create_subscription(StepAck, "/lockstep/ack",
                              lambda m: readies.append(m) if m.kind == StepAck.READY else None, _qos(True, False))
    recorder = _recorder(ros_context, bag, split_duration=1.0)
    executor.add_node(recorder)
    readiness = recorder.readiness
    # long enough for a READY had the (unmatched) topics counted as matched
    assert spin_until(executor, lambda: readiness.ticks >= readiness.settle_ticks + 2, 10.0)
    assert readiness.reports == 0 and not readies, "READY before the fleet's publishers exist"
    fleet = FakeFleet(ros_context, executor, names={n for n, *_ in TOPICS} - {"/world/terrain_markers"})
    fleet.sent["/world/terrain_markers"] = 1
    assert spin_until(executor, lambda: readies, 10.0), "recorder never reported READY"
    assert (readies[0].node, readies[0].robot) == ("recorder", 0)
    # matched with every publisher, including the best-effort ones, before the first step
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in fleet.pubs.values()), 5.0)
    fleet.publish("/world/reference_path", PathMsg())
    fleet.publish("/robot_0/actual_path", PathMsg())
    fleet.publish("/robot_0/local_information", LocalInformation(robot=0, fit_index=1))
    fleet.publish("/robot_0/slip_model", SlipModel(robot=0, round=1))
    steps = 100                                   # 2 s of sim time -> 2 files of 1 s
    _run_steps(executor, fleet, recorder, steps)
    assert readiness.timer is None, "READY must stop at the first /clock"
    assert spin_until(executor, lambda: len(readies) == readiness.reports, 10.0)
    hashes = {n: str(fleet.node.get_publishers_info_by_topic(n)[0].topic_type_hash) for n in fleet.pubs}
    markers = early.get_publishers_info_by_topic("/world/terrain_markers")
    hashes["/world/terrain_markers"] = str(markers[0].topic_type_hash)
    executor.remove_node(recorder)
    recorder.destroy_node()                       # closes the bag

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert len(meta["relative_file_paths"]) == 2 and all(p.endswith(".mcap") for p in meta["relative_file_paths"])
    assert meta["custom_data"]["slip.state"] == "complete"
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
           for t in meta["topics_with_message_count"]}
    for name, _, reliable, latched in TOPICS:
        assert qos[name]["reliability"] == ("reliable" if reliable else "best_effort"), name
        assert qos[name]["durability"] == ("transient_local" if latched else "volatile"), name

    with AnyReader([bag], default_typestore=fleet_typestore()) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == {n for n, *_ in TOPICS}
        for name, conn in conns.items():
            assert conn.msgtype == TYPE[name]
            assert conn.msgdef.data, f"no message definition for {name}"
            assert conn.digest == hashes[name], name          # RIHS01 as the publisher reports it
        assert "MSG: std_msgs/Header" in conns["/robot_0/ground_truth"].msgdef.data
        counts = {name: conn.msgcount for name, conn in conns.items()}
        for name, _, reliable, _ in TOPICS:
            if name == "/lockstep/ack":                         # the recorder's own READYs are in it too
                acks = [reader.deserialize(raw, "slip_msgs/msg/StepAck")
                        for _, _, raw in reader.messages(connections=[conns[name]])]
                assert sum(a.kind == StepAck.STEP for a in acks) == fleet.sent[name]
                assert {a.node for a in acks if a.kind == StepAck.READY} <= {"recorder"}
            elif reliable:
                assert counts[name] == fleet.sent[name], name
            else:
                assert 0 < counts[name] <= fleet.sent[name], name
        xs, clock_stamps = [], []
        for conn, stamp, raw in reader.messages(connections=[conns["/robot_0/ground_truth"], conns["/clock"]]):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/clock":
                clock_stamps.append((stamp, msg.clock.sec * 10**9 + msg.clock.nanosec))
            else:
                xs.append(msg.pose.pose.position.x)
                header_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                assert stamp == header_ns          # data messages are filed at their header stamp
        assert sorted(xs) == [float(k) for k in range(steps)]
        assert all(stamp == value for stamp, value in clock_stamps)    # /clock is stamped with itself
        assert reader.duration >= (steps - 1) * STEP_NS

    # the MCAP publish time keeps the sim clock at receipt: a /clock value, near the header stamp
    with open(bag / meta["relative_file_paths"][0], "rb") as f:
        checked = 0
        for _, _, message in make_reader(f).iter_messages(topics=["/robot_0/ground_truth", "/world/events"]):
            assert message.publish_time % STEP_NS == 0 and abs(message.publish_time - message.log_time) <= 5 * STEP_NS
            checked += 1
        assert checked > 0


def test_bag_of_a_killed_recorder_is_readable_and_recoverable(ros_context, executor, tmp_path):
    bag = tmp_path / "bag"
    recorder = _recorder(ros_context, bag, split_duration=1.0, flush_period=0.2)
    executor.add_node(recorder)
    fleet = FakeFleet(ros_context, executor)
    assert spin_until(executor, lambda: fleet.ready_acks > 0, 15.0), "recorder never reported READY"
    steps = 80                                    # 1.6 s of sim time: file 0 closed, file 1 open
    _run_steps(executor, fleet, recorder, steps)
    recorder._flush()                             # what the one-second checkpoint timer does
    # A SIGKILL now leaves exactly what is on disk: copy it while the recorder still runs.
    crashed = tmp_path / "crashed"
    shutil.copytree(bag, crashed)
    assert bag_state(crashed) == "recording"
    with AnyReader([crashed], default_typestore=fleet_typestore()) as reader:   # usable as it is
        closed = {c.topic: c.msgcount for c in reader.connections}
        assert 0 < sum(1 for _ in reader.messages()) == reader.message_count
    assert closed["/robot_0/ground_truth"] < fleet.sent["/robot_0/ground_truth"]

    report = recover(crashed)
    assert report.recovered and all(n > 0 for n in report.recovered.values())
    assert bag_state(crashed) == "recovered"
    with AnyReader([crashed], default_typestore=fleet_typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert sum(1 for _ in reader.messages()) == reader.message_count == report.message_count
    for name, _, reliable, _ in TOPICS:
        if reliable and name != "/lockstep/ack":
            assert counts[name] == fleet.sent[name], name   # everything before the checkpoint is back
    # recover() on the live bag's final state leaves a complete bag untouched in content
    executor.remove_node(recorder)
    recorder.destroy_node()
    assert bag_state(bag) == "complete"
    assert recover(bag).recovered == {}


def test_console_recorder_drains_and_closes_on_sigterm(ros_context, executor, tmp_path):
    exe = Path(get_package_prefix("slip_recording")) / "lib" / "slip_recording" / "recorder"
    bag = tmp_path / "bag"
    proc = subprocess.Popen([str(exe), "--ros-args", "-p", f"output:={bag}", "-p", "robots:=0",
                             "-p", "stats_period:=0.0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        # the six global topics (robots = 0), so the recorder reports READY as in a fleet: only
        # then does it know the publishers (matched on its side, not just on the writer's)
        fleet = FakeFleet(ros_context, executor, names={n for n, *_ in TOPICS[:6]})
        assert spin_until(executor, lambda: fleet.ready_acks > 0, 30.0), "recorder never reported READY"
        # The recorder is stopped during the burst, as a loaded machine may stall it: then every
        # event waits in the writer's history (depth 1000 > n) and must be drained after SIGTERM,
        # not dropped. (With depth 1 a stalled recorder got 512 of the 900; a CI run lost 212.)
        proc.send_signal(signal.SIGSTOP)
        n = 900
        for i in range(n):
            fleet.publish("/world/events", String(data=str(i)))
        proc.send_signal(signal.SIGCONT)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert bag_state(bag) == "complete", out
    with AnyReader([bag], default_typestore=fleet_typestore()) as reader:
        conn = next(c for c in reader.connections if c.topic == "/world/events")
        assert conn.msgcount == n, out
        data = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(connections=[conn])]
    assert data == [str(i) for i in range(n)]
