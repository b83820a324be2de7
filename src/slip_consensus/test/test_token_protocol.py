"""Ring token protocol on a deterministic simulated network (virtual clock, seeded faults).

Expected values come from the inputs (each robot's own LocalInformation, the seed's hop order),
never from the protocol's own output."""
import hashlib
import heapq
import hmac
import json
from dataclasses import replace

import numpy as np
import pytest

from slip_consensus.token_codec import ERROR_KINDS, Token, encode_token
from slip_consensus.token_protocol import Outgoing, ProtocolConfig, RingNode, RoundResult
from slip_estimator.features import FeatureMap
from slip_estimator.information import LocalInformation, PatchInformation


def make_info(robot, seed=0, patches=(0, 4), fit_index=3, n=200):
    """X'WX and X'Wy of random wheel speeds on the seed's features (exactly symmetric F)."""
    rng = np.random.default_rng(seed + 1000 * robot)
    out = {}
    for pid in patches:
        wl, wr = rng.uniform(0.0, 11.0, n), rng.uniform(0.0, 11.0, n)
        X = FeatureMap.seed().transform(wl, wr)
        W, Y = rng.uniform(0.0, 1.0, (3, n)), rng.normal(0.0, 0.3, (3, n))
        F = np.stack([X.T @ (W[k][:, None] * X) for k in range(3)])
        a = np.stack([X.T @ (W[k] * Y[k]) for k in range(3)])
        out[pid] = PatchInformation(0.5 * (F + np.swapaxes(F, 1, 2)), a, n)
    return LocalInformation(robot, fit_index, out)


def assert_info_bit_equal(got, want):
    assert got.robot == want.robot and got.fit_index == want.fit_index
    assert sorted(got.patches) == sorted(want.patches)
    for pid, pw in want.patches.items():
        pg = got.patches[pid]
        assert pg.num_samples == pw.num_samples
        assert pg.F.tobytes() == pw.F.tobytes() and pg.a.tobytes() == pw.a.tobytes()


def dumps(obj, key=None):
    """Independent canonical encoder (+ HMAC) for hand-made malformed tokens."""
    body = {k: v for k, v in obj.items() if k != "hmac"}
    if key is not None:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"))
        body["hmac"] = hmac.new(key, text.encode(), hashlib.sha256).hexdigest()
    return json.dumps(body, sort_keys=True, separators=(",", ":"))


KEY = b"ring-test-key"
IDS = [0, 1, 2, 3, 4]
LATENCY = (0.005, 0.03)
CFG = ProtocolConfig(ack_timeout=0.1, max_retries=3, round_timeout=3.0, round_period=1.0,
                     key=KEY, meta={"features": "seed3", "p": 7})


