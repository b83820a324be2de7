"""Parameters of the recorder node, declared once (pure: no rclpy).

The node declares RECORDER_PARAMS (slip_common.ros_util.declare_parameters); the fleet
configuration (slip_bringup.config_schema) and docs/parameters.md read the same list.
"""
from __future__ import annotations

from typing import Any

from slip_common.params import DERIVED, Param, at_least, non_negative, one_of, positive


def _nonempty(v: Any) -> str | None:
    return None if str(v).strip() else "must name the bag directory to create"


RECORDER_PARAMS: tuple[Param, ...] = (
    Param("output", "", "Bag directory to create (rosbag2 layout, MCAP storage; the fleet: RUN/bag)", _nonempty,
          DERIVED),
    Param("robots", 5, "Robots whose /robot_<i>/ topics are recorded (count)", at_least(0), "robots"),
    Param("overwrite", True, "Replace an existing bag at output (a fleet run rewrites its run directory); "
          "false: refuse to start", None, DERIVED),
    Param("split_duration", 120.0, "Start a new MCAP file every this much bag (sim) time; 0 = one file (s)",
          non_negative, "recorder.split_duration"),
    Param("flush_period", 1.0, "Wall time between flushes of the open file to disk; bounds what a SIGKILL "
          "loses (s)", positive, "recorder.flush_period"),
    Param("compression", "zstd", "MCAP chunk compression: zstd, lz4 or none", one_of("zstd", "lz4", "none"),
          "recorder.compression"),
    Param("stamps", "header", "Bag stamps: header = header stamp of Header-first messages, else the sim clock "
          "at receipt; receive = sim clock at receipt for all", one_of("header", "receive"), "recorder.stamps"),
    Param("max_batch", 1000, "Messages taken from one subscription per wake-up before the others get their "
          "turn (count)", at_least(1), "recorder.max_batch"),
    Param("reliable_depth", 10000, "Queue depth of subscriptions to reliable topics (count)", at_least(1),
          "recorder.reliable_depth"),
    Param("best_effort_depth", 1000, "Queue depth of subscriptions to best-effort sensor topics (count)",
          at_least(1), "recorder.best_effort_depth"),
    Param("require_publishers", True, "Report READY only once every fleet topic has a publisher; false: as "
          "soon as the subscriptions exist", None, DERIVED),
    # the fleet stops every process at once and sends SIGTERM 5 s after SIGINT: a 1 s quiet window
    # lets the last messages of dying nodes (the world's "finished") arrive on a loaded machine, 4 s
    # bounds the drain below that grace
    Param("drain_quiet", 1.0, "On SIGINT/SIGTERM, stop once no message came for this long (s)", positive,
          "recorder.drain_quiet"),
    Param("drain_timeout", 4.0, "On SIGINT/SIGTERM, stop after at most this long (s)", positive,
          "recorder.drain_timeout"),
    Param("stats_period", 10.0, "Wall time between progress log lines, 0 = none (s)", non_negative,
          "recorder.stats_period"),
)
