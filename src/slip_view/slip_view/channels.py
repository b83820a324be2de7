"""The channels the viewer serves to the Foxglove app (pure: no rclpy).

Every topic of the fleet's table (slip_common.topics) for a fleet of n robots, as it is: schema
encoding ``ros2msg`` with the full message definition from the workspace's type store (what
``ros2 bag record`` stores, so the Foxglove app decodes the fleet's own messages too), message
encoding ``cdr``, the bytes the publishers sent. Beside them, what no topic carries in a form the
app shows (slip_view.scene, slip_view.ring):

- ``/view/slip_map`` (visualization_msgs/MarkerArray, CDR): the fleet's learned slip map at a fixed
  turn, one panel per output (beta_l, beta_r, alpha) beside the terrain;
- ``/view/robots`` (visualization_msgs/MarkerArray, CDR): every robot at its true pose, labelled with
  its model and round, the robot that holds the ring token marked;
- ``/view/ring`` (JSON, a JSON schema): the ring's state, who holds the token and each robot's update.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

from slip_common.topics import (
    CLOCK,
    CONSENSUS_STATUS,
    FLEET_TOPICS,
    GROUND_TRUTH,
    RING_INBOX,
    ROBOT_TOPICS,
    TRACKING_STATUS,
    Topic,
)

ROS2MSG, CDR = "ros2msg", "cdr"
JSONSCHEMA, JSON = "jsonschema", "json"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
SLIP_MAP_TOPIC = "/view/slip_map"
ROBOTS_TOPIC = "/view/robots"
RING_TOPIC = "/view/ring"
RING_SCHEMA_NAME = "slip_view/RingState"
LATCHED_KINDS = ("latched", "estimate", "events")     # QoS kinds whose last message a late reader needs


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema_encoding: str
    schema: str              # the message definition (ros2msg) or the JSON schema (jsonschema)
    message_encoding: str
    latched: bool            # its last message is sent again to a client that subscribes later
    source: Topic | None = None    # the fleet topic it carries, None for the viewer's own


def message_definition(msg_type: str) -> str:
    """The full ROS 2 message definition of a type (its own fields, then every type it uses after
    a line of '=' and ``MSG: pkg/msg/Name``), from the workspace's type store."""
    from slip_common.typestore import fleet_typestore
    text, _ = fleet_typestore().generate_msgdef(msg_type, ros_version=2)
    return text


def topic_channels(robots: int) -> list[ChannelSpec]:
    """A channel per topic of the table for a fleet of ``robots`` robots, in the table's order."""
    if robots < 0:
        raise ValueError(f"robots must be >= 0, got {robots}")
    definitions: dict[str, str] = {}
    out = []
    topics = [(t, t.name) for t in FLEET_TOPICS] + [(t, t.of_robot(r)) for r in range(robots) for t in ROBOT_TOPICS]
    for topic, name in topics:
        if topic.msg_type not in definitions:
            definitions[topic.msg_type] = message_definition(topic.msg_type)
        out.append(ChannelSpec(name, topic.msg_type, ROS2MSG, definitions[topic.msg_type], CDR,
                               topic.qos in LATCHED_KINDS, topic))
    return out


ROBOT_STATE_SCHEMA = {
    "type": "object",
    "required": ["robot", "model_update", "model_round", "irls_iteration", "contributors", "controller_round",
                 "lap", "error_xy", "rounds_completed", "bytes_sent", "retransmissions", "holds_token"],
    "properties": {
        "robot": {"type": "integer", "description": "robot index"},
        "model_update": {"type": "integer", "description": "estimator update of the model the robot holds (-1: none)"},
        "model_round": {"type": "integer", "description": "consensus round of that model (-1: none)"},
        "irls_iteration": {"type": "integer", "description": "distributed-IRLS iteration of that model (-1: none)"},
        "contributors": {"type": "array", "items": {"type": "integer"}, "description": "robots in that model"},
        "controller_round": {"type": "integer", "description": "round of the model the controller uses (0: none)"},
        "lap": {"type": "integer", "description": "current lap (0: not started)"},
        "error_xy": {"type": "number", "description": "last position tracking error (m)"},
        "rounds_completed": {"type": "integer", "description": "ring rounds this robot completed"},
        "bytes_sent": {"type": "integer", "description": "bytes this robot sent on the ring"},
        "retransmissions": {"type": "integer", "description": "ring messages it sent again"},
        "holds_token": {"type": "boolean", "description": "the last ring token went to this robot"},
    },
}
RING_SCHEMA = {
    "title": "the ring's state",
    "type": "object",
    "required": ["stamp_s", "holder", "pass", "round", "origin", "hop", "key", "tokens", "robots"],
    "properties": {
        "stamp_s": {"type": "number", "description": "sim time (s)"},
        "holder": {"type": "integer", "description": "robot the last token (collect or distribute) went to (-1: none)"},
        "pass": {"type": "string", "description": "the token's pass: collect, distribute, or '' before any"},
        "round": {"type": "integer", "description": "the token's round id (-1: none)"},
        "origin": {"type": "integer", "description": "the round's leader (-1: none)"},
        "hop": {"type": "integer", "description": "forwards of the token so far (-1: none)"},
        "key": {"type": "integer", "description": "update (fit_index) the token's sum or model belongs to (-1: none)"},
        "tokens": {"type": "integer", "description": "ring messages seen (tokens, acks, greetings)"},
        "robots": {"type": "array", "items": ROBOT_STATE_SCHEMA},
    },
}


def view_channels(slip_map: bool = True) -> list[ChannelSpec]:
    """The viewer's own channels (the module docstring)."""
    markers = message_definition(MARKER_ARRAY)
    out = [ChannelSpec(ROBOTS_TOPIC, MARKER_ARRAY, ROS2MSG, markers, CDR, True),
           ChannelSpec(RING_TOPIC, RING_SCHEMA_NAME, JSONSCHEMA, json.dumps(RING_SCHEMA, sort_keys=True), JSON, True)]
    if slip_map:
        out.insert(0, ChannelSpec(SLIP_MAP_TOPIC, MARKER_ARRAY, ROS2MSG, markers, CDR, True))
    return out


def all_channels(robots: int, slip_map: bool = True) -> list[ChannelSpec]:
    return topic_channels(robots) + view_channels(slip_map)


# what the viewer reads whether a client watches or not: the clock, every latched topic (a client
# that comes later gets their last message) and the ring's low-rate topics (the ring's state)
ALWAYS_READ = (CLOCK, RING_INBOX, CONSENSUS_STATUS)
# what the viewer's own channels are drawn from, beyond that
DRAWN_FROM = {ROBOTS_TOPIC: (GROUND_TRUTH, TRACKING_STATUS), RING_TOPIC: (TRACKING_STATUS,)}


def topics_to_read(specs: list[ChannelSpec], watched: set[str]) -> set[str]:
    """The fleet topics the viewer subscribes to while clients watch the channels ``watched``: the
    ones it always reads (ALWAYS_READ, latched), the watched ones, and those a watched channel of
    its own is drawn from. The busy per-step topics are read only while someone watches them, so a
    viewer without clients costs the fleet almost nothing."""
    out = set()
    drawn = {t for channel in watched for t in DRAWN_FROM.get(channel, ())}
    for s in specs:
        if s.source is None:
            continue
        if s.latched or s.source in ALWAYS_READ or s.topic in watched or s.source in drawn:
            out.add(s.topic)
    return out