class SimNet:
    """Delivers Outgoing texts between RingNodes with a virtual clock.

    Each message gets a uniform latency; ``drop`` / ``dup`` are probabilities per message; a
    ``fault(index, record)`` hook returning "drop" or "dup" overrides them for message number
    ``index`` (in send order). Dead robots neither tick nor receive. All draws from one seeded
    Generator, so a run is reproducible.
    """

    def __init__(self, config=CFG, seed=0, drop=0.0, dup=0.0, latency=LATENCY, tick=0.01,
                 infos=None, fault=None, ids=IDS):
        self.ids, self.config, self.tick = list(ids), config, tick
        self.rng = np.random.default_rng(seed)
        self.drop, self.dup, self.latency, self.fault = drop, dup, latency, fault
        self.infos = infos if infos is not None else {i: make_info(i, patches=(0, 4)) for i in ids}
        self.nodes, self.alive = {}, set()
        self.now, self.queue, self.seq = 0.0, [], 0
        self.log = []          # one dict per sent message
        self.results = {i: [] for i in self.ids}   # robot -> [(time, RoundResult)]
        for i in self.ids:
            self.revive(i)

    def revive(self, i):
        """(Re)start robot i as a fresh process with its estimate."""
        node = RingNode(i, self.ids, self.config)
        if self.infos.get(i) is not None:
            node.on_local_estimate(self.infos[i])
        self.nodes[i] = node
        self.alive.add(i)

    def kill(self, i):
        self.alive.discard(i)

    def post(self, sender, outs):
        for o in outs:
            assert isinstance(o, Outgoing) and o.to != sender
            obj = json.loads(o.text)
            rec = dict(index=len(self.log), t=self.now, sender=sender, to=o.to, kind=obj["kind"],
                       of=obj.get("of"), round=obj["round"], origin=obj["origin"],
                       hop=obj["hop"], text=o.text)
            self.log.append(rec)
            action = self.fault(rec["index"], rec) if self.fault else None
            if action is None:
                if self.drop and self.rng.random() < self.drop:
                    action = "drop"
                elif self.dup and self.rng.random() < self.dup:
                    action = "dup"
            for _ in range({"drop": 0, "dup": 2}.get(action, 1)):
                t = self.now + self.rng.uniform(*self.latency)
                heapq.heappush(self.queue, (t, self.seq, o.to, sender, o.text))
                self.seq += 1

    def inject(self, to, text, sender=None):
        self.post(to, self.nodes[to].on_message(sender, text, now=self.now))

    def step(self):
        end = round(self.now + self.tick, 9)
        while self.queue and self.queue[0][0] <= end:
            t, _, to, sender, text = heapq.heappop(self.queue)
            if to in self.alive:
                self.now = t
                self.post(to, self.nodes[to].on_message(sender, text, now=t))
        self.now = end
        for i in sorted(self.alive):
            self.post(i, self.nodes[i].on_tick(end))
        for i in sorted(self.alive):
            self.results[i].extend((end, r) for r in self.nodes[i].pop_results())

    def run(self, until, stop=None):
        while self.now < until - 1e-9:
            self.step()
            if stop is not None and stop(self):
                return True
        return False

    def all_have(self, count=1, robots=None):
        robots = self.alive if robots is None else robots
        return lambda net: all(len(net.results[i]) >= count for i in robots)


def payload_log(net):
    return [m for m in net.log if m["kind"] in ("collect", "distribute")]


def result_signature(r: RoundResult):
    """Everything a caller uses, as bytes: equal signatures = bit-identical results."""
    parts = [(r.origin, r.round, r.contributors, r.skipped)]
    for rid in r.contributors:
        info = r.estimates[rid]
        for pid in sorted(info.patches):
            p = info.patches[pid]
            parts.append((rid, info.fit_index, pid, p.num_samples, p.F.tobytes(), p.a.tobytes()))
    return tuple(parts)


def assert_round_agreement(net):
    """All robots that emitted a round emitted the same set; returns {(origin, round): robots}."""
    seen, who = {}, {}
    for i, rs in net.results.items():
        for _, r in rs:
            key = (r.origin, r.round)
            sig = result_signature(r)
            assert seen.setdefault(key, sig) == sig, f"robots disagree on round {key}"
            who.setdefault(key, set()).add(i)
    return who


def assert_contains_originals(result, infos, robots):
    assert result.contributors == tuple(sorted(robots))
    for rid in robots:
        assert_info_bit_equal(result.estimates[rid], infos[rid])


def no_internal_errors(net):
    return all(n.stats["internal_errors"] == 0 for n in net.nodes.values())


ONE_ROUND = replace(CFG, round_period=1000.0)   # only the first round within a test's horizon


