#!/usr/bin/env python3
"""Benchmark of the local IRLS and of the consensus (prints only; writes nothing).

1. Local fits, N = 1e4 and 1e5 samples of a synthetic slip surface (full cubic of the wheel
   speeds plus a smooth non-polynomial part, Student-t noise at the Table-I scale and 10 %
   one-sided gross outliers): ours (block-diagonal IRLS, three outputs at once) against
   statsmodels RLM(HuberT) and QuantReg(q = 0.5), one fit per output. Reports wall time, the
   time ratio statsmodels / ours, r^2 against the noise-free surface on a held-out grid (as the
   seed's Table III), and the coefficient difference between equivalent estimators.
2. Consensus on the 5-ring: iterations to a relative disagreement of 1e-9 for each weight
   scheme, and the cost of distributed IRLS against the centralised robust fit.

statsmodels is a benchmark-only dependency (pip install statsmodels).
Run:  ./bench/bench_irls.py
"""
from __future__ import annotations

import os

# One BLAS thread for every method (set before numpy loads): on a small shared machine a
# multi-threaded OpenBLAS makes tall-skinny Gram products X'WX ~20x slower, not faster.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from project_env import enter_environment  # noqa: E402  (bench/project_env.py: a link to scripts/project_env.py)

if __name__ == "__main__":
    enter_environment(__file__)     # a fresh clone: ./scripts/setup.sh, then into scripts/env.sh

import time  # noqa: E402

import numpy as np  # noqa: E402

from slip_consensus.consensus import (  # noqa: E402
    convergence_factor,
    iterate_consensus,
    laplacian_nulling_steps,
    max_degree_weights,
    metropolis_weights,
    one_shot_average,
    ring_adjacency,
)
from slip_estimator.features import FeatureMap  # noqa: E402
from slip_estimator.fleet_irls import combine_contributions, next_round_inputs, robot_contribution  # noqa: E402
from slip_estimator.irls import fit_irls  # noqa: E402

try:
    import statsmodels.api as sm
    from statsmodels.regression.quantile_regression import QuantReg
except ImportError:  # pragma: no cover
    sm = None

FM = FeatureMap.full(3)
SEED = 12345


def truth(wl: np.ndarray, wr: np.ndarray) -> np.ndarray:
    """Noise-free slip-like surface (N, 3): beta_l, beta_r (m/s), alpha (rad)."""
    d = (wr - wl) / 11.0
    s = (wr + wl) / 22.0
    return np.column_stack([-0.03 * d + 0.02 * d * s - 0.01 * np.tanh(4 * d),
                            0.04 * d - 0.01 * s * d**2 + 0.008 * np.tanh(4 * d),
                            -0.15 * d / (0.3 + s) + 0.02 * d**3])


def make_data(n: int, rng: np.random.Generator, outlier_frac: float = 0.10):
    wl = rng.uniform(1.5, 10.5, n)
    wr = rng.uniform(1.5, 10.5, n)
    Y = truth(wl, wr) + rng.standard_t(5, (n, 3)) * np.array([0.005, 0.005, 0.01])
    bad = rng.random((n, 3)) < outlier_frac
    Y[bad] += rng.uniform(0.1, 0.5, bad.sum())
    return FM.transform(wl, wr), Y


