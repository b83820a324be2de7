"""The orchestrator's own rclpy session: init with its own signal handling, and release.

fleet.py watches the run with one rclpy node of its own (the monitor, or a part's watcher); both
the whole fleet (``runtime``) and a part of it (``part_run``) start and end that session here.
"""
from __future__ import annotations

import signal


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


def release_ros(executor, node, previous: dict) -> None:
    """Undo init_ros_catching_signals: drop the watching node, shut rclpy down, restore the handlers."""
    import rclpy

    executor.remove_node(node)
    node.destroy_node()
    rclpy.try_shutdown()
    for sig, handler in previous.items():
        signal.signal(sig, handler)
