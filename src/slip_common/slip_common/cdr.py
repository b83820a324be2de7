"""The fields the fleet's per-step paths need, read straight from serialized messages (CDR).

Pure Python (no rclpy). rclpy turns every message it takes into a Python object, constructing
each nested message with its checks: measured here, a node that took nav_msgs/Odometry typed
spent ~0.2 ms of CPU more per message than one that took the same message raw (bytes), several
times what the field access the nodes do afterwards costs. The nodes therefore subscribe raw to
their per-step topics and read the few fields they use with these functions; the message types
on the wire are the standard ones.

Encoding: XCDR1 as rmw_fastrtps writes it, a 4-byte encapsulation header (0x00 0x01 little
endian, 0x00 0x00 big endian) and each primitive aligned to its size counted from the end of
that header. Strings are a uint32 length (with the terminating NUL) and the bytes. A truncated
or malformed message raises ValueError.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

__all__ = ["CdrReader", "ClockFields", "StepAckFields", "OdometryFields", "ImuFields", "JointStateFields",
           "read_clock", "read_step_ack", "read_odometry", "read_imu", "read_joint_state"]

_HEADER = 4


class CdrReader:
    """Sequential reader of one serialized message."""

    __slots__ = ("data", "pos", "_e")

    def __init__(self, data: bytes) -> None:
        if len(data) < _HEADER or data[0] != 0 or data[1] not in (0, 1):
            raise ValueError("not a CDR-encoded message (bad encapsulation header)")
        self.data = data
        self.pos = _HEADER
        self._e = "<" if data[1] == 1 else ">"

    def _take(self, fmt: str, size: int, align: int) -> tuple:
        self.pos += -(self.pos - _HEADER) % align
        try:
            out = struct.unpack_from(self._e + fmt, self.data, self.pos)
        except struct.error as exc:
            raise ValueError(f"CDR message too short or malformed ({exc})") from None
        self.pos += size
        return out

    def uint8(self) -> int:
        return self._take("B", 1, 1)[0]

    def int32(self) -> int:
        return self._take("i", 4, 4)[0]

    def uint32(self) -> int:
        return self._take("I", 4, 4)[0]

    def float64s(self, n: int) -> tuple[float, ...]:
        if n == 0:          # an empty sequence has no element to align
            return ()
        return self._take(f"{n}d", 8 * n, 8)

    def string(self) -> str:
        n = self.uint32()
        if n == 0 or self.pos + n > len(self.data):
            raise ValueError("malformed string in CDR message")
        raw = self.data[self.pos:self.pos + n - 1]
        self.pos += n
        return raw.decode("utf-8", errors="replace")

    def skip_float64s(self, n: int) -> None:
        self.pos += -(self.pos - _HEADER) % 8 + 8 * n
        if self.pos > len(self.data):
            raise ValueError("CDR message too short")

    def stamp_ns(self) -> int:
        """builtin_interfaces/Time (int32 sec, uint32 nanosec) as integer nanoseconds."""
        sec, nsec = self._take("iI", 8, 4)
        return sec * 1_000_000_000 + nsec

    def header(self) -> tuple[int, str]:
        """std_msgs/Header: (stamp in ns, frame_id)."""
        return self.stamp_ns(), self.string()


class ClockFields(NamedTuple):
    stamp_ns: int


class StepAckFields(NamedTuple):
    kind: int
    stamp_ns: int
    robot: int
    node: str
    model_round: int


class OdometryFields(NamedTuple):
    stamp_ns: int
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float
    vx: float              # twist.twist.linear
    vy: float
    vz: float
    wx: float              # twist.twist.angular
    wy: float
    wz: float


class ImuFields(NamedTuple):
    stamp_ns: int
    frame_id: str
    qx: float
    qy: float
    qz: float
    qw: float
    wx: float              # angular_velocity
    wy: float
    wz: float


class JointStateFields(NamedTuple):
    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]


def _sequence_length(r: CdrReader, data: bytes) -> int:
    n = r.uint32()
    if n > len(data):                      # each element takes at least one byte
        raise ValueError(f"malformed CDR sequence length {n}")
    return n


def read_clock(data: bytes) -> ClockFields:
    """rosgraph_msgs/Clock."""
    return ClockFields(CdrReader(data).stamp_ns())


def read_step_ack(data: bytes) -> StepAckFields:
    """slip_msgs/StepAck: uint8 kind, builtin_interfaces/Time stamp, uint32 robot, string node,
    uint32 model_round."""
    r = CdrReader(data)
    kind = r.uint8()
    stamp = r.stamp_ns()
    robot = r.uint32()
    node = r.string()
    return StepAckFields(kind, stamp, robot, node, r.uint32())


def read_odometry(data: bytes) -> OdometryFields:
    """nav_msgs/Odometry without its covariances."""
    r = CdrReader(data)
    stamp, frame = r.header()
    child = r.string()
    pose = r.float64s(7)            # position x, y, z; orientation x, y, z, w
    r.skip_float64s(36)
    twist = r.float64s(6)           # linear x, y, z; angular x, y, z
    return OdometryFields(stamp, frame, child, *pose, *twist)


def read_imu(data: bytes) -> ImuFields:
    """sensor_msgs/Imu: orientation and angular velocity."""
    r = CdrReader(data)
    stamp, frame = r.header()
    q = r.float64s(4)
    r.skip_float64s(9)
    w = r.float64s(3)
    return ImuFields(stamp, frame, *q, *w)


def read_joint_state(data: bytes) -> JointStateFields:
    """sensor_msgs/JointState: names, positions and velocities (efforts not read)."""
    r = CdrReader(data)
    stamp, frame = r.header()
    n = _sequence_length(r, data)
    names = tuple(r.string() for _ in range(n))
    position = r.float64s(_sequence_length(r, data))
    velocity = r.float64s(_sequence_length(r, data))
    return JointStateFields(stamp, frame, names, position, velocity)
