"""Ring token protocol on a deterministic simulated network (virtual clock, seeded faults).

Expected values come from the inputs (each robot's own LocalInformation, the hop order of the
scheme), never from the protocol's own output."""
import hashlib
import heapq
import hmac
import json
from dataclasses import replace

import numpy as np
import pytest

from slip_consensus.token_codec import ERROR_KINDS, RoundSums, Token, encode_token
from slip_consensus.token_protocol import Outgoing, ProtocolConfig, RingNode, RoundResult
from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import PATCH_RIDGE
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
                     hold_timeout=0.5, key=KEY, meta={"features": "seed3", "p": 7})


class SimNet:
    """Delivers Outgoing texts between RingNodes with a virtual clock.

    Each message gets a uniform latency (in order per link); ``drop`` / ``dup`` are probabilities per message; a
    ``fault(index, record)`` hook returning "drop" or "dup" overrides them for message number
    ``index`` (in send order). Dead robots neither tick nor receive. All draws from one seeded
    Generator, so a run is reproducible.

    With ``last_key`` each robot also plays its estimator: once it holds the model of its
    estimate's key k it computes (``compute`` seconds) the estimate of key k + 1, up to
    ``last_key``: ``info_of(robot, key)``, known to the test, never taken from the protocol
    (``compute``: seconds, or robot -> seconds).
    """

    def __init__(self, config=CFG, seed=0, drop=0.0, dup=0.0, latency=LATENCY, tick=0.01,
                 infos=None, fault=None, ids=IDS, last_key=None, compute=0.02, first_key=3,
                 patches=(0, 4)):
        self.ids, self.config, self.tick = list(ids), config, tick
        self.rng = np.random.default_rng(seed)
        self.drop, self.dup, self.latency, self.fault = drop, dup, latency, fault
        self.patches, self.last_key, self.compute = patches, last_key, compute
        self.infos = infos if infos is not None else {
            i: make_info(i, seed=first_key, patches=patches, fit_index=first_key) for i in self.ids}
        self.current = {i: (None if self.infos.get(i) is None else self.infos[i].fit_index)
                        for i in self.ids}
        self.computing = []    # (time, robot, key)
        self.nodes, self.alive = {}, set()
        self.now, self.queue, self.seq = 0.0, [], 0
        self.link = {}         # (sender, to) -> delivery time of the last message on that link
        self.log = []          # one dict per sent message
        self.results = {i: [] for i in self.ids}   # robot -> [(time, RoundResult)]
        for i in self.ids:
            self.revive(i)

    def info_of(self, robot, key):
        if key == self.infos[robot].fit_index:
            return self.infos[robot]
        return make_info(robot, seed=key, patches=self.patches, fit_index=key)

    def revive(self, i):
        """(Re)start robot i as a fresh process with its current estimate."""
        node = RingNode(i, self.ids, self.config)
        if self.current.get(i) is not None:
            node.on_local_estimate(self.info_of(i, self.current[i]), self.now)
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
                # one link delivers in order, as a reliable DDS topic from one writer does
                t = max(self.now + self.rng.uniform(*self.latency), self.link.get((sender, o.to), 0.0))
                self.link[(sender, o.to)] = t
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
        for t, i, key in [c for c in self.computing if c[0] <= end]:
            self.computing.remove((t, i, key))
            if i in self.alive:
                self.current[i] = key
                self.post(i, self.nodes[i].on_local_estimate(self.info_of(i, key), end))
        for i in sorted(self.alive):
            self.post(i, self.nodes[i].on_tick(end))
        for i in sorted(self.alive):
            for r in self.nodes[i].pop_results():
                self.results[i].append((end, r))
                cur = self.current[i]
                if self.last_key is not None and cur is not None and cur <= r.key < self.last_key \
                        and not any(c[1] == i and c[2] > r.key for c in self.computing):
                    # the estimator goes on from the newest model it holds
                    self.computing = [c for c in self.computing if c[1] != i]
                    delay = self.compute.get(i, 0.02) if isinstance(self.compute, dict) else self.compute
                    self.computing.append((end + delay, i, r.key + 1))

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
    """The model, as bytes: equal signatures = bit-identical models (``skipped`` says who did
    not answer whom, and may differ when the last robot decided for a leader that was alive)."""
    parts = [(r.origin, r.round, r.key, r.contributors)]
    for pid, ps in sorted(r.solution.patches.items()):
        parts.append((pid, ps.num_samples, None if ps.theta is None else ps.theta.tobytes(),
                      None if ps.scale is None else ps.scale.tobytes(),
                      None if ps.input_range is None else ps.input_range.tobytes()))
    return tuple(parts)