def r2(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return 1.0 - np.sum((pred - ref) ** 2, axis=0) / np.sum((ref - ref.mean(axis=0)) ** 2, axis=0)


def timed(fn, repeat: int = 1):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def bench_local() -> None:
    g = np.linspace(1.5, 10.5, 61)
    gl, gr = np.meshgrid(g, g)
    Xg, Yg = FM.transform(gl.ravel(), gr.ravel()), truth(gl.ravel(), gr.ravel())
    fmt = "{:<28s} {:>9s} {:>8s}   r^2 beta_l beta_r  alpha   {}"
    print("\n== local fits (full cubic, p = 10, 3 outputs; 10 % gross outliers) ==")
    for n in (10_000, 100_000):
        rng = np.random.default_rng(SEED + n)
        X, Y = make_data(n, rng)
        print(f"\nN = {n}")
        print(fmt.format("method", "time [s]", "ratio", "note"))

        def row(name, theta, t, ref_t=None, note=""):
            ratio = "" if ref_t is None else f"{t / ref_t:8.1f}"
            q = r2(Xg @ theta.T, Yg)
            print(f"{name:<28s} {t:9.4f} {ratio:>8s}          "
                  f"{q[0]:.3f}  {q[1]:.3f}  {q[2]:.3f}   {note}")

        ols, t_ols = timed(lambda: fit_irls(X, Y, "ols"), 3)
        row("ours OLS (= seed, 1 iter)", ols.theta, t_ols)
        hub, t_hub = timed(lambda: fit_irls(X, Y), 3)
        row("ours Huber (MAD, k=1.345)", hub.theta, t_hub, note=f"{hub.iterations} solves")
        tuk, t_tuk = timed(lambda: fit_irls(X, Y, weight="tukey"), 3)
        row("ours Tukey (c=4.685)", tuk.theta, t_tuk, note=f"{tuk.iterations} solves")
        sd, t_sd = timed(lambda: fit_irls(X, Y, "seed", iterations=50), 3)
        row("ours seed L1-IRLS, 50 it", sd.theta, t_sd,
            note=f"{sd.iterations} solves" + ("" if sd.converged else ", stopped: ill-conditioned"))
        if sm is None:
            print("statsmodels not installed: skipped")
            continue
        rlm, t_rlm = timed(lambda: np.stack([sm.RLM(Y[:, k], X, M=sm.robust.norms.HuberT())
                                             .fit().params for k in range(3)]))
        d = np.max(np.abs(rlm - hub.theta)) / np.max(np.abs(rlm))
        row("statsmodels RLM(HuberT)", rlm, t_rlm, t_hub,
            note=f"|theta - ours Huber| = {d:.1e} rel")
        qr, t_qr = timed(lambda: np.stack([QuantReg(Y[:, k], X).fit(q=0.5).params
                                           for k in range(3)]))
        d = np.max(np.abs(qr - sd.theta)) / np.max(np.abs(qr))
        row("statsmodels QuantReg(0.5)", qr, t_qr, t_sd,
            note=f"|theta - ours seed L1| = {d:.1e} rel")


def bench_consensus() -> None:
    n = 5
    A = ring_adjacency(n)
    rng = np.random.default_rng(SEED)
    x0 = rng.normal(size=(n, 3 * 10 * 10 + 3 * 10)) * rng.uniform(1, 100, (n, 1))
    print("\n== consensus on the 5-ring, relative disagreement 1e-9 ==")
    print(f"{'scheme':<22s} {'rho':>7s} {'iterations':>11s}")
    for name, Q in (("max-degree (eq. 17)", max_degree_weights(A)),
                    ("Metropolis", metropolis_weights(A))):
        _, its = iterate_consensus(x0, Q, tol=1e-9)
        print(f"{name:<22s} {convergence_factor(Q):7.4f} {its:11d}")
    print(f"{'Laplacian nulling':<22s} {0.0:7.4f} {len(laplacian_nulling_steps(A)):11d}   (exact)")
    print(f"{'two-pass token':<22s} {'':>7s} {2 * (n - 1):11d}   hops, exact sum")

    print("\n== the fleet's distributed IRLS (Huber, pooled histogram scale), 5 robots, 10 % outliers, "
          "unequal data ==")
    sizes = [200, 5000, 1200, 50, 3000]
    robots = [make_data(k, np.random.default_rng(SEED + 7 * i)) for i, k in enumerate(sizes)]
    Xp = np.vstack([X for X, _ in robots])
    Yp = np.vstack([Y for _, Y in robots])
    central, t_c = timed(lambda: fit_irls(Xp, Yp, tol=1e-10, max_iter=500))
    print(f"centralised robust fit (exact MAD scale, converged): {central.iterations} solves, {t_c:.3f} s")
    print(f"{'rounds':>6s} {'rel err':>9s} {'time':>7s}   (robot contributions summed exactly, as the ring does)")

    def fleet_rounds(n_rounds: int):
        prev = None
        for _ in range(n_rounds):
            theta, scale = next_round_inputs(prev)
            prev = combine_contributions([robot_contribution(X, Y, theta, scale) for X, Y in robots])
        return prev

    for n_rounds in (1, 4, 8, 25):
        d, t = timed(lambda: fleet_rounds(n_rounds))
        err = np.max(np.abs(d.theta - central.theta)) / np.max(np.abs(central.theta))
        print(f"{n_rounds:6d} {err:9.1e} {t:7.2f}")
    shot = one_shot_average(robots, tol=1e-10, max_iter=500)
    err = np.max(np.abs(shot.theta - central.theta)) / np.max(np.abs(central.theta))
    print(f"{'one-shot':<12s} {1:6d} {'':>9s} {'':>9s} {err:9.1e}   "
          "(seed scheme: not the pooled fit)")


if __name__ == "__main__":
    bench_local()
    bench_consensus()
