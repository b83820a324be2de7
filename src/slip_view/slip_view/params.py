"""Parameters of the viewer node, declared once (pure: no rclpy).

The node declares VIEWER_PARAMS (slip_common.ros_util.declare_parameters); the fleet configuration
(slip_bringup.config_schema) and docs/parameters.md read the same list. ``fleet.py --view
[HOST:]PORT`` sets host and port; play.py --view sets robots and the terrain from the bag's run.
"""
from __future__ import annotations

from typing import Any

from slip_common.params import DERIVED, Param, at_least, finite_array, in_range, positive
from slip_common.shared_params import TERRAIN_PARAMS

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def _host(v: Any) -> str | None:
    text = str(v)
    ok = bool(text) and not any(c.isspace() or c == "/" for c in text)
    return None if ok else "must be a host name or an IP address (127.0.0.1: this host only; 0.0.0.0: every interface)"


VIEWER_PARAMS: tuple[Param, ...] = (
    Param("host", DEFAULT_HOST, "Address the Foxglove WebSocket server binds to: 127.0.0.1 serves this host only, "
          "0.0.0.0 (or an interface's address) every client that reaches it, the user's explicit choice",
          _host, DERIVED),
    Param("port", DEFAULT_PORT, "TCP port of the Foxglove WebSocket server; 0 = a free port, named in the log "
          "(port)", in_range(0, 65535), DERIVED),
    Param("robots", 5, "Robots whose /robot_<i>/ topics are served (count)", at_least(0), "robots"),
    Param("scene_period", 0.5, "Wall time between updates of the robots' scene and the ring's state (s)", positive),
    Param("backlog", 1024, "Messages queued for a client before its oldest are dropped: a slow client loses "
          "messages, the fleet never waits for it (count)", at_least(16)),
    Param("slip_map", True, "Draw the learned slip map (needs the run's terrain parameters; play.py sets false "
          "when the bag's run directory has none)", None, DERIVED),
    Param("turn", [4.4, 7.6], "Wheel speeds (wheel_l, wheel_r) at which the learned slip map is drawn: the loop's "
          "left turn (rad/s)", finite_array(2)),
    Param("map_cell", 0.25, "Cell side of the grid a position-aware slip map is drawn on (m)", positive),
    *TERRAIN_PARAMS,
)
