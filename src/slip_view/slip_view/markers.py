"""visualization_msgs/MarkerArray from plain descriptions, serialized to CDR (pure: no rclpy).

The scene modules describe what to draw as `MarkerSpec`s; `marker_array_cdr` turns them into the
bytes a ROS publisher would send (rosbags' serializer on the workspace's type store), so the
Foxglove app decodes them as the fleet's own MarkerArray topics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Rgba = tuple[float, float, float, float]
Point = tuple[float, float, float]

KINDS = {"arrow": 0, "cube": 1, "sphere": 2, "cube_list": 6, "text": 9}
ADD, DELETEALL = 0, 3


@dataclass
class MarkerSpec:
    """One marker: ``kind`` a key of KINDS, or "delete_all" (clears the namespace's markers)."""

    ns: str
    id: int
    kind: str
    position: Point = (0.0, 0.0, 0.0)
    yaw: float = 0.0                              # rotation about z (rad)
    scale: Point = (1.0, 1.0, 1.0)                # m; text: scale[2] is the letter height
    color: Rgba = (1.0, 1.0, 1.0, 1.0)
    points: list[Point] = field(default_factory=list)     # cube_list: cell centres
    colors: list[Rgba] = field(default_factory=list)      # cube_list: one per point
    text: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS and self.kind != "delete_all":
            raise ValueError(f"marker kind must be one of {', '.join(KINDS)} or delete_all, got {self.kind!r}")
        if self.colors and len(self.colors) != len(self.points):
            raise ValueError(f"{len(self.colors)} colours for {len(self.points)} points")
        values = [*self.position, self.yaw, *self.scale, *self.color, *(v for p in self.points for v in p),
                  *(v for c in self.colors for v in c)]
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"marker {self.ns}/{self.id}: non-finite value")


def _types() -> Any:
    from slip_common.typestore import fleet_typestore
    return fleet_typestore()


def marker_array_cdr(markers: list[MarkerSpec], *, frame_id: str = "map", stamp_ns: int = 0) -> bytes:
    """The CDR bytes (little endian, with the encapsulation header) of a MarkerArray of ``markers``."""
    store = _types()
    t = store.types
    Time, Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
    Duration = t["builtin_interfaces/msg/Duration"]
    Pose, PointMsg = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Point"]
    Quaternion, Vector3 = t["geometry_msgs/msg/Quaternion"], t["geometry_msgs/msg/Vector3"]
    Color = t["std_msgs/msg/ColorRGBA"]
    Marker, MarkerArray = t["visualization_msgs/msg/Marker"], t["visualization_msgs/msg/MarkerArray"]
    Image, MeshFile = t["sensor_msgs/msg/CompressedImage"], t["visualization_msgs/msg/MeshFile"]
    stamp = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    header = Header(stamp=stamp, frame_id=frame_id)

    def colour(c: Rgba) -> Any:
        return Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))

    out = []
    for m in markers:
        delete = m.kind == "delete_all"
        out.append(Marker(
            header=header, ns=m.ns, id=int(m.id), type=0 if delete else KINDS[m.kind],
            action=DELETEALL if delete else ADD,
            pose=Pose(position=PointMsg(x=float(m.position[0]), y=float(m.position[1]), z=float(m.position[2])),
                      orientation=Quaternion(x=0.0, y=0.0, z=math.sin(m.yaw / 2), w=math.cos(m.yaw / 2))),
            scale=Vector3(x=float(m.scale[0]), y=float(m.scale[1]), z=float(m.scale[2])),
            color=colour(m.color), lifetime=Duration(sec=0, nanosec=0), frame_locked=False,
            points=[PointMsg(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in m.points],
            colors=[colour(c) for c in m.colors], texture_resource="",
            texture=Image(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), format="",
                          data=np.zeros(0, dtype=np.uint8)),
            uv_coordinates=[], text=m.text, mesh_resource="",
            mesh_file=MeshFile(filename="", data=np.zeros(0, dtype=np.uint8)), mesh_use_embedded_materials=False))
    return bytes(store.serialize_cdr(MarkerArray(markers=out), "visualization_msgs/msg/MarkerArray"))


def viridis(s: float) -> Rgba:
    """A colour of the viridis scale for s in [0, 1] (clipped), opaque: low dark blue, high yellow."""
    stops = ((0.267, 0.005, 0.329), (0.283, 0.141, 0.458), (0.254, 0.265, 0.530), (0.207, 0.372, 0.553),
             (0.164, 0.471, 0.558), (0.128, 0.567, 0.551), (0.135, 0.659, 0.518), (0.267, 0.749, 0.441),
             (0.478, 0.821, 0.318), (0.741, 0.873, 0.150), (0.993, 0.906, 0.144))
    s = 0.5 if not math.isfinite(s) else min(1.0, max(0.0, s))
    x = s * (len(stops) - 1)
    i = min(int(x), len(stops) - 2)
    f = x - i
    a, b = stops[i], stops[i + 1]
    return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), 1.0)
