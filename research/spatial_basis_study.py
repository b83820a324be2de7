#!/usr/bin/env python3
"""Choosing the position-aware model's basis offline, from runs cached by research/strategy_study.py.

    research/spatial_basis_study.py OUT [--maps seed smooth] [--seed 13] [--source exponential]

Training set: every robot's measured slip samples (seed eq. 11-16, noisy sensors) of laps 1-3 of
a cached run, filtered by the estimator's sample rules (slip_map.SlipMap); test set: laps 4-5.
Each candidate is fitted as the fleet would (8 robust rounds on the pooled samples, penalty added
once) and scored by r^2 at the test samples' measured inputs against the true instantaneous slip
(noise-free state) and against the steady-state slip at the local friction. Prints one table
per map with the parameters and the bytes one robot's information takes on the ring. It
measures and prints; it asserts nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from project_env import enter_environment  # noqa: E402  (research/project_env.py: a link to scripts/project_env.py)

if __name__ == "__main__":
    enter_environment(__file__)     # a fresh clone: ./scripts/setup.sh, then into scripts/env.sh

import numpy as np  # noqa: E402  (after entering the environment: the venv has numpy, the system python may not)
from strategy_study import Context, _load  # noqa: E402

from slip_domain.terrain import TerrainMap  # noqa: E402
from slip_estimator.features import FeatureMap  # noqa: E402
from slip_estimator.fleet_irls import centralised_fleet_irls, robot_contribution  # noqa: E402
from slip_estimator.position_map import centralised_position_irls  # noqa: E402
from slip_estimator.slip_map import SlipMap  # noqa: E402
from slip_offline.learning_loop import information_bytes  # noqa: E402
from slip_offline.position_learning import default_features  # noqa: E402

CANDIDATES = [  # (name, overrides of position_learning.DEFAULT_SPATIAL)
    ("hat 3x3 linear", dict(nx=3, ny=3, degree=1, modulated="linear")),
    ("hat 4x4 linear", dict(nx=4, ny=4, degree=1, modulated="linear")),
    ("hat 6x6 linear", dict(nx=6, ny=6, degree=1, modulated="linear")),
    ("cubic 2x2 linear", dict(nx=2, ny=2, degree=3, modulated="linear")),
    ("cubic 3x3 linear", dict(nx=3, ny=3, degree=3, modulated="linear")),
    ("cubic 4x4 linear", dict(nx=4, ny=4, degree=3, modulated="linear")),
    ("cubic 3x3 quadratic", dict(nx=3, ny=3, degree=3, modulated="quadratic")),
]
SMOOTHING = (0.1, 1.0, 10.0, 100.0)


def _r2(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    return 1.0 - np.sum((t - p) ** 2, axis=1) / np.sum((t - t.mean(axis=1, keepdims=True)) ** 2, axis=1)


def dataset(ctx: Context, runs: list[dict], laps: tuple[int, int]):
    """Accepted samples (node rules) of the given laps, all robots pooled, with truths."""
    cols = {k: [] for k in ("wl", "wr", "x", "y", "Y", "inst", "mu")}
    for r in runs:
        sm = SlipMap(TerrainMap(-4.5, -4.5, 9.0, [[1.0]]), FeatureMap.full(3), "robust",
                     max_samples_per_patch=10 ** 6, start_time=0.0)
        acc = sm.add_samples(r["t"], r["meas_x"], r["meas_y"], r["meas_wheel_l"], r["meas_wheel_r"],
                             r["beta_l"], r["beta_r"], r["alpha"])
        sel = acc & (r["lap"] >= laps[0]) & (r["lap"] <= laps[1])
        cols["wl"].append(r["meas_wheel_l"][sel])
        cols["wr"].append(r["meas_wheel_r"][sel])
        cols["x"].append(r["meas_x"][sel])
        cols["y"].append(r["meas_y"][sel])
        cols["Y"].append(np.stack([r["beta_l"][sel], r["beta_r"][sel], r["alpha"][sel]], axis=1))
        cols["inst"].append(np.stack([r["true_beta_l"][sel], r["true_beta_r"][sel], r["true_alpha"][sel]]))
        cols["mu"].append(np.asarray(ctx.terrain.friction_at(r["x"][sel], r["y"][sel]), dtype=float))
    d = {k: np.concatenate(v, axis=0 if k != "inst" else 1) for k, v in cols.items()}
    d["ss"] = ctx.steady_state(d["wl"], d["wr"], d["mu"])
    return d


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--maps", nargs="+", default=["seed", "smooth"])
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--source", default="exponential", help="cached strategy whose samples to use")
    args = ap.parse_args(argv)
    fm = FeatureMap.full(3)
    for m in args.maps:
        ctx = Context(args.out, m, args.seed, 5.0, 5)
        runs, _ = _load(args.out / "runs" / f"{m}_s{args.seed}_{args.source}")
        tr, te = dataset(ctx, runs, (1, 3)), dataset(ctx, runs, (4, 5))
        print(f"\n### {m} map, seed {args.seed}, samples of the {args.source} run: "
              f"{tr['wl'].size} training (laps 1-3), {te['wl'].size} test (laps 4-5)")
        print("| model | P | smoothing | r2 vs instantaneous (bl, br, alpha) | r2 vs steady state | "
              "bytes / robot / round | fit s |")
        print("|---|---|---|---|---|---|---|")
        print(f"| (steady state itself) | | | {', '.join(f'{v:.3f}' for v in _r2(te['ss'], te['inst']))} | | | |")
        # references: one global model, per patch of the 3 x 3 layout
        for name, layout in (("global (no position)", TerrainMap(-4.5, -4.5, 9.0, [[1.0]])),
                             ("per patch, told the 3x3 layout", ctx.layout)):
            t0 = time.perf_counter()
            pred = np.zeros((3, te["wl"].size))
            contrib = {}
            pi_tr = np.asarray(layout.patch_index(tr["x"], tr["y"]))
            pi_te = np.asarray(layout.patch_index(te["x"], te["y"]))
            for p in np.unique(pi_tr):
                s = pi_tr == p
                X = fm.transform(tr["wl"][s], tr["wr"][s])
                rounds = centralised_fleet_irls(X, tr["Y"][s], 8)
                th = rounds[-1].theta
                if th is None:
                    continue
                contrib[int(p)] = robot_contribution(X[::5], tr["Y"][s][::5], rounds[-2].theta, rounds[-2].scale,
                                                     input_range=np.array([[0, 11.0], [0, 11.0]]))
                q = pi_te == p
                lo = [tr["wl"][s].min(), tr["wr"][s].min()]
                hi = [tr["wl"][s].max(), tr["wr"][s].max()]
                Xt = fm.transform(np.clip(te["wl"][q], lo[0], hi[0]), np.clip(te["wr"][q], lo[1], hi[1]))
                pred[:, q] = (Xt @ th.T).T
            print(f"| {name} | {10 * len(contrib)} | | {', '.join(f'{v:.3f}' for v in _r2(pred, te['inst']))} | "
                  f"{', '.join(f'{v:.3f}' for v in _r2(pred, te['ss']))} | {information_bytes(contrib)} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)
        for name, o in CANDIDATES:
            for lam in SMOOTHING:
                t0 = time.perf_counter()
                f = default_features((ctx.layout.x_min, ctx.layout.y_min, ctx.layout.x_max,
                                      ctx.layout.y_max), **o, smoothing=lam, smoothing_per_sample=0.0)
                X = f.transform(tr["wl"], tr["wr"], tr["x"], tr["y"])
                rounds = centralised_position_irls(X, tr["Y"], 8, f.penalty())
                th = rounds[-1].theta
                if th is None:
                    print(f"| {name} | {f.num_features} | {lam:g} | ill-conditioned | | | |")
                    continue
                lo = [tr["wl"].min(), tr["wr"].min()]
                hi = [tr["wl"].max(), tr["wr"].max()]
                Xt = f.transform(np.clip(te["wl"], lo[0], hi[0]), np.clip(te["wr"], lo[1], hi[1]), te["x"], te["y"])
                pred = (Xt @ th.T).T
                nbytes = information_bytes({0: robot_contribution(X[::5], tr["Y"][::5], rounds[-2].theta,
                                                                  rounds[-2].scale,
                                                                  input_range=np.array([[0, 11.0], [0, 11.0]]))})
                print(f"| {name} | {f.num_features} | {lam:g} | {', '.join(f'{v:.3f}' for v in _r2(pred, te['inst']))} | "  # noqa: E501
                      f"{', '.join(f'{v:.3f}' for v in _r2(pred, te['ss']))} | {nbytes} | "
                      f"{time.perf_counter() - t0:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