def assert_round_agreement(net):
    """All robots that emitted a round emitted the same model; returns {(origin, round): robots}."""
    seen, who = {}, {}
    for i, rs in net.results.items():
        for _, r in rs:
            key = (r.origin, r.round)
            sig = result_signature(r)
            assert seen.setdefault(key, sig) == sig, f"robots disagree on round {key}"
            who.setdefault(key, set()).add(i)
    return who


def pooled_theta(infos, pid):
    """The centralised fit of the pooled information, solved independently of the fleet code:
    (F + ridge diag F) theta = a with the per-patch solve's ridge (fleet_irls.PATCH_RIDGE)."""
    F = sum(info.patches[pid].F for info in infos)
    a = sum(info.patches[pid].a for info in infos)
    return np.stack([np.linalg.solve(F[k] + PATCH_RIDGE * np.diag(np.diag(F[k])), a[k]) for k in range(3)])


def assert_model_of(result, net, robots):
    """``result`` is the model of exactly ``robots``' estimates of its key (to 1e-9, relative)."""
    assert tuple(sorted(result.contributors)) == tuple(sorted(robots))
    infos = [net.info_of(r, result.key) for r in robots]
    for pid in net.patches:
        want = pooled_theta(infos, pid)
        got = result.solution.patches[pid].theta
        assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want)), pid
        assert result.solution.patches[pid].num_samples == sum(i.patches[pid].num_samples for i in infos)


def no_internal_errors(net):
    return all(n.stats["internal_errors"] == 0 for n in net.nodes.values())


ONE_ROUND = replace(CFG, round_period=1000.0)   # only the first round within a test's horizon


# ------------------------------------------------------------------------------- fault-free
def test_five_robots_one_sum_out_one_model_back():
    net = SimNet(ONE_ROUND)
    assert net.run(5.0, net.all_have(1))
    for i in IDS:
        (_, r), = net.results[i]
        assert (r.origin, r.round, r.key, r.skipped) == (0, 1, 3, ())
        assert r.contributors == tuple(IDS)              # added in ring order
        assert_model_of(r, net, IDS)
    assert_round_agreement(net)
    # the sum goes round the ring and back to the leader, then the model:
    # 0 -> 1 -> 2 -> 3 -> 4 -> 0, then 0 -> 1 -> 2 -> 3 -> 4, 2n - 1 hops
    hops = [(m["kind"], m["sender"], m["to"], m["hop"]) for m in payload_log(net)]
    assert hops == [("collect", 0, 1, 1), ("collect", 1, 2, 2), ("collect", 2, 3, 3),
                    ("collect", 3, 4, 4), ("collect", 4, 0, 5), ("distribute", 0, 1, 6),
                    ("distribute", 1, 2, 7), ("distribute", 2, 3, 8), ("distribute", 3, 4, 9)]
    acks = [(m["sender"], m["to"], m["of"]) for m in net.log if m["kind"] == "ack"]
    assert sorted(acks) == sorted([(b, a, k) for k, a, b, _ in hops])
    # the sum does not grow with the robots in it: one patch set, a longer contributor list
    collects = [len(m["text"]) for m in payload_log(net) if m["kind"] == "collect"]
    assert max(collects) - min(collects) < 20
    contributors = [json.loads(m["text"])["sum"]["contributors"] for m in payload_log(net)
                    if m["kind"] == "collect"]
    assert contributors == [[0], [0, 1], [0, 1, 2], [0, 1, 2, 3], [0, 1, 2, 3, 4]]
    assert all(n.stats["retransmissions"] == 0 and n.stats["rejected"] == 0
               for n in net.nodes.values())


def test_robot_without_estimate_forwards_and_is_not_a_contributor():
    infos = {i: make_info(i, patches=(1,)) for i in IDS}
    infos[3] = None
    net = SimNet(ONE_ROUND, infos=infos, patches=(1,))
    assert net.run(5.0, net.all_have(1))
    for i in IDS:
        assert net.results[i][0][1].contributors == (0, 1, 2, 4)


