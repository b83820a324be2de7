"""tools/ros2/ros2_lite (the `ros2` command of the wheel install) against in-process publishers on
this run's private domain: ros2cli's output formats of topic list/info/echo/hz, node list and
bag info; pkg list/executables and run."""
from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy  # noqa: F401  (fails loudly when the ROS environment is missing)
import yaml
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from slip_msgs.msg import StepAck  # noqa: E402
from slip_recording.bag_writer import BagWriter, TopicSpec, make_qos  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("ros2_lite", ROOT / "tools" / "ros2" / "ros2_lite.py")
ros2_lite = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ros2_lite)

RATE_HZ = 50.0


@pytest.fixture
def talker(ros_context, executor):
    """/robot_0/cli_talker: ground_truth (reliable, 50 Hz), encoders (sensor QoS), acks, a latched path."""
    node = Node("cli_talker", namespace="/robot_0", context=ros_context)
    executor.add_node(node)
    truth = node.create_publisher(Odometry, "ground_truth",
                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    enc = node.create_publisher(JointState, "encoders", qos_profile_sensor_data)
    ack = node.create_publisher(StepAck, "/lockstep/ack", 10)
    latched = node.create_publisher(PathMsg, "/world/reference_path",
                                    QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    path = PathMsg()
    path.header.frame_id = "map"
    latched.publish(path)

    def tick() -> None:
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = "map", "robot_0/base_link"
        msg.pose.pose.position.x, msg.pose.pose.orientation.w = 1.25, 1.0
        truth.publish(msg)
        enc.publish(JointState(name=["left_sprocket_joint", "right_sprocket_joint"], velocity=[0.5, -0.5]))
        ack.publish(StepAck(kind=StepAck.STEP, robot=3, node="simulator", model_round=7))

    node.create_timer(1.0 / RATE_HZ, tick)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)],
                              daemon=True)
    thread.start()
    try:
        yield node
    finally:
        stop.set()
        thread.join(timeout=5)


# every call is a new participant that has to discover the talker; a loaded CI machine can take
# longer than the tool's default wait (discovery returns as soon as the graph is stable)
SPIN = ("--spin-time", "15")


def run(capsys, *argv: str) -> tuple[int | str, str, str]:
    rc = ros2_lite.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_topic_list_types_and_node_list(talker, capsys):
    rc, out, _ = run(capsys, "topic", "list", "-t", *SPIN)
    assert rc == 0
    lines = out.splitlines()
    for line in ["/lockstep/ack [slip_msgs/msg/StepAck]", "/robot_0/encoders [sensor_msgs/msg/JointState]",
                 "/robot_0/ground_truth [nav_msgs/msg/Odometry]", "/world/reference_path [nav_msgs/msg/Path]",
                 "/rosout [rcl_interfaces/msg/Log]"]:
        assert line in lines
    assert lines == sorted(lines)
    assert all(re.fullmatch(r"/\S+ \[[\w/, ]+\]", line) for line in lines), lines
    rc, out, _ = run(capsys, "node", "list", *SPIN)
    assert rc == 0 and "/robot_0/cli_talker" in out.splitlines()
    assert "_ros2cli" not in out                         # the tool's own node is hidden


def test_topic_info_verbose(talker, capsys):
    rc, out, _ = run(capsys, "topic", "info", "/robot_0/ground_truth", "-v", *SPIN)
    assert rc == 0
    hash_ = str(talker.get_publishers_info_by_topic("/robot_0/ground_truth")[0].topic_type_hash)
    assert out.startswith("Type: nav_msgs/msg/Odometry\n\nPublisher count: 1\n\n"
                          "Node name: cli_talker\nNode namespace: /robot_0\nTopic type: nav_msgs/msg/Odometry\n"
                          f"Topic type hash: {hash_}\nEndpoint type: PUBLISHER\nGID: "), out
    assert "QoS profile:\n  Reliability: RELIABLE\n" in out
    assert "  Durability: VOLATILE\n" in out
    assert out.rstrip("\n").endswith("Subscription count: 0")
    rc, _, _ = run(capsys, "topic", "info", "/nope", "--spin-time", "0.5")
    assert rc == "Unknown topic '/nope'"           # ros2cli prints it on stderr and exits 1


