"""Ring token protocol as a pure event-driven state machine (seed section II-A).

Seed scheme: the first robot puts its local estimate in a JSON message and passes it to the
next; each robot appends its own and forwards; a second pass brings the full set back, so every
robot can form the global estimate (an exact average: seed eq. 17-18 need no iterations once
every F_i, a_i is known; docs/model.md section 9). That token grows with every robot: a round
costs O(n^2) bytes and the robot after the leader carries the whole fleet.

Here the token carries what the global estimate needs and nothing more. The first pass carries
the running SUM of the robots' information (``token_codec.RoundSums``: F, a, counts and
histograms add; input ranges unite) with the list of robots in it, and closes the ring: the last
robot hands the full sum back to the leader, which solves it (``decide``) and starts the second
pass with the global model (``token_codec.RoundSolution``) round the ring the same way. Every
robot sends about one sum and one model per round, whatever the fleet's size, and every robot
holds the one model the leader solved: bit-identical by construction.

``RingNode`` runs that scheme for one robot. It has no ROS, no threads and no clock: the caller
feeds events and sends what comes back.

    on_local_estimate(info, now)     store this robot's latest LocalInformation (a leader with no
                                     round out starts one) -> list[Outgoing]
    on_message(sender, text, now)    one received text -> list[Outgoing] (never raises)
    on_tick(now)                     timers: retransmissions, skips, holds, round start/restart,
                                     leader take-over, hello -> list[Outgoing]
    start_round(now)                 start a round now (this robot as leader)
    pop_results()                    RoundResults completed since the last call

Roles. The leader is the first robot in ring order that this node does not suspect. It starts a
round every ``round_period`` (and soon after its own estimate changes), with round id one above
the last it used; the round's ring is the robots it does not suspect, in ring order from itself.

Keys. A LocalInformation's fit_index is its key (which update and IRLS round it belongs to); a
sum holds contributions of one key only, and keys are ordered. A robot passed a collect adds its
latest estimate when the sum is empty or of the same key; its estimate of a NEWER key replaces
the sum (the older contributions are dropped: their round is over for this robot); an estimate
of an OLDER key is never added. A leader whose own estimate came while its round was out runs the
round again with its estimate first: a sum is always added in ring order, so its floats do not
depend on timing. A robot whose estimate is older than the sum's while it already
holds the model of its own key is computing the next one (and one whose estimate is in a round
not back yet will get that model soon): it keeps the collect (acknowledged) until its estimate
arrives, at most ``hold_timeout``, then forwards it without. A robot that lacks the model of its
own key and is in no round (it was left out of one) forwards at once and takes the model
of the newer key when it comes: the distributed IRLS round j depends only on round j - 1's
global model, so a robot rejoins at any round. An estimate whose key already has a model here is
not sent again (heartbeat rounds of a settled fleet carry no sum), and a leader whose returned
sum is of a key it already solved sends that model again rather than a new one.

First pass ("collect", leader -> ... -> last -> leader). A robot acknowledges the hop, adds its
estimate (above) and forwards to its successor in the token's ring; the last robot forwards to
the leader. The leader, given the full sum, calls ``decide(sums, ring, skipped)``: a
RoundSolution, or None to conclude nothing (a heartbeat without a sum, or a round the caller
does not accept yet); the round then ends.

Second pass ("distribute", leader -> second -> ... -> last). A robot accepts the first model it
receives for the round, acknowledges, emits a RoundResult and forwards to its successor; the
last robot ends the pass. It runs the way the first pass ran, so the leader's next round, started
once the leader has computed its next estimate, finds every robot holding the model already.

Reliability. Every collect/distribute hop is acknowledged ("ack" to the sender). The sender
retransmits the same text every ``ack_timeout``, ``max_retries`` times; a peer that still does
not answer is skipped: it is removed from the token's ring (first-pass skips are also listed in
``skipped``), marked suspected, and the sender forwards to the next robot in the pass direction,
so the ring closes around it. If the leader does not take the full sum back, the last robot
decides in its place and starts the second pass itself, at the second robot. A "distribute" from
a peer also acknowledges an unanswered "collect" to that peer (it could only come from a robot
that got it).
A robot that sends anything valid but a greeting is no longer suspected and is in the next round's
ring. A robot that has not been sent a token for ``hello_interval`` (a fresh start, or it was
skipped) sends "hello" to everyone; the answer carries the last round id the peer saw from it, so
a restarted leader continues above it. A suspected robot's greeting is answered with a greeting
back, and only its answer takes it back in: a greeting shows that a peer can send, not that it
receives (one whose subscription never matched would be skipped again in every round).

Duplicates: a copy of a collect/distribute already processed for the round (same hop, or another
branch of a fork) is acknowledged again but processed once. Stale rounds (a collect older than
the newest round seen from that origin, a distribute older than the one before it) are refused
with an empty "nack" so the sender stops. The leader restarts
a round that has not come back within ``round_timeout`` with a new round id. If the leader is
silent, robot k of the ring (k = 1, 2, ...) takes over after ``k * leader_timeout`` without a
message from any robot ranked before it; when a robot ranked before it speaks again it hands
leadership back.

Forks. With finite retries a robot that answered but whose acks were all lost is skipped while it
also forwards its copy: the token forks. A robot processes the first copy it gets and only
acknowledges the others, so first-pass branches merge at the first robot both reach, at the
latest at the leader, which decides once per round. Two models for one round exist only if the
last robot took the leader for dead while the leader also got a sum back (every ack from the
leader lost), and differ only if that sum came by another branch (a second false suspicion in
the same round); a robot that receives a model other than the one it took counts "conflicts"
and keeps its own; the next round is independent and heals it.

Faults (drop, duplicate, delay, kill) are injected by the caller around this class, not inside.
All timing comes from the ``now`` arguments (seconds, any monotonic origin).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence, Union

from slip_consensus.fleet_round import solve_sums
from slip_consensus.token_codec import (
    DEFAULT_BOUNDS,
    DEFAULT_MAX_BYTES,
    ERROR_KINDS,
    PhysicalBounds,
    RoundSolution,
    RoundSums,
    Token,
    TokenError,
    checked_sums,
    decode_token,
    encode_token,
    solution_to_wire,
    wire_to_solution,
)
from slip_estimator.information import LocalInformation

STAT_KEYS = (
    "sent", "received", "acks_sent", "retransmissions", "duplicates", "forks", "implicit_acks",
    "late_acks", "skipped_peers", "rounds_started", "rounds_restarted", "rounds_completed",
    "rounds_led_completed", "rounds_empty", "takeovers", "hellos_sent", "nacks_sent",
    "refusals_received", "conflicts", "decided_for_leader", "resent_models", "holds",
    "hold_timeouts", "replaced_older", "not_added_older", "not_added", "rounds_rerun", "oversize_own",
    "rejected", "internal_errors",
) + tuple(f"rejected_{k}" for k in ERROR_KINDS)

SOLUTIONS_KEPT = 16     # models kept by key: enough to answer a robot a few rounds behind

# decide(sums, ring, skipped) -> the round's global model, or None to conclude nothing
Decider = Callable[[RoundSums, tuple[int, ...], tuple[int, ...]], Optional[RoundSolution]]


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing (s), retry and validation settings. Derived defaults are documented per field."""

    # the defaults are the fleet's (slip_consensus.params declares the node's parameters from them)
    ack_timeout: float = 0.5          # wait for an ack before retransmitting
    max_retries: int = 3              # retransmissions before the peer is skipped
    round_timeout: float = 10.0       # leader restarts a round not back by then
    round_period: float = 2.0         # leader starts a round this often (it is also the heartbeat)
    hold_timeout: float = 2.0         # longest a robot keeps a collect for its next estimate
    leader_timeout: Optional[float] = None   # per rank; default round_period + round_timeout
    hello_interval: Optional[float] = None   # default min(1.5 round_period, leader_timeout / 2)
    startup_delay: Optional[float] = None    # first round after first tick; default 2 ack_timeout
    start_on_new_estimate: bool = True       # leader starts early when its own estimate changed
    max_token_bytes: int = DEFAULT_MAX_BYTES
    key: Optional[bytes] = field(default=None, repr=False)   # HMAC key; None: unsigned
    bounds: PhysicalBounds = DEFAULT_BOUNDS
    meta: Optional[dict] = None       # e.g. {"features": "seed3", "p": 7}, sent in every token

    def __post_init__(self) -> None:
        for name in ("ack_timeout", "round_timeout", "round_period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        for name in ("hold_timeout", "leader_timeout", "hello_interval", "startup_delay"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"{name} must be >= 0 or None, got {v!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) \
                or self.max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.key is not None and (not isinstance(self.key, bytes) or not self.key):
            raise ValueError("key must be non-empty bytes or None")
        if self.max_token_bytes < 256:
            raise ValueError("max_token_bytes must be >= 256")
        if self.meta is not None:
            if not isinstance(self.meta, dict) or not set(self.meta) <= {"features", "p"}:
                raise ValueError("meta may only hold 'features' (str) and 'p' (int)")
            if "features" in self.meta and not isinstance(self.meta["features"], str):
                raise ValueError("meta['features'] must be a string")
            p = self.meta.get("p")
            if p is not None and (isinstance(p, bool) or not isinstance(p, int)
                                  or not 1 <= p <= self.bounds.max_features):
                raise ValueError(f"meta['p'] must be an integer in [1, {self.bounds.max_features}]")

    @property
    def leader_timeout_s(self) -> float:
        if self.leader_timeout is not None:
            return float(self.leader_timeout)
        return self.round_period + self.round_timeout

    @property
    def hello_interval_s(self) -> float:
        if self.hello_interval is not None:
            return float(self.hello_interval)
        return min(1.5 * self.round_period, 0.5 * self.leader_timeout_s)

    @property
    def startup_delay_s(self) -> float:
        return 2.0 * self.ack_timeout if self.startup_delay is None else float(self.startup_delay)


@dataclass(frozen=True)
class Outgoing:
    """A text to send to robot ``to``."""

    to: int
    text: str


@dataclass(frozen=True)
class RoundResult:
    """The global model of one round, as every robot that emits the round holds it.

    skipped: robots dropped from the ring during the first pass. The arrays are shared with the
    node: treat them as read-only.
    """

    origin: int
    round: int
    skipped: tuple[int, ...]
    solution: RoundSolution

    @property
    def key(self) -> int:
        """The fit_index of the contributions."""
        return self.solution.key

    @property
    def contributors(self) -> tuple[int, ...]:
        """The robots in the sum, in the order they were added."""
        return self.solution.contributors


def exact_decider(sums: RoundSums, ring: tuple[int, ...], skipped: tuple[int, ...]
                  ) -> Optional[RoundSolution]:
    """Solve every sum as it comes (per-patch models, no prior): the default ``decide``."""
    return solve_sums(sums)


@dataclass
class _Pending:
    token: Token
    text: str
    deadline: float
    attempts: int = 1


@dataclass
class _Round:
    created: float
    collect_from: Optional[tuple[int, int]] = None     # (sender, hop) of the copy processed
    closed: bool = False                               # the full sum was taken (the leader)
    accepted: Optional[RoundResult] = None             # the model taken for the round
    emitted: bool = False


@dataclass
class _Held:
    token: Token
    since: float


def _result_key(r: RoundResult) -> tuple:
    return (r.key, r.contributors)


class RingNode:
    """One robot's side of the ring token protocol (see the module docstring)."""

    def __init__(self, robot_id: int, ring: Sequence[int],
                 config: ProtocolConfig = ProtocolConfig(),
                 on_result: Optional[Callable[[RoundResult], None]] = None,
                 decide: Optional[Decider] = None) -> None:
        ids = [int(r) for r in ring]
        if len(set(ids)) != len(ids) or not ids:
            raise ValueError("ring must be a non-empty list of distinct robot ids")
        if robot_id not in ids:
            raise ValueError(f"robot {robot_id} is not in the ring")
        self.id = int(robot_id)
        self.ring = tuple(ids)
        self.config = config
        self.stats: dict[str, int] = {k: 0 for k in STAT_KEYS}
        self._on_result = on_result
        self._decide: Decider = decide if decide is not None else exact_decider
        self._results: list[RoundResult] = []
        self._rank = self.ring.index(self.id)
        self._known = frozenset(self.ring)
        self._now = 0.0
        self._started = False
        self._local: Optional[LocalInformation] = None
        self._local_dirty = False
        self._solutions: OrderedDict[int, RoundResult] = OrderedDict()   # key -> model held
        self._held: Optional[_Held] = None
        self._contributed: Optional[int] = None    # key of the estimate we last added to a sum
        self._suspected: set[int] = set()
        self._last_heard: dict[int, float] = {}
        self._latest: dict[int, int] = {}          # origin -> newest round id seen
        self._counter = 0                          # last round id this robot used as origin
        self._rounds: dict[tuple[int, int], _Round] = {}
        self._pending: dict[tuple[int, int, str], _Pending] = {}
        self._active: Optional[tuple[int, float]] = None   # (round, start time) as leader
        self._restart = False
        self._next_round_at = 0.0
        self._last_lower = 0.0                     # last message from a robot ranked before me
        self._last_token = 0.0                     # last collect/distribute addressed to me
        self._last_hello = 0.0

    # ---------------------------------------------------------------------------- queries
    @property
    def suspected(self) -> frozenset[int]:
        return frozenset(self._suspected)

    @property
    def leader(self) -> int:
        return next(r for r in self.ring if r == self.id or r not in self._suspected)

    @property
    def is_leader(self) -> bool:
        return self.leader == self.id

    @property
    def leading_round(self) -> Optional[int]:
        """The id of the round this robot started and has not seen back yet, or None."""
        return None if self._active is None else self._active[0]

    def solution_for(self, key: int) -> Optional[RoundResult]:
        """The model this robot holds for ``key`` (one of the last few), or None."""
        return self._solutions.get(int(key))

    def pop_results(self) -> list[RoundResult]:
        out, self._results = self._results, []
        return out

    # ---------------------------------------------------------------------------- events
    def on_local_estimate(self, info: LocalInformation, now: Optional[float] = None
                          ) -> list[Outgoing]:
        """Store this robot's latest estimate; it goes into the next collect that passes here
        (a collect held for it goes on now: what to send is returned).

        Raises ValueError (TokenError) if it is not this robot's, or fails the wire checks.
        """
        if not isinstance(info, LocalInformation) or info.robot != self.id:
            raise ValueError(f"expected a LocalInformation of robot {self.id}")
        p = (self.config.meta or {}).get("p")
        if p is not None and any(pi.num_features != p for pi in info.patches.values()):
            raise ValueError(f"every patch must have p = {p} features (config.meta)")
        # Checked as peers will check it, and kept in the form they decode, so every sum is
        # formed from the same floats.
        decoded = checked_sums(RoundSums.of(info), self.config.bounds)
        self._local = LocalInformation(self.id, decoded.key, decoded.patches)
        self._local_dirty = True
        if now is not None:
            self._now = float(now)
        out: list[Outgoing] = []
        held = self._held
        if held is not None and held.token.sums is not None and info.fit_index >= held.token.sums.key:
            self._held = None
            self._pass_collect(held.token, out)
        elif (self.config.start_on_new_estimate and self._started and self.is_leader
              and self._active is None and self.stats["rounds_started"] > 0):
            self._start_round(out)     # now, not at the next tick: each IRLS round waits for it
        return out

    def start_round(self, now: float) -> list[Outgoing]:
        """Start a round with this robot as origin (whatever its rank)."""
        self._now = float(now)
        out: list[Outgoing] = []
        self._start_round(out)
        return out

    def on_message(self, sender: Optional[int], text: Union[str, bytes],
                   now: Optional[float] = None) -> list[Outgoing]:
        """Handle one received text. ``sender``: transport-level sender id if known, else None.

        Malformed or unauthentic input is counted under stats["rejected_<kind>"] and dropped.
        """
        if now is not None:
            self._now = float(now)
        self.stats["received"] += 1
        out: list[Outgoing] = []
        try:
            self._handle(sender, text, out)
        except TokenError as exc:
            self._reject(exc.kind)
        except Exception:  # noqa: BLE001 - a bug here must not take the robot's loop down
            self.stats["internal_errors"] += 1
        return out

    def on_tick(self, now: float) -> list[Outgoing]:
        """Advance timers to ``now``."""
        self._now = now = float(now)
        out: list[Outgoing] = []
        cfg = self.config
        if not self._started:
            self._started = True
            self._next_round_at = now + cfg.startup_delay_s
            self._last_lower = self._last_token = now
            self._send_hello(out)
        # a collect kept for our next estimate goes on without it
        held = self._held
        if held is not None and now - held.since >= cfg.hold_timeout:
            self._held = None
            self.stats["hold_timeouts"] += 1
            # the model our estimate waited for is not coming (its round ended without us):
            # the next collect goes on at once, and we take the model that comes back
            self._contributed = None
            self._forward_collect(held.token, held.token.sums, held.token.wire, out)
        # retransmissions and skips
        for key in [k for k, p in self._pending.items() if p.deadline <= now]:
            p = self._pending.get(key)
            if p is None:
                continue
            if p.attempts <= cfg.max_retries:
                p.attempts += 1
                p.deadline = now + cfg.ack_timeout
                self.stats["retransmissions"] += 1
                self._emit_text(p.token.to, p.text, out)
            else:
                del self._pending[key]
                self._skip_peer(p.token, out)
        # leadership
        if self.is_leader:
            if self._active is not None:
                r, t0 = self._active
                if self._restart or now - t0 > cfg.round_timeout:
                    if not self._restart:
                        self.stats["rounds_restarted"] += 1
                    self._start_round(out)
            elif now >= self._next_round_at or (
                    cfg.start_on_new_estimate and self._local_dirty
                    and self.stats["rounds_started"] > 0):
                self._start_round(out)
        else:
            if self._active is not None and now - self._active[1] > cfg.round_timeout:
                self._active = None  # a robot ranked before us is back: let it lead
            if now - self._last_lower > self._rank * cfg.leader_timeout_s:
                self.stats["takeovers"] += 1
                self._suspected.update(self.ring[:self._rank])
                self._last_lower = now
                self._start_round(out)
        # announce ourselves when nobody sends us tokens
        if now - max(self._last_token, self._last_hello) > cfg.hello_interval_s:
            self._send_hello(out)
        return out

    # ---------------------------------------------------------------------------- internals
    def _reject(self, kind: str) -> None:
        self.stats["rejected"] += 1
        self.stats[f"rejected_{kind}"] += 1

    def _emit_text(self, to: int, text: str, out: list[Outgoing]) -> None:
        self.stats["sent"] += 1
        out.append(Outgoing(to, text))

    def _encode(self, token: Token) -> str:
        return encode_token(token, self.config.key, self.config.max_token_bytes)

    def _send(self, token: Token, out: list[Outgoing], reliable: bool) -> None:
        text = self._encode(token)
        if reliable:
            self._pending[(token.origin, token.round, token.kind)] = _Pending(
                token, text, self._now + self.config.ack_timeout)
        self._emit_text(token.to, text, out)

    def _reply(self, kind: str, token: Token, out: list[Outgoing]) -> None:
        """ack to the sender of ``token``, or a nack that refuses its (stale) round."""
        reply = Token(kind, token.round, token.origin, token.hop, self.id, token.sender,
                      of=token.kind, meta=self.config.meta)
        self.stats["acks_sent" if kind == "ack" else "nacks_sent"] += 1
        self._send(reply, out, reliable=False)

    def _send_hello(self, out: list[Outgoing]) -> None:
        self._last_hello = self._now
        for r in self.ring:
            if r != self.id:
                self.stats["hellos_sent"] += 1
                self._send(Token("hello", self._counter, self.id, 0, self.id, r,
                                 meta=self.config.meta), out, reliable=False)

    def _round_state(self, origin: int, rnd: int) -> _Round:
        st = self._rounds.get((origin, rnd))
        if st is None:
            st = self._rounds[(origin, rnd)] = _Round(self._now)
        return st

    def _see_round(self, origin: int, rnd: int) -> None:
        """Newest round of ``origin`` is now ``rnd``: forget older ones and their pending sends."""
        if rnd <= self._latest.get(origin, -1):
            return
        self._latest[origin] = rnd
        # the previous round's model may still be on its way (the leader starts the next round
        # as soon as it has its next estimate): only older sends are given up
        for key in [k for k in self._pending if k[0] == origin
                    and (k[1] < rnd - 1 or (k[1] < rnd and k[2] == "collect"))]:
            del self._pending[key]
        for key in [k for k in self._rounds if k[0] == origin and k[1] < rnd - 1]:
            del self._rounds[key]

    def _heard_from(self, peer: int, receives: bool = True) -> None:
        """A valid message from ``peer``; ``receives``: it also shows the peer gets what we send
        (anything but a greeting), which is what takes it back into the ring."""
        if receives:
            self._suspected.discard(peer)
        self._last_heard[peer] = self._now
        if self.ring.index(peer) < self._rank:
            self._last_lower = self._now

    # ---- first pass
    def _start_round(self, out: list[Outgoing]) -> None:
        if self._active is not None:
            old = self._active[0]
            for key in [k for k in self._pending if k[0] == self.id and k[1] == old]:
                del self._pending[key]
        self._restart = False
        self._counter = max(self._counter, self._latest.get(self.id, 0)) + 1
        rnd = self._counter
        self._see_round(self.id, rnd)
        alive = [r for r in self.ring if r == self.id or r not in self._suspected]
        i = alive.index(self.id)
        ring = tuple(alive[i:] + alive[:i])
        self._active = (rnd, self._now)
        self._next_round_at = self._now + self.config.round_period
        self._local_dirty = False
        self.stats["rounds_started"] += 1
        st = self._round_state(self.id, rnd)
        st.collect_from = (self.id, 0)
        sums = None
        if self._local is not None and self._local.fit_index not in self._solutions:
            sums = RoundSums.of(self._local)
            self._contributed = self._local.fit_index
        token = Token("collect", rnd, self.id, 0, self.id, self.id, ring, (), sums,
                      meta=self.config.meta)
        self._forward_collect(token, sums, None, out)

    def _pass_collect(self, token: Token, out: list[Outgoing]) -> None:
        """Add our estimate to a collect (module docstring, "Keys") and forward it, or keep it
        for our next estimate."""
        mine, sums = self._local, token.sums
        if mine is None:
            self._forward_collect(token, sums, token.wire, out)
            return
        settled = mine.fit_index in self._solutions     # we hold the model of our own key
        if sums is not None and mine.fit_index < sums.key:
            if (settled or mine.fit_index == self._contributed) and self._held is None:
                # our estimate of the sum's key is being computed (or the model it needs is on
                # its way: our estimate is in a round not back yet): keep the collect for it
                self.stats["holds"] += 1
                self._held = _Held(token, self._now)
                return
            self.stats["not_added_older"] += 1
            self._forward_collect(token, sums, token.wire, out)
            return
        if settled:
            self.stats["not_added"] += 1
            self._forward_collect(token, sums, token.wire, out)
            return
        if sums is None or mine.fit_index > sums.key:
            if sums is not None:
                self.stats["replaced_older"] += 1
            self._contributed = mine.fit_index
            self._forward_collect(token, RoundSums.of(mine), None, out)
            return
        try:
            total = sums.plus(mine)
        except ValueError:
            self.stats["not_added"] += 1
            self._forward_collect(token, sums, token.wire, out)
            return
        self._contributed = mine.fit_index
        self._forward_collect(token, total, None, out)

    def _forward_collect(self, token: Token, sums: Optional[RoundSums], wire: Optional[dict],
                         out: list[Outgoing]) -> None:
        """Send the collect on: to our successor in the token's ring, or back to the leader."""
        ring, origin = token.ring, token.origin
        i = ring.index(self.id)
        to = ring[i + 1] if i + 1 < len(ring) else origin
        if to == self.id or origin not in ring:
            # a ring of one, or the leader was skipped: the last robot decides in its place
            self._close_round(token, sums, token.skipped, ring, out)
            return
        fwd = Token("collect", token.round, origin, token.hop + 1, self.id, to, ring,
                    token.skipped, sums, meta=self.config.meta, wire=wire)
        try:
            self._send(fwd, out, reliable=True)
        except TokenError:
            # Too large with our estimate: forward the sum without it rather than stall the round.
            self.stats["oversize_own"] += 1
            if sums is token.sums:
                return        # not even the others' sum fits: the leader restarts the round
            fwd.sums, fwd.wire = token.sums, token.wire
            self._send(fwd, out, reliable=True)

    def _close_round(self, token: Token, sums: Optional[RoundSums], skipped: tuple[int, ...],
                     ring: tuple[int, ...], out: list[Outgoing]) -> None:
        """The full sum is here (we lead, or the leader was skipped): decide and distribute."""
        st = self._round_state(token.origin, token.round)
        if st.closed:
            return
        st.closed = True
        self._learn_skipped(skipped, st)
        if token.origin == self.id and self._active is not None and self._active[0] == token.round:
            self._active = None
        elif token.origin != self.id:
            self.stats["decided_for_leader"] += 1
        if sums is None:
            self.stats["rounds_empty"] += 1
            return
        held = self._solutions.get(sums.key)
        if held is not None:
            self.stats["resent_models"] += 1
            solution = held.solution
        else:
            solution = self._decide(sums, ring, skipped)
            if solution is None:
                return
            # what the robots will decode, so the leader holds the same floats as everyone
            solution = wire_to_solution(solution_to_wire(solution, self.config.bounds),
                                        self.config.bounds)
        result = RoundResult(token.origin, token.round, skipped, solution)
        st.accepted = result
        self._emit(st)
        nxt = self._distribute_next(ring, token.origin)
        if nxt is not None:
            self._send(Token("distribute", token.round, token.origin, token.hop + 1, self.id, nxt,
                             ring, skipped, result=solution, meta=self.config.meta), out,
                       reliable=True)

    # ---- second pass
    @staticmethod
    def _distribute_order(ring: tuple[int, ...], origin: int) -> tuple[int, list[int]]:
        """(decider, robots the model goes to in turn): from the leader to the second, third, ...
        robot; when the leader was skipped the last robot decided and starts at the second."""
        decider = origin if origin in ring else ring[-1]
        i = ring.index(decider)
        return decider, [r for r in ring[i + 1:] + ring[:i] if r != origin]

    def _distribute_next(self, ring: tuple[int, ...], origin: int) -> Optional[int]:
        """Who the model goes to from here (None: the pass ends here). It runs the way the sum
        did, so the next round's sum, which the leader starts once it has computed its next
        estimate, finds every robot it reaches already holding the model."""
        decider, order = self._distribute_order(ring, origin)
        rest = order if self.id == decider else order[order.index(self.id) + 1:]
        return rest[0] if rest else None

    def _forward_distribute(self, token: Token, out: list[Outgoing]) -> None:
        nxt = self._distribute_next(token.ring, token.origin)
        if nxt is None:
            return
        fwd = Token("distribute", token.round, token.origin, token.hop + 1, self.id, nxt,
                    token.ring, token.skipped, result=token.result, meta=self.config.meta,
                    wire=token.wire)
        self._send(fwd, out, reliable=True)

    def _skip_peer(self, token: Token, out: list[Outgoing]) -> None:
        """``token.to`` never acknowledged: close the ring around it."""
        dead = token.to
        self.stats["skipped_peers"] += 1
        self._suspected.add(dead)
        ring = tuple(r for r in token.ring if r != dead)
        if token.kind == "collect":
            prev = Token("collect", token.round, token.origin, token.hop - 1, self.id, self.id,
                         ring, token.skipped + (dead,), token.sums, meta=self.config.meta,
                         wire=token.wire)
            self._forward_collect(prev, token.sums, token.wire, out)
            return
        rest = Token("distribute", token.round, token.origin, token.hop - 1, self.id, self.id,
                     ring, token.skipped, result=token.result, meta=self.config.meta,
                     wire=token.wire)
        self._forward_distribute(rest, out)

    def _learn_skipped(self, skipped: tuple[int, ...], st: _Round) -> None:
        """Learn who did not answer this round (unless we heard from them since it began)."""
        for r in skipped:
            if r != self.id and self._last_heard.get(r, -1.0) <= st.created:
                self._suspected.add(r)

    def _emit(self, st: _Round) -> None:
        if st.emitted or st.accepted is None:
            return
        st.emitted = True
        result = st.accepted
        self._solutions[result.key] = result
        self._solutions.move_to_end(result.key)
        while len(self._solutions) > SOLUTIONS_KEPT:
            self._solutions.popitem(last=False)
        self.stats["rounds_completed"] += 1
        if result.origin == self.id:
            self.stats["rounds_led_completed"] += 1
        self._results.append(result)
        if self._on_result is not None:
            self._on_result(result)

    # ---------------------------------------------------------------------------- receive
    def _handle(self, sender: Optional[int], text: Union[str, bytes], out: list[Outgoing]
                ) -> None:
        cfg = self.config
        try:
            token = decode_token(text, cfg.key, self.ring, cfg.max_token_bytes, cfg.bounds,
                                 self._latest)
        except TokenError as exc:
            if exc.kind != "stale_round" or exc.token is None:
                raise
            self._check_addressing(sender, exc.token)   # a misaddressed copy counts as protocol
            self._reject("stale_round")
            self._heard_from(exc.token.sender)
            self._reply("nack", exc.token, out)   # refuse: the sender stops retransmitting
            origin = exc.token.origin
            if origin != self.id:   # tell the origin which round id to beat
                self._send(Token("hello", self._latest.get(origin, 0), self.id, 1, self.id,
                                 origin, meta=cfg.meta), out, reliable=False)
            return
        self._check_addressing(sender, token)
        self._heard_from(token.sender, receives=not (token.kind == "hello" and token.hop == 0))
        getattr(self, f"_on_{token.kind}")(token, out)

    def _check_addressing(self, sender: Optional[int], token: Token) -> None:
        if sender is not None and sender != token.sender:
            raise TokenError("protocol", "transport sender differs from the token's sender")
        if token.to != self.id:
            raise TokenError("protocol", "token addressed to another robot")
        if token.sender == self.id:
            raise TokenError("protocol", "token claims to come from this robot")
        if token.kind in ("collect", "distribute"):
            ring = token.ring
            if self.id not in ring or token.sender not in ring:
                raise TokenError("protocol", "sender or receiver not in the token's ring")
            before = ring.index(token.sender) < ring.index(self.id)
            if token.kind == "collect":
                if ring[0] != token.origin:
                    raise TokenError("protocol", "collect ring must start at its origin")
                if not before and self.id != token.origin:
                    raise TokenError("protocol", "collect from the wrong side of the ring")
            else:
                decider, order = self._distribute_order(ring, token.origin)
                if self.id not in order:
                    raise TokenError("protocol", "a distribute goes to neither its leader nor its decider")
                if token.sender != decider and (token.sender not in order
                                                or order.index(token.sender) > order.index(self.id)):
                    raise TokenError("protocol", "distribute from the wrong side of the ring")
            # a robot skipped in this pass cannot have added to its sum (the leader, skipped on
            # the way back, added first)
            added = token.sums.contributors if token.sums is not None else ()
            if any(r in token.skipped and r != token.origin for r in added):
                raise TokenError("protocol", "a skipped robot is in the sum")

    def _on_collect(self, token: Token, out: list[Outgoing]) -> None:
        self._last_token = self._now
        self._see_round(token.origin, token.round)
        st = self._round_state(token.origin, token.round)
        self._reply("ack", token, out)
        if token.origin == self.id:       # the full sum is back
            if st.closed:
                self.stats["duplicates" if st.collect_from == (token.sender, token.hop)
                           else "forks"] += 1
                return
            st.collect_from = (token.sender, token.hop)
            total, mine = token.sums, self._local
            if mine is not None and mine.fit_index not in self._solutions and (
                    total is None or (mine.fit_index >= total.key and self.id not in total.contributors)):
                # our estimate came while the round was out: run it again with ours first, so a sum
                # is always added in ring order (the same floats, whatever the timing)
                st.closed = True
                self.stats["rounds_rerun"] += 1
                self._start_round(out)
                return
            self._close_round(token, total, token.skipped, token.ring, out)
            return
        if st.collect_from is not None:
            self.stats["duplicates" if st.collect_from == (token.sender, token.hop)
                       else "forks"] += 1
            return
        st.collect_from = (token.sender, token.hop)
        held = self._held
        if held is not None:       # a newer round came: the kept one goes on as it is
            self._held = None
            self._forward_collect(held.token, held.token.sums, held.token.wire, out)
        self._pass_collect(token, out)

    def _on_distribute(self, token: Token, out: list[Outgoing]) -> None:
        self._last_token = self._now
        self._see_round(token.origin, token.round)
        key = (token.origin, token.round, "collect")
        p = self._pending.get(key)
        if p is not None and p.token.to == token.sender:
            del self._pending[key]          # it got our collect: that is an acknowledgement
            self.stats["implicit_acks"] += 1
        st = self._round_state(token.origin, token.round)
        self._reply("ack", token, out)
        assert token.result is not None     # decode_token: a distribute carries a result
        result = RoundResult(token.origin, token.round, token.skipped, token.result)
        if st.accepted is None:
            st.accepted = result
            self._learn_skipped(token.skipped, st)
            self._emit(st)
            self._forward_distribute(token, out)
        elif _result_key(st.accepted) == _result_key(result):
            self.stats["duplicates"] += 1
        else:
            self.stats["conflicts"] += 1

    def _on_ack(self, token: Token, out: list[Outgoing]) -> None:
        key = (token.origin, token.round, token.of)
        p = self._pending.get(key)
        if p is None or p.token.to != token.sender:
            self.stats["late_acks"] += 1
            return
        del self._pending[key]

    def _on_nack(self, token: Token, out: list[Outgoing]) -> None:
        key = (token.origin, token.round, token.of)
        p = self._pending.get(key)
        if p is None or p.token.to != token.sender:
            self.stats["late_acks"] += 1
            return
        del self._pending[key]
        self.stats["refusals_received"] += 1

    def _on_hello(self, token: Token, out: list[Outgoing]) -> None:
        if token.hop == 0:                  # greeting: answer with the last round we saw from it
            self._send(Token("hello", self._latest.get(token.sender, 0), self.id, 1, self.id,
                             token.sender, meta=self.config.meta), out, reliable=False)
            if token.sender in self._suspected:
                # it can send; greet it back, and its answer shows it also receives
                self.stats["hellos_sent"] += 1
                self._send(Token("hello", self._counter, self.id, 0, self.id, token.sender,
                                 meta=self.config.meta), out, reliable=False)
            return
        if token.round > self._counter:
            self._counter = token.round
            if self._active is not None and self._active[0] <= token.round:
                self._restart = True        # our round id is already used: start above it