def test_a_settled_fleet_sends_no_sums_and_a_late_robot_gets_the_model_again():
    net = SimNet(CFG)
    assert net.run(3.0, net.all_have(1))
    net.run(net.now + 3.0)                       # heartbeat rounds: everyone holds key 3
    late = [m for m in payload_log(net) if m["t"] > 2.5]
    assert late and all(m["kind"] == "collect" and json.loads(m["text"])["sum"] is None
                        for m in late)
    assert net.nodes[0].stats["rounds_empty"] >= 2
    # a robot restarted with its old estimate has no model for it: the leader sends the same again
    before = len(net.results[2])
    net.revive(2)
    assert net.run(net.now + 3.0, lambda n: len(n.results[2]) > before)
    again = net.results[2][before][1]
    assert result_signature(again)[1:] == result_signature(net.results[1][0][1])[1:]
    assert net.nodes[0].stats["resent_models"] >= 1


def _baseline_round():
    net = SimNet(ONE_ROUND)
    assert net.run(5.0, net.all_have(1))
    first = min(m["index"] for m in payload_log(net))
    indices = [m["index"] for m in net.log[first:] if m["kind"] in ("collect", "distribute", "ack")]
    return net, indices


# ------------------------------------------------------------------------------- drop / dup
def test_any_single_dropped_message_is_retransmitted_and_the_round_completes():
    base, indices = _baseline_round()
    assert len(indices) == 18           # 9 hops + 9 acks
    expected = result_signature(base.results[0][0][1])
    for k in indices:
        net = SimNet(ONE_ROUND, fault=lambda idx, rec, k=k: "drop" if idx == k else None)
        assert net.run(5.0, net.all_have(1)), f"round stuck after dropping message {k}"
        net.run(net.now + 1.0)          # a lost ack shows once the sender's timer runs out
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
        # forwarded exactly once per hop: still 2n - 1 payload messages
        assert len(payload_log(net)) == 9


# ------------------------------------------------------------------------------- dead robots
def _round_time_bound(cfg, skips):
    """Start delay + 2n - 1 worst-case hops + per skip (1 + max_retries) ack timeouts (+ ticks)."""
    tick = 0.01
    return (cfg.startup_delay_s + tick + (2 * len(IDS) - 1) * (LATENCY[1] + tick)
            + skips * (cfg.max_retries + 1) * (cfg.ack_timeout + tick))


@pytest.mark.parametrize("dead", [1, 2, 3, 4])
def test_dead_robot_is_skipped_then_rejoins(dead):
    net = SimNet(CFG, last_key=60)
    net.kill(dead)
    live = [i for i in IDS if i != dead]
    assert net.run(5.0, net.all_have(1))
    for i in live:
        t, r = net.results[i][0]
        assert r.skipped == (dead,) and r.origin == 0
        assert_model_of(r, net, live)
        assert t <= _round_time_bound(CFG, skips=1) < CFG.round_timeout
    assert_round_agreement(net)
    assert sum(net.nodes[i].stats["skipped_peers"] for i in live) == 1
    # later rounds leave it out without waiting for it again
    net.run(net.now + 2.5)
    assert sum(net.nodes[i].stats["skipped_peers"] for i in live) == 1
    assert len(net.results[live[0]]) >= 5        # one model per key, as the estimators go on
    # it comes back as a fresh process with its first estimate: it takes the newest model,
    # goes on from it, and is in a following round's sum
    net.revive(dead)

    def everyone_in(n):
        rounds = [{(r.origin, r.round) for _, r in n.results[i] if r.contributors == tuple(IDS)}
                  for i in IDS]
        return bool(set.intersection(*rounds))

    assert net.run(net.now + 4.0, everyone_in)
    for i in IDS:
        _, r = next((t, r) for t, r in net.results[i] if r.contributors == tuple(IDS))
        assert_model_of(r, net, IDS)
    assert_round_agreement(net)
    assert no_internal_errors(net)


def test_dead_leader_another_robot_takes_over_and_hands_back():
    net = SimNet(CFG, last_key=400)
    assert net.run(3.5, net.all_have(2))         # leader 0 runs a few rounds first
    last_round_of_0 = max(r.round for _, r in net.results[1] if r.origin == 0)
    net.kill(0)
    t_kill = net.now
    live = [1, 2, 3, 4]

    def got(n):
        return all(any(r.origin == 1 and r.contributors == (1, 2, 3, 4) for _, r in n.results[i])
                   for i in live)
    assert net.run(t_kill + 12.0, got)
    for i in live:
        t, r = next((t, r) for t, r in net.results[i] if r.origin == 1 and r.contributors == (1, 2, 3, 4))
        assert_model_of(r, net, live)
        # robot 1 (rank 1) leads once a round's second pass says 0 did not answer, at the
        # latest after one leader_timeout of silence, then one round
        assert t - t_kill <= CFG.leader_timeout_s + CFG.round_period + _round_time_bound(CFG, 1)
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
    late = [r for t, r in net.results[2] if t > net.now - 2.0]
    assert late and all(r.origin == 0 for r in late)
    assert_round_agreement(net)
    assert no_internal_errors(net)