def test_topic_echo_once_prints_message_yaml(talker, capsys):
    def echo(*argv: str) -> str:
        rc, out, err = run(capsys, "topic", "echo", *argv, "--once", *SPIN)
        assert rc == 0, (argv, rc, out, err)
        return out

    out = echo("/robot_0/ground_truth")
    assert out.endswith("\n---\n")
    doc = yaml.safe_load(out[:-len("---\n")])
    assert list(doc) == ["header", "child_frame_id", "pose", "twist"]       # .msg field order
    assert doc["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "map"}
    assert doc["child_frame_id"] == "robot_0/base_link"
    assert doc["pose"]["pose"]["position"] == {"x": 1.25, "y": 0.0, "z": 0.0}
    assert doc["pose"]["covariance"] == [0.0] * 36
    assert "  pose:\n    position:\n      x: 1.25\n" in out                   # block style, 2-space indent
    out = echo("/robot_0/ground_truth", "--field", "pose.pose.position")
    assert out == "x: 1.25\ny: 0.0\nz: 0.0\n---\n"
    out = echo("/lockstep/ack")
    assert out == "kind: 1\nstamp:\n  sec: 0\n  nanosec: 0\nrobot: 3\nnode: simulator\nmodel_round: 7\n---\n"
    out = echo("/robot_0/encoders", "--field", "velocity")
    assert out == "array('d', [0.5, -0.5])\n---\n"        # a non-message field is print()ed, as ros2cli does
    out = echo("/world/reference_path")    # latched: QoS adapts
    assert yaml.safe_load(out[:-4])["header"]["frame_id"] == "map"


class FakeClock:
    """A clock whose now() the test sets (ros2_lite.TopicHz reads only now().nanoseconds)."""

    def __init__(self) -> None:
        self.ns = 0

    def now(self):
        return type("T", (), {"nanoseconds": self.ns})()


def test_topic_hz_arithmetic_and_print_schedule(capsys):
    """ros2cli's ROSTopicHz: mean/min/max/std of the receive intervals over the window, printed
    at most once per second of receptions; time reset (a zero stamp) clears the window."""
    clock = FakeClock()
    hz = ros2_lite.TopicHz(clock, window_size=4)
    intervals = [20e6, 30e6, 20e6, 30e6, 20e6, 40e6]      # ns, after a first message at 1 s
    clock.ns = 1_000_000_000
    hz.callback(None)
    for dt in intervals:
        clock.ns += int(dt)
        hz.callback(None)
    assert hz.times == [int(dt) for dt in intervals[-4:]]          # the window
    assert hz.get_hz() is None                     # the first call only marks the print time
    assert hz.get_hz() is None                     # < 1 s of receptions since
    for _ in range(40):
        clock.ns += 25_000_000
        hz.callback(None)
    rate, lo, hi, std, n = hz.get_hz()
    assert (n, lo, hi, std) == (4, 25_000_000, 25_000_000, 0.0) and rate * 1e9 == pytest.approx(40.0)
    clock.ns = 0
    hz.callback(None)
    assert hz.times == [] and "time has reset" in capsys.readouterr().out


def test_topic_hz_prints_average_rate(talker, capsys):
    rc, out, _ = run(capsys, "topic", "hz", "/robot_0/ground_truth", "--timeout", "2.6", *SPIN)
    assert rc == 0
    blocks = re.findall(r"average rate: (\d+\.\d{3})\n\tmin: (\d+\.\d{3})s max: (\d+\.\d{3})s "
                        r"std dev: \d+\.\d{5}s window: (\d+)\n", out)
    assert blocks, out
    # the talker's timer rate depends on the machine's load, so the rate is checked against the
    # intervals the tool itself printed (the arithmetic is checked exactly above)
    # (printed to 1 ms and 0.001 Hz: the bounds allow for that rounding)
    for rate, lo, hi, window in blocks:
        rate, lo, hi = float(rate), float(lo), float(hi)
        assert int(window) >= 1 and lo <= hi
        assert 1.0 / (hi + 5e-4) - 1e-3 <= rate
        assert lo <= 5e-4 or rate <= 1.0 / (lo - 5e-4) + 1e-3


def test_bag_info_format(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("TZ", "UTC")
    time.tzset()
    bag = tmp_path / "bag"
    with BagWriter(bag, [TopicSpec("/robot_0/events", "std_msgs/msg/String", (make_qos("reliable"),)),
                         TopicSpec("/clock", "rosgraph_msgs/msg/Clock", (make_qos("reliable", depth=100),))],
                   split_duration_ns=0) as writer:
        string_cdr = bytes([0, 1, 0, 0, 3, 0, 0, 0, ord("h"), ord("i"), 0, 0])
        for k in range(3):
            writer.write("/robot_0/events", 1_500_000_000 + k * 750_000_000, string_cdr)
    size = sum(p.stat().st_size for p in bag.iterdir())
    rc, out, err = run(capsys, "bag", "info", str(bag))
    assert rc == 0 and not err
    unit = "KiB" if size >= 1024 else "B"
    shown = f"{size / 1024:.1f} KiB" if unit == "KiB" else f"{size} B"
    assert out == (
        "\n"
        "Files:             bag_0.mcap\n"
        f"Bag size:          {shown}\n"
        "Storage id:        mcap\n"
        "ROS Distro:        jazzy\n"
        "Duration:          1.500000000s\n"
        "Start:             Jan  1 1970 00:00:01.500000000 (1.500000000)\n"
        "End:               Jan  1 1970 00:00:03.000000000 (3.000000000)\n"
        "Messages:          3\n"
        "Topic information: Topic: /clock | Type: rosgraph_msgs/msg/Clock | Count: 0 | Serialization Format: cdr\n"
        "                   Topic: /robot_0/events | Type: std_msgs/msg/String | Count: 3 | Serialization Format: cdr\n"
        "Service:           0\n"
        "Service information: \n")
    rc = ros2_lite.main(["bag", "info", str(tmp_path / "missing")])
    assert isinstance(rc, str) and "metadata" in rc


def test_pkg_executables_and_run_start_an_installed_entry_point(capsys):
    rc, out, _ = run(capsys, "pkg", "executables", "slip_bringup")
    assert rc == 0 and "slip_bringup fleet" in out.splitlines()
    rc, out, _ = run(capsys, "pkg", "list")
    assert rc == 0 and {"slip_bringup", "slip_msgs", "std_msgs"} <= set(out.split())
    assert ros2_lite.main(["run", "no_such_package", "fleet"]) == "Package not found"
    assert ros2_lite.main(["run", "slip_bringup", "no_such_executable"]) == "No executable found"
    # run replaces its process with the executable, so it runs in a child here
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "ros2" / "ros2"), "run", "slip_bringup", "fleet",
                           "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--robots" in done.stdout and "--config" in done.stdout