# ------------------------------------------------------------------------------- fault-free
def test_five_robots_end_with_the_same_bit_exact_set():
    net = SimNet(ONE_ROUND)
    assert net.run(5.0, net.all_have(1))
    sums = []
    for i in IDS:
        (_, r), = net.results[i]
        assert (r.origin, r.round, r.skipped) == (0, 1, ())
        assert_contains_originals(r, net.infos, IDS)
        # the caller's global estimate: exact sum of the five informations, per patch
        sums.append({pid: sum((r.estimates[j].patches[pid].F for j in IDS), np.zeros((3, 7, 7)))
                     for pid in (0, 4)})
    for pid in (0, 4):
        independent = sum((net.infos[j].patches[pid].F for j in IDS), np.zeros((3, 7, 7)))
        for s in sums:
            assert s[pid].tobytes() == independent.tobytes()
    # the seed's two passes: 0 -> 1 -> 2 -> 3 -> 4, then 4 -> 3 -> 2 -> 1 -> 0, 2(n-1) hops
    hops = [(m["kind"], m["sender"], m["to"], m["hop"]) for m in payload_log(net)]
    assert hops == [("collect", 0, 1, 1), ("collect", 1, 2, 2), ("collect", 2, 3, 3),
                    ("collect", 3, 4, 4), ("distribute", 4, 3, 5), ("distribute", 3, 2, 6),
                    ("distribute", 2, 1, 7), ("distribute", 1, 0, 8)]
    acks = [(m["sender"], m["to"], m["of"]) for m in net.log if m["kind"] == "ack"]
    assert sorted(acks) == sorted([(b, a, k) for k, a, b, _ in hops])
    # the collect grows by one estimate per hop
    sizes = [len(json.loads(m["text"])["estimates"]) for m in payload_log(net)]
    assert sizes == [1, 2, 3, 4, 5, 5, 5, 5]
    assert all(n.stats["retransmissions"] == 0 and n.stats["rejected"] == 0
               for n in net.nodes.values())


def test_robot_without_estimate_forwards_and_is_not_a_contributor():
    infos = {i: make_info(i, patches=(1,)) for i in IDS}
    infos[3] = None
    net = SimNet(ONE_ROUND, infos=infos)
    assert net.run(5.0, net.all_have(1))
    for i in IDS:
        assert net.results[i][0][1].contributors == (0, 1, 2, 4)


def _baseline_round():
    net = SimNet(ONE_ROUND)
    assert net.run(5.0, net.all_have(1))
    first = min(m["index"] for m in payload_log(net))
    indices = [m["index"] for m in net.log[first:] if m["kind"] in ("collect", "distribute", "ack")]
    return net, indices


# ------------------------------------------------------------------------------- drop / dup
def test_any_single_dropped_message_is_retransmitted_and_the_round_completes():
    base, indices = _baseline_round()
    assert len(indices) == 16           # 8 hops + 8 acks
    expected = result_signature(base.results[0][0][1])
    for k in indices:
        net = SimNet(ONE_ROUND, fault=lambda idx, rec, k=k: "drop" if idx == k else None)
        assert net.run(5.0, net.all_have(1)), f"round stuck after dropping message {k}"
        for i in IDS:
            assert [result_signature(r) for _, r in net.results[i]] == [expected]
        totals = {s: sum(n.stats[s] for n in net.nodes.values())
                  for s in ("retransmissions", "implicit_acks", "skipped_peers")}
        assert totals["retransmissions"] + totals["implicit_acks"] >= 1
        assert totals["skipped_peers"] == 0
        assert no_internal_errors(net)


def test_any_duplicated_message_is_processed_once():
    base, indices = _baseline_round()
    expected = result_signature(base.results[0][0][1])
    for k in indices:
        net = SimNet(ONE_ROUND, fault=lambda idx, rec, k=k: "dup" if idx == k else None)
        net.run(3.0)
        for i in IDS:
            assert [result_signature(r) for _, r in net.results[i]] == [expected]
        kind = net.log[k]["kind"]
        receiver = net.nodes[net.log[k]["to"]]
        if kind == "ack":
            assert receiver.stats["late_acks"] >= 1   # the copy finds nothing pending
        else:
            assert receiver.stats["duplicates"] == 1
        # forwarded exactly once per hop: still 2(n-1) payload messages
        assert len(payload_log(net)) == 8


