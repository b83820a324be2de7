"""Shared fixtures for the in-process ROS tests: a private rclpy context per test, and waits on
conditions (never on time) that say what they waited for when they give up."""
from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Callable, Iterator

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg


@pytest.fixture
def ros_context() -> Iterator[Context]:
    """A fresh, initialised rclpy context, shut down even when the test fails."""
    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def executor(ros_context: Context) -> Iterator[SingleThreadedExecutor]:
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown()


def spin_until(executor: SingleThreadedExecutor, condition: Callable[[], bool],
               timeout: float = 10.0) -> bool:
    """Spin until condition() holds or timeout (wall seconds) passes; returns condition()."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return condition()


def record_messages(fleet, msg_type, name: str, robots=None) -> dict[int, list]:
    """Every message of /robot_<r>/<name> an in-process fleet publishes, per robot, from now on."""
    out: dict[int, list] = {r: [] for r in (fleet.plan.robots if robots is None else robots)}
    for r in out:
        fleet.world.create_subscription(msg_type, f"/robot_{r}/{name}", lambda m, r=r: out[r].append(m), 1000)
    return out


def capture_update_snapshots(fleet) -> dict[int, dict[int, dict]]:
    """update -> robot -> patch -> (X, Y): the samples each estimator pools when an update starts
    (the inputs of the centralised fit the consensus result is checked against)."""
    snapshots: dict[int, dict[int, dict]] = {}
    for r in fleet.plan.robots:
        est = fleet.nodes[(r, "estimator")]
        start = est._start_update

        def spy(t_ns, est=est, start=start, r=r):
            start(t_ns)
            snapshots.setdefault(est.update, {})[r] = {k: (X.copy(), Y.copy()) for k, (X, Y, _) in
                                                       est.snapshot.items()}
        est._start_update = spy
    return snapshots


def free_port() -> int:
    """A TCP port of localhost that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """Whether something accepts TCP connections on localhost:port."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_until(condition: Callable[[], bool], timeout: float, what: str, poll: float = 0.1) -> None:
    """Poll condition() (no ROS spinning: processes, files) until it holds; after timeout wall
    seconds fail with what was waited for."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up after {timeout:g} s waiting for {what}")
        time.sleep(poll)


class ClockWatcher:
    """Follows /clock on this process's ROS domain (its own rclpy context), so a test of a fleet
    in other processes can wait for sim time to pass instead of sleeping a wall time."""

    def __init__(self) -> None:
        from slip_common.ros_util import CLOCK_QOS
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node("test_clock_watcher", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sim_ns = 0
        self.node.create_subscription(ClockMsg, "/clock", self._on_clock, CLOCK_QOS)

    def _on_clock(self, msg: ClockMsg) -> None:
        self.sim_ns = max(self.sim_ns, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def wait_sim_time(self, seconds: float, proc: subprocess.Popen, timeout: float = 300.0) -> None:
        """Until the fleet's clock reaches `seconds` of sim time; fails if proc exits first."""
        deadline = time.monotonic() + timeout
        while self.sim_ns < seconds * 1e9:
            if proc.poll() is not None:
                raise AssertionError(f"the fleet exited (code {proc.returncode}) at sim time "
                                     f"{self.sim_ns * 1e-9:.2f} s, before {seconds:g} s")
            if time.monotonic() > deadline:
                raise AssertionError(f"gave up after {timeout:g} s waiting for sim time {seconds:g} s "
                                     f"(clock at {self.sim_ns * 1e-9:.2f} s)")
            self.executor.spin_once(timeout_sec=0.1)

    def wait_for_topics(self, wanted: set[str], proc: subprocess.Popen, timeout: float = 120.0) -> set[str]:
        """Until every topic of `wanted` is on the graph; returns the topics seen."""
        deadline = time.monotonic() + timeout
        while True:
            topics = {name for name, _ in self.node.get_topic_names_and_types()}
            if wanted <= topics:
                return topics
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"gave up waiting for topics {sorted(wanted - topics)} "
                                     f"({'the fleet exited' if proc.poll() is not None else f'{timeout:g} s'})")
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self.context.try_shutdown()


@pytest.fixture
def clock_watcher() -> Iterator[ClockWatcher]:
    watcher = ClockWatcher()
    try:
        yield watcher
    finally:
        watcher.close()
