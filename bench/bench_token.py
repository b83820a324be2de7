#!/usr/bin/env python3
"""Ring token size and codec speed (seed section II-A token; docs/model.md section 9 payload).

Prints, for the seed's features (p = 7) and the full cubic (p = 10): numbers and bytes per patch
on the wire (and what full symmetric matrices would cost as decimal text), the size of a
first-pass token holding the sum of 5 robots x 9 patches (signed; a sum of any number of robots
is the same size), and best-of-N times to encode it from arrays, to re-encode a decoded token
(what a robot that adds nothing does: the wire form is reused) and to decode + validate it. Run
from the repository root:

    ./bench/bench_token.py [--repeats 20] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

if __name__ == "__main__":
    enter_environment(__file__)     # a fresh clone: ./scripts/setup.sh, then into scripts/env.sh

import numpy as np

from slip_consensus.token_codec import (  # noqa: E402
    RoundSums,
    Token,
    canonical_json,
    decode_token,
    encode_token,
    sums_to_wire,
)
from slip_estimator.features import FeatureMap  # noqa: E402
from slip_estimator.information import LocalInformation, PatchInformation  # noqa: E402

ROBOTS = 5
PATCHES = 9     # 3 x 3 grid (docs/model.md)
SAMPLES = 500   # per robot per patch
KEY = b"bench-key-32-bytes-long-000000000"


def make_info(robot: int, fmap: FeatureMap, rng: np.random.Generator) -> LocalInformation:
    patches = {}
    for pid in range(PATCHES):
        wl, wr = rng.uniform(1.5, 10.5, SAMPLES), rng.uniform(1.5, 10.5, SAMPLES)
        X = fmap.transform(wl, wr)
        W = rng.uniform(0.2, 1.0, (3, SAMPLES))          # Huber-like weights
        Y = rng.normal(0.0, 0.2, (3, SAMPLES))
        F = np.stack([X.T @ (W[k][:, None] * X) for k in range(3)])
        a = np.stack([X.T @ (W[k] * Y[k]) for k in range(3)])
        patches[pid] = PatchInformation(0.5 * (F + np.swapaxes(F, 1, 2)), a, SAMPLES)
    return LocalInformation(robot, 1, patches)


def best_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    ring = tuple(range(ROBOTS))
    print(f"{ROBOTS} robots x {PATCHES} patches, {SAMPLES} samples per patch, HMAC-SHA256 signed")
    print(f"{'features':>10} {'p':>3} {'numbers/patch':>13} {'bytes/patch':>17} "
          f"{'full-matrix bytes':>17} {'token bytes':>11} {'encode ms':>9} {'forward ms':>10} "
          f"{'decode ms':>9}")
    for name, fmap in (("seed", FeatureMap.seed()), ("full3", FeatureMap.full(3))):
        p = fmap.num_features
        infos = {r: make_info(r, fmap, rng) for r in ring}
        sums = RoundSums.of(infos[0])
        for r in ring[1:]:
            sums = sums.plus(infos[r])
        token = Token("collect", 12, 0, 5, 4, 0, ring, (), sums, meta={"features": name, "p": p})
        empty = Token("collect", 12, 0, 5, 4, 0, ring, (), None, meta={"features": name, "p": p})
        text = encode_token(token, KEY)
        per_patch = (len(text) - len(encode_token(empty, KEY))) / PATCHES
        full = np.mean([len(canonical_json({"n": pi.num_samples, "F": pi.F.tolist(),
                                            "a": pi.a.tolist()}))
                        for info in infos.values() for pi in info.patches.values()])
        numbers = 3 * p * (p + 1) // 2 + 3 * p
        t_enc = best_time(lambda: encode_token(token, KEY), args.repeats)
        t_dec = best_time(lambda: decode_token(text, KEY, ring), args.repeats)
        decoded = decode_token(text, KEY, ring)
        assert encode_token(decoded, KEY) == text
        t_fwd = best_time(lambda: encode_token(decoded, KEY), args.repeats)
        print(f"{name:>10} {p:>3} {numbers:>13} {per_patch:>17.0f} {full:>17.0f} "
              f"{len(text):>11} {1e3 * t_enc:>9.2f} {1e3 * t_fwd:>10.2f} {1e3 * t_dec:>9.2f}")
    print(f"optional residual histogram (3 x 98 counts) + input range: "
          f"+{histogram_overhead(rng):.0f} bytes per robot per patch")


def histogram_overhead(rng: np.random.Generator) -> float:
    """Extra bytes per patch when the fleet IRLS residual histogram and input range ride along."""
    from slip_estimator.fleet_irls import residual_histogram
    info = make_info(0, FeatureMap.seed(), rng)
    plain = len(canonical_json(sums_to_wire(RoundSums.of(info))))
    for patch in info.patches.values():
        patch.histogram = residual_histogram(rng.normal(0.0, 0.02, (3, SAMPLES)))
        patch.input_range = np.array([[1.5, 10.5], [1.5, 10.5]])
    return (len(canonical_json(sums_to_wire(RoundSums.of(info)))) - plain) / PATCHES


if __name__ == "__main__":
    main()