# ------------------------------------------------------------------------------- dead robots
def _round_time_bound(cfg, skips):
    """Start delay + 2(n-1) worst-case hops + per skip (1 + max_retries) ack timeouts (+ ticks)."""
    tick = 0.01
    return (cfg.startup_delay_s + tick + 2 * (len(IDS) - 1) * (LATENCY[1] + tick)
            + skips * (cfg.max_retries + 1) * (cfg.ack_timeout + tick))


@pytest.mark.parametrize("dead", [1, 2, 3, 4])
def test_dead_robot_is_skipped_then_rejoins(dead):
    net = SimNet(CFG)
    net.kill(dead)
    live = [i for i in IDS if i != dead]
    assert net.run(5.0, net.all_have(1))
    for i in live:
        t, r = net.results[i][0]
        assert r.skipped == (dead,) and r.origin == 0
        assert_contains_originals(r, net.infos, live)
        assert t <= _round_time_bound(CFG, skips=1) < CFG.round_timeout
    assert_round_agreement(net)
    assert sum(net.nodes[i].stats["skipped_peers"] for i in live) == 1
    # later rounds leave it out without waiting for it again
    net.run(net.now + 2.5)
    assert sum(net.nodes[i].stats["skipped_peers"] for i in live) == 1
    # it comes back as a fresh process: taken back in for a following round
    net.revive(dead)

    def everyone_has_everyone(n):
        rounds = [{(r.origin, r.round) for _, r in n.results[i] if r.contributors == tuple(IDS)}
                  for i in IDS]
        return bool(set.intersection(*rounds))

    assert net.run(net.now + 4.0, everyone_has_everyone)
    for i in IDS:
        _, r = next((t, r) for t, r in net.results[i] if r.contributors == tuple(IDS))
        assert_contains_originals(r, net.infos, IDS)
    assert_round_agreement(net)
    assert no_internal_errors(net)


def test_dead_leader_another_robot_takes_over_and_hands_back():
    net = SimNet(CFG)
    assert net.run(3.5, net.all_have(2))         # leader 0 runs a few rounds first
    last_round_of_0 = max(r.round for _, r in net.results[1] if r.origin == 0)
    net.kill(0)
    t_kill = net.now
    live = [1, 2, 3, 4]
    def got(n):
        return all(any(r.origin == 1 for _, r in n.results[i]) for i in live)
    assert net.run(t_kill + 12.0, got)
    for i in live:
        t, r = next((t, r) for t, r in net.results[i] if r.origin == 1)
        assert_contains_originals(r, net.infos, live)
        # robot 1 (rank 1) takes over after one leader_timeout of silence, then one round
        assert t - t_kill <= CFG.leader_timeout_s + CFG.round_period + _round_time_bound(CFG, 1)
    assert net.nodes[1].stats["takeovers"] == 1
    assert all(net.nodes[i].stats["takeovers"] == 0 for i in (2, 3, 4))
    # 0 restarts fresh: it learns its old round ids and leads again with fresh ones
    net.revive(0)
    t_back = net.now
    def back(n):
        return all(any(r.origin == 0 and r.round > last_round_of_0 and r.contributors == tuple(IDS)
                       for _, r in n.results[i]) for i in IDS)
    assert net.run(t_back + 6.0, back)
    assert all(net.nodes[i].stats["rejected_stale_round"] == 0 for i in live)
    net.run(net.now + 3.0)
    assert not net.nodes[1].is_leader and net.nodes[0].is_leader
    late = [r for _, r in net.results[2] if _ > net.now - 2.0]
    assert late and all(r.origin == 0 for r in late)
    assert_round_agreement(net)
    assert no_internal_errors(net)


