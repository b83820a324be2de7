"""Which share of the fleet one `fleet.py` starts (robots on separate hosts).

Pure Python (no rclpy). Every host runs `fleet.py` with the same config and fleet key and a
`--part`:

    (no --part)       everything on this host, as before
    world             the world, the recorder and the monitor (progress, final table)
    robots=0,1        the four nodes of robots 0 and 1
    robots=2-4        ranges and lists mix: robots=0,2-3

The parts find each other through DDS; the world's READY handshake already waits for every
expected node, so the order in which hosts start does not matter. This module parses and
validates the spelling (a one-line ValueError before any process starts), says which nodes a
part spawns and which READY reports a part waits for, and formats the "still waiting for" line.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable

from slip_bringup.fleet_config import NODE_KINDS  # the four node kinds of a robot

PART_HELP = ("world (world + recorder + monitor: progress and the final table), robots=LIST "
             "(e.g. robots=0,1 or robots=2-4: those robots' four nodes); default: the whole fleet")
# wall s a part waits for the others (the world alone starts without READY after 120 s)
DEFAULT_PEER_TIMEOUT = 120.0
_LIST_ITEM = re.compile(r"^(\d+)(?:-(\d+))?$")

Node = tuple[int, str]          # (robot, kind); fleet-wide nodes have robot -1


@dataclass(frozen=True)
class Part:
    """One host's share: the world side (world, recorder, monitor) and/or some robots."""

    world: bool
    robots: tuple[int, ...]
    spec: str                    # as the user wrote it, for messages ("world", "robots=0,1", "all")
    fleet_size: int

    @property
    def whole(self) -> bool:
        """The whole fleet on this host (no --part): exactly the single-host behaviour."""
        return self.world and self.robots == tuple(range(self.fleet_size))

    @property
    def split(self) -> bool:
        return not self.whole

    def spawns(self) -> list[Node]:
        """The node processes this part starts (the recorder only if the run is recorded)."""
        out: list[Node] = [(-1, "world")] if self.world else []
        return out + [(r, k) for r in self.robots for k in NODE_KINDS]

    def remote_robots(self) -> list[int]:
        """Robots whose nodes run on other hosts."""
        return [r for r in range(self.fleet_size) if r not in self.robots]


def parse_part(spec: str | None, robots: int) -> Part:
    """Parse --part against the fleet's robot count; ValueError with a one-line reason."""
    if robots < 1:
        raise ValueError(f"--part: the fleet has {robots} robots")
    if spec is None or spec.strip() in ("", "all"):
        return Part(True, tuple(range(robots)), "all", robots)
    text = spec.strip()
    if text == "world":
        return Part(True, (), "world", robots)
    name, sep, items = text.partition("=")
    if name.strip() != "robots" or not sep:
        raise ValueError(f"--part must be 'world' or 'robots=LIST' (e.g. robots=0,1 or robots=2-4), got {spec!r}")
    chosen = parse_robot_list(items, robots, where=f"--part {text}")
    return Part(False, chosen, f"robots={format_robot_list(chosen)}", robots)


def parse_robot_list(items: str, robots: int, where: str = "robot list") -> tuple[int, ...]:
    """'0,1' / '2-4' / '0,2-3' -> sorted robot ids, each < robots, none twice."""
    chosen: list[int] = []
    for item in items.split(","):
        m = _LIST_ITEM.match(item.strip())
        if not m:
            raise ValueError(f"{where}: {item.strip()!r} is not a robot id or a range a-b "
                             f"(e.g. robots=0,1 or robots=2-4)")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise ValueError(f"{where}: range {lo}-{hi} is empty (write the lower id first)")
        for r in range(lo, hi + 1):
            if r >= robots:
                raise ValueError(f"{where}: robot {r} does not exist (the fleet has {robots} robots: "
                                 f"{format_robot_list(range(robots))})")
            if r in chosen:
                raise ValueError(f"{where}: robot {r} is named twice")
            chosen.append(r)
    return tuple(sorted(chosen))


def format_robot_list(robots: Iterable[int]) -> str:
    """[0, 1, 2, 4, 6, 7] -> '0-2,4,6,7' (the spelling parse_robot_list reads)."""
    ids = sorted(set(robots))
    runs: list[str] = []
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        runs.append(str(ids[i]) if i == j else f"{ids[i]},{ids[j]}" if j == i + 1 else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ",".join(runs)


def expected_ready(robots: int, recorded: bool) -> set[Node]:
    """Every READY report the world waits for before step 0 (world_node's ready set as the
    orchestrator configures it): four nodes per robot, the monitor, and the recorder if any."""
    out = {(r, k) for r in range(robots) for k in NODE_KINDS} | {(-1, "monitor")}
    if recorded:
        out.add((-1, "recorder"))
    return out


def node_label(node: Node) -> str:
    robot, kind = node
    return kind if robot < 0 else f"robot_{robot}/{kind}"


def format_missing(missing: Iterable[Node], world_seen: bool = True) -> str:
    """The nodes still missing, compactly: a robot missing all four nodes is 'robot_2 (all 4
    nodes)'; 'world' first when the world is not on the graph yet."""
    missing = set(missing)
    parts: list[str] = [] if world_seen else ["world"]
    for kind in ("monitor", "recorder"):
        if (-1, kind) in missing:
            parts.append(kind)
    for robot in sorted({r for r, _ in missing if r >= 0}):
        kinds = [k for k in NODE_KINDS if (robot, k) in missing]
        parts.append(f"robot_{robot} (all 4 nodes)" if len(kinds) == len(NODE_KINDS)
                     else ", ".join(f"robot_{robot}/{k}" for k in kinds))
    return ", ".join(parts) if parts else "nothing"


def start_warning(event: dict) -> str | None:
    """What to tell the user about the world's "started" event of /world/events when it started
    without some node's READY (world.start_timeout), or None when every node was ready."""
    missing = {(int(r), str(k)) for r, k in event.get("missing") or []}
    if not missing:
        return None
    return (f"fleet: the world started without READY from {format_missing(missing)}: they did not find the "
            "rest of the fleet within world.start_timeout, and the run goes on without them. On one host with "
            "many robots (ten robots are 42 processes) that is DDS discovery not done in time: run a Fast DDS "
            "discovery server on the host (docs/multihost.md, 'Many robots on one host').")
