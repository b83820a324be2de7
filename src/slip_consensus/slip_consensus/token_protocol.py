"""Two-pass ring token protocol as a pure event-driven state machine (seed section II-A).

Seed scheme: the first robot puts its local estimate in a JSON message and passes it to the
next; each robot appends its own and forwards; the last robot then holds every estimate and a
second pass carries the full set back through the ring, so every robot can form the global
estimate (an exact average: seed eq. 17-18 need no iterations once every F_i, a_i is known;
docs/model.md section 9: 2(n-1) hops).

``RingNode`` runs that scheme for one robot. It has no ROS, no threads and no clock: the caller
feeds events and sends what comes back.

    on_local_estimate(info)          store this robot's latest LocalInformation
    on_message(sender, text, now)    one received text -> list[Outgoing] (never raises)
    on_tick(now)                     timers: retransmissions, skips, round start/restart,
                                     leader take-over, hello -> list[Outgoing]
    start_round(now)                 start a round now (this robot as leader)
    pop_results()                    RoundResults completed since the last call

Roles. The leader is the first robot in ring order that this node does not suspect. It starts a
round every ``round_period`` (and soon after its own estimate changes), with round id one above
the last it used; the round's ring is the robots it does not suspect, in ring order from itself.

First pass ("collect", leader -> last). A robot acknowledges the hop, adds its latest estimate
keyed by its id and forwards to its successor in the token's ring. The robot with no successor
left is the terminal: it holds the full set and starts the second pass.

Second pass ("distribute", last -> ... -> first). A robot accepts the first set it receives for
the round, acknowledges, emits a RoundResult and forwards to its predecessor. The first robot of
the ring ends the round. The terminal emits once its predecessor has acknowledged (or when it
has no predecessor left), see "Forks" below.

Reliability. Every collect/distribute hop is acknowledged ("ack" to the sender). The sender
retransmits the same text every ``ack_timeout``, ``max_retries`` times; a peer that still does
not answer is skipped: it is removed from the token's ring (first-pass skips are also listed in
``skipped``), marked suspected, and the sender forwards to the next robot in the pass direction,
so the ring closes around it. A "distribute" from a peer also acknowledges an unanswered
"collect" to that peer (it could only come from a robot that got it). A robot that sends anything
valid is no longer suspected and is in the next round's ring. A robot that has not been sent a
token for ``hello_interval`` (a fresh start, or it was skipped) sends "hello" to everyone; the
answer carries the last round id the peer saw from it, so a restarted leader continues above it.

Duplicates: a copy of a collect/distribute already processed for the round (same hop, or another
branch of a fork) is acknowledged again but processed once. Stale rounds (older than the newest
seen from that origin) are refused with an empty "nack" so the sender stops. The leader restarts
a round that has not come back within ``round_timeout`` with a new round id. If the leader is
silent, robot k of the ring (k = 1, 2, ...) takes over after ``k * leader_timeout`` without a
message from any robot ranked before it; when a robot ranked before it speaks again it hands
leadership back.

Forks. With finite retries a robot that answered but whose acks were all lost is skipped while it
also forwards its copy: the token forks. A robot processes the first copy it gets and only
acknowledges the others, so first-pass branches merge at the first robot both reach; a branch
survives alone unless it ends at a different terminal (the skipped-but-alive robot was the last
one). For that case the terminal emits only once a predecessor has acknowledged its set (never
when it had to skip all of them: "unconfirmed"); a predecessor that already accepted another set
answers "nack" with that set and the terminal adopts it ("adopted"). Robots skipped in a round do
not emit it. No protocol with bounded retries can rule out disagreement when live robots are
taken for dead: here two robots emit different sets for one round only if both passes fork around
falsely skipped robots and the branches race, i.e. at least three false suspicions in one round.
A robot that sees it happened counts "conflicts"; the next round is independent and heals it.
Measured on the test network (5 robots, 20 % loss, 10 % duplication, a robot killed and restarted
in half the runs; 200 seeded runs at max_retries 3, 100 at 4; 100 at 30 % loss): no disagreement;
at 35 % loss with max_retries 1 it does occur.

Faults (drop, duplicate, delay, kill) are injected by the caller around this class, not inside.
All timing comes from the ``now`` arguments (seconds, any monotonic origin).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence, Union

from slip_consensus.token_codec import (
    DEFAULT_BOUNDS,
    DEFAULT_MAX_BYTES,
    ERROR_KINDS,
    PhysicalBounds,
    Token,
    TokenError,
    decode_token,
    encode_token,
    local_information_to_wire,
    wire_to_local_information,
)
from slip_estimator.information import LocalInformation

STAT_KEYS = (
    "sent", "received", "acks_sent", "retransmissions", "duplicates", "forks", "implicit_acks",
    "late_acks", "skipped_peers", "rounds_started", "rounds_restarted", "rounds_completed",
    "rounds_led_completed", "takeovers", "hellos_sent", "nacks_sent", "refusals_received",
    "adopted", "conflicts", "unconfirmed", "oversize_own", "rejected", "internal_errors",
) + tuple(f"rejected_{k}" for k in ERROR_KINDS)


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing (s), retry and validation settings. Derived defaults are documented per field."""

    # the defaults are the fleet's (slip_consensus.params declares the node's parameters from them)
    ack_timeout: float = 0.5          # wait for an ack before retransmitting
    max_retries: int = 3              # retransmissions before the peer is skipped
    round_timeout: float = 10.0       # leader restarts a round not back by then
    round_period: float = 2.0         # leader starts a round this often (it is also the heartbeat)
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
        for name in ("leader_timeout", "hello_interval", "startup_delay"):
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
    """The set of estimates a robot received in one round.

    estimates: robot id -> LocalInformation (bit-exact copies of what each robot sent);
    contributors: sorted ids in ``estimates``; skipped: sorted ids dropped from the ring during
    the first pass (the same on every robot that emits the round). The arrays are shared with
    the node and with other results: treat them as read-only (what is forwarded is the wire
    form, so a caller's edit cannot leak onto the network, but it would show in later results).
    """

    origin: int
    round: int
    estimates: dict[int, LocalInformation]
    contributors: tuple[int, ...]
    skipped: tuple[int, ...]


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
    accepted: Optional[Token] = None                   # the distribute set accepted
    terminal: bool = False                             # this robot started the second pass
    emitted: bool = False


