"""Noise-free steady-state slip surfaces over a grid of wheel commands (seed IV-C, Fig. 3).

For every command pair (wheel_l, wheel_r) a vehicle starts at rest on uniform friction mu,
holds the command for ``settle_time`` seconds, and the steady-state slips
(beta_l, beta_r, alpha) are computed with :func:`slip_domain.slip.slip_from_measurements`
(seed eq. 11-16) from the true final state. All pairs are simulated together as one
:class:`slip_sim.vehicle.VehicleBatch` (chunked), so a 15 x 15 grid takes seconds, not minutes.

CLI: ``python -m slip_sim.ground_truth --mu 0.1 --out surface.npz``
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from slip_domain.slip import slip_from_measurements
from slip_sim.vehicle import DEFAULT_DT, VehicleBatch, VehicleParams

__all__ = ["slip_surface", "save_surface", "load_surface", "main", "DEFAULT_WHEEL_VALUES"]

# Seed trajectory sprocket speeds span about 1.5..10.5 rad/s (docs/model.md section 6).
DEFAULT_WHEEL_VALUES = np.linspace(1.5, 10.5, 15)
_KEYS = ("wheel_l", "wheel_r", "beta_l", "beta_r", "alpha", "u", "v", "omega", "settle_change")


def slip_surface(mu: float, wheel_l_values: Sequence[float] = DEFAULT_WHEEL_VALUES,
                 wheel_r_values: Sequence[float] = DEFAULT_WHEEL_VALUES,
                 settle_time: float = 6.0, params: VehicleParams | None = None,
                 dt: float = DEFAULT_DT, chunk: int = 64, progress: bool = False) -> dict[str, Any]:
    """Steady-state slips on uniform friction ``mu`` for every (wheel_l, wheel_r) pair.

    Returns a dict of arrays of shape (len(wheel_l_values), len(wheel_r_values)), indexed
    ``[i, j]`` for ``wheel_l_values[i], wheel_r_values[j]``: ``wheel_l, wheel_r, beta_l, beta_r,
    alpha`` (m/s, m/s, rad), the body velocities ``u, v, omega``, and ``settle_change``, the
    largest change of (beta_l, beta_r, alpha) over the last 0.5 s (a steadiness check); plus
    scalars ``mu, settle_time, dt``.
    """
    mu = float(mu)
    if not math.isfinite(mu) or mu <= 0.0:
        raise ValueError(f"mu must be a positive finite number, got {mu}")
    settle_time = float(settle_time)
    if not math.isfinite(settle_time) or settle_time <= 0.5:
        raise ValueError(f"settle_time must be > 0.5 s, got {settle_time}")
    wl_vals = np.asarray(wheel_l_values, dtype=float).ravel()
    wr_vals = np.asarray(wheel_r_values, dtype=float).ravel()
    if wl_vals.size == 0 or wr_vals.size == 0:
        raise ValueError("wheel value lists must not be empty")
    if not (np.all(np.isfinite(wl_vals)) and np.all(np.isfinite(wr_vals))):
        raise ValueError("wheel values must be finite")
    chunk = max(1, int(chunk))
    params = params or VehicleParams()
    WL, WR = np.meshgrid(wl_vals, wr_vals, indexing="ij")
    flat_l, flat_r = WL.ravel(), WR.ravel()
    n = flat_l.size
    res = {k: np.empty(n) for k in ("beta_l", "beta_r", "alpha", "u", "v", "omega", "settle_change")}
    t_start = time.monotonic()
    for c0 in range(0, n, chunk):
        sl = slice(c0, min(n, c0 + chunk))
        batch = VehicleBatch(sl.stop - sl.start, params, mu, dt)
        batch.step(flat_l[sl], flat_r[sl], settle_time - 0.5)
        before = _slips(batch, params)
        batch.step(flat_l[sl], flat_r[sl], 0.5)
        after = _slips(batch, params)
        for key, val in zip(("beta_l", "beta_r", "alpha"), after):
            res[key][sl] = val
        res["settle_change"][sl] = np.max(np.abs(np.stack(after) - np.stack(before)), axis=0)
        res["u"][sl], res["v"][sl], res["omega"][sl] = batch.u, batch.v, batch.omega
        if progress:
            print(f"  mu={mu:g}: {sl.stop}/{n} command pairs ({time.monotonic() - t_start:.1f} s)",
                  flush=True)
    out: dict[str, Any] = {k: v.reshape(WL.shape) for k, v in res.items()}
    out.update(wheel_l=WL, wheel_r=WR, mu=mu, settle_time=settle_time, dt=float(dt))
    return out


def _slips(batch: VehicleBatch, params: VehicleParams):
    return slip_from_measurements(batch.wheel_l, batch.wheel_r, batch.vx, batch.vy, batch.theta,
                                  batch.omega, params.track_spacing, params.sprocket_radius)


def save_surface(path: str | Path, surface: dict[str, Any]) -> None:
    """Write a surface from :func:`slip_surface` to ``.npz``."""
    missing = [k for k in _KEYS if k not in surface]
    if missing:
        raise ValueError(f"surface is missing keys: {', '.join(missing)}")
    np.savez(path, **{k: np.asarray(v) for k, v in surface.items()})


def load_surface(path: str | Path) -> dict[str, Any]:
    """Read a surface written by :func:`save_surface` (scalars come back as floats)."""
    with np.load(path) as data:
        out = {k: (float(data[k]) if data[k].ndim == 0 else data[k].copy()) for k in data.files}
    missing = [k for k in _KEYS if k not in out]
    if missing:
        raise ValueError(f"{path} is not a slip surface (missing {', '.join(missing)})")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slip_sim.ground_truth", description=__doc__.split("\n")[0])
    ap.add_argument("--mu", type=float, default=0.1, help="uniform friction coefficient")
    ap.add_argument("--out", type=Path, required=True, help="output .npz path")
    ap.add_argument("--wmin", type=float, default=1.5, help="smallest sprocket speed (rad/s)")
    ap.add_argument("--wmax", type=float, default=10.5, help="largest sprocket speed (rad/s)")
    ap.add_argument("--n", type=int, default=15, help="grid points per wheel")
    ap.add_argument("--settle-time", type=float, default=6.0, help="seconds per command pair")
    ap.add_argument("--dt", type=float, default=DEFAULT_DT, help="physics step (s)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be >= 1")
    vals = np.linspace(args.wmin, args.wmax, args.n)
    try:
        surf = slip_surface(args.mu, vals, vals, settle_time=args.settle_time, dt=args.dt, progress=True)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    save_surface(args.out, surf)
    print(f"wrote {args.out}: {args.n}x{args.n} pairs, mu={args.mu:g}, "
          f"max settle change {np.max(surf['settle_change']):.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
