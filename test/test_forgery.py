"""Forged input is inert in the default fleet: a node that does not belong publishes, while an
in-process fleet runs two model updates in its default security configuration (signed with a key
made for the run):

- schema-valid, in-bounds but false ring tokens, unsigned, into a robot's ring inbox;
- a forged global model with a higher round on a robot's slip_model (unsigned, and signed with
  another key);
- forged local information on a robot's local_information;
- a replay of a real model of the first update after the second one;
- a real model of robot 1 sent to robot 0.

The per-lap table, every robot's models and the model in use at the end equal those of the same
run without the forger, and each kind shows up in the counters of the node that refused it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import rclpy  # noqa: F401  (fails loudly when the ROS environment is missing)
from rclpy.node import Node
from std_msgs.msg import String

from slip_bringup.fleet_config import load_config, make_plan
from slip_bringup.inprocess import InProcessFleet
from slip_common.fleet_key import load_key
from slip_common.message_auth import sign, verify
from slip_common.ros_util import qos_for
from slip_common.topics import LOCAL_INFORMATION, RING_INBOX, SLIP_MODEL
from slip_consensus.token_codec import RoundSums, Token, encode_token
from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import robot_contribution
from slip_estimator.information import LocalInformation
from slip_estimator.msg_conversions import local_information_to_msg
from slip_msgs.msg import LocalInformation as LocalInformationMsg
from slip_msgs.msg import SlipModel

from ros_testing import record_messages

CIRCLE = [(2.0 * math.cos(2 * math.pi * k / 8), 1.2 * math.sin(2 * math.pi * k / 8)) for k in range(8)]
ROUNDS = 2
FORGED_ROUND = 10_000


def _plan():
    # two updates: half a lap in (9 s of sim) and a quarter lap later (13.5 s)
    cfg = load_config(None, {"robots": 2, "laps": 0.85, "seed": 5, "strategy": "irls",
                             "estimator.first_update_laps": 0.5, "estimator.update_laps": 0.25,
                             "trajectory.via_points": [list(p) for p in CIRCLE],
                             "trajectory.lap_time": 18.0, "trajectory.ramp_time": 2.0, "estimator.degree": 2,
                             "trajectory.start_gap": [3.0, 4.0], "estimator.irls_rounds": ROUNDS})
    return make_plan(cfg)


def _false_information(robot: int, features: FeatureMap, update: int) -> LocalInformation:
    """A plausible, in-bounds estimate of a slip five times the size of anything real."""
    rng = np.random.default_rng(robot)
    wl, wr = rng.uniform(2.0, 8.0, 200), rng.uniform(2.0, 8.0, 200)
    X = features.transform(wl, wr)
    Y = np.column_stack([0.25 + 0 * wl, -0.25 + 0 * wr, 0.3 + 0 * wl]) + rng.normal(0, 0.01, (200, 3))
    rng_in = np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]])
    return LocalInformation(robot, update, {0: robot_contribution(X, Y, input_range=rng_in),
                                            4: robot_contribution(X, Y, input_range=rng_in)})


class Forger:
    """The node that does not belong: it knows the topics and the message formats, not the key."""

    def __init__(self, fleet: InProcessFleet, real_models: dict[int, list]) -> None:
        self.node = Node("forger", context=fleet.context)
        fleet.executor.add_node(self.node)
        self.fleet, self.real = fleet, real_models
        self.features = FeatureMap.full(2, (0.0, 11.0))
        self.inbox = self.node.create_publisher(String, RING_INBOX.of_robot(1), qos_for(RING_INBOX))
        self.model_pub = self.node.create_publisher(SlipModel, f"/robot_0/{SLIP_MODEL.name}", qos_for(SLIP_MODEL))
        self.local = self.node.create_publisher(LocalInformationMsg, f"/robot_0/{LOCAL_INFORMATION.name}",
                                                qos_for(LOCAL_INFORMATION))
        self.sent: dict[str, int] = {}
        self.node.create_timer(0.25, self.attack)

    def _count(self, kind: str) -> None:
        self.sent[kind] = self.sent.get(kind, 0) + 1

    def attack(self) -> None:
        est = self.fleet.nodes[(0, "estimator")]
        update = max(est.update, 1)
        # false ring tokens, unsigned: a collect of robot 0's "estimate" to robot 1
        for rnd in (1, 2, 50):
            false = RoundSums.of(_false_information(0, self.features, 1000))
            token = Token("collect", rnd, 0, 1, 0, 1, (0, 1), (), false)
            self.inbox.publish(String(data=encode_token(token)))
            self._count("token")
        # a forged model with a far higher round, unsigned and under another key
        self.model_pub.publish(local_model(self.features, round_id=FORGED_ROUND))
        self.model_pub.publish(sign(local_model(self.features, round_id=FORGED_ROUND + 1), b"not-the-fleet-key"))
        self._count("model")
        # forged local information of robot 0, for the round its estimator is in
        info = local_information_to_msg(_false_information(0, self.features, update), self.features,
                                        est.round_in_update)
        self.local.publish(info)
        self._count("local")
        # replays: the real models of the first update once the second has begun, and robot 1's
        # latest real model to robot 0
        # what it captured of robot 0's, not its own
        real = [m for m in self.real[0] if m.round < FORGED_ROUND and m.robot == 0]
        first = [m for m in real if m.update == 1]
        if first and any(m.update == 2 for m in real):
            self.model_pub.publish(first[-1])
            self._count("replay")
        if self.real[1]:
            self.model_pub.publish(self.real[1][-1])
            self._count("foreign")


def local_model(features: FeatureMap, round_id: int) -> SlipModel:
    from slip_estimator.msg_conversions import patch_models_to_msg
    from slip_estimator.slip_map import PatchModel

    theta = np.zeros((3, features.num_features))
    theta[:, 0] = [0.4, -0.4, 0.3]     # a slip that drives the robot off its path
    models = {k: PatchModel(k, theta, features, np.array([[0.0, 11.0], [0.0, 11.0]]), 500) for k in range(9)}
    return patch_models_to_msg(models, features, robot=0, round_id=round_id, update=1, irls_iteration=0,
                               contributors=[0, 1], skipped=[])


def _run(ros_context, forge: bool):
    plan = _plan()
    with InProcessFleet(plan, ros_context) as fleet:
        assert fleet.key_file is not None, "the default in-process fleet makes a key for the run"
        models = record_messages(fleet, SlipModel, "slip_model")
        forger = Forger(fleet, models) if forge else None
        assert fleet.run_until(lambda: fleet.world.started, 60), "fleet never became READY"
        assert fleet.run_until(lambda: fleet.world.finished, 300), f"stuck at t = {fleet.sim_time}"
        fleet.monitor.flush()
        table = fleet.monitor.errors.rows()
        in_use = {r: (fleet.nodes[(r, "controller")].model_round,
                      {k: m.theta.copy() for k, m in fleet.nodes[(r, "controller")].patch_models.items()})
                  for r in plan.robots}
        counters = {
            "controller": dict(fleet.nodes[(0, "controller")].rejected),
            "estimator": dict(fleet.nodes[(0, "estimator")].rejected_inputs),
            "consensus_local": dict(fleet.nodes[(0, "consensus")].rejected_local_kinds),
            "ring": {k: v for k, v in fleet.nodes[(1, "consensus")].ring.stats.items()
                     if k.startswith("rejected_") and v},
        }
        sent = dict(forger.sent) if forger else {}
        # what each robot's consensus node published: the messages on its topic that its key
        # signs and that name it (the forger's and the replays' are not, or repeat one)
        key = load_key(fleet.key_file)
        real: dict[int, list] = {}
        for r, ms in models.items():
            seen = set()
            for m in ms:
                if verify(m, key) is None and m.robot == r and m.mac not in seen:
                    seen.add(m.mac)
                    real.setdefault(r, []).append((m.round, m.update, m.irls_iteration,
                                                   [list(p.coefficients) for p in m.patches]))
    return table, in_use, counters, sent, real


@pytest.mark.slow
def test_forged_tokens_models_and_estimates_change_nothing(ros_context):
    clean_table, clean_use, clean_counters, _, clean_models = _run(ros_context, forge=False)
    table, in_use, counters, sent, models = _run(ros_context, forge=True)
    print(f"\nforger sent {sent}; rejected: {counters}")
    assert sent.get("token") and sent.get("model") and sent.get("local"), sent
    assert sent.get("replay") and sent.get("foreign"), f"the run gave the forger nothing to replay: {sent}"
    assert table == clean_table
    assert models == clean_models and len(models[0]) >= 2 * ROUNDS
    for r in clean_use:
        assert in_use[r][0] == clean_use[r][0] and set(in_use[r][1]) == set(clean_use[r][1])
        for k, theta in clean_use[r][1].items():
            assert np.array_equal(in_use[r][1][k], theta)
    assert not any(clean_counters.values()), clean_counters
    ctl, est = counters["controller"], counters["estimator"]
    assert ctl.get("model_unsigned") and ctl.get("model_bad_signature"), ctl
    assert ctl.get("stale_model") and ctl.get("foreign_model"), ctl
    assert est.get("model_unsigned") and est.get("foreign_model"), est
    assert counters["consensus_local"].get("unsigned"), counters
    assert counters["ring"].get("rejected_unsigned"), counters
