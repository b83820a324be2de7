"""The viewer's address: ``--view [HOST:]PORT`` of fleet.py and play.py (pure: no rclpy)."""
from __future__ import annotations

import socket
from pathlib import Path

from slip_common.share import share_path
from slip_view.params import DEFAULT_HOST, DEFAULT_PORT

DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
VIEW_HELP = (f"serve the fleet to the Foxglove app on ws://HOST:PORT (default {DEFAULT_ADDRESS}: this host only; "
             "a HOST such as 0.0.0.0 serves every client that can reach it, so give one only on purpose); "
             "docs/viewer.md")


def parse_view(text: str) -> tuple[str, int]:
    """``PORT`` or ``HOST:PORT`` (``[v6]:PORT``) -> (host, port); ValueError with one line when malformed."""
    host, sep, port_text = str(text).strip().rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"--view {text!r}: the port must be a number ([HOST:]PORT, e.g. {DEFAULT_ADDRESS})") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"--view {text!r}: the port must be in 1..65535")
    if any(c.isspace() or c == "/" for c in host):
        raise ValueError(f"--view {text!r}: {host!r} is not a host name or an IP address")
    return host, port


def check_free(host: str, port: int) -> None:
    """ValueError naming the address when it cannot be bound (in use, or no such local address), so a
    run refuses before any process starts."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ValueError(f"--view {host}:{port}: cannot resolve {host!r} ({exc.strerror})") from None
    family, _, _, _, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as exc:
            raise ValueError(f"--view {host}:{port}: cannot listen there ({exc.strerror}); choose another port "
                             f"with --view [HOST:]PORT") from None


def layout_path() -> Path:
    """The shipped Foxglove layout: share/slip_view/layouts/fleet.json."""
    return share_path("slip_view", "layouts", "fleet.json")


def how_to_connect(host: str, port: int) -> str:
    """The line fleet.py and play.py print when they start a viewer."""
    shown = "localhost" if host in ("127.0.0.1", "::1", "localhost") else host
    return (f"viewer: Foxglove WebSocket on ws://{shown}:{port} (Foxglove app: Open connection > Foxglove "
            f"WebSocket; layout: {layout_path()})")
