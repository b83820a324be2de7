#!/usr/bin/env python3
"""What the ring costs per model update as the fleet grows: the real token codec and protocol
state machines (slip_consensus.token_protocol.RingNode, signed), no physics, one process.

    ./bench/bench_ring.py [--robots 5 10 20 40] [--models per_patch position] [--updates 2]
                          [--rounds 8] [--seed 0]

Each robot holds realistic information: per_patch, the fleet's 9 patches with the full cubic
(p = 10) of samples spread over the patches; position, the position-aware map (one block of
P = 154, sparse: each sample touches four spatial hats) of samples along a loop. An update is
``--rounds`` distributed-IRLS rounds (residual histograms from the second on): every robot gives
its estimate of the round, the ring runs until every robot holds the round's model, and the
estimator's next round starts. Messages are delivered at once, in order; nothing is lost.

Prints, per robot count and model kind: bytes each robot sends per update (mean, min, max over
robots, and max / min), ring rounds per update (rounds the leader started), the CPU seconds the
whole fleet's protocol spends per update (codec, signatures, sums; the solve of the model
included) and per robot. It measures and prints; it asserts nothing.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import deque

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

if __name__ == "__main__":
    enter_environment(__file__)

import numpy as np  # noqa: E402

from slip_consensus.token_protocol import ProtocolConfig, RingNode  # noqa: E402
from slip_estimator.features import FeatureMap  # noqa: E402
from slip_estimator.fleet_irls import residual_histogram  # noqa: E402
from slip_estimator.information import LocalInformation  # noqa: E402
from slip_estimator.irls import information  # noqa: E402

KEY = b"bench-ring-key-0123456789abcdef!"
SAMPLES = 2000          # per robot per update (about 40 s of driving at 50 Hz)
PATCHES = 9


def position_features():
    """The fleet's default position-aware map over the seed's 9 m x 9 m map."""
    from slip_estimator.params import ESTIMATOR_PARAMS
    from slip_estimator.params import position_features as make
    return make({p.name: p.default for p in ESTIMATOR_PARAMS}, (-4.5, -4.5, 4.5, 4.5))


def robot_samples(robot: int, model: str, rng: np.random.Generator, fmap, pmap):
    """(X, Y) per patch of one robot: wheel speeds of a loop, slip of a smooth field plus noise."""
    t = rng.uniform(0.0, 2 * np.pi, SAMPLES)
    wl, wr = 6.0 + 3.0 * np.sin(t + robot), 6.0 + 3.0 * np.cos(t)
    x, y = 3.5 * np.cos(t), 3.5 * np.sin(t)
    Y = np.stack([0.05 + 0.02 * np.sin(x), 0.04 + 0.02 * np.cos(y), 0.01 * (wr - wl) / 6], axis=1)
    Y = Y + rng.standard_t(3, Y.shape) * 0.003
    if model == "position":
        return {0: (pmap.transform(wl, wr, x, y), Y)}
    patch = np.floor((x + 4.5) / 3.0).astype(int) * 3 + np.floor((y + 4.5) / 3.0).astype(int)
    X = fmap.transform(wl, wr)
    return {int(k): (X[patch == k], Y[patch == k]) for k in np.unique(patch)}


def contribution(X, Y, rnd: int, rng):
    """Round rnd's information: unit weights first, then Huber-like weights and a histogram."""
    w = None if rnd == 0 else np.clip(rng.uniform(0.3, 1.2, (3, len(Y))), 0, 1)
    info = information(X, Y, w)
    if rnd >= 1:
        info.histogram = residual_histogram(rng.normal(0, 0.01, (3, len(Y))))
    info.input_range = np.array([[3.0, 9.0], [3.0, 9.0]])
    return info


def run(n: int, model: str, updates: int, rounds: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    fmap, pmap = FeatureMap.full(3, (0.0, 21.0)), position_features() if model == "position" else None
    samples = {r: robot_samples(r, model, rng, fmap, pmap) for r in range(n)}
    # no heartbeat, no retransmission (nothing is lost), the first round at once
    cfg = ProtocolConfig(key=KEY, round_period=1e9, ack_timeout=1e9, startup_delay=0.0)
    ids = list(range(n))
    nodes = {i: RingNode(i, ids, cfg) for i in ids}
    sent = {i: 0 for i in ids}
    queue: deque = deque()

    def deliver(sender: int, outs) -> None:
        for o in outs:
            sent[sender] += len(o.text)
            queue.append((sender, o))

    now = 0.0
    # a fresh start, not counted: the greetings and the leader's first (empty) round, delivered
    # so that no round is left out waiting for its timeout
    for i in ids:
        deliver(i, nodes[i].on_tick(now))
    while queue:
        sender, o = queue.popleft()
        deliver(o.to, nodes[o.to].on_message(sender, o.text, now))
    for node in nodes.values():
        node.pop_results()
    base_sent, base_started = dict(sent), nodes[0].stats["rounds_started"]
    cpu = 0.0
    for u in range(1, updates + 1):
        for j in range(rounds):
            key = u * 1000 + j
            infos = {i: LocalInformation(i, key, {k: contribution(X, Y, j, rng)
                                                  for k, (X, Y) in samples[i].items()}) for i in ids}
            t0 = time.process_time()
            for i in ids:
                deliver(i, _give(nodes[i], infos[i], now))
            done: set[int] = set()
            while len(done) < n:
                if not queue:           # timers only when nothing is on its way
                    now += 0.001
                    for i in ids:
                        deliver(i, nodes[i].on_tick(now))
                while queue:
                    sender, o = queue.popleft()
                    deliver(o.to, nodes[o.to].on_message(sender, o.text, now))
                for i in ids:
                    if any(_key_of(r) == key for r in nodes[i].pop_results()):
                        done.add(i)
            cpu += time.process_time() - t0
    per_robot = {i: (sent[i] - base_sent[i]) / updates for i in ids}
    return {"bytes": per_robot, "rounds": (nodes[0].stats["rounds_started"] - base_started) / updates,
            "cpu": cpu / updates}


def _give(node: RingNode, info: LocalInformation, now: float) -> list:
    """Hand a robot its estimate (an older protocol took no time and sent nothing back)."""
    try:
        return node.on_local_estimate(info, now)
    except TypeError:
        node.on_local_estimate(info)
        return []


def _key_of(result) -> int:
    """The key of a round's result (older protocol versions carried every robot's estimate)."""
    key = getattr(result, "key", None)
    return key if key is not None else next(iter(result.estimates.values())).fit_index


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[5, 10, 20, 40])
    ap.add_argument("--models", nargs="+", default=["per_patch", "position"], choices=["per_patch", "position"])
    ap.add_argument("--updates", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=8, help="distributed-IRLS rounds per update (the fleet: 8)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print("| model | robots | bytes / robot / update, mean | min | max | max / min | ring rounds / update | "
          "CPU s / update (fleet) | CPU ms / update / robot |")
    print("|---|---|---|---|---|---|---|---|---|")
    for model in args.models:
        for n in args.robots:
            print(f"{model}, {n} robots ...", file=sys.stderr, flush=True)
            r = run(n, model, args.updates, args.rounds, args.seed)
            b = list(r["bytes"].values())
            print(f"| {model} | {n} | {statistics.mean(b) / 1e6:.3f} MB | {min(b) / 1e6:.3f} MB | "
                  f"{max(b) / 1e6:.3f} MB | {max(b) / min(b):.2f} | {r['rounds']:.1f} | {r['cpu']:.2f} | "
                  f"{1e3 * r['cpu'] / n:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