def test_leader_dying_mid_round_the_others_complete_it():
    killed = {}

    def fault(idx, rec):
        if rec["kind"] == "collect" and rec["sender"] == 0 and not killed:
            killed["t"] = rec["t"]
        return None

    net = SimNet(ONE_ROUND, fault=fault)
    net.run(1.0, lambda n: bool(killed))
    net.kill(0)                               # its collect is in flight, it never acks again
    live = [1, 2, 3, 4]
    assert net.run(5.0, net.all_have(1, live))
    net.run(net.now + 1.0)                    # let robot 1 give up on 0
    for i in live:
        _, r = net.results[i][0]
        assert (r.origin, r.round) == (0, 1)
        assert_contains_originals(r, net.infos, IDS)   # 0's estimate travelled with the token
    assert net.nodes[1].stats["skipped_peers"] == 1    # 1 closed the second pass around 0
    # 0 did not answer 1, so 1 now leads: its next round is the four live robots
    assert net.nodes[1].is_leader
    for i in live:
        assert all(r.origin == 1 and r.contributors == (1, 2, 3, 4) for _, r in net.results[i][1:])
    assert_round_agreement(net)


def test_fork_with_two_terminals_still_ends_in_one_set():
    # 4 gets the collect but nothing from 4 reaches 3 until 3 has given up on it: 3 ends the
    # first pass without 4 while 4 also holds a full set. Every robot must still emit one set.
    nodes = {}

    def fault(idx, rec):
        if rec["sender"] == 4 and rec["to"] == 3 and nodes[3].stats["skipped_peers"] == 0:
            return "drop"
        return None

    net = SimNet(ONE_ROUND, fault=fault)
    nodes.update(net.nodes)
    assert net.run(5.0, net.all_have(1))
    net.run(net.now + 1.0)
    who = assert_round_agreement(net)
    assert who[(0, 1)] == set(IDS)
    stats = {k: sum(n.stats[k] for n in net.nodes.values())
             for k in ("adopted", "nacks_sent", "conflicts")}
    assert stats["adopted"] == 1 and stats["nacks_sent"] >= 1 and stats["conflicts"] == 0
    r = net.results[0][0][1]
    assert r.contributors in ((0, 1, 2, 3), (0, 1, 2, 3, 4))
    assert_contains_originals(r, net.infos, r.contributors)


def test_leader_restarts_a_round_that_does_not_come_back():
    # every distribute 1 -> 0 is lost, so the leader never sees its round end
    net = SimNet(replace(CFG, round_period=100.0),
                 fault=lambda i, rec: "drop" if rec["kind"] == "distribute" and rec["to"] == 0
                 else None)
    net.run(CFG.round_timeout + 2.0)
    leader = net.nodes[0]
    assert leader.stats["rounds_restarted"] >= 1 and leader.stats["rounds_started"] >= 2
    rounds = sorted({r.round for _, r in net.results[1]})
    assert rounds[:2] == [1, 2]               # the restart used a new round id
    assert net.results[0] == []
    assert_round_agreement(net)


# ------------------------------------------------------------------------------- malformed
def _signed(obj, key=KEY):
    return dumps(obj, key)