def _set_key(estimates: dict[int, LocalInformation]) -> tuple[tuple[int, int], ...]:
    # A robot contributes once per round, so (robot, fit_index) pairs identify the set.
    return tuple(sorted((rid, info.fit_index) for rid, info in estimates.items()))


class RingNode:
    """One robot's side of the ring token protocol (see the module docstring)."""

    def __init__(self, robot_id: int, ring: Sequence[int],
                 config: ProtocolConfig = ProtocolConfig(),
                 on_result: Optional[Callable[[RoundResult], None]] = None) -> None:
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
        self._results: list[RoundResult] = []
        self._rank = self.ring.index(self.id)
        self._now = 0.0
        self._started = False
        self._local: Optional[LocalInformation] = None
        self._local_wire: Optional[dict] = None
        self._local_dirty = False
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

    def pop_results(self) -> list[RoundResult]:
        out, self._results = self._results, []
        return out

    # ---------------------------------------------------------------------------- events
    def on_local_estimate(self, info: LocalInformation) -> None:
        """Store this robot's latest estimate; it goes into the next round that passes here.

        Raises ValueError (TokenError) if it is not this robot's, or fails the wire checks.
        """
        if not isinstance(info, LocalInformation) or info.robot != self.id:
            raise ValueError(f"expected a LocalInformation of robot {self.id}")
        p = (self.config.meta or {}).get("p")
        if p is not None and any(pi.num_features != p for pi in info.patches.values()):
            raise ValueError(f"every patch must have p = {p} features (config.meta)")
        wire = local_information_to_wire(info, self.config.bounds)
        # Keep the form peers will decode (upper triangle mirrored): all results agree bit-exactly.
        self._local = wire_to_local_information(self.id, wire, self.config.bounds)
        self._local_wire = wire
        self._local_dirty = True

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

    def _reply(self, kind: str, token: Token, out: list[Outgoing],
               accepted: Optional[Token] = None) -> None:
        """ack or nack to the sender of ``token``; a nack carries ``accepted`` or refuses."""
        if kind == "nack" and accepted is not None:
            reply = Token("nack", token.round, token.origin, token.hop, self.id, token.sender,
                          accepted.ring, accepted.skipped, accepted.estimates, token.kind,
                          self.config.meta, wire=accepted.wire)
        else:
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
        for key in [k for k in self._pending if k[0] == origin and k[1] < rnd]:
            del self._pending[key]
        for key in [k for k in self._rounds if k[0] == origin and k[1] < rnd - 1]:
            del self._rounds[key]

    def _heard_from(self, peer: int) -> None:
        self._suspected.discard(peer)
        self._last_heard[peer] = self._now
        if self.ring.index(peer) < self._rank:
            self._last_lower = self._now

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
        estimates, wire = self._with_own({}, {})
        self._forward_collect(self.id, rnd, ring, (), estimates, wire, 0, out)

    def _with_own(self, estimates: dict[int, LocalInformation], wire: dict[int, dict]
                  ) -> tuple[dict[int, LocalInformation], dict[int, dict]]:
        """Copies of a token's estimates (and their wire form) with this robot's latest put in."""
        estimates, wire = dict(estimates), dict(wire)
        if self._local is not None:
            estimates[self.id], wire[self.id] = self._local, self._local_wire
        else:   # we have nothing yet: nobody may speak for us
            estimates.pop(self.id, None)
            wire.pop(self.id, None)
        return estimates, wire

    def _forward_collect(self, origin: int, rnd: int, ring: tuple[int, ...],
                         skipped: tuple[int, ...], estimates: dict[int, LocalInformation],
                         wire: dict[int, dict], hop_in: int, out: list[Outgoing]) -> None:
        i = ring.index(self.id)
        if i + 1 >= len(ring):
            self._become_terminal(origin, rnd, ring, skipped, estimates, wire, hop_in, out)
            return
        token = Token("collect", rnd, origin, hop_in + 1, self.id, ring[i + 1], ring, skipped,
                      estimates, meta=self.config.meta, wire=wire)
        try:
            self._send(token, out, reliable=True)
        except TokenError:
            # Too large with our estimate: forward the others' rather than stall the round.
            self.stats["oversize_own"] += 1
            token.estimates = {k: v for k, v in estimates.items() if k != self.id}
            self._send(token, out, reliable=True)

    def _become_terminal(self, origin: int, rnd: int, ring: tuple[int, ...],
                         skipped: tuple[int, ...], estimates: dict[int, LocalInformation],
                         wire: dict[int, dict], hop_in: int, out: list[Outgoing]) -> None:
        st = self._round_state(origin, rnd)
        st.terminal = True
        i = ring.index(self.id)
        token = Token("distribute", rnd, origin, hop_in + 1, self.id,
                      ring[i - 1] if i > 0 else self.id, ring, skipped, estimates,
                      meta=self.config.meta, wire=wire)
        st.accepted = token
        if i == 0:
            self._emit(origin, rnd, st)
        else:
            self._send(token, out, reliable=True)   # emit when acknowledged

    def _forward_distribute(self, token: Token, out: list[Outgoing]) -> None:
        """Pass the accepted set to our predecessor in token.ring (or finish: we are first)."""
        i = token.ring.index(self.id)
        if i == 0:
            return
        fwd = Token("distribute", token.round, token.origin, token.hop + 1, self.id,
                    token.ring[i - 1], token.ring, token.skipped, token.estimates,
                    meta=self.config.meta, wire=token.wire)
        self._send(fwd, out, reliable=True)

    def _skip_peer(self, token: Token, out: list[Outgoing]) -> None:
        """``token.to`` never acknowledged: close the ring around it."""
        dead = token.to
        self.stats["skipped_peers"] += 1
        self._suspected.add(dead)
        ring = tuple(r for r in token.ring if r != dead)
        st = self._rounds.get((token.origin, token.round))
        if token.kind == "collect":
            self._forward_collect(token.origin, token.round, ring, token.skipped + (dead,),
                                  token.estimates, token.wire or {}, token.hop - 1, out)
            return
        # distribute: try the next predecessor; with none left, the pass ends here
        if st is None:
            return
        i = ring.index(self.id)
        if i == 0:
            if st.terminal and not st.emitted:
                # Nobody confirmed our set: emitting it could contradict what the others hold.
                self.stats["unconfirmed"] += 1
            return
        fwd = Token("distribute", token.round, token.origin, token.hop, self.id, ring[i - 1],
                    ring, token.skipped, token.estimates, meta=self.config.meta, wire=token.wire)
        self._send(fwd, out, reliable=True)

    def _emit(self, origin: int, rnd: int, st: _Round) -> None:
        if st.emitted or st.accepted is None:
            return
        st.emitted = True
        tok = st.accepted
        result = RoundResult(origin, rnd, dict(sorted(tok.estimates.items())),
                             tuple(sorted(tok.estimates)), tuple(sorted(tok.skipped)))
        self.stats["rounds_completed"] += 1
        if origin == self.id and self._active is not None and self._active[0] == rnd:
            self._active = None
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
        self._heard_from(token.sender)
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
            if before != (token.kind == "collect"):
                raise TokenError("protocol", f"{token.kind} from the wrong side of the ring")
            if token.kind == "collect" and ring[0] != token.origin:
                raise TokenError("protocol", "collect ring must start at its origin")

    def _on_collect(self, token: Token, out: list[Outgoing]) -> None:
        self._last_token = self._now
        self._see_round(token.origin, token.round)
        st = self._round_state(token.origin, token.round)
        self._reply("ack", token, out)
        if st.collect_from is not None:
            self.stats["duplicates" if st.collect_from == (token.sender, token.hop)
                       else "forks"] += 1
            return
        st.collect_from = (token.sender, token.hop)
        estimates, wire = self._with_own(token.estimates, token.wire or {})
        self._forward_collect(token.origin, token.round, token.ring, token.skipped, estimates,
                              wire, token.hop, out)

    def _on_distribute(self, token: Token, out: list[Outgoing]) -> None:
        self._last_token = self._now
        self._see_round(token.origin, token.round)
        key = (token.origin, token.round, "collect")
        p = self._pending.get(key)
        if p is not None and p.token.to == token.sender:
            del self._pending[key]          # it got our collect: that is an acknowledgement
            self.stats["implicit_acks"] += 1
        st = self._round_state(token.origin, token.round)
        if st.accepted is None:
            st.accepted = token
            self._reply("ack", token, out)
            for s in token.skipped:         # learn who did not answer this round
                if s != self.id and self._last_heard.get(s, -1.0) < st.created:
                    self._suspected.add(s)
            self._emit(token.origin, token.round, st)
            self._forward_distribute(token, out)
        elif _set_key(st.accepted.estimates) == _set_key(token.estimates):
            self.stats["duplicates"] += 1
            self._reply("ack", token, out)
        else:
            self._reply("nack", token, out, accepted=st.accepted)

    def _on_ack(self, token: Token, out: list[Outgoing]) -> None:
        key = (token.origin, token.round, token.of)
        p = self._pending.get(key)
        if p is None or p.token.to != token.sender:
            self.stats["late_acks"] += 1
            return
        del self._pending[key]
        st = self._rounds.get((token.origin, token.round))
        if token.of == "distribute" and st is not None and st.terminal:
            self._emit(token.origin, token.round, st)

    def _on_nack(self, token: Token, out: list[Outgoing]) -> None:
        key = (token.origin, token.round, token.of)
        p = self._pending.get(key)
        if p is None or p.token.to != token.sender:
            self.stats["late_acks"] += 1
            return
        del self._pending[key]
        st = self._rounds.get((token.origin, token.round))
        if not token.ring:                  # refused: the round is stale over there
            self.stats["refusals_received"] += 1
            return
        if st is None:
            return
        if not st.emitted:
            # we are a terminal whose set lost: adopt the one the ring already carries
            self.stats["adopted"] += 1
            st.accepted = Token("distribute", token.round, token.origin, token.hop, token.sender,
                                self.id, token.ring, token.skipped, token.estimates,
                                wire=token.wire)
            self._emit(token.origin, token.round, st)
        elif _set_key(st.accepted.estimates) != _set_key(token.estimates):
            self.stats["conflicts"] += 1

    def _on_hello(self, token: Token, out: list[Outgoing]) -> None:
        if token.hop == 0:                  # greeting: answer with the last round we saw from it
            self._send(Token("hello", self._latest.get(token.sender, 0), self.id, 1, self.id,
                             token.sender, meta=self.config.meta), out, reliable=False)
            return
        if token.round > self._counter:
            self._counter = token.round
            if self._active is not None and self._active[0] <= token.round:
                self._restart = True        # our round id is already used: start above it
