"""Open-loop identification of the exponential slip constants on our simulator (model.md 8).

Procedure, per friction value (uniform map): forward speed held at 0.2 m/s, turning radius
stepped 0.1, 0.15, ..., 0.6 m, 6 s per radius, once turning left and once turning right
(the two directions run side by side as a two-vehicle batch, each one continuous run from rest).
Wheel commands are the unicycle ones, ``qdot = (v -+ omega B/2)/r`` with ``omega = v/R``.
The steady-state slips of each segment are the mean over its last 2 s of
:func:`slip_sim.slip.slip_from_measurements` (seed eq. 11-16) on the noise-free state.
Then (fits of ``a exp(b R)``):

- (C1, C2): left-turn alpha(R) pooled with the mirrored right-turn -alpha(|R|)
- inner_left: beta_L(R), outer_left: beta_R(R) on left turns (R > 0)
- inner_right: beta_R(R), outer_right: beta_L(R) on right turns (R < 0)

CLI: ``python -m slip_controller.identify_exponential [--mu 0.1 ...] [--out file.yaml]``
(default: the distinct frictions of the default terrain map, written to the shipped table).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from slip_controller.exponential import (ExponentialConstants, default_constants_path,
                                         fit_exponential, save_constants)
from slip_sim.slip import slip_from_measurements
from slip_sim.terrain import TerrainMap
from slip_sim.vehicle import DEFAULT_DT, VehicleBatch, VehicleParams, wheel_speeds_for

__all__ = ["steady_state_sweep", "fit_constants", "identify", "main", "DEFAULT_RADII"]

DEFAULT_SPEED = 0.2  # m/s
DEFAULT_RADII = tuple(round(0.1 + 0.05 * k, 2) for k in range(11))  # 0.1 .. 0.6 m
DEFAULT_SEGMENT = 6.0  # s per radius
DEFAULT_AVERAGE = 2.0  # s averaged at the end of each segment
CONTROL_PERIOD = 0.01  # s between recorded samples


def steady_state_sweep(mu: float, speed: float = DEFAULT_SPEED, radii: Sequence[float] = DEFAULT_RADII,
                       segment_time: float = DEFAULT_SEGMENT, average_last: float = DEFAULT_AVERAGE,
                       params: VehicleParams | None = None, dt: float = DEFAULT_DT) -> dict[str, np.ndarray]:
    """Steady-state slips for each radius, left turns (R > 0) and right turns (R < 0).

    Returns arrays ``radius`` (signed: left turns first, then right turns), ``beta_l``,
    ``beta_r``, ``alpha``, and ``spread`` (max - min of the three over the averaging window,
    a steadiness check).
    """
    radii = np.asarray(radii, dtype=float).ravel()
    if radii.size < 2 or not np.all(np.isfinite(radii)) or np.any(radii <= 0):
        raise ValueError("radii must be at least two positive finite values")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be > 0, got {speed}")
    if not (0 < average_last <= segment_time):
        raise ValueError(f"need 0 < average_last <= segment_time, got {average_last}, {segment_time}")
    params = params or VehicleParams()
    batch = VehicleBatch(2, params, TerrainMap.uniform(mu), dt)  # vehicle 0 turns left, 1 right
    n_seg = int(round(segment_time / CONTROL_PERIOD))
    n_avg = max(1, int(round(average_last / CONTROL_PERIOD)))
    out = {k: np.empty((2, radii.size)) for k in ("beta_l", "beta_r", "alpha", "spread")}
    for i, R in enumerate(radii):
        omega = np.array([speed / R, -speed / R])
        wl, wr = wheel_speeds_for(speed, omega, params)
        window = []
        for k in range(n_seg):
            batch.step(wl, wr, CONTROL_PERIOD)
            if k >= n_seg - n_avg:
                window.append(slip_from_measurements(batch.wheel_l, batch.wheel_r, batch.vx, batch.vy,
                                                     batch.theta, batch.omega, params.track_spacing,
                                                     params.sprocket_radius))
        w = np.asarray(window)  # (n_avg, 3, 2)
        for j, key in enumerate(("beta_l", "beta_r", "alpha")):
            out[key][:, i] = w[:, j, :].mean(axis=0)
        out["spread"][:, i] = np.max(w.max(axis=0) - w.min(axis=0), axis=0)
    res = {k: np.concatenate([v[0], v[1]]) for k, v in out.items()}
    res["radius"] = np.concatenate([radii, -radii])
    return res


def fit_constants(sweep: dict[str, np.ndarray]) -> tuple[ExponentialConstants, dict[str, float]]:
    """Fit the model.md 8 constants to a sweep; returns (constants, rms residual per curve)."""
    R = np.asarray(sweep["radius"], dtype=float)
    left, right = R > 0, R < 0
    curves = {
        "alpha": (np.concatenate([R[left], -R[right]]),
                  np.concatenate([sweep["alpha"][left], -sweep["alpha"][right]])),
        "inner_left": (R[left], sweep["beta_l"][left]),
        "outer_left": (R[left], sweep["beta_r"][left]),
        "inner_right": (R[right], sweep["beta_r"][right]),
        "outer_right": (R[right], sweep["beta_l"][right]),
    }
    fits, rms = {}, {}
    for name, (r, y) in curves.items():
        a, b = fit_exponential(r, y)
        fits[name] = (a, b)
        rms[name] = float(np.sqrt(np.mean((a * np.exp(b * r) - y) ** 2)))
    consts = ExponentialConstants(fits["alpha"][0], fits["alpha"][1], fits["inner_left"],
                                  fits["outer_left"], fits["inner_right"], fits["outer_right"])
    return consts, rms


def identify(frictions: Sequence[float], progress: bool = False, **kwargs: Any):
    """Run the sweep and fit for every friction; returns ({mu: constants}, {mu: details})."""
    table, details = {}, {}
    for mu in frictions:
        t0 = time.monotonic()
        sweep = steady_state_sweep(float(mu), **kwargs)
        consts, rms = fit_constants(sweep)
        table[float(mu)] = consts
        details[float(mu)] = {"fit_rms": rms, "max_window_spread": float(np.max(sweep["spread"])),
                              "sweep": {k: [round(float(x), 7) for x in v] for k, v in sweep.items()
                                        if k != "spread"}}
        if progress:
            print(f"mu={mu:g}: C1={consts.C1:.4f} C2={consts.C2:.4f} il={_fmt(consts.inner_left)} "
                  f"ol={_fmt(consts.outer_left)} ir={_fmt(consts.inner_right)} "
                  f"or={_fmt(consts.outer_right)} ({time.monotonic() - t0:.1f} s)", flush=True)
    return table, details


def _fmt(pair: tuple[float, float]) -> str:
    return f"({pair[0]:.4f}, {pair[1]:.4f})"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slip_controller.identify_exponential",
                                 description="Identify the exponential slip constants (model.md 8).")
    ap.add_argument("--mu", type=float, nargs="+", default=None,
                    help="friction values (default: distinct values of the default terrain map)")
    ap.add_argument("--out", type=Path, default=None, help="YAML output (default: the shipped table)")
    ap.add_argument("--speed", type=float, default=DEFAULT_SPEED, help="forward speed (m/s)")
    ap.add_argument("--segment-time", type=float, default=DEFAULT_SEGMENT, help="seconds per radius")
    ap.add_argument("--average-last", type=float, default=DEFAULT_AVERAGE, help="seconds averaged")
    ap.add_argument("--dt", type=float, default=DEFAULT_DT, help="physics step (s)")
    args = ap.parse_args(argv)
    frictions = args.mu if args.mu else TerrainMap.load_default().distinct_frictions()
    out = args.out or default_constants_path()
    try:
        table, details = identify(frictions, progress=True, speed=args.speed,
                                  segment_time=args.segment_time, average_last=args.average_last,
                                  dt=args.dt)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    meta = {
        "identification": {"speed": args.speed, "radii": list(DEFAULT_RADII),
                           "segment_time": args.segment_time, "average_last": args.average_last,
                           "dt": args.dt, "simulator": "slip_sim.vehicle (Wong firm ground, defaults)"},
        "details": details,
    }
    header = ("Exponential slip constants per friction value (model.md section 8), identified on\n"
              "slip_sim by: python -m slip_controller.identify_exponential\n"
              "alpha = C1 exp(C2 R) (R >= 0), -C1 exp(-C2 R) (R < 0); pairs are (a, b) of a exp(b R).\n"
              "details: fit rms per curve and the steady-state sweep the fit used.")
    save_constants(out, table, meta, header)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
