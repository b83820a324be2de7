"""Faults the fleet survives: a consensus node dying and coming back, a whole robot
dying in a multi-process run, ring token loss and duplication, malformed input on every
subscribed topic, ill-conditioned or empty patches, Ctrl-C while recording, bounded buffers.

In-process runs use slip_bringup.inprocess on the small ellipse of test_fleet_inprocess (18 s
laps, quadratic features: patch fits are well conditioned early) with early, frequent updates;
multi-process runs start scripts/fleet.py on the small circle of test_fleet_orchestrator.
Expected values come from the inputs (independent least squares, the number of lockstep steps),
never from the code's own output."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy  # noqa: F401  (fails loudly when the ROS environment is missing)
from geometry_msgs.msg import Quaternion  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from slip_bringup.fleet_config import load_config, make_plan  # noqa: E402
from slip_bringup.inprocess import InProcessFleet  # noqa: E402
from slip_common.ros_util import ESTIMATE_QOS, RELIABLE_QOS, SENSOR_QOS, WHEEL_JOINTS, parameter_overrides  # noqa: E402
from slip_common.stamps import DEFAULT_MAX_PENDING as MAX_PENDING  # noqa: E402
from slip_consensus.consensus_node import ConsensusNode  # noqa: E402
from slip_consensus.token_codec import DEFAULT_MAX_BYTES, RoundSums, Token, encode_token  # noqa: E402
from slip_consensus.token_protocol import ProtocolConfig, RingNode  # noqa: E402
from slip_controller.controller_node import ControllerNode  # noqa: E402
from slip_domain.terrain import TerrainMap  # noqa: E402
from slip_estimator.estimator_node import EstimatorNode  # noqa: E402
from slip_estimator.fleet_irls import centralised_fleet_irls, robot_contribution  # noqa: E402
from slip_estimator.information import LocalInformation  # noqa: E402
from slip_estimator.msg_conversions import local_information_to_msg, patch_models_to_msg  # noqa: E402
from slip_estimator.slip_map import PatchModel, SlipMap  # noqa: E402
from slip_msgs.msg import ConsensusStatus, SlipModel  # noqa: E402
from slip_msgs.msg import LocalInformation as LocalInformationMsg  # noqa: E402
from slip_sim.simulator_node import SimulatorNode  # noqa: E402

from ros_testing import (  # noqa: E402
    capture_update_snapshots,
    free_port,
    listening,
    record_messages,
    spin_until,
    wait_until,
)
from test_trust import FAST, FEATURES, ConsensusRing, coefficients, make_samples, pooled_fit, status_kinds  # noqa: E402

ELLIPSE = [(2.0 * math.cos(2 * math.pi * k / 8), 1.2 * math.sin(2 * math.pi * k / 8)) for k in range(8)]
CIRCLE = [(1.5 * math.cos(2 * math.pi * k / 8), 1.5 * math.sin(2 * math.pi * k / 8)) for k in range(8)]
DT_NS = 20_000_000


def plan_for(robots: int, laps: float, first_update_laps: float = 0.6, update_laps: float = 0.1,
             rounds: int = 2, seed: int = 5, **extra):
    """The small ellipse; first update at 11.8 s sim (6.8 s of samples after the warm-up), then
    every 1.8 s."""
    cfg = load_config(None, {"robots": robots, "laps": laps, "seed": seed, "strategy": "irls",
                             "trajectory.via_points": [list(p) for p in ELLIPSE],
                             "trajectory.lap_time": 18.0, "trajectory.ramp_time": 2.0,
                             "trajectory.start_gap": [3.0, 4.0], "estimator.degree": 2,
                             "estimator.irls_rounds": rounds,
                             "estimator.first_update_laps": first_update_laps,
                             "estimator.update_laps": update_laps, **extra})
    return make_plan(cfg)


def finals(models: list, rounds: int) -> dict[int, SlipModel]:
    """update -> the final (last IRLS round) model of that update."""
    return {m.update: m for m in models if m.irls_iteration == rounds - 1}


# ------------------------------------------------------------------------------------------------
# 1. a consensus node dies mid-run and comes back
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_consensus_node_dies_the_ring_closes_around_it_and_it_rejoins(ros_context):
    rounds = 2
    plan = plan_for(3, laps=0.95, rounds=rounds)    # updates at 11.8, 13.6, 15.4, 17.2 s sim
    con = {**FAST}
    timeout_bound = con["round_period"] + (con["max_retries"] + 1) * con["ack_timeout"]
    with InProcessFleet(plan, ros_context, robot_overrides={"consensus": con, "estimator": {"update_timeout": 5.0}},
                        world_overrides={"step_timeout": 60.0}) as fleet:
        models = record_messages(fleet, SlipModel, "slip_model")
        assert fleet.run_until(lambda: all(1 in finals(models[r], rounds) for r in plan.robots), 300), \
            f"no first update by t = {fleet.sim_time:.2f} s"
        ctl1 = fleet.nodes[(1, "controller")]
        assert fleet.run_until(lambda: ctl1.model_round == finals(models[1], rounds)[1].round, 30)
        held = ctl1.model_round
        assert list(finals(models[0], rounds)[1].contributors) == [0, 1, 2]

        fleet.kill_node(1, "consensus")
        t_kill = time.monotonic()
        # the leader (robot 0) skips the silent robot and leaves it out of the next rounds' ring
        leader = fleet.nodes[(0, "consensus")]
        assert fleet.run_until(lambda: 1 in leader.ring.suspected, 30)
        closed_after = time.monotonic() - t_kill
        # the next update goes on without robot 1
        assert fleet.run_until(lambda: all(2 in finals(models[r], rounds) for r in (0, 2)), 300), \
            f"no second update by t = {fleet.sim_time:.2f} s"
        second = [m for r in (0, 2) for m in models[r] if m.update == 2]
        assert second and all(list(m.contributors) == [0, 2] for m in second), \
            [(m.robot, list(m.contributors)) for m in second]
        skipped = sorted({s for m in second for s in m.skipped})
        est1 = fleet.nodes[(1, "estimator")]
        assert fleet.run_until(lambda: est1.update_timeouts >= 1 and not est1.updating, 60)
        assert ctl1.model_round == held, "the dead robot's controller lost its model"
        assert not fleet.world.dead, f"world declared {fleet.world.dead} dead"

        revived = fleet.start_node(1, "consensus")
        t_back = fleet.sim_time

        def rejoined() -> bool:
            back = [m for m in models[1] if m.update >= 3 and 1 in m.contributors]
            return bool(back) and ctl1.model_round == back[-1].round and all(
                any(m.update >= 3 and list(m.contributors) == [0, 1, 2] for m in models[r]) for r in (0, 2))
        assert fleet.run_until(rejoined, 300), f"robot 1 did not rejoin by t = {fleet.sim_time:.2f} s"
        back = [m for m in models[1] if m.update >= 3 and 1 in m.contributors]
        assert back[0].round > held, "a restarted consensus node must continue the round numbering"
        live = [dict(fleet.nodes[(r, "consensus")].ring.stats) for r in (0, 2)]
    print(f"\nring closed around the dead consensus node in {closed_after:.2f} s wall "
          f"(round_period + (max_retries + 1) ack_timeout = {timeout_bound:.2f} s); "
          f"update 2: contributors [0, 2], skipped lists {skipped}; robot 1's controller kept round {held}; "
          f"revived at t = {t_back:.2f} s, rejoined in update {back[0].update} (round {back[0].round}); "
          f"ring rounds completed on the revived node: {revived.ring.stats['rounds_completed']}")
    # How long closing takes is wall time (the protocol's timeouts; printed above, and bounded in
    # virtual time by test_token_protocol). Here: it closed the way the protocol says, by skipping
    # the silent peer once its message had been re-sent max_retries times.
    assert sum(st["skipped_peers"] for st in live) >= 1
    assert sum(st["retransmissions"] for st in live) >= con["max_retries"]


# ------------------------------------------------------------------------------------------------
# 2. a whole robot dies in a real multi-process run
# ------------------------------------------------------------------------------------------------
MP_CIRCLE = [[round(p[0], 4), round(p[1], 4)] for p in CIRCLE]
MP_SHORT = ["--robots", "2", "--seed", "3", "--set", f"trajectory.via_points={json.dumps(MP_CIRCLE)}",
            "--set", "trajectory.lap_time=20.0", "--set", "trajectory.start_gap=[4.0, 6.0]", "--quiet"]


def _processes_of(out: Path, prefix: str = "") -> list[tuple[int, str]]:
    res = subprocess.run(["pgrep", "-af", str(out / "params" / prefix)], capture_output=True, text=True)
    rows = [line.split(" ", 1) for line in res.stdout.splitlines() if "pgrep" not in line]
    return [(int(pid), cmd) for pid, cmd in rows]


def _clock_started(out: Path) -> bool:
    try:   # "all nodes ready; starting the clock" (or "starting without READY from ...")
        return "starting" in (out / "logs" / "world.log").read_text()
    except OSError:
        return False


def _start_fleet(out: Path, *args: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "SLIP_FLEET_KEY"}
    return subprocess.Popen([str(ROOT / "scripts" / "fleet.py"), "--out", str(out), *MP_SHORT, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _wait(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        time.sleep(0.2)
    return cond()


@pytest.mark.slow
@pytest.mark.parametrize("keep_going", [False, True], ids=["stop", "keep_going"])
def test_whole_robot_dies_in_a_multiprocess_run(tmp_path, keep_going, clock_watcher):
    out = tmp_path / "run"
    extra = ["--strategy", "none", "--laps", "0.5" if keep_going else "3", "--no-record"]
    if keep_going:
        extra += ["--keep-going", "--set", "world.step_timeout=3.0"]
    proc = _start_fleet(out, *extra)
    try:
        assert _wait(lambda: _clock_started(out) or proc.poll() is not None, 180), "the clock never started"
        clock_watcher.wait_sim_time(1.0, proc)             # mid-run
        victims = _processes_of(out, "robot_1_")
        assert len(victims) == 4, victims
        for pid, _ in victims:
            os.kill(pid, signal.SIGKILL)
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
    print(output[-3000:])
    assert "node robot_1/" in output and "died" in output, output
    assert _processes_of(out) == [], "node processes left behind"
    # without a key of the user's the fleet signs with one made for the run, and says so
    assert "signed with a key made for this run" in output, output
    log = (out / "logs" / "robot_0_consensus.log").read_text()
    assert "signed with the fleet key" in log and "UNSIGNED" not in log
    if not keep_going:
        assert proc.returncode == 1, output
        return
    assert proc.returncode == 0, output
    assert "world reported robot 1 simulator dead" in output and "world reported robot 1 estimator dead" in output
    run = json.loads((out / "run.json").read_text())
    assert run["completed"] and run["exit_status"] == 0
    dead = {(e["robot"], e["node"]) for e in run["events"] if e.get("event") == "dead"}
    assert {(1, "estimator"), (1, "simulator")} <= dead, run["events"]
    assert (out / "tracking_errors.json").is_file()


# ------------------------------------------------------------------------------------------------
# 3. ring token loss and duplication
# ------------------------------------------------------------------------------------------------
def test_rounds_complete_under_token_loss_and_duplication(ros_context, executor):
    ring = ConsensusRing(ros_context, executor, 3, fault_drop=0.2, fault_duplicate=0.2, max_retries=6)
    data = {u: {r: make_samples(r, u, (0, 4)) for r in range(3)} for u in range(1, 7)}
    try:
        for update, samples in data.items():
            ring.feed(update, 0, samples)
            models = ring.wait_models(update, 0, timeout=60)
            c0 = coefficients(models[0])
            for r, m in models.items():
                assert list(m.contributors) == [0, 1, 2], (update, r, list(m.contributors))
                c = coefficients(m)
                assert sorted(c) == [0, 4]
                assert all(c[p].tobytes() == c0[p].tobytes() for p in c), "robots disagree"
            for patch, theta in c0.items():
                ref = pooled_fit(samples, patch)
                assert np.max(np.abs(theta - ref)) < 1e-8 * np.max(np.abs(ref)), (update, patch)
        spin_until(executor, lambda: all(len(ring.status[r]) >= len(data) for r in range(3)), 5.0)
        last = {r: ring.last_status(r) for r in range(3)}
        injected = {r: dict(ring.nodes[r].injected) for r in range(3)}
    finally:
        ring.close()
    print("\nring under 20 % loss and 20 % duplication (per robot: rounds completed, messages sent, "
          "retransmissions, duplicates received, injected drops / duplications):")
    for r, st in last.items():
        print(f"  robot {r}: rounds {st.rounds_completed}, sent {st.messages_sent}, "
              f"retransmissions {st.retransmissions}, duplicates {st.duplicates}, "
              f"dropped {injected[r]['dropped']}, duplicated {injected[r]['duplicated']}")
    assert sum(st.retransmissions for st in last.values()) > 0
    assert sum(st.duplicates for st in last.values()) > 0
    assert all(st.rounds_completed >= len(data) for st in last.values())


# ------------------------------------------------------------------------------------------------
# 4. malformed input on every subscribed topic (node level: exact counts, logged once per kind)
# ------------------------------------------------------------------------------------------------
def _stamp(t_ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def _sensors(t_ns: int, wheels=(5.0, 5.0), pos=(0.0, 0.0), yaw_q=None):
    enc = JointState()
    enc.header.stamp = _stamp(t_ns)
    enc.name, enc.velocity = list(WHEEL_JOINTS), [float(w) for w in wheels]
    gps = Odometry()
    gps.header.stamp, gps.header.frame_id = _stamp(t_ns), "map"
    gps.pose.pose.position.x, gps.pose.pose.position.y = (float(v) for v in pos)
    gps.twist.twist.linear.x = 0.3
    imu = Imu()
    imu.header.stamp = _stamp(t_ns)
    imu.orientation = yaw_q or Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    imu.angular_velocity.z = 0.1
    return enc, gps, imu


class WallStamps:
    """Stamps for nodes that run on the wall clock (no /clock): each new one is at least the wall
    clock and a step after the previous one.

    The controller answers every sensor pair it accepts with a wheel command carrying the pair's
    stamp. Stamps of the form `base + k * DT_NS` therefore put commands up to a few steps ahead of
    the wall clock, and a command the test stamped with the wall clock afterwards was older than
    them whenever the test ran faster than those steps (an idle machine): the simulator held the
    controller's command and counted the test's as stale. Taking every stamp from here orders the
    test's messages after everything the nodes answered, whatever the machine's speed."""

    def __init__(self) -> None:
        self.last_ns = 0

    def next(self) -> int:
        self.last_ns = max(time.time_ns(), self.last_ns + DT_NS)
        return self.last_ns


def _bad_models() -> list[SlipModel]:
    """Malformed SlipModels, one per kind of damage."""
    fm = FEATURES
    good = PatchModel(4, np.zeros((3, fm.num_features)), fm, np.array([[1.0, 9.0], [1.0, 9.0]]), 100)

    def model(**change) -> SlipModel:
        msg = patch_models_to_msg({4: good}, fm, robot=0, round_id=50, update=0, irls_iteration=0,
                                  contributors=[0], skipped=[])
        patch = msg.patches[0]
        for k, v in change.items():
            if k in ("feature_set", "degree"):
                setattr(msg, k, v)
            else:
                setattr(patch, k, v)
        return msg
    coeffs = [0.0] * (3 * fm.num_features)
    return [model(coefficients=[math.nan] + coeffs[1:]), model(coefficients=coeffs[:-1]),
            model(patch=99), model(feature_set="bogus"), model(degree=10 ** 6),
            model(input_min=[9.0, 1.0], input_max=[1.0, 9.0]), model(input_max=[math.inf, 9.0])]


def _bad_local_information() -> list[LocalInformationMsg]:
    X, Y, rng = make_samples(0, 1, (4,))[4]
    good = LocalInformation(0, 1, {4: robot_contribution(X, Y, input_range=rng)})

    def info(robot=0, **change) -> LocalInformationMsg:
        msg = local_information_to_msg(LocalInformation(robot, 1, good.patches), FEATURES, 0)
        for k, v in change.items():
            if k in ("feature_set", "degree"):
                setattr(msg, k, v)
            else:
                setattr(msg.patches[0], k, v)
        return msg
    upper = list(local_information_to_msg(good, FEATURES).patches[0].information_upper)
    return [info(information_upper=[math.nan] + upper[1:]), info(information_upper=upper[:-3]),
            info(robot=1), info(degree=10 ** 6), info(residual_histogram=[1, 2, 3]),
            info(num_features=7), info(input_range=[1.0, math.inf, 1.0, 9.0])]


def _bad_tokens() -> list[tuple[str, str]]:
    """(text, expected rejection kind) for ring_inbox of robot 0 in an unsigned ring [0, 1]."""
    info = LocalInformation(1, 1001, {})
    good = encode_token(Token("collect", 5, 1, 1, 1, 0, (1, 0), (), RoundSums.of(info)))
    return [
        (good[: len(good) // 2], "bad_json"),
        ("definitely { not json", "bad_json"),
        (good.replace('"version":3', '"version":2'), "version"),
        ("[" + "1," * (DEFAULT_MAX_BYTES // 2 + 50_000) + "1]", "too_large"),   # over the limit
        (good.replace('"hop":1', '"hop":NaN'), "non_finite"),
        (good.replace('"hop":1', '"hop":Infinity'), "non_finite"),
        (good.replace('"sender":1', '"sender":7'), "unknown_robot"),
        (good.replace('"hop":1', '"hop":1,"hop":1'), "duplicate"),
    ]


def test_every_node_rejects_malformed_input_logs_once_per_kind_and_keeps_running(
        ros_context, executor, capfd, monkeypatch):
    monkeypatch.delenv("SLIP_FLEET_KEY", raising=False)
    ov = lambda **v: parameter_overrides({"robot": 0, **v})  # noqa: E731
    sim = SimulatorNode(context=ros_context, namespace="/robot_0", parameter_overrides=ov())
    ctl = ControllerNode(context=ros_context, namespace="/robot_0", parameter_overrides=ov(strategy="irls"))
    # no update during the test (its first one would publish local information); the nodes run on
    # the wall clock, so "never" is far ahead of it
    est = EstimatorNode(context=ros_context, namespace="/robot_0", parameter_overrides=ov(first_update_time=4e9))
    con = ConsensusNode(context=ros_context, namespace="/robot_0", parameter_overrides=ov(ring=[0, 1]))
    chaos = Node("chaos", context=ros_context)
    for n in (sim, ctl, est, con, chaos):
        executor.add_node(n)
    pub = {name: chaos.create_publisher(typ, f"/robot_0/{name}", qos) for name, typ, qos in [
        ("encoders", JointState, SENSOR_QOS), ("gps", Odometry, SENSOR_QOS), ("imu", Imu, SENSOR_QOS),
        ("wheel_cmd", JointState, RELIABLE_QOS), ("slip_model", SlipModel, ESTIMATE_QOS),
        ("local_information", LocalInformationMsg, ESTIMATE_QOS), ("ring_inbox", String, RELIABLE_QOS)]}
    assert spin_until(executor, lambda: pub["gps"].get_subscription_count() >= 2 and all(
        p.get_subscription_count() >= 1 for p in pub.values()), 20)

    def send(name: str, msg, cond) -> None:
        pub[name].publish(msg)
        assert spin_until(executor, cond, 10.0), (
            f"{name} message never handled: {est.rejected_inputs} {dict(est.slip_map.rejected)} {ctl.rejected}")

    def triple(t_ns: int, cond, **kw) -> None:
        enc, gps, imu = _sensors(t_ns, **kw)
        pub["encoders"].publish(enc)
        pub["gps"].publish(gps)
        send("imu", imu, cond)

    nan_q = Quaternion(x=0.0, y=0.0, z=math.nan, w=1.0)
    bad_models, bad_infos, bad_tokens = _bad_models(), _bad_local_information(), _bad_tokens()
    stamps = WallStamps()          # these nodes run on the wall clock (no /clock)
    for k in range(2):                                    # twice: the second round is not logged
        smap = est.slip_map.rejected
        n = smap["non_finite"]
        triple(stamps.next(), lambda: smap["non_finite"] == n + 1, wheels=(math.nan, 5.0))
        triple(stamps.next(), lambda: smap["non_finite"] == n + 2, pos=(math.inf, 0.0))
        triple(stamps.next(), lambda: smap["non_finite"] == n + 3, yaw_q=nan_q)
        m = est.rejected_inputs.get("encoders", 0)
        triple(stamps.next(), lambda: est.rejected_inputs.get("encoders", 0) == m + 1, wheels=(5.0,))
        s = est.rejected_inputs.get("stamp", 0)
        triple(-3 * 1_000_000_000, lambda: est.rejected_inputs.get("stamp", 0) == s + 3)     # negative
        triple((2 ** 31 - 1) * 1_000_000_000, lambda: est.rejected_inputs.get("stamp", 0) == s + 6)  # 2038
        # a replay of a step long gone (10 s before the clock): neither files nor controls it
        c, e = ctl.rejected.get("stale_stamp", 0), est.rejected_inputs.get("stale_stamp", 0)
        triple(time.time_ns() - 10 * 1_000_000_000, lambda: ctl.rejected.get("stale_stamp", 0) == c + 1
               and est.rejected_inputs.get("stale_stamp", 0) == e + 1)
        for i, vel in enumerate(([math.nan, 1.0], [1.0, 2.0, 3.0], [math.inf, 0.0], [])):
            c = sim.rejected_commands
            cmd = JointState(name=list(WHEEL_JOINTS), velocity=[float(v) for v in vel])
            send("wheel_cmd", cmd, lambda c=c: sim.rejected_commands == c + 1)
        for msg in bad_models:
            c = ctl.rejected.get("slip_model", 0)
            send("slip_model", msg, lambda c=c: ctl.rejected.get("slip_model", 0) == c + 1)
        for msg in bad_infos:
            c = con.rejected_local
            send("local_information", msg, lambda c=c: con.rejected_local == c + 1)
        for text, kind in bad_tokens:
            c = con.ring.stats[f"rejected_{kind}"]
            send("ring_inbox", String(data=text), lambda c=c, kind=kind: con.ring.stats[f"rejected_{kind}"] == c + 1)

    # counted: exactly what was sent
    assert est.slip_map.rejected["non_finite"] == 6
    assert est.rejected_inputs == {"encoders": 2, "stamp": 12, "stale_stamp": 2}, est.rejected_inputs
    assert ctl.rejected["non_finite_sensor"] == 4 and ctl.rejected["stamp"] == 8, ctl.rejected
    assert ctl.rejected["stale_stamp"] == 2, ctl.rejected
    assert ctl.rejected["slip_model"] == 2 * len(bad_models) and ctl.model_round == 0
    assert sim.rejected_commands == 8
    assert con.rejected_local == 2 * len(bad_infos) and con.current_key is None
    for kind in {k for _, k in bad_tokens}:
        assert con.ring.stats[f"rejected_{kind}"] == 2 * sum(1 for _, k2 in bad_tokens if k2 == kind), kind
    assert con.ring.stats["internal_errors"] == 0

    # ... and each kind logged once
    err = capfd.readouterr().err
    once = ["rejecting malformed/non-finite wheel command", "rejected slip_model", "rejected non_finite_sensor",
            "rejected encoders", "rejected local information"] + \
           [f"rejected a ring token: {k}" for k in sorted({k for _, k in bad_tokens})]
    for line in once:
        assert err.count(line) == 1, (line, err.count(line))
    assert err.count("rejected stamp") == 2      # controller and estimator, once each
    assert err.count("rejected stale_stamp") == 2

    # still running: a good command, a good sensor pair, good local information are used
    # (newer than the commands the controller sent: an older one would be ignored as stale)
    good_cmd = JointState(name=list(WHEEL_JOINTS), velocity=[1.5, 2.5])
    good_cmd.header.stamp = _stamp(stamps.next())
    send("wheel_cmd", good_cmd, lambda: sim.command == (1.5, 2.5))
    stale = sim.stale_commands
    old_cmd = JointState(name=list(WHEEL_JOINTS), velocity=[9.0, 9.0])
    old_cmd.header.stamp = _stamp(time.time_ns() - 10 * 1_000_000_000)
    send("wheel_cmd", old_cmd, lambda: sim.stale_commands == stale + 1)
    assert sim.command == (1.5, 2.5)
    steps = ctl.steps
    # a forged pair stamped ahead does not lock out the real ones that follow it
    triple(stamps.next() + 2 * 1_000_000_000, lambda: ctl.steps == steps + 1)
    triple(stamps.next(), lambda: ctl.steps == steps + 2)
    good_info = local_information_to_msg(LocalInformation(0, 1, {}), FEATURES, 0)
    send("local_information", good_info, lambda: con.current_key == 1000)

    # unmatched sensor messages stay bounded
    for i in range(3 * MAX_PENDING):
        t_ns = stamps.next()
        enc, gps, _ = _sensors(t_ns)
        pub["encoders"].publish(enc)
        waiting = (est.sensors.pending["gps"], est.sensors.pending["encoders"], ctl.sensors.pending["gps"])
        send("gps", gps, lambda t_ns=t_ns: all(t_ns in w for w in waiting))
        assert all(len(w) <= MAX_PENDING for w in waiting)
    assert [len(w) for w in waiting] == [MAX_PENDING] * 3


@pytest.mark.slow
def test_fleet_finishes_its_run_under_malformed_input_on_every_topic(ros_context, tmp_path):
    """Two robots, signed (ring, models, estimates); a chaos node throws malformed messages at every
    topic of every robot all run long. The run completes and the model equals the centralised fit.
    Its models and estimates are unsigned, so they are refused before they are parsed (their
    parsing is checked unsigned, in the test above)."""
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(b"chaos-test-fleet-key")
    rounds = 2
    plan = plan_for(2, laps=0.75, rounds=rounds)          # updates at 11.8 and 13.6 s sim
    keyed = {"key_file": str(key_file)}
    with InProcessFleet(plan, ros_context, robot_overrides={"consensus": {**FAST, **keyed}, "controller": keyed,
                                                            "estimator": keyed},
                        world_overrides={"step_timeout": 60.0}) as fleet:
        models = record_messages(fleet, SlipModel, "slip_model")
        status = record_messages(fleet, ConsensusStatus, "consensus_status")
        snapshots = capture_update_snapshots(fleet)
        chaos = Node("chaos", context=ros_context)
        fleet.executor.add_node(chaos)
        pubs = {}
        for r in plan.robots:
            for name, typ, qos in [("encoders", JointState, SENSOR_QOS), ("gps", Odometry, SENSOR_QOS),
                                   ("imu", Imu, SENSOR_QOS), ("wheel_cmd", JointState, RELIABLE_QOS),
                                   ("slip_model", SlipModel, ESTIMATE_QOS),
                                   ("local_information", LocalInformationMsg, ESTIMATE_QOS),
                                   ("ring_inbox", String, RELIABLE_QOS)]:
                pubs[(r, name)] = chaos.create_publisher(typ, f"/robot_{r}/{name}", qos)
        bad_models, bad_infos, bad_tokens = _bad_models(), _bad_local_information(), _bad_tokens()
        thrown = [0]

        def throw() -> None:
            """One malformed message per topic and robot; sensors stamped in the past (off the
            step grid), so the lockstep is not disturbed."""
            k = thrown[0]
            thrown[0] += 1
            t_ns = max(fleet.world.now_ns - 500_000_000, 0) + 1_000_000
            for r in plan.robots:
                enc, gps, imu = _sensors(t_ns, wheels=(math.nan, 1.0) if k % 2 else (1.0,),
                                         pos=(math.inf, 0.0) if k % 3 == 0 else (0.0, 0.0))
                for name, msg in (("encoders", enc), ("gps", gps), ("imu", imu)):
                    pubs[(r, name)].publish(msg)
                pubs[(r, "wheel_cmd")].publish(JointState(name=list(WHEEL_JOINTS), velocity=[math.nan, 1.0]))
                pubs[(r, "slip_model")].publish(bad_models[k % len(bad_models)])
                info = bad_infos[k % len(bad_infos)]
                # entry 2 is "another robot's information on this robot's topic"; the rest are
                # damaged information of this robot
                info.robot = (r + 1) % len(plan.robots) if k % len(bad_infos) == 2 else r
                pubs[(r, "local_information")].publish(info)
                pubs[(r, "ring_inbox")].publish(String(data=bad_tokens[k % len(bad_tokens)][0]))
        chaos.create_timer(0.3, throw)
        assert fleet.run_until(lambda: fleet.world.finished, 300), f"stuck at t = {fleet.sim_time:.2f} s"
        # the junk sent before the clock started did not keep any node from reporting READY
        assert fleet.world.missing_at_start == [], fleet.world.missing_at_start
        nodes = fleet.nodes
        counts = {r: {"simulator.rejected_commands": nodes[(r, "simulator")].rejected_commands,
                      "controller.rejected": dict(nodes[(r, "controller")].rejected),
                      "estimator.rejected_inputs": dict(nodes[(r, "estimator")].rejected_inputs),
                      "slip_map.rejected": {k: v for k, v in nodes[(r, "estimator")].slip_map.rejected.items() if v},
                      "consensus.rejected_local": nodes[(r, "consensus")].rejected_local,
                      "consensus_status": status_kinds(status[r][-1]) if status[r] else {}}
                  for r in plan.robots}
        dead = set(fleet.world.dead)
    print(f"\nchaos: {thrown[0]} batches of malformed messages; rejections per robot:")
    for r, c in counts.items():
        print(f"  robot {r}: {c}")
    assert thrown[0] >= 5 and not dead
    for r, c in counts.items():
        assert c["simulator.rejected_commands"] > 0
        assert c["controller.rejected"].get("model_unsigned", 0) > 0
        assert c["controller.rejected"].get("non_finite_sensor", 0) > 0
        assert c["estimator.rejected_inputs"].get("encoders", 0) > 0 and c["slip_map.rejected"].get("non_finite", 0) > 0
        assert c["consensus.rejected_local"] > 0
        assert {"bad_json", "local_information_unsigned"} <= set(c["consensus_status"]), c["consensus_status"]
    # the global model of each update is the centralised fit of the robots' own samples
    checked = 0
    for update, per_robot in snapshots.items():
        final = {r: finals(models[r], rounds).get(update) for r in plan.robots}
        assert all(m is not None and list(m.contributors) == [0, 1] for m in final.values()), update
        m0, m1 = final[0], final[1]
        assert [list(p.coefficients) for p in m0.patches] == [list(p.coefficients) for p in m1.patches]
        for p in m0.patches:
            parts = [per_robot[r][p.patch] for r in plan.robots if p.patch in per_robot[r]]
            ref = centralised_fleet_irls(np.vstack([a for a, _ in parts]), np.vstack([b for _, b in parts]),
                                         rounds)[-1].theta
            got = np.asarray(p.coefficients).reshape(ref.shape)
            assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9, (update, p.patch)
            checked += 1
    print(f"  models checked against the centralised fit: {checked} patch fits in {len(snapshots)} updates")
    assert checked >= 1


# ------------------------------------------------------------------------------------------------
# 5. ill-conditioned or empty patches: no update, the previous model is kept
# ------------------------------------------------------------------------------------------------
def test_ill_conditioned_or_empty_patch_keeps_the_previous_model(ros_context, executor):
    ring = ConsensusRing(ros_context, executor, 2)
    ctl = ControllerNode(context=ros_context, namespace="/robot_0",
                         parameter_overrides=parameter_overrides({"robot": 0, "strategy": "irls"}))
    executor.add_node(ctl)
    try:
        first = {r: make_samples(r, 1, (0, 4, 8)) for r in range(2)}
        ring.feed(1, 0, first)
        m1 = ring.wait_models(1, 0)[0]
        assert spin_until(executor, lambda: ctl.model_round == m1.round, 10)
        c1 = coefficients(m1)
        assert sorted(c1) == [0, 4, 8]
        # update 2: patch 0 rich; patch 4 has 3 samples in all (p = 10 features); patch 8 only
        # constant wheel speeds (rank one): neither can be fitted
        second = {r: make_samples(r, 2, (0,)) for r in range(2)}
        second[0].update(make_samples(0, 2, (4,), n=3))
        for r in range(2):
            second[r].update(make_samples(r, 2, (8,), n=200, wheels=(4.0, 6.0)))
        ring.feed(2, 0, second)
        m2 = ring.wait_models(2, 0)[0]
        assert spin_until(executor, lambda: ctl.model_round == m2.round, 10)
        c2 = coefficients(m2)
        assert sorted(c2) == [0], "an ill-conditioned or empty patch must not be in the model"
        assert np.max(np.abs(c2[0] - pooled_fit(second, 0))) < 1e-8 * np.max(np.abs(c2[0]))
        held = ctl.predictor.models
        assert held[0].theta.tobytes() == c2[0].tobytes()         # updated
        assert held[4].theta.tobytes() == c1[4].tobytes()         # kept
        assert held[8].theta.tobytes() == c1[8].tobytes()         # kept
    finally:
        ring.close()


# ------------------------------------------------------------------------------------------------
# 6. Ctrl-C while recording (with the viewer): every node stops on the SIGINT the orchestrator
#    forwards; the bag is readable and holds every message up to the stop
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_ctrl_c_during_recording_leaves_a_complete_bag(tmp_path, clock_watcher):
    from rosbags.highlevel import AnyReader

    from slip_common.typestore import fleet_typestore
    out, port = tmp_path / "run", free_port()
    proc = _start_fleet(out, "--strategy", "none", "--laps", "3", "--view", str(port))
    try:
        clock_watcher.wait_sim_time(1.0, proc)   # 50 steps (the assertion below needs > 25)
        wait_until(lambda: listening(port) or proc.poll() is not None, 120, f"the viewer listening on {port}")
        nodes = {Path(cmd.split("--params-file")[1].split()[0]).stem for _, cmd in _processes_of(out)}
        assert {"recorder", "viewer", "world"} <= nodes, nodes
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    # none needed SIGTERM or SIGKILL (the orchestrator names any that did)
    assert "did not stop" not in output, output
    assert _processes_of(out) == [], "node processes left behind"
    assert not listening(port), "the viewer's port still listens"
    stamps: dict[str, list[int]] = {}
    wanted = {"/clock", "/lockstep/tick"} | {f"/robot_{r}/{t}" for r in (0, 1)
                                             for t in ("tracking_status", "ground_truth", "wheel_cmd", "slip_samples")}
    with AnyReader([out / "bag"], default_typestore=fleet_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        assert {c.topic for c in conns} == wanted
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            st = msg.clock if conn.topic in ("/clock", "/lockstep/tick") else msg.header.stamp
            stamps.setdefault(conn.topic, []).append(st.sec * 1_000_000_000 + st.nanosec)
    last_clock = max(stamps["/lockstep/tick"])
    steps = last_clock // DT_NS
    clock_every = 5 * DT_NS                  # /clock: every world.clock_period (0.1 s)
    print(f"\nbag after Ctrl-C: {steps} steps on /lockstep/tick; per topic " +
          ", ".join(f"{t} {len(v)}" for t, v in sorted(stamps.items())))
    assert steps > 25, "the clock hardly ran"
    for topic, v in stamps.items():
        # every step once, from step 0 (READY waits until the recorder has matched both ends
        # of every topic: slip_common.readiness), with no gap, up to the stop
        every = clock_every if topic == "/clock" else DT_NS
        assert min(v) == 0, (topic, min(v))
        assert v == list(range(min(v), max(v) + 1, every)), (topic, len(v), max(v))
        assert max(v) >= last_clock - 2 * max(every, DT_NS), (topic, max(v), last_clock)


# ------------------------------------------------------------------------------------------------
# bounded buffers (the soak's light cousin: bench/soak.py prints the figures of a long run)
# ------------------------------------------------------------------------------------------------
def test_buffers_stay_bounded_over_many_samples_and_rounds():
    terrain = TerrainMap.seed_default()
    smap = SlipMap(terrain, FEATURES, max_samples_per_patch=50, warmup_time=0.0, start_time=0.0,
                   max_wheel_accel=None, rng=np.random.default_rng(0))
    rng = np.random.default_rng(1)
    n = 20_000
    t = np.arange(n) * 0.02
    wl, wr = rng.uniform(1, 10, n), rng.uniform(1, 10, n)
    smap.add_samples(t, np.zeros(n), np.zeros(n), wl, wr, *rng.normal(0, 0.01, (3, n)))
    assert smap.buffer_sizes.max() == 50 and smap.samples_seen.sum() == n

    # three ring nodes over an instant loopback, 300 rounds with a new estimate each
    ids = [0, 1, 2]
    cfg = ProtocolConfig(ack_timeout=0.1, round_period=0.05, round_timeout=1.0)
    nodes = {i: RingNode(i, ids, cfg) for i in ids}
    sizes = []
    now = 0.0
    for k in range(150):
        queue = []
        for i in ids:
            X, Y, r = make_samples(i, k, (k % 9,), n=20)[k % 9]
            info = LocalInformation(i, k, {k % 9: robot_contribution(X, Y, input_range=r)})
            queue += [(i, o) for o in nodes[i].on_local_estimate(info, now)]
        for _ in range(3):
            now += 0.05
            queue += [(i, o) for i in ids for o in nodes[i].on_tick(now)]
            while queue:
                sender, o = queue.pop(0)
                queue += [(o.to, x) for x in nodes[o.to].on_message(sender, o.text, now)]
        for node in nodes.values():
            node.pop_results()
        sizes.append(max(len(n._rounds) + len(n._pending) for n in nodes.values()))
    assert nodes[0].stats["rounds_completed"] >= 149      # a model per estimate after the start
    assert max(sizes[30:]) <= max(sizes[:30]), sizes
