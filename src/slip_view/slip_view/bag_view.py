"""The viewer of a bag (play.py --view): its parameters from the bag and its run, and its process
(pure: no rclpy).

A fleet's bag sits in its run directory (RUN/bag), next to the parameters every node ran with
(RUN/params/): the world's give the terrain, so the learned slip map is drawn where the robots
drove. A bag without them is served all the same, without the slip map. The robots are the ones
the recorder recorded (its ``slip.recorder.robots`` entry), else those its topics name.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any

import yaml

from slip_common.shared_params import TERRAIN_PARAMS
from slip_view.fleet_view import robot_topic


def bag_robots(info: dict[str, Any], topic_names: list[str]) -> int:
    """How many robots a bag holds (its rosbag2 metadata ``info``, the names of its topics)."""
    recorded = str((info.get("custom_data") or {}).get("slip.recorder.robots", ""))
    if recorded.isdigit():
        return int(recorded)
    robots = {found[0] for found in map(robot_topic, topic_names) if found}
    return max(robots) + 1 if robots else 0


def run_terrain(bag: Path) -> dict[str, Any] | None:
    """The terrain parameters of the run the bag was recorded in (RUN/params/world.yaml), or None."""
    path = Path(bag).resolve().parent / "params" / "world.yaml"
    try:
        data = yaml.safe_load(path.read_text())
        params = next(iter(data.values()))["ros__parameters"]
        return {p.name: params[p.name] for p in TERRAIN_PARAMS if p.name in params}
    except (OSError, yaml.YAMLError, AttributeError, KeyError, StopIteration, TypeError):
        return None


def bag_viewer_parameters(bag: Path, info: dict[str, Any], topic_names: list[str], host: str,
                          port: int) -> dict[str, Any]:
    terrain = run_terrain(bag)
    return {"host": host, "port": int(port), "robots": bag_robots(info, topic_names),
            "slip_map": terrain is not None, **(terrain or {}), "use_sim_time": False}


def viewer_executable() -> Path:
    """The installed viewer: <prefix of slip_view>/lib/slip_view/viewer."""
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix("slip_view")) / "lib" / "slip_view" / "viewer"


def start_viewer(params: dict[str, Any], params_file: Path) -> subprocess.Popen:
    """The viewer as a process of its own, in its own process group (stopped with SIGINT)."""
    params_file.write_text(yaml.safe_dump({"/viewer": {"ros__parameters": params}}, sort_keys=True))
    return subprocess.Popen([str(viewer_executable()), "--ros-args", "--params-file", str(params_file)],
                            stdin=subprocess.DEVNULL, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
