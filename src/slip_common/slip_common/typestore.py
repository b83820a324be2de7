"""The one rosbags typestore of the project: ROS 2 Jazzy's types plus slip_msgs, read from its .msg
files (the bag writer, the bag reader, the analysis and the viewer all decode with it)."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from slip_common.share import share_path


def register_msg_dir(typestore: Typestore, package: str, msg_dir: Path) -> list[str]:
    """Register every `<msg_dir>/*.msg` as `<package>/msg/<Name>`; returns the type names."""
    types: dict = {}
    for path in sorted(Path(msg_dir).glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    if not types:
        raise ValueError(f"no .msg files for {package} in {msg_dir}")
    typestore.register(types)
    return sorted(types)


@lru_cache(maxsize=1)
def fleet_typestore() -> Typestore:
    """The Jazzy typestore of rosbags plus slip_msgs, read from its .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    register_msg_dir(store, "slip_msgs", share_path("slip_msgs", "msg"))
    return store
