"""The ring's state and the robots' scene, from the fleet's own messages (pure: no rclpy).

Who holds the token is read from the ring messages themselves (/robot_i/ring_inbox, the token
JSON of slip_consensus.token_codec): the recipient of the last "collect" or "distribute" token
holds it until the next one goes out. Each robot's update state comes from the model its
consensus node published (slip_model: update, IRLS iteration, round, contributors), its ring
statistics (consensus_status) and the model its controller uses (tracking_status). The viewer
only reads: a message it cannot parse is counted and skipped (the signature is the consensus
nodes' business, not the viewer's).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from slip_domain.geometry import TRACK_SPACING
from slip_view.markers import MarkerSpec, Rgba

TOKEN_KINDS = ("collect", "distribute")
NAMESPACE = "robots"
ROBOT_COLOURS: tuple[Rgba, ...] = ((0.12, 0.47, 0.71, 1.0), (1.0, 0.5, 0.05, 1.0), (0.17, 0.63, 0.17, 1.0),
                                   (0.84, 0.15, 0.16, 1.0), (0.58, 0.4, 0.74, 1.0), (0.55, 0.34, 0.29, 1.0),
                                   (0.89, 0.47, 0.76, 1.0), (0.5, 0.5, 0.5, 1.0), (0.74, 0.74, 0.13, 1.0),
                                   (0.09, 0.75, 0.81, 1.0))
TOKEN_COLOUR: Rgba = (1.0, 0.84, 0.0, 1.0)
BODY = (1.2 * TRACK_SPACING, TRACK_SPACING, 0.3)     # m: a box the size of the MAXXII, for the scene


@dataclass
class RobotState:
    robot: int
    model_update: int = -1
    model_round: int = -1
    irls_iteration: int = -1
    contributors: list[int] = field(default_factory=list)
    controller_round: int = 0
    lap: int = 0
    error_xy: float = 0.0
    rounds_completed: int = 0
    bytes_sent: int = 0
    retransmissions: int = 0
    pose: tuple[float, float, float] | None = None      # x, y (m), yaw (rad) from the ground truth


@dataclass
class TokenState:
    holder: int = -1
    kind: str = ""
    round: int = -1
    origin: int = -1
    hop: int = -1
    key: int = -1


class RingView:
    """The state of the ring and of each robot, fed message by message."""

    def __init__(self, robots: int) -> None:
        self.robots = {r: RobotState(r) for r in range(int(robots))}
        self.token = TokenState()
        self.messages = 0          # ring messages read (tokens, acks, greetings)
        self.unreadable = 0        # ring messages that were not a token's JSON

    def _robot(self, robot: int) -> RobotState | None:
        return self.robots.get(int(robot))

    def on_ring_message(self, receiver: int, text: str) -> None:
        """A message on robot ``receiver``'s inbox (token JSON); a token moves the holder."""
        try:
            token = json.loads(text)
            if not isinstance(token, dict) or token.get("schema") != "slip-token":
                raise ValueError("not a ring token")
            kind = str(token.get("kind", ""))
            self.messages += 1
            if kind not in TOKEN_KINDS:
                return
            body = token.get("sum") if kind == "collect" else token.get("result")
            key = int(body["key"]) if isinstance(body, dict) and "key" in body else -1
            self.token = TokenState(int(token.get("to", receiver)), kind, int(token.get("round", -1)),
                                    int(token.get("origin", -1)), int(token.get("hop", -1)), key)
        except (ValueError, TypeError, KeyError):
            self.unreadable += 1

    def on_model(self, robot: int, msg: Any) -> None:
        """A SlipModel (fields as slip_msgs/SlipModel) robot ``robot``'s consensus node published."""
        state = self._robot(robot)
        if state is None:
            return
        state.model_update, state.model_round = int(msg.update), int(msg.round)
        state.irls_iteration = int(msg.irls_iteration)
        state.contributors = sorted(int(c) for c in msg.contributors)

    def on_status(self, robot: int, msg: Any) -> None:
        """A ConsensusStatus (fields as slip_msgs/ConsensusStatus)."""
        state = self._robot(robot)
        if state is None:
            return
        state.rounds_completed, state.bytes_sent = int(msg.rounds_completed), int(msg.bytes_sent)
        state.retransmissions = int(msg.retransmissions)

    def on_tracking(self, robot: int, msg: Any) -> None:
        """A TrackingStatus (fields as slip_msgs/TrackingStatus)."""
        state = self._robot(robot)
        if state is None:
            return
        state.lap, state.controller_round = int(msg.lap), int(msg.model_round)
        error = float(msg.error_xy)
        state.error_xy = error if math.isfinite(error) else 0.0

    def on_pose(self, robot: int, x: float, y: float, yaw: float) -> None:
        state = self._robot(robot)
        if state is not None and all(math.isfinite(v) for v in (x, y, yaw)):
            state.pose = (float(x), float(y), float(yaw))

    def summary(self, stamp_ns: int) -> dict[str, Any]:
        """The ring's state as slip_view.channels.RING_SCHEMA describes it."""
        t = self.token
        return {"stamp_s": stamp_ns * 1e-9, "holder": t.holder, "pass": t.kind, "round": t.round,
                "origin": t.origin, "hop": t.hop, "key": t.key, "tokens": self.messages,
                "robots": [{"robot": s.robot, "model_update": s.model_update, "model_round": s.model_round,
                            "irls_iteration": s.irls_iteration, "contributors": list(s.contributors),
                            "controller_round": s.controller_round, "lap": s.lap, "error_xy": s.error_xy,
                            "rounds_completed": s.rounds_completed, "bytes_sent": s.bytes_sent,
                            "retransmissions": s.retransmissions, "holds_token": s.robot == t.holder}
                           for s in self.robots.values()]}

    def robot_markers(self) -> list[MarkerSpec]:
        """Each robot with a pose as a box at its true pose, in its colour, labelled with its name, its
        model (update, round) and what its controller uses; a gold sphere above the token's holder."""
        out = [MarkerSpec(NAMESPACE, 0, "delete_all")]
        for s in self.robots.values():
            if s.pose is None:
                continue
            x, y, yaw = s.pose
            colour = ROBOT_COLOURS[s.robot % len(ROBOT_COLOURS)]
            out.append(MarkerSpec(NAMESPACE, 1 + 3 * s.robot, "cube", (x, y, 0.5 * BODY[2]), yaw, BODY, colour))
            model = "no model" if s.model_update < 0 else f"update {s.model_update} round {s.model_round}"
            label = f"robot_{s.robot}\n{model}\nlap {s.lap}, e_xy {s.error_xy:.3f} m"
            out.append(MarkerSpec(NAMESPACE, 2 + 3 * s.robot, "text", (x, y, 0.9), scale=(0.0, 0.0, 0.22),
                                  text=label))
            if s.robot == self.token.holder:
                out.append(MarkerSpec(NAMESPACE, 3 + 3 * s.robot, "sphere", (x, y, 1.4), scale=(0.3, 0.3, 0.3),
                                      color=TOKEN_COLOUR))
        return out
