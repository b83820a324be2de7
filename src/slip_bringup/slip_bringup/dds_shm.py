"""Fast DDS shared-memory segments a run's ended processes left behind (pure: no rclpy).

Fast DDS's shared-memory transport keeps its segments and port queues in /dev/shm
(``fastrtps_<id>``, ``fastrtps_port<N>``, their ``_el`` lock files and ``sem.fastrtps_port<N>_mutex``
semaphores) and removes them when a participant is destroyed. A process that ends without that (a
shutdown watchdog's exit, SIGKILL) leaves them. The orchestrator takes a snapshot before it starts
the nodes (``snapshot``) and, once every node is gone and its own ROS session is shut down,
removes what appeared since and no other live process maps (``remove_orphans``): a process still
using a segment has it in /proc/<pid>/maps.
"""
from __future__ import annotations

import os
from pathlib import Path

SHM = Path("/dev/shm")
PREFIXES = ("fastrtps_", "sem.fastrtps_")


def snapshot(shm: Path = SHM) -> set[str]:
    """The names of the Fast DDS files in ``shm`` now."""
    try:
        return {p.name for p in shm.iterdir() if p.name.startswith(PREFIXES)}
    except OSError:
        return set()


def mapped(shm: Path = SHM, proc: Path = Path("/proc"), exclude: int | None = None) -> set[str]:
    """Names of the files in ``shm`` that some process maps (those it can see), but process ``exclude``."""
    out: set[str] = set()
    prefix = f"{shm}/"
    for maps in proc.glob("[0-9]*/maps"):
        if exclude is not None and maps.parent.name == str(exclude):
            continue
        try:
            text = maps.read_text(errors="replace")
        except OSError:
            continue
        for line in text.splitlines():
            at = line.find(prefix)
            if at >= 0:
                out.add(line[at + len(prefix):].split(" ")[0])
    return out


def owner(name: str) -> str:
    """The segment a file belongs to: fastrtps_X for fastrtps_X, fastrtps_X_el and sem.fastrtps_X_mutex."""
    name = name.removeprefix("sem.")
    for suffix in ("_el", "_mutex"):
        name = name.removesuffix(suffix)
    return name


def remove_orphans(before: set[str], shm: Path = SHM, proc: Path = Path("/proc")) -> list[str]:
    """Remove the Fast DDS files that appeared since ``before`` and belong to a segment no live
    process maps; returns their names. This process's own mappings do not count: it calls this
    after its ROS shutdown, when rclpy may still hold its participant's memory until exit."""
    new = snapshot(shm) - before
    if not new:
        return []
    in_use = {owner(name) for name in mapped(shm, proc, exclude=os.getpid())}
    removed = []
    for name in sorted(new):
        if owner(name) in in_use:
            continue
        try:
            os.unlink(shm / name)
            removed.append(name)
        except OSError:
            continue
    return removed