def test_leader_dying_mid_round_the_last_robot_decides_for_it():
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
    for i in live:
        _, r = net.results[i][0]
        assert (r.origin, r.round, r.skipped) == (0, 1, (0,))
        assert_model_of(r, net, IDS)          # 0's estimate travelled in the sum
    assert net.nodes[4].stats["decided_for_leader"] == 1
    # the second pass told everyone 0 did not answer: 1 leads the next round
    net.run(net.now + 2.0)
    assert net.nodes[1].is_leader
    assert_round_agreement(net)


def test_last_robot_and_leader_both_deciding_give_one_model():
    # every ack of 0 to 4 is lost: 4 takes 0 for dead and decides, while 0 also got the sum
    net = SimNet(ONE_ROUND, fault=lambda idx, rec: "drop" if rec["kind"] == "ack" and rec["sender"] == 0
                 and rec["to"] == 4 else None)
    assert net.run(5.0, net.all_have(1))
    net.run(net.now + 1.0)
    who = assert_round_agreement(net)
    assert who[(0, 1)] == set(IDS)
    assert net.nodes[4].stats["decided_for_leader"] == 1
    assert sum(n.stats["conflicts"] for n in net.nodes.values()) == 0
    assert_model_of(net.results[0][0][1], net, IDS)


def test_fork_of_the_first_pass_ends_in_one_model():
    # 4 gets the sum but nothing from 4 reaches 3 until 3 has given up on it: 3 closes the ring
    # without 4 while 4 also sends the leader its sum. The leader takes the first it gets.
    nodes = {}

    def fault(idx, rec):
        if rec["sender"] == 4 and rec["to"] == 3 and nodes[3].stats["skipped_peers"] == 0:
            return "drop"
        return None

    net = SimNet(ONE_ROUND, fault=fault)
    nodes.update(net.nodes)
    assert net.run(5.0, net.all_have(1, [0, 1, 2, 3]))
    net.run(net.now + 1.0)
    assert_round_agreement(net)
    assert net.nodes[0].stats["forks"] + net.nodes[0].stats["duplicates"] >= 1
    assert sum(n.stats["conflicts"] for n in net.nodes.values()) == 0
    r = net.results[0][0][1]
    assert r.contributors in ((0, 1, 2, 3), (0, 1, 2, 3, 4))
    assert_model_of(r, net, r.contributors)


def test_leader_restarts_a_round_that_does_not_come_back():
    # every collect to 0 is lost: 4 decides in its place, and the leader never sees its round end
    net = SimNet(replace(CFG, round_period=100.0),
                 fault=lambda i, rec: "drop" if rec["kind"] == "collect" and rec["to"] == 0 else None)
    net.run(CFG.round_timeout + 2.0)
    leader = net.nodes[0]
    assert leader.stats["rounds_restarted"] >= 1 and leader.stats["rounds_started"] >= 2
    rounds = sorted({r.round for _, r in net.results[1]})
    assert rounds[:2] == [1, 2]               # the restart used a new round id
    assert net.results[0] == []
    assert_round_agreement(net)


# ------------------------------------------------------------------------------- keys and holds
def test_a_robot_still_computing_is_waited_for_not_left_out():
    # robot 3 takes 0.3 s per estimate, the others 0.02 s: every round waits for it (held)
    net = SimNet(CFG, last_key=12, compute={0: 0.02, 1: 0.02, 2: 0.02, 3: 0.3, 4: 0.02})
    assert net.run(20.0, lambda n: any(r.key == 12 for _, r in n.results[0]))
    keys = [r.key for _, r in net.results[0]]
    assert keys == list(range(3, 13))            # one model per key, none repeated or skipped
    for _, r in net.results[0]:
        assert r.contributors == tuple(IDS)
        assert_model_of(r, net, IDS)
    assert net.nodes[3].stats["holds"] >= 5
    assert all(n.stats["hold_timeouts"] == 0 for n in net.nodes.values())


