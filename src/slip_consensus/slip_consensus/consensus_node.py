"""Consensus node (one per robot): the ring token protocol over topics, and the global model.

Each robot has one inbox topic, /robot_<i>/ring_inbox (std_msgs/String, JSON tokens of
slip_consensus.token_codec). The pure state machine token_protocol.RingNode decides what to send
to whom; this node feeds it the messages it receives, its estimator's local information
(`local_information`) and wall-clock ticks (protocol timeouts are wall time: the sim clock is
held during updates), and publishes what it returns on the peers' inboxes.

The ring's first pass sums the robots' information; the robot that closes a round (the leader)
decides whether to conclude it: when every robot of the ring is in the sum, or, once
`partial_after` has passed since this update began here, without the robots that are missing
(taken as dead); otherwise it runs the round again after `resync_delay`. It solves the sum once
(fleet_round.solve_sums, which also tells against the model of the update's round before whether
the update's rounds end here: `convergence_tolerance`) and the second pass carries the model to
every robot, which publishes it on `slip_model` (reliable, transient local) for the controller
and the estimator: the model of its current (update, IRLS round), or of a later round of it when
this robot was left out of one (its estimator goes on from there). Statistics go to `consensus_status`.

With the fleet key (`key_file`, or the SLIP_FLEET_KEY environment variable: slip_common.fleet_key)
ring tokens carry an HMAC-SHA256, and so do the models it publishes; local information that its
estimator did not sign is refused (slip_common.message_auth). Without a key the node runs unsigned
and says so.
Fault injection for tests: `fault_drop` / `fault_duplicate` drop or repeat outgoing messages;
`fault_hang_on_shutdown` blocks the node's shutdown for good, holding the interpreter lock
(slip_common.ros_util.StopWatchdog bounds it).
Rejected input (ring tokens by kind, see token_codec.ERROR_KINDS, and local information) is
logged once per kind and counted (`consensus_status` rejected_kinds / rejected_counts).

A restarted node continues the model round numbering of the model its controller holds (read
once from `tracking_status`), so the controller does not take its models for stale ones.
"""
from __future__ import annotations

import ctypes
import time
from collections import deque
from typing import Optional

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from slip_common.message_auth import REASONS, node_fleet_key, sign, verify
from slip_common.readiness import Readiness
from slip_common.ros_util import (
    LOCKSTEP_ACK_TOPIC,
    RELIABLE_QOS,
    ParameterValidationError,
    declare_parameters,
    qos_for,
    run_node,
)
from slip_common.topics import CONSENSUS_STATUS, LOCAL_INFORMATION, RING_INBOX, SLIP_MODEL, TRACKING_STATUS
from slip_consensus.fleet_round import round_key, solve_sums, split_key
from slip_consensus.params import CONSENSUS_PARAMS
from slip_consensus.token_codec import ERROR_KINDS, REJECTION_HINTS, RoundSolution, RoundSums
from slip_consensus.token_protocol import ProtocolConfig, RingNode, RoundResult
from slip_estimator.instantaneous import InstantaneousFeatureMap
from slip_estimator.msg_conversions import msg_to_local_information, patch_models_to_msg
from slip_estimator.position_map import PositionFeatureMap
from slip_estimator.slip_map import PatchModel
from slip_msgs.msg import ConsensusStatus, SlipModel, StepAck, TrackingStatus
from slip_msgs.msg import LocalInformation as LocalInformationMsg

DONE_KEYS_KEPT = 64


class ConsensusNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("consensus", **kwargs)
        p = declare_parameters(self, CONSENSUS_PARAMS)
        self.robot = int(p["robot"])
        self.ring_order = [int(r) for r in p["ring"]]
        if self.robot not in self.ring_order:
            raise ParameterValidationError(
                f"{self.get_fully_qualified_name()}: robot {self.robot} is not in 'ring' {self.ring_order}")
        key = node_fleet_key(self, p, "ring tokens, the models it publishes and the local information it takes")
        self.key = key
        self.p = p
        config = ProtocolConfig(ack_timeout=p["ack_timeout"], max_retries=int(p["max_retries"]),
                                round_timeout=p["round_timeout"], round_period=p["round_period"],
                                hold_timeout=p["hold_timeout"], max_token_bytes=int(p["max_token_bytes"]),
                                key=key)
        self.ring = RingNode(self.robot, self.ring_order, config, decide=self._decide)
        self.fault_rng = np.random.default_rng(int(p["fault_seed"]))
        self.features = None             # the feature map of the estimator's latest round
        self.nested_features: Optional[InstantaneousFeatureMap] = None   # its last round's, if nested
        self.current_key: Optional[int] = None
        # round keys whose global model is out; only the current key is ever looked up, so the
        # last few are enough (bounded: a long run must not grow it)
        self.done_keys: deque[int] = deque(maxlen=DONE_KEYS_KEPT)
        self.last_solution: Optional[RoundSolution] = None   # of the newest key published here
        self.model_round = 0
        self.bytes_sent = 0
        self.bytes_received = 0
        self.rejected_local_kinds: dict[str, int] = {}
        self.logged_kinds: set[str] = set()
        self.injected = {"dropped": 0, "duplicated": 0}
        self.last_round_wall = 0.0
        self.key_since_wall = time.monotonic()
        self.t0 = time.monotonic()
        self.resync_at: Optional[float] = None
        self.update_seen: dict[int, float] = {}   # update -> wall time it was first seen here
        self.update_stamp = Time()

        self.inbox_pubs = {r: self.create_publisher(String, RING_INBOX.of_robot(r), qos_for(RING_INBOX))
                           for r in self.ring_order if r != self.robot}
        self.model_pub = self.create_publisher(SlipModel, SLIP_MODEL.name, qos_for(SLIP_MODEL))
        self.status_pub = self.create_publisher(ConsensusStatus, CONSENSUS_STATUS.name, qos_for(CONSENSUS_STATUS))
        self.ack_pub = self.create_publisher(StepAck, LOCKSTEP_ACK_TOPIC, RELIABLE_QOS)
        inbox = self.create_subscription(String, RING_INBOX.of_robot(self.robot), self._on_inbox,
                                         qos_for(RING_INBOX))
        local = self.create_subscription(LocalInformationMsg, LOCAL_INFORMATION.name, self._on_local,
                                         qos_for(LOCAL_INFORMATION))
        # until the first status: the round of the model the controller holds (see the docstring)
        self._status_sub = self.create_subscription(TrackingStatus, TRACKING_STATUS.name, self._on_tracking,
                                                    qos_for(TRACKING_STATUS))
        self._status_seen = False
        self.create_timer(p["tick_period"], self._on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.readiness = Readiness(self, self.ack_pub, self.robot, "consensus",
                                   publishers=[(pub, 1) for pub in self.inbox_pubs.values()] + [(self.model_pub, 0)],
                                   subscriptions=[(local, 1), (inbox, 0)])

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def destroy_node(self) -> None:
        if self.p["fault_hang_on_shutdown"]:
            self.get_logger().warning("fault injection: blocking in the shutdown for good")
            # libc's pause() through PyDLL: a C call that keeps the interpreter lock, so no Python
            # thread of this process runs again (a signal ends one pause, the loop starts the next)
            block = ctypes.PyDLL(None).pause
            while True:
                block()
        super().destroy_node()

    # ---- transport ----------------------------------------------------------------------------
    def _send(self, outgoing) -> None:
        for out in outgoing:
            pub = self.inbox_pubs.get(out.to)
            if pub is None:
                continue
            copies = 1
            if self.p["fault_drop"] and self.fault_rng.random() < self.p["fault_drop"]:
                self.injected["dropped"] += 1
                copies = 0
            elif self.p["fault_duplicate"] and self.fault_rng.random() < self.p["fault_duplicate"]:
                self.injected["duplicated"] += 1
                copies = 2
            for _ in range(copies):
                pub.publish(String(data=out.text))
                self.bytes_sent += len(out.text)

    def _on_inbox(self, msg: String) -> None:
        self.bytes_received += len(msg.data)
        outgoing = self.ring.on_message(None, msg.data, self._now())
        # the model first, then the token: the next round waits for the leader's estimator, and
        # the model's pass round the ring runs ahead of the next round's sum anyway
        self._collect_results()
        self._send(outgoing)
        self._log_rejections()

    def _on_tick(self) -> None:
        if self._status_seen and self._status_sub is not None:
            self.destroy_subscription(self._status_sub)
            self._status_sub = None
        now = self._now()
        self._send(self.ring.on_tick(now))
        if self.resync_at is not None and now >= self.resync_at:
            self.resync_at = None
            # Not over a round of ours still on the ring (started meanwhile for a new estimate or
            # as the heartbeat): a new round id would make the robots it has not reached yet
            # refuse it as stale. That round is judged when it is back.
            if self.ring.is_leader and self.ring.leading_round is None:
                self._send(self.ring.start_round(now))
        self._collect_results()

    def _log_rejections(self) -> None:
        """Log the first rejected token of each kind (the protocol counts them all)."""
        st = self.ring.stats
        for kind in ERROR_KINDS + ("internal_errors",):
            name = kind if kind == "internal_errors" else f"rejected_{kind}"
            if st[name] and kind not in self.logged_kinds:
                self.logged_kinds.add(kind)
                hint = f" ({REJECTION_HINTS[kind]})" if kind in REJECTION_HINTS else ""
                self.get_logger().error(f"rejected a ring token: {kind}{hint} (further ones counted, not logged)")

    def _on_tracking(self, msg: TrackingStatus) -> None:
        if not self._status_seen:
            self._status_seen = True
            # (below 2^31: a bogus huge value would overflow the uint32 round ids)
            if self.model_round < int(msg.model_round) < 2 ** 31:
                self.model_round = int(msg.model_round)
                self.get_logger().info(f"controller holds model round {msg.model_round}: continuing from there")

    # ---- local information ------------------------------------------------------------------------
    def _on_local(self, msg: LocalInformationMsg) -> None:
        reason = verify(msg, self.key)
        if reason is not None:
            self._reject_local(reason, f"local information {REASONS[reason]}")
            return
        try:
            info, features, iteration = msg_to_local_information(msg)
            if info.robot != self.robot:
                raise ValueError(f"local information of robot {info.robot} on robot {self.robot}'s topic")
            key = round_key(info.fit_index, iteration)
            info.fit_index = key
            outgoing = self.ring.on_local_estimate(info, self._now())
        except ValueError as exc:
            self._reject_local("malformed", f"local information: {exc}")
            return
        self.features, self.current_key, self.key_since_wall = features, key, time.monotonic()
        if isinstance(features, InstantaneousFeatureMap):
            self.nested_features = features
        self.update_seen.setdefault(split_key(key)[0], self.key_since_wall)
        while len(self.update_seen) > DONE_KEYS_KEPT:     # bounded, as done_keys
            del self.update_seen[min(self.update_seen)]
        self.update_stamp = msg.header.stamp
        self._send(outgoing)

    def _reject_local(self, kind: str, detail: str) -> None:
        self.rejected_local_kinds[kind] = self.rejected_local_kinds.get(kind, 0) + 1
        if self.rejected_local_kinds[kind] == 1:
            self.get_logger().error(f"rejected {detail} (further ones of this kind counted, not logged)")

    @property
    def rejected_local(self) -> int:
        """Local information refused, all kinds."""
        return sum(self.rejected_local_kinds.values())

    # ---- rounds -> global model -----------------------------------------------------------------
    def _solve_features(self, sums: RoundSums):
        """(penalty, nested) for a sum: the position-aware map's prior, or the nested model when
        the sum has its columns (only the update's last round does)."""
        p = next(iter(sums.patches.values())).num_features if sums.patches else 0
        nested = self.nested_features
        if nested is not None and p == nested.num_features:
            return None, nested
        features = nested.map if nested is not None else self.features
        # the prior as a function of the sum's sample count (position_map.PositionFeatureMap.penalty)
        return (features.penalty if isinstance(features, PositionFeatureMap) else None), None

    def _decide(self, sums: RoundSums, ring: tuple[int, ...], skipped: tuple[int, ...]) -> Optional[RoundSolution]:
        """The leader's call on a returned sum (the module docstring): its model, or None."""
        if self.features is None or (self.done_keys and sums.key < max(self.done_keys)):
            return None      # nothing to solve with yet, or a sum of a round the fleet is past
        now = time.monotonic()
        seen = self.update_seen.setdefault(split_key(sums.key)[0], now)
        missing = set(self.ring_order) - set(sums.contributors)
        if missing and now - seen < self.p["partial_after"]:
            delay = self.p["resync_delay"]
            if missing <= self.ring.suspected:   # nothing changes before they count as dead
                delay = max(delay, seen + self.p["partial_after"] - now)
            self.resync_at = self._now() + delay
            return None
        penalty, nested = self._solve_features(sums)
        return solve_sums(sums, penalty=penalty, nested=nested, ridge=self.p["patch_ridge"],
                          previous=self.last_solution, tolerance=self.p["convergence_tolerance"])

    def _collect_results(self) -> None:
        for result in self.ring.pop_results():
            key = result.key
            if key in self.done_keys or (self.current_key is not None and key < self.current_key):
                continue     # a model we published, or of a round this robot is past
            self.done_keys.append(key)
            if self.last_solution is None or key > self.last_solution.key:
                self.last_solution = result.solution
            self._publish_model(result)

    def _publish_model(self, result: RoundResult) -> None:
        update, iteration = split_key(result.key)
        nested = self.nested_features
        map_features = nested.map if nested is not None else self.features
        models, scales, instantaneous = {}, {}, None
        for patch, ps in result.solution.patches.items():
            if ps.theta is None or ps.input_range is None:
                continue
            models[patch] = PatchModel(patch, ps.theta, map_features, ps.input_range, ps.num_samples)
            if ps.scale is not None:
                scales[patch] = ps.scale
            if nested is not None and ps.instantaneous is not None:
                instantaneous = (nested, ps.instantaneous)
        self.model_round += 1
        msg = patch_models_to_msg(models, map_features, robot=self.robot, round_id=self.model_round,
                                  update=update, irls_iteration=iteration, contributors=sorted(result.contributors),
                                  skipped=result.skipped, scales=scales, instantaneous=instantaneous,
                                  converged=result.solution.converged)
        msg.header.stamp = self.update_stamp
        self.model_pub.publish(sign(msg, self.key))
        self.last_round_wall = time.monotonic() - self.key_since_wall
        self._publish_status(result, iteration)

    def _publish_status(self, result, iteration: int) -> None:
        st = self.ring.stats
        s = ConsensusStatus()
        s.header.stamp = self.update_stamp
        s.robot, s.round, s.irls_iteration = self.robot, self.model_round, int(iteration)
        s.contributors = sorted(int(c) for c in result.contributors)
        s.skipped = [int(c) for c in result.skipped]
        s.rounds_completed = int(st["rounds_completed"])
        s.messages_sent, s.messages_received = int(st["sent"]), int(st["received"])
        s.bytes_sent, s.bytes_received = int(self.bytes_sent), int(self.bytes_received)
        s.retransmissions, s.duplicates = int(st["retransmissions"]), int(st["duplicates"])
        s.rejected = int(st["rejected"]) + self.rejected_local
        kinds = sorted(k for k in st if k.startswith("rejected_") and st[k])
        s.rejected_kinds = [k[len("rejected_"):] for k in kinds]
        s.rejected_counts = [int(st[k]) for k in kinds]
        for kind, count in sorted(self.rejected_local_kinds.items()):
            s.rejected_kinds.append("local_information" if kind == "malformed" else f"local_information_{kind}")
            s.rejected_counts.append(int(count))
        s.round_wall_time = float(self.last_round_wall)
        self.status_pub.publish(s)


def main(args: list[str] | None = None) -> int:
    return run_node(ConsensusNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
