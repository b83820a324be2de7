"""The Foxglove WebSocket server of the viewer (foxglove-sdk; pure: no rclpy).

One channel per `slip_view.channels.ChannelSpec`, on a context of its own. The SDK serves each
client from its own queue (``backlog`` messages; when a client reads too slowly its oldest data
messages are dropped), so logging never waits for a client. Messages go out only on channels a
client subscribes to. A latched channel keeps its last message and sends it again when a client
subscribes later (from `flush_subscriptions`, called on the node's timer: the SDK's callbacks run
on its own threads). What a client sends that breaks the protocol (garbage, an unknown channel,
an abrupt disconnect) the SDK answers as the protocol says (a status message, or dropping that
connection); the other clients are served on.
"""
from __future__ import annotations

import threading
from typing import Any

from foxglove.websocket import ServerListener

from slip_view.channels import JSON, ChannelSpec

SERVER_NAME = "slip-fleet"


class _Listener(ServerListener):
    """Notes subscriptions for the node's thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscribed: list[int] = []
        self.subscriptions = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscribed.append(int(channel.id))
            self.subscriptions += 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscriptions -= 1


class ViewerServer:
    """The server of a list of channels; the SDK raises its own error when the address cannot be bound."""

    def __init__(self, specs: list[ChannelSpec], *, host: str, port: int, backlog: int = 1024) -> None:
        import foxglove
        from foxglove import Channel, Schema
        from foxglove.websocket import Capability

        self.context = foxglove.Context()
        self.listener = _Listener()
        self.specs = {s.topic: s for s in specs}
        self.channels: dict[str, Any] = {}
        for s in specs:
            schema = Schema(name=s.schema_name, encoding=s.schema_encoding, data=s.schema.encode())
            self.channels[s.topic] = Channel(s.topic, schema=schema, message_encoding=s.message_encoding,
                                             context=self.context)
        self._by_id = {ch.id(): topic for topic, ch in self.channels.items()}
        self._last: dict[str, tuple[bytes, int]] = {}
        self.logged = 0
        self.server = foxglove.start_server(name=SERVER_NAME, host=host, port=int(port),
                                            capabilities=[Capability.Time], server_listener=self.listener,
                                            context=self.context, message_backlog_size=int(backlog))
        self.host = host
        self.port = int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def wanted(self, topic: str) -> bool:
        """A client subscribes to the topic's channel."""
        return bool(self.channels[topic].has_sinks())

    def log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """One message on a channel (CDR bytes, or JSON text for a JSON channel), stamped in sim time."""
        if self.specs[topic].latched:
            self._last[topic] = (data, log_time_ns)
        channel = self.channels[topic]
        if channel.has_sinks():
            channel.log(data, log_time=int(log_time_ns))
            self.logged += 1

    def log_json(self, topic: str, value: Any, log_time_ns: int) -> None:
        import json
        assert self.specs[topic].message_encoding == JSON
        self.log(topic, json.dumps(value, sort_keys=True).encode(), log_time_ns)

    def flush_subscriptions(self) -> None:
        """Send the last message of each latched channel a client subscribed to since the last call."""
        with self.listener.lock:
            ids, self.listener.subscribed = self.listener.subscribed, []
        for topic in dict.fromkeys(self._by_id[i] for i in ids if i in self._by_id):
            if topic in self._last:
                data, stamp = self._last[topic]
                self.channels[topic].log(data, log_time=int(stamp))

    def broadcast_time(self, ns: int) -> None:
        self.server.broadcast_time(int(ns))

    def stop(self) -> None:
        self.server.stop()