def test_malformed_and_forged_input_is_counted_and_changes_nothing():
    net = SimNet(CFG)
    assert net.run(3.0, net.all_have(1))
    old = next(m for m in net.log if m["kind"] == "collect" and m["round"] == 1 and m["to"] == 2)
    # wait until robot 2 is inside a later round, then throw everything at it
    assert net.run(6.0, lambda n: n.nodes[2]._latest.get(0, 0) >= 2
                   and any(m["kind"] == "collect" and m["to"] == 3 and m["round"] >= 2
                           for m in n.log))
    current = [m for m in net.log if m["kind"] == "collect" and m["to"] == 2][-1]
    obj = json.loads(current["text"])
    max_bytes = CFG.max_token_bytes
    forged_info = make_info(1, seed=99, patches=(0, 4))
    forged = Token("collect", obj["round"], 0, 2, 1, 2, tuple(IDS), (), {0: net.infos[0],
                                                                       1: forged_info})
    garbage = [
        (current["text"][:-9], "bad_json", None),
        ("definitely not json", "bad_json", None),
        (_signed(dict(obj, version=2)), "version", None),
        ("{" + " " * max_bytes + "}", "too_large", None),
        (current["text"].replace('"hop":2', '"hop":NaN'), "non_finite", None),
        (current["text"].replace('"hop":2', '"hop":Infinity'), "non_finite", None),
        (_signed(dict(obj, sender=17)), "unknown_robot", None),
        (current["text"].replace('"hop":2', '"hop":2,"hop":2'), "duplicate", None),
        (old["text"], "stale_round", 1),
        (current["text"].replace('"hop":2', '"hop":3'), "bad_signature", None),
        (_signed(obj, key=None), "unsigned", None),
        (encode_token(forged, b"outsider-guess"), "bad_signature", None),
        (_signed(dict(obj, to=3)), "protocol", None),
        (current["text"], "protocol", 4),            # transport says robot 4 sent it
        (_signed(dict(obj, extra=1)), "schema", None),
        (_signed(dict(obj, round=-3)), "out_of_bounds", None),
        (b"\x00\xff", "bad_json", None),
        (12345, "bad_json", None),
    ]
    before = dict(net.nodes[2].stats)
    for text, _, sender in garbage:
        net.inject(2, text, sender)               # must not raise
    stats = net.nodes[2].stats
    for kind in ERROR_KINDS:
        want = sum(1 for _, k, _ in garbage if k == kind)
        assert stats[f"rejected_{kind}"] - before[f"rejected_{kind}"] == want, kind
    assert stats["rejected"] - before["rejected"] == len(garbage)
    # the round in progress and the next ones still carry exactly the five originals
    t_inject = net.now
    assert net.run(t_inject + 4.0, lambda n: all(any(t > t_inject for t, _ in n.results[i])
                                                  for i in IDS))
    for i in IDS:
        for _, r in net.results[i]:
            assert_contains_originals(r, net.infos, IDS)
            assert r.skipped == ()
    assert_round_agreement(net)
    assert no_internal_errors(net)


# ------------------------------------------------------------------------------- soak
SOAK_CFG = replace(CFG, max_retries=4, meta=None)


@pytest.mark.parametrize("seed", range(20))
def test_soak_random_drop_and_duplication(seed):
    rng = np.random.default_rng(1000 + seed)
    infos = {i: make_info(i, seed=seed, patches=(int(rng.integers(9)),)) for i in IDS}
    net = SimNet(SOAK_CFG, seed=seed, drop=0.2, dup=0.1, latency=(0.002, 0.04), tick=0.02,
                 infos=infos)
    victim = int(rng.integers(1, 5)) if seed % 2 else None
    horizon = 14.0
    if victim is not None:                      # half the runs also lose a robot for a while
        net.run(4.0)
        net.kill(victim)
        net.run(7.0)
        net.revive(victim)
    net.run(horizon)
    who = assert_round_agreement(net)
    for i in IDS:
        times = [t for t, _ in net.results[i]]
        assert len(times) >= 4, f"robot {i} completed only {len(times)} rounds"
        assert times[-1] > horizon - 2.5, f"robot {i} stopped completing rounds"
    # after the faults, some round reached everyone with everyone's data
    full = [k for k, robots in who.items() if robots == set(IDS)
            and any(r.contributors == tuple(IDS) and t > horizon - 4.0
                    for t, r in net.results[0] if (r.origin, r.round) == k)]
    assert full, "no late round with all five robots"
    for i in IDS:
        last_full = [r for _, r in net.results[i] if r.contributors == tuple(IDS)][-1]
        assert_contains_originals(last_full, infos, IDS)
    assert no_internal_errors(net)
    assert all(n.stats["conflicts"] == 0 for n in net.nodes.values())
    assert sum(n.stats["retransmissions"] for n in net.nodes.values()) > 0


