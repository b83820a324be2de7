"""Parameters of the consensus node, declared once (pure: no rclpy).

The node declares CONSENSUS_PARAMS (slip_common.ros_util.declare_parameters); the fleet
configuration (slip_bringup.config_schema) and docs/parameters.md read the same list. The ring
protocol's timing defaults are ProtocolConfig's, so the node, the fleet and the pure protocol agree.
"""
from __future__ import annotations

from typing import Any

from slip_common.params import (
    DERIVED,
    ROBOT_PARAM,
    SEED,
    TESTING,
    WAIT_FOR_RECORDER_PARAM,
    Param,
    at_least,
    non_negative,
    positive,
    probability,
)
from slip_common.shared_params import SECURITY_PARAMS
from slip_consensus.token_protocol import ProtocolConfig
from slip_estimator.fleet_irls import CONVERGENCE_TOLERANCE, PATCH_RIDGE


def _ring(v: Any) -> str | None:
    return None if len(v) >= 1 and len(set(v)) == len(v) else "must be distinct robot ids"


CONSENSUS_PARAMS: tuple[Param, ...] = (
    ROBOT_PARAM,
    Param("ring", [0, 1, 2, 3, 4], "Robot ids in ring order (neighbours are adjacent entries; the fleet: "
          "0 .. robots - 1)", _ring, DERIVED),
    Param("ack_timeout", ProtocolConfig.ack_timeout, "Wall seconds before an unacknowledged ring message is "
          "re-sent (s)", positive, "consensus.ack_timeout"),
    Param("max_retries", ProtocolConfig.max_retries, "Re-sends before a silent peer is skipped (count)",
          at_least(0), "consensus.max_retries"),
    Param("round_timeout", ProtocolConfig.round_timeout, "Wall seconds before the leader restarts a round (s)",
          positive, "consensus.round_timeout"),
    Param("round_period", ProtocolConfig.round_period, "Wall seconds between heartbeat rounds started by the "
          "leader (s)", positive, "consensus.round_period"),
    Param("hold_timeout", ProtocolConfig.hold_timeout, "Wall seconds a robot keeps a ring token for the estimate "
          "its estimator is computing before passing it on without (s)", non_negative, "consensus.hold_timeout"),
    Param("resync_delay", 0.05, "Wall seconds before the leader runs again a round it did not conclude (robots "
          "missing, not yet taken as dead) (s)",
          positive, "consensus.resync_delay"),
    Param("partial_after", 3.0, "Wall seconds after which a round missing some robots is accepted (they are "
          "taken as dead) (s)", positive, "consensus.partial_after"),
    Param("tick_period", 0.05, "Wall seconds between protocol timer ticks (s)", positive, "consensus.tick_period"),
    Param("max_token_bytes", ProtocolConfig.max_token_bytes, "Largest token accepted (bytes)", at_least(256),
          "consensus.max_token_bytes"),
    Param("patch_ridge", PATCH_RIDGE, "Ridge of the per-patch solve, relative to the diagonal of the summed "
          "information: a patch crossed along one path gets no model that swings wide off it; 0 solves F theta "
          "= a as the seed (-)", non_negative, "consensus.patch_ridge", group=SEED),
    Param("convergence_tolerance", CONVERGENCE_TOLERANCE, "An update's IRLS rounds end after the first robust "
          "round that moved every patch's prediction by at most this fraction of its residual scale (RMS over "
          "the round's weighted samples; at most estimator.irls_rounds rounds); 0 runs every round as the seed (-)",
          non_negative, "consensus.convergence_tolerance", group=SEED),
    *SECURITY_PARAMS,
    Param("fault_drop", 0.0, "Fault injection: fraction of outgoing ring messages dropped (-)", probability,
          "consensus.fault_drop", group=TESTING),
    Param("fault_duplicate", 0.0, "Fault injection: fraction of outgoing ring messages sent twice (-)",
          probability, "consensus.fault_duplicate", group=TESTING),
    Param("fault_hang_on_shutdown", False, "Fault injection: block for good in the node's shutdown, holding "
          "Python's interpreter lock as a C++ destructor that never returns would (the stop watchdog then ends "
          "the process)", None, "consensus.fault_hang_on_shutdown", group=TESTING),
    Param("fault_seed", 0, "Seed of the fault-injection generator (the fleet: seed x 1000 + robot)", None, DERIVED),
    WAIT_FOR_RECORDER_PARAM,
)
