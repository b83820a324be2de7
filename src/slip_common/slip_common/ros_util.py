"""ROS-side helpers shared by every node of the fleet (this module imports rclpy; the cores never do).

- QoS profiles (house style: sensor topics use sensor-data QoS; estimates and maps reliable +
  transient local);
- declaring the parameters of slip_common.params specs on a node, with a one-line failure;
- the lockstep READY handshake;
- `run_node`, the main() idiom of ros2/examples.
"""
from __future__ import annotations

import faulthandler
import math
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Sequence

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from slip_common.params import Param, ParameterValidationError, coerce
from slip_common.topics import CLOCK, LOCKSTEP_ACK, LOCKSTEP_TICK, Topic

SENSOR_QOS = qos_profile_sensor_data
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
ESTIMATE_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Lockstep acks, commands and ring messages: reliable, deep enough never to overwrite in lockstep.
RELIABLE_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# the world's JSON events: every one kept for late joiners (a split fleet's parts, the CLI)
EVENTS_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_PROFILES = {"sensor": SENSOR_QOS, "reliable": RELIABLE_QOS, "latched": LATCHED_QOS,
                "estimate": ESTIMATE_QOS, "clock": CLOCK_QOS, "events": EVENTS_QOS}

# /lockstep/tick goes out every lockstep step, for the simulators (and the recorder); /clock,
# which every use_sim_time node's time source takes, only every world.clock_period (world_node
# says why). Names, types and QoS kinds of every topic: slip_common.topics.
LOCKSTEP_ACK_TOPIC = LOCKSTEP_ACK.name
LOCKSTEP_TICK_TOPIC = LOCKSTEP_TICK.name
CLOCK_TOPIC = CLOCK.name
WHEEL_JOINTS = ("left_sprocket_joint", "right_sprocket_joint")


def qos_for(topic: Topic) -> QoSProfile:
    """The QoS profile of a topic of the table (slip_common.topics)."""
    return QOS_PROFILES[topic.qos]


def declare_parameters(node: Node, specs: Sequence[Param]) -> dict[str, Any]:
    """Declare every parameter with its description and default, validate, return the values.

    A wrong type or a failed check stops the node with one line (ParameterValidationError).
    """
    values: dict[str, Any] = {}
    for spec in specs:
        descriptor = ParameterDescriptor(description=spec.description)
        value = node.declare_parameter(spec.name, spec.default, descriptor).value
        try:
            values[spec.name] = coerce(spec, value)
        except ParameterValidationError as exc:
            raise ParameterValidationError(
                f"{node.get_fully_qualified_name()}: parameter '{spec.name}' {exc}") from None
    return values


# ---- time ----------------------------------------------------------------------------------------

def to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def from_ns(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def ns_to_s(ns: int) -> float:
    return ns * 1e-9


def s_to_ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def all_finite(*values: float) -> bool:
    """True when every value is a finite number (scalars checked in plain floats: a per-step call)."""
    try:
        return all(math.isfinite(v) for v in values)
    except TypeError:       # arrays among the values
        return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


# ---- main() idiom --------------------------------------------------------------------------------

EXECUTOR_ENV = "SLIP_EXECUTOR"
EXECUTORS = ("events", "single")


def make_executor(context=None):
    """The executor every node process spins: rclpy's EventsExecutor unless $SLIP_EXECUTOR says
    'single' (rclpy's SingleThreadedExecutor, for comparison or debugging).

    Why events: SingleThreadedExecutor rebuilds its wait set in Python at every wake-up and walks
    every entity of the node (parameter and type-description services included); measured here,
    a ping-pong of std_msgs/Int64 between two processes cost the pinging process 0.25-0.31 ms of
    CPU per round trip with it and 0.073 ms with the EventsExecutor.
    """
    kind = os.environ.get(EXECUTOR_ENV, "events") or "events"
    if kind not in EXECUTORS:
        raise ParameterValidationError(f"${EXECUTOR_ENV} = {kind!r} must be one of {', '.join(EXECUTORS)}")
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin(executor, context=None) -> None:
    """Spin until the context shuts down (Ctrl-C, SIGTERM, rclpy.shutdown).

    A loop of spin_once, not executor.spin(): the EventsExecutor of rclpy 7.1.6 (the Jazzy
    wheels) busy-loops in spin() and spin_until_future_complete() without ever running a
    callback, while spin_once() works (checked here with a bare timer).
    """
    context = context or rclpy.get_default_context()
    while context.ok():
        executor.spin_once(timeout_sec=1.0)


# Once a node is told to stop, rclpy's shutdown (node, executor, context: Fast DDS destructors) may
# take this long before the process ends without it. Fast DDS 2.14 has been seen to block for good in
# a DataWriter's destructor; everything the node owes (its messages, a closed bag) is done by then.
SHUTDOWN_BOUND = 4.0     # s, below the orchestrator's grace before it escalates (slip_bringup.runtime)
WATCHDOG_SIGNAL = signal.SIGALRM   # what ends a process its shutdown watchdog ended


class StopWatchdog:
    """Ends this process ``bound`` wall seconds after it was told to stop, whatever blocks.

    Armed once, by whichever comes first: the context shutting down (Ctrl-C and SIGTERM through
    rclpy's handlers, rclpy.shutdown), seen by a thread that polls it, or ``arm()`` (run_node's
    finally, on any way out of the spin). Armed, it leaves the ending to the kernel and to
    faulthandler's C thread, neither of which needs Python's interpreter lock: a destructor that
    blocks in C++ while holding it (where a Python timer would never run again) is ended as well.
    faulthandler writes every thread's stack to stderr (the node's log) just before, to show
    where it blocked; then SIGALRM, left at its default action, ends the process.
    """

    POLL = 0.1   # s between looks at the context

    def __init__(self, context, bound: float = SHUTDOWN_BOUND) -> None:
        self.context, self.bound = context, bound
        self._lock = threading.Lock()
        self.armed = False
        # the default action (terminate) is what ends the process; set from the main thread
        signal.signal(WATCHDOG_SIGNAL, signal.SIG_DFL)
        threading.Thread(target=self._watch, name="stop-watchdog", daemon=True).start()

    def _watch(self) -> None:
        while self.context.ok() and not self.armed:
            time.sleep(self.POLL)
        self.arm()

    def arm(self) -> None:
        with self._lock:
            if self.armed:
                return
            self.armed = True
        faulthandler.dump_traceback_later(max(self.bound - 0.1, 0.05), exit=False)
        signal.setitimer(signal.ITIMER_REAL, self.bound)


def run_node(factory: Callable[..., Node], args: list[str] | None = None) -> int:
    """Spin one node: the try/spin/except/finally idiom of ros2/examples.

    A ParameterValidationError stops the node with its one-line reason and exit code 2. The end of
    the process is bounded (StopWatchdog): a node whose shutdown blocks is ended by SIGALRM
    SHUTDOWN_BOUND seconds after it was told to stop.
    """
    rclpy.init(args=args)
    watchdog = StopWatchdog(rclpy.get_default_context())
    node = None
    executor = None
    status = 0
    try:
        node = factory()
        executor = make_executor()
        executor.add_node(node)
        spin(executor)
    except ParameterValidationError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        watchdog.arm()
        if executor is not None and node is not None:
            executor.remove_node(node)
        if node is not None:
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
    return status


def parameter_overrides(values: dict[str, Any]) -> list[Parameter]:
    """Parameters for Node(parameter_overrides=...) when nodes are built in-process (tests, benches)."""
    return [Parameter(name, value=value) for name, value in values.items()]