def test_residual_histograms_and_input_ranges_reach_everyone():
    from slip_estimator.fleet_irls import residual_histogram
    infos = {}
    for i in IDS:
        info = make_info(i, patches=(2,))
        r = np.random.default_rng(i).normal(0.0, 0.01, (3, 200))
        info.patches[2].histogram = residual_histogram(r)
        info.patches[2].input_range = np.array([[1.0 + i, 9.5], [2.0, 10.0 - i / 7]])
        infos[i] = info
    net = SimNet(ONE_ROUND, infos=infos)
    assert net.run(5.0, net.all_have(1))
    for i in IDS:
        r = net.results[i][0][1]
        for j in IDS:
            got, want = r.estimates[j].patches[2], infos[j].patches[2]
            assert np.array_equal(got.histogram, want.histogram)
            assert got.input_range.tobytes() == want.input_range.tobytes()


@pytest.mark.parametrize("key", [KEY, None])
def test_fuzzed_tokens_never_escape_and_are_all_counted(key):
    cfg = replace(ONE_ROUND, key=key)
    net = SimNet(cfg)
    assert net.run(5.0, net.all_have(1))
    texts = [m["text"] for m in net.log]
    rng = np.random.default_rng(7)
    node = net.nodes[2]
    before = dict(node.stats)
    count = 400
    for _ in range(count):
        t = texts[int(rng.integers(len(texts)))]
        op = int(rng.integers(4))
        pos = int(rng.integers(len(t)))
        if op == 0:
            t = t[:pos]
        elif op == 1:
            t = t[:pos] + chr(int(rng.integers(32, 0x2FF))) + t[pos + 1:]
        elif op == 2:
            t = t[:pos] + t[pos:pos + int(rng.integers(1, 40))] * 2 + t[pos:]
        else:
            t = t.replace(",", ",,", 1) if rng.random() < 0.5 else t[::-1]
        node.on_message(None, t, now=net.now)
    handled = node.stats["received"] - before["received"]
    assert handled == count and node.stats["internal_errors"] == 0
    rejected = node.stats["rejected"] - before["rejected"]
    assert rejected >= (count * 0.9 if key else count * 0.5)


def test_leading_round_and_why_a_round_in_flight_must_not_be_preempted():
    """leading_round is the leader's round until it is back. A new round started over it (what
    the consensus node's resync once did) gives the robots the old round has passed its
    result, while those it has not reached refuse its second pass as stale: the fleet splits
    between IRLS rounds and the update stalls. The node therefore resyncs only when
    leading_round is None."""
    net = SimNet(seed=3)
    leader = net.nodes[0]
    assert net.run(1.0, stop=lambda n: n.nodes[0].stats["rounds_started"] > 0)
    assert leader.leading_round == 1             # the first round is out
    assert net.run(3.0, stop=net.all_have(1))
    assert leader.leading_round is None          # back at the leader: nothing in flight

    # a round in flight, preempted when its first pass has reached robot 2
    first = leader.start_round(net.now)
    net.post(0, first)
    rnd = leader.leading_round
    counts = {i: len(net.results[i]) for i in IDS}
    reached = lambda n: any(m["kind"] == "collect" and m["round"] == rnd and m["to"] == 3 for m in n.log)  # noqa: E731
    assert net.run(net.now + 1.0, stop=reached)
    net.post(0, leader.start_round(net.now))     # the preempting round
    assert leader.leading_round == rnd + 1
    net.run(net.now + 2.0)
    got_old = {i for i in IDS if any(r.round == rnd for _, r in net.results[i][counts[i]:])}
    assert got_old and got_old != set(IDS)       # a split: some robots took the old round, some not
    assert net.nodes[1].stats["rejected_stale_round"] + net.nodes[2].stats["rejected_stale_round"] > 0
