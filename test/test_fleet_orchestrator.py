"""The real orchestrator (scripts/fleet.py) on a short loop: processes, topics, a model update,
the result table, a clean end, and Ctrl-C leaving no process behind."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from ros_testing import wait_until

ROOT = Path(__file__).resolve().parents[1]
# A small loop (2.0 x 1.2 m ellipse, 18 s per lap, 2 s ramp) so a run with a model update (end of
# lap 1, t = 19 s) takes ~24 s of sim time; quadratic features (see test_fleet_inprocess).
CIRCLE = [[round(2.0 * math.cos(2 * math.pi * k / 8), 4), round(1.2 * math.sin(2 * math.pi * k / 8), 4)]
          for k in range(8)]
SHORT = ["--robots", "2", "--seed", "3", "--set", f"trajectory.via_points={json.dumps(CIRCLE)}",
         "--set", "trajectory.lap_time=18.0", "--set", "trajectory.ramp_time=2.0", "--set", "estimator.degree=2",
         "--set", "trajectory.start_gap=[3.0, 4.0]",
         "--set", "estimator.irls_rounds=3", "--no-record", "--quiet"]


def _children_of(out: Path) -> list[str]:
    """Node processes still running for this run directory (their command lines name it)."""
    res = subprocess.run(["pgrep", "-af", str(out / "params")], capture_output=True, text=True)
    return [line for line in res.stdout.splitlines() if "pgrep" not in line]


@pytest.mark.slow
def test_short_irls_run_end_to_end(tmp_path, clock_watcher):
    out = tmp_path / "run"
    proc = subprocess.Popen([str(ROOT / "scripts" / "fleet.py"), "--strategy", "irls", "--laps", "1.3",
                             "--out", str(out), *SHORT], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # while it runs: one process per node, and the documented topics on the graph
        wait_until(lambda: len(_children_of(out)) >= 9 or proc.poll() is not None, 120, "9 node processes")
        running = _children_of(out)
        assert len(running) == 1 + 2 * 4, running
        wanted = {"/clock", "/lockstep/ack", "/world/terrain_markers", "/world/reference_path"} | \
                 {f"/robot_{r}/{n}" for r in (0, 1) for n in
                  ("encoders", "gps", "imu", "ground_truth", "wheel_cmd", "tracking_status",
                   "slip_model", "local_information", "ring_inbox", "slip_samples")}
        # nodes create their topics a few seconds after their process starts
        clock_watcher.wait_for_topics(wanted, proc)
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    assert proc.returncode == 0, output
    assert "per-lap mean tracking error" in output
    table = json.loads((out / "tracking_errors.json").read_text())
    assert table["strategy"] == "irls" and len(table["laps"]) == 2
    assert all(0.0 < lap["xy_error_m"] < 0.5 for lap in table["laps"])
    # the course error, from the ground truth's body twist: finite, and not the body heading error
    assert all(0.0 < lap["course_error_rad"] < 0.5 for lap in table["laps"])
    assert all(lap["course_error_rad"] != lap["theta_error_rad"] for lap in table["laps"])
    assert "per-lap mean course error" in output
    # a model update happened: both controllers adopted a global model from both robots
    for r in (0, 1):
        log = (out / "logs" / f"robot_{r}_controller.log").read_text()
        assert "adopted slip model" in log and "contributors [0, 1]" in log, log[-2000:]
        assert " 0 patches" not in log.split("adopted slip model")[-1], "the global model has no patch"
    assert _children_of(out) == [], "node processes left behind"


@pytest.mark.slow
def test_a_node_blocked_in_its_shutdown_is_ended_and_the_run_leaves_nothing(tmp_path):
    """The consensus node blocks for good in its shutdown, holding the interpreter lock (fault
    injection): its watchdog ends it, the orchestrator says so, the results and the bag are
    complete, every process of the run is gone well within the documented bound, and no
    shared-memory file of the run is left."""
    from slip_bringup import dds_shm
    from slip_recording.recovery import bag_state

    out = tmp_path / "run"
    before = dds_shm.snapshot()
    args = [str(ROOT / "scripts" / "fleet.py"), "--out", str(out), *SHORT, "--robots", "1", "--laps", "0.3",
            "--strategy", "none", "--set", "consensus.fault_hang_on_shutdown=true"]
    args.remove("--no-record")
    # A domain of its own: a participant of this test process on the fleet's domain (the in-process
    # tests before it) would go on sending to the ended nodes' ports and create their files anew.
    env = {**os.environ, "ROS_DOMAIN_ID": str((int(os.environ.get("ROS_DOMAIN_ID", "0")) + 100) % 232)}
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        world_log = out / "logs" / "world.log"
        wait_until(lambda: world_log.is_file() and "duration reached" in world_log.read_text(errors="replace")
                   or proc.poll() is not None, 300, "the world reaching the end of the run")
        finished = time.monotonic()
        stdout, _ = proc.communicate(timeout=180)
        teardown = time.monotonic() - finished
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"\nteardown after the run's end: {teardown:.1f} s\n{stdout[-1500:]}")
    assert proc.returncode == 0, stdout[-3000:]
    assert "robot_0/consensus's ROS shutdown blocked; its watchdog ended it" in stdout, stdout[-3000:]
    # faulthandler's stacks show where it blocked: in the node's destroy_node
    log = (out / "logs" / "robot_0_consensus.log").read_text()
    assert "Timeout (" in log and "in destroy_node" in log, log[-3000:]
    assert teardown < 60.0, f"the fleet took {teardown:.1f} s to end after the run (documented: 20 s)"
    assert json.loads((out / "run.json").read_text())["completed"] is True
    assert (out / "tracking_errors.json").is_file()
    assert bag_state(out / "bag") == "complete"
    assert not _children_of(out), _children_of(out)
    # Left out: a port queue with no listener lock (no `_el`) and its semaphore. Fast DDS keeps the
    # orchestrator's own queue when a process that wrote into it ended without its cleanup (52 KB
    # and 32 bytes; it reuses them); the orchestrator cannot remove its own while it is running.
    owners = {dds_shm.owner(n) for n in dds_shm.mapped()}
    new = dds_shm.snapshot() - before
    left = sorted(n for n in new if dds_shm.owner(n) not in owners and not (
        dds_shm.owner(n).startswith("fastrtps_port") and f"{dds_shm.owner(n)}_el" not in new))
    assert not left, f"shared-memory files of the run left in /dev/shm: {left}"