def test_an_old_estimate_is_never_added_and_its_robot_catches_up_without_retries():
    """The stall: robot 3 is cut off in an update's first round, the others conclude it without
    3 and go on; 3 comes back with its estimate of that first round and no model for it. Its
    estimate must not go into the newer sums (a sum of mixed rounds is no fit, and waiting for
    it would keep the ring retrying): 3 passes the sum on, takes the next model, goes on from it,
    and is in the round after that."""
    cut = {"on": True}
    net = SimNet(CFG, last_key=30,
                 fault=lambda idx, rec: "drop" if cut["on"] and 3 in (rec["sender"], rec["to"]) else None)
    # the others conclude key 3 without 3 and move on
    assert net.run(6.0, lambda n: any(r.key >= 5 for _, r in n.results[0]))
    assert net.results[3] == [] and net.current[3] == 3
    cut["on"] = False
    t_back = net.now
    assert net.run(t_back + 6.0, lambda n: any(r.contributors == tuple(IDS) for _, r in n.results[0]))
    t_full = max(t for t, r in net.results[0] if r.contributors == tuple(IDS))
    # 3's old estimate was passed on, never added; its first model is a newer key's
    assert net.nodes[3].stats["not_added_older"] >= 1
    assert net.results[3][0][1].key > 3
    full = next(r for _, r in net.results[0] if r.contributors == tuple(IDS))
    assert_model_of(full, net, IDS)
    for _, r in net.results[0]:
        assert 3 not in r.contributors or r.key == full.key or r.key > full.key
    # back within a few rounds: no round restarted, no hold timed out, far below any timeout
    assert t_full - t_back < CFG.round_timeout
    assert net.nodes[0].stats["rounds_restarted"] == 0
    assert_round_agreement(net)
    assert no_internal_errors(net)


@pytest.mark.parametrize("n", [10, 40])
def test_exact_at_fleet_scale_and_no_robot_pays_for_the_fleet(n):
    ids = list(range(n))
    net = SimNet(ONE_ROUND, ids=ids, latency=(0.001, 0.004))
    assert net.run(10.0, net.all_have(1))
    for i in ids:
        (_, r), = net.results[i]
        assert r.contributors == tuple(ids)
        assert_model_of(r, net, ids)
    assert_round_agreement(net)
    # what a round costs each robot (the greetings of a fresh start aside)
    sent = {i: sum(len(m["text"]) for m in net.log if m["sender"] == i and m["kind"] != "hello")
            for i in ids}
    mean = sum(sent.values()) / n
    assert max(sent.values()) <= 1.5 * min(sent.values())
    assert max(sent.values()) <= 1.5 * mean and min(sent.values()) >= mean / 1.5
    # the same per robot as five robots pay
    five = SimNet(ONE_ROUND)
    assert five.run(5.0, five.all_have(1))
    mean5 = sum(len(m["text"]) for m in five.log if m["kind"] != "hello") / 5
    assert mean5 / 1.5 <= mean <= 1.5 * mean5


# ------------------------------------------------------------------------------- malformed
def _signed(obj, key=KEY):
    return dumps(obj, key)


