"""Shared fixtures for the in-process ROS tests: a private rclpy context per test."""
from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402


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
