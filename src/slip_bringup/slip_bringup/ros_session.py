"""The orchestrator's own rclpy session: init with its own signal handling, and release.

fleet.py watches the run with one rclpy node of its own (the monitor, or a part's watcher); both
the whole fleet (``runtime``) and a part of it (``part_run``) start and end that session here.
"""
from __future__ import annotations

import signal
import sys
import threading

# s the orchestrator's own ROS shutdown may take before it goes on without it (as a node's:
# slip_common.ros_util.SHUTDOWN_BOUND; Fast DDS has been seen to block for good in a destructor)
OWN_SHUTDOWN_BOUND = 4.0
_hung: list[threading.Thread] = []


def init_ros_catching_signals() -> tuple[list[int], dict]:
    """rclpy.init for fleet.py's own watching node, with SIGINT / SIGTERM appended to the returned
    list (the caller's loop checks it) and the previous handlers, for ``release_ros``.

    A KeyboardInterrupt raised inside rclpy's C++ take_message surfaced as "RuntimeError: Unable to
    convert call argument" (exit 1, traceback) instead of a clean stop, so rclpy's own handlers are
    off in this process.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop_signal: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: stop_signal.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    return stop_signal, previous


def release_ros(executor, node, previous: dict, bound: float = OWN_SHUTDOWN_BOUND) -> bool:
    """Undo init_ros_catching_signals: drop the watching node, shut rclpy down, restore the handlers.

    The shutdown runs in a thread given ``bound`` wall seconds: when it does not return, this says
    so and goes on (the run's results still get written); ``shutdown_hung()`` then tells the caller
    to end the process with os._exit. Returns whether the shutdown finished."""
    import rclpy

    def shutdown() -> None:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()

    worker = threading.Thread(target=shutdown, name="ros-shutdown", daemon=True)
    worker.start()
    worker.join(bound)
    for sig, handler in previous.items():
        signal.signal(sig, handler)
    if worker.is_alive():
        _hung.append(worker)
        print(f"fleet: its own ROS shutdown did not finish within {bound:g} s; going on without it",
              file=sys.stderr, flush=True)
        return False
    return True


def shutdown_hung() -> bool:
    """A release_ros of this process did not finish: end it with os._exit, not a normal exit (which
    would wait on the blocked shutdown)."""
    return any(t.is_alive() for t in _hung)
