"""The shared-memory files of Fast DDS a run's ended nodes left: only new ones that no other live
process maps are removed, with their lock files and semaphores."""
from __future__ import annotations

import os

from slip_bringup.dds_shm import owner, remove_orphans, snapshot


def test_only_new_unmapped_segments_are_removed(tmp_path):
    shm, proc = tmp_path / "shm", tmp_path / "proc"
    shm.mkdir()
    (shm / "fastrtps_old").touch()
    (shm / "other_file").touch()
    before = snapshot(shm)
    assert before == {"fastrtps_old"}
    for name in ("fastrtps_dead", "fastrtps_dead_el", "fastrtps_port7001", "fastrtps_port7001_el",
                 "sem.fastrtps_port7001_mutex", "fastrtps_live", "fastrtps_live_el", "fastrtps_mine"):
        (shm / name).touch()
    (proc / "4242").mkdir(parents=True)
    (proc / "4242" / "maps").write_text(f"7f00-7f10 rw-s 00000000 00:1a 12 {shm}/fastrtps_live\n")
    (proc / str(os.getpid())).mkdir()      # this process's own mappings do not count
    (proc / str(os.getpid()) / "maps").write_text(f"7f00-7f10 rw-s 00000000 00:1a 13 {shm}/fastrtps_mine\n")
    removed = remove_orphans(before, shm, proc)
    assert removed == ["fastrtps_dead", "fastrtps_dead_el", "fastrtps_mine", "fastrtps_port7001",
                       "fastrtps_port7001_el", "sem.fastrtps_port7001_mutex"]
    assert sorted(p.name for p in shm.iterdir()) == ["fastrtps_live", "fastrtps_live_el", "fastrtps_old",
                                                      "other_file"]
    assert owner("sem.fastrtps_port7001_mutex") == owner("fastrtps_port7001_el") == "fastrtps_port7001"
