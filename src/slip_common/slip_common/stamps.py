"""Sensor stamps: the rules a node judges them by, and matching the messages of one step.

Pure Python. The controller (GPS + IMU) and the estimator (encoders + GPS + IMU) both take the
sensors of one step as separate messages with the same header stamp, and both reject stamps
that cannot belong to the run:

- negative, or more than MAX_STAMP_LEAD_NS ahead of the node's clock: malformed or forged (for
  the estimator it would start an update early; the simulator would hold the controller's
  command for it). Lockstep stamps lead the clock by a step; in realtime a starved node's clock
  queue can lag its newest sensors by about 2 s.
- more than max_sensor_age behind the clock once the step is complete: a replay or a very late
  delivery of a step long gone. Judged against the clock, not against the newest stamp seen, so
  one forged future stamp cannot lock out the real ones.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any, Sequence

from slip_common.params import Param, positive

MAX_STAMP_LEAD_NS = 5_000_000_000
DEFAULT_MAX_PENDING = 64      # unmatched messages kept per topic while waiting for the others


def max_sensor_age_param(config: str) -> Param:
    """The stale-sensor bound, declared alike by the controller and the estimator."""
    return Param("max_sensor_age", 1.0, "Sensor messages stamped more than this before the clock are stale "
                 "(replays, very late deliveries) and rejected (s, sim time)", positive, config)


def out_of_range(t_ns: int, now_ns: int, lead_ns: int = MAX_STAMP_LEAD_NS) -> bool:
    """The stamp is negative or further ahead of the clock than lead_ns."""
    return t_ns < 0 or t_ns > now_ns + lead_ns


def is_stale(t_ns: int, now_ns: int, max_age_ns: int) -> bool:
    """The stamp is more than max_age_ns before the clock."""
    return t_ns < now_ns - max_age_ns


class StampMatcher:
    """Groups the messages of several topics by stamp.

    add() files a message and returns the group {topic: message} once every topic has one with
    that stamp (the group leaves the matcher). At most max_pending messages wait per topic (the
    oldest go first); drop_older(t) forgets what is older than a step the node has used, since
    those steps can no longer complete usefully.
    """

    def __init__(self, topics: Sequence[str], max_pending: int = DEFAULT_MAX_PENDING) -> None:
        if not topics or len(set(topics)) != len(topics):
            raise ValueError(f"need distinct topics, got {topics}")
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.topics = tuple(topics)
        self.max_pending = int(max_pending)
        self.pending: dict[str, OrderedDict[int, Any]] = {t: OrderedDict() for t in self.topics}

    def add(self, topic: str, t_ns: int, message: Any) -> dict[str, Any] | None:
        buf = self.pending[topic]
        buf[t_ns] = message
        while len(buf) > self.max_pending:
            buf.popitem(last=False)
        if all(t_ns in b for b in self.pending.values()):
            return {t: self.pending[t].pop(t_ns) for t in self.topics}
        return None

    def drop_older(self, t_ns: int) -> None:
        for buf in self.pending.values():
            for old in [k for k in buf if k < t_ns]:
                del buf[old]

    def __len__(self) -> int:
        """Messages waiting, all topics together."""
        return sum(len(b) for b in self.pending.values())


class RejectCounts(dict):
    """Rejected inputs counted by kind; count() says whether this is the first of its kind (the
    one a node logs: bad input is logged once per kind, then only counted)."""

    def count(self, kind: str) -> bool:
        self[kind] = self.get(kind, 0) + 1
        return self[kind] == 1