def test_malformed_and_forged_input_is_counted_and_changes_nothing():
    net = SimNet(CFG, last_key=200)
    assert net.run(3.0, net.all_have(1))
    old = next(m for m in net.log if m["kind"] == "collect" and m["round"] == 1 and m["to"] == 2)
    # wait until robot 2 is inside a later round, then throw everything at it
    assert net.run(6.0, lambda n: n.nodes[2]._latest.get(0, 0) >= 2
                   and any(m["kind"] == "collect" and m["to"] == 3 and m["round"] >= 2
                           for m in n.log))
    current = [m for m in net.log if m["kind"] == "collect" and m["to"] == 2][-1]
    obj = json.loads(current["text"])
    max_bytes = CFG.max_token_bytes
    forged_sum = RoundSums.of(make_info(1, seed=99, patches=(0, 4), fit_index=obj["sum"]["key"]))
    forged = Token("collect", obj["round"], 0, 2, 1, 2, tuple(IDS), (), forged_sum)
    garbage = [
        (current["text"][:-9], "bad_json", None),
        ("definitely not json", "bad_json", None),
        (_signed(dict(obj, version=1)), "version", None),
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
        (_signed(dict(obj, sum=dict(obj["sum"], contributors=[0, 0]))), "duplicate", None),
        (_signed(dict(obj, skipped=obj["sum"]["contributors"][:1],
                      ring=[r for r in obj["ring"] if r not in obj["sum"]["contributors"][:1]]
                      )), "protocol", None),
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
    # the round in progress and the next ones are still the models of the five robots' estimates
    t_inject = net.now
    assert net.run(t_inject + 4.0, lambda n: all(any(t > t_inject for t, _ in n.results[i])
                                                  for i in IDS))
    for i in IDS:
        for _, r in net.results[i]:
            assert_model_of(r, net, IDS)
            assert r.skipped == ()
    assert_round_agreement(net)
    assert no_internal_errors(net)


# ------------------------------------------------------------------------------- soak
SOAK_CFG = replace(CFG, max_retries=4, meta=None)


@pytest.mark.parametrize("seed", range(20))
def test_soak_random_drop_and_duplication(seed):
    rng = np.random.default_rng(1000 + seed)
    pid = int(rng.integers(9))
    net = SimNet(SOAK_CFG, seed=seed, drop=0.2, dup=0.1, latency=(0.002, 0.04), tick=0.02,
                 last_key=10_000, patches=(pid,))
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
        for _, r in net.results[i]:
            assert_model_of(r, net, r.contributors)
    assert no_internal_errors(net)
    assert all(n.stats["conflicts"] == 0 for n in net.nodes.values())
    assert sum(n.stats["retransmissions"] for n in net.nodes.values()) > 0


def test_residual_histograms_and_input_ranges_are_summed_for_everyone():
    from slip_estimator.fleet_irls import histogram_scale, residual_histogram
    infos = {}
    for i in IDS:
        info = make_info(i, patches=(2,))
        r = np.random.default_rng(i).normal(0.0, 0.01, (3, 200))
        info.patches[2].histogram = residual_histogram(r)
        info.patches[2].input_range = np.array([[1.0 + i, 9.5], [2.0, 10.0 - i / 7]])
        infos[i] = info
    net = SimNet(ONE_ROUND, infos=infos, patches=(2,))
    assert net.run(5.0, net.all_have(1))
    pooled = sum(infos[j].patches[2].histogram for j in IDS)
    for i in IDS:
        ps = net.results[i][0][1].solution.patches[2]
        assert ps.scale.tobytes() == histogram_scale(pooled).tobytes()
        assert ps.input_range.tolist() == [[1.0, 9.5], [2.0, 10.0]]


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


def test_a_round_preempted_in_flight_gives_no_model_anywhere():
    """leading_round is the leader's round until it is back. A round started over it makes its
    sum come back stale to the leader, so nobody gets its model (one decider per round): the
    consensus node still resyncs only when leading_round is None, not to waste the ring."""
    net = SimNet(seed=3)
    leader = net.nodes[0]
    assert net.run(1.0, stop=lambda n: n.nodes[0].stats["rounds_started"] > 0)
    assert leader.leading_round == 1             # the first round is out
    assert net.run(3.0, stop=net.all_have(1))
    assert leader.leading_round is None          # back at the leader: nothing in flight
    net.nodes[2].on_local_estimate(make_info(2, seed=5, fit_index=5), net.now)   # something new
    first = leader.start_round(net.now)
    net.post(0, first)
    rnd = leader.leading_round
    counts = {i: len(net.results[i]) for i in IDS}
    reached = lambda n: any(m["kind"] == "collect" and m["round"] == rnd and m["to"] == 3 for m in n.log)  # noqa: E731
    assert net.run(net.now + 1.0, stop=reached)
    net.post(0, leader.start_round(net.now))     # the preempting round
    assert leader.leading_round == rnd + 1
    net.run(net.now + 2.0)
    assert not any(r.round == rnd for i in IDS for _, r in net.results[i][counts[i]:])
    assert leader.stats["rejected_stale_round"] >= 1
    assert_round_agreement(net)


def test_a_robot_that_sends_but_never_receives_is_skipped_once():
    """Robot 3's subscription never matched: its greetings reach everyone, nothing reaches it.
    Its greetings must not take it back into the ring, or every round would pay the retries to
    skip it again."""
    net = SimNet(CFG, last_key=10_000, fault=lambda idx, rec: "drop" if rec["to"] == 3 else None)
    assert net.run(12.0, lambda n: False) is False
    live = [0, 1, 2, 4]
    skips = sum(net.nodes[i].stats["skipped_peers"] for i in live)
    assert skips <= 2, skips
    assert 3 in net.nodes[0].suspected
    assert len(net.results[0]) >= 40              # rounds go on at full pace without it
    for _, r in net.results[0][1:]:
        assert r.contributors == (0, 1, 2, 4)
    assert_round_agreement(net)
