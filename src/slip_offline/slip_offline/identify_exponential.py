"""Open-loop identification of the exponential slip constants on the simulator (docs/model.md
section 8).

Procedure, per friction value (uniform map): forward speed held at 0.2 m/s, turning radius
stepped 0.1, 0.15, ..., 0.6 m, 6 s per radius, once turning left and once turning right
(the two directions run side by side as a two-vehicle batch, each one continuous run from rest).
Wheel commands are the unicycle ones, ``qdot = (v -+ omega B/2)/r`` with ``omega = v/R``.
The steady-state slips of each segment are the mean over its last 2 s of
:func:`slip_domain.slip.slip_from_measurements` (seed eq. 11-16) on the noise-free state.
Then (fits of ``a exp(b R)``):

- (C1, C2): left-turn alpha(R) pooled with the mirrored right-turn -alpha(|R|)
- inner_left: beta_L(R), outer_left: beta_R(R) on left turns (R > 0)
- inner_right: beta_R(R), outer_right: beta_L(R) on right turns (R < 0)

Each term must vanish on straights (``ExponentialConstants``); where the slip changes sign or grows
along the radii (alpha at high friction and wide turns does), the fit is the best exponential that
still decays (``fit_exponential``'s ``decay``).

Two protocols (``--protocol``), differing only in speed and radii:

- ``seed``: docs/model.md section 8 as above (0.2 m/s, R = 0.1..0.6 m); the controller ships its
  table as ``exponential_constants.yaml``;
- ``loop`` (the default table of the controller): the operating point of the fleet's loop
  (:func:`loop_operating_point`: the median forward speed, and 11 radii geometrically spaced
  between the 10th and 90th percentile of the loop's |R| while it moves and turns, capped at
  ``MAX_LOOP_RADIUS``), shipped as ``exponential_constants_loop.yaml``. An exponential in R has no
  speed in it, so constants identified at 0.2 m/s and R <= 0.6 m are extrapolated far on a loop
  driven at 0.34-0.89 m/s with R mostly 0.9-13 m.

The command line is ``ros2 run slip_offline identify_exponential`` (or ``python -m
slip_offline.identify_exponential``); it reads a fleet config (the loop and the terrain's
frictions) and writes ``exponential_constants_<protocol>.yaml`` unless told ``--out``.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from slip_bringup.fleet_config import load_config, make_plan
from slip_controller.exponential import ExponentialConstants, fit_exponential, save_constants
from slip_domain.slip import slip_from_measurements
from slip_domain.terrain import TerrainMap
from slip_sim.vehicle import DEFAULT_DT, VehicleBatch, VehicleParams, wheel_speeds_for

__all__ = ["steady_state_sweep", "exact_sweep", "fit_constants", "identify", "DEFAULT_RADII", "loop_operating_point"]

DEFAULT_SPEED = 0.2  # m/s
DEFAULT_RADII = tuple(round(0.1 + 0.05 * k, 2) for k in range(11))  # 0.1 .. 0.6 m
DEFAULT_SEGMENT = 6.0  # s per radius
DEFAULT_AVERAGE = 2.0  # s averaged at the end of each segment
CONTROL_PERIOD = 0.01  # s between recorded samples
MAX_LOOP_RADIUS = 5.0  # m; beyond it every slip term is ~0 and only dilutes the fit
LOOP_RADII = 11


def loop_operating_point(trajectory: Any, n_radii: int = LOOP_RADII,
                         max_radius: float = MAX_LOOP_RADIUS) -> tuple[float, tuple[float, ...]]:
    """(speed, radii) of the ``loop`` protocol for a slip_controller Trajectory (phase 0, one lap
    after the start-up ramp, sampled every 0.01 s): median v_d while moving (> 0.05 m/s), and
    ``n_radii`` radii geometrically spaced between the 10th and 90th percentile of |v_d / omega_d|
    while moving and turning (|omega_d| > 0.01 rad/s), the upper one capped at ``max_radius``."""
    t = float(trajectory.ramp_time) + np.arange(0.0, float(trajectory.lap_time), 0.01)
    ref = trajectory.sample(t, 0.0)
    v, w = np.asarray(ref.v, dtype=float), np.asarray(ref.omega, dtype=float)
    moving = v > 0.05
    turning = moving & (np.abs(w) > 0.01)
    if moving.sum() < 10 or turning.sum() < 10:
        raise ValueError("the trajectory hardly moves or turns: no operating point to identify at")
    speed = float(np.median(v[moving]))
    lo, hi = np.percentile(np.abs(v[turning] / w[turning]), [10.0, 90.0])
    hi = min(float(hi), float(max_radius))
    if not lo < hi:
        raise ValueError(f"degenerate radius range {lo:.3g}..{hi:.3g} m")
    radii = tuple(round(float(r), 4) for r in np.geomspace(lo, hi, int(n_radii)))
    return round(speed, 4), radii


def steady_state_sweep(mu: float, speed: float = DEFAULT_SPEED, radii: Sequence[float] = DEFAULT_RADII,
                       segment_time: float = DEFAULT_SEGMENT, average_last: float = DEFAULT_AVERAGE,
                       params: VehicleParams | None = None, dt: float = DEFAULT_DT) -> dict[str, np.ndarray]:
    """Steady-state slips for each radius, left turns (R > 0) and right turns (R < 0).

    Returns arrays ``radius`` (signed: left turns first, then right turns), ``beta_l``,
    ``beta_r``, ``alpha``, and ``spread`` (max - min of the three over the averaging window,
    a steadiness check).
    """
    radii_arr = np.asarray(radii, dtype=float).ravel()
    if radii_arr.size < 2 or not np.all(np.isfinite(radii_arr)) or np.any(radii_arr <= 0):
        raise ValueError("radii must be at least two positive finite values")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be > 0, got {speed}")
    if not (0 < average_last <= segment_time):
        raise ValueError(f"need 0 < average_last <= segment_time, got {average_last}, {segment_time}")
    params = params or VehicleParams()
    batch = VehicleBatch(2, params, TerrainMap.uniform(mu), dt)  # vehicle 0 turns left, 1 right
    n_seg = int(round(segment_time / CONTROL_PERIOD))
    n_avg = max(1, int(round(average_last / CONTROL_PERIOD)))
    out = {k: np.empty((2, radii_arr.size)) for k in ("beta_l", "beta_r", "alpha", "spread")}
    for i, R in enumerate(radii_arr):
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
    res["radius"] = np.concatenate([radii_arr, -radii_arr])
    return res


def exact_sweep(mu: float, speed: float = DEFAULT_SPEED, radii: Sequence[float] = DEFAULT_RADII,
                params: VehicleParams | None = None) -> dict[str, np.ndarray]:
    """``steady_state_sweep`` from the simulator's exact steady state (closed_loop.
    steady_state_slips: the body velocities at which the contact forces balance) instead of
    simulating each radius: the same slips to about 1e-11 (test_identify_exponential), in
    milliseconds instead of seconds; ``spread`` is 0."""
    from slip_offline.closed_loop import steady_state_slips

    radii_arr = np.asarray(radii, dtype=float).ravel()
    if radii_arr.size < 2 or not np.all(np.isfinite(radii_arr)) or np.any(radii_arr <= 0):
        raise ValueError("radii must be at least two positive finite values")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be > 0, got {speed}")
    params = params or VehicleParams()
    signed = np.concatenate([radii_arr, -radii_arr])
    wl, wr = wheel_speeds_for(speed, speed / signed, params)
    bl, br, al = steady_state_slips(wl, wr, float(mu), params)
    return {"beta_l": bl, "beta_r": br, "alpha": al, "spread": np.zeros(signed.size), "radius": signed}


def fit_constants(sweep: dict[str, np.ndarray]) -> tuple[ExponentialConstants, dict[str, float]]:
    """Fit the docs/model.md section 8 constants to a sweep; returns (constants, rms residual per curve)."""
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
    # the sign of b that makes each term vanish on straights (ExponentialConstants)
    decay = {"alpha": -1, "inner_left": -1, "outer_left": -1, "inner_right": 1, "outer_right": 1}
    fits, rms = {}, {}
    for name, (r, y) in curves.items():
        a, b = fit_exponential(r, y, decay[name])
        fits[name] = (a, b)
        rms[name] = float(np.sqrt(np.mean((a * np.exp(b * r) - y) ** 2)))
    consts = ExponentialConstants(fits["alpha"][0], fits["alpha"][1], fits["inner_left"],
                                  fits["outer_left"], fits["inner_right"], fits["outer_right"])
    return consts, rms


def identify(frictions: Sequence[float], progress: bool = False, exact: bool = False, **kwargs: Any):
    """Run the sweep and fit for every friction; returns ({mu: constants}, {mu: details}).
    exact: the sweep from the exact steady state (``exact_sweep``), not simulated."""
    table, details = {}, {}
    for mu in frictions:
        t0 = time.monotonic()
        sweep = exact_sweep(float(mu), **kwargs) if exact else steady_state_sweep(float(mu), **kwargs)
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
    ap = argparse.ArgumentParser(prog="python -m slip_offline.identify_exponential",
                                 description="Identify the exponential slip constants (docs/model.md section 8).")
    ap.add_argument("--mu", type=float, nargs="+", default=None,
                    help="friction values (default: the distinct frictions of the terrain of --config)")
    ap.add_argument("--protocol", choices=("seed", "loop"), default="seed",
                    help="seed: docs/model.md section 8 (0.2 m/s, R 0.1-0.6 m); loop: the operating point of the "
                         "loop of --config (median speed, its turning radii)")
    ap.add_argument("--config", default=None, metavar="FILE_OR_PRESET", help="fleet config: its terrain's "
                    "frictions and, with --protocol loop, its loop (default: the shipped fleet.yaml)")
    ap.add_argument("--out", type=Path, default=None, help="YAML output (default: exponential_constants_"
                    "<protocol>.yaml in the current directory; controller.exponential_constants takes its path)")
    ap.add_argument("--speed", type=float, default=None, help="forward speed (m/s); overrides the protocol's")
    ap.add_argument("--segment-time", type=float, default=DEFAULT_SEGMENT, help="seconds per radius")
    ap.add_argument("--average-last", type=float, default=DEFAULT_AVERAGE, help="seconds averaged")
    ap.add_argument("--dt", type=float, default=DEFAULT_DT, help="physics step (s)")
    ap.add_argument("--exact", action="store_true",
                    help="the steady state solved exactly instead of simulated per radius (the same slips to "
                         "about 1e-11, in milliseconds; --segment-time, --average-last and --dt do not apply)")
    args = ap.parse_args(argv)
    out = args.out or Path(f"exponential_constants_{args.protocol}.yaml")
    try:
        plan = make_plan(load_config(args.config))
        frictions = args.mu if args.mu else plan.terrain.distinct_frictions()
        print(f"frictions {', '.join(f'{mu:g}' for mu in frictions)}", flush=True)
        if args.protocol == "loop":
            speed, radii = loop_operating_point(plan.trajectory)
        else:
            speed, radii = DEFAULT_SPEED, DEFAULT_RADII
        speed = speed if args.speed is None else args.speed
        print(f"protocol {args.protocol}: speed {speed:g} m/s, radii {', '.join(f'{r:g}' for r in radii)} m",
              flush=True)
        timing = {} if args.exact else {"segment_time": args.segment_time, "average_last": args.average_last,
                                        "dt": args.dt}
        table, details = identify(frictions, progress=True, exact=args.exact, speed=speed, radii=radii, **timing)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    meta = {
        "identification": {"protocol": args.protocol, "speed": speed, "radii": list(radii),
                           **(timing or {"steady_state": "exact"}),
                           "simulator": "slip_sim.vehicle (Wong firm ground, defaults)"},
        "details": details,
    }
    header = ("Exponential slip constants per friction value (docs/model.md section 8), identified on\n"
              f"slip_sim by: python -m slip_offline.identify_exponential --protocol {args.protocol}"
              f"{' --exact' if args.exact else ''}\n"
              "alpha = C1 exp(C2 R) (R >= 0), -C1 exp(-C2 R) (R < 0); pairs are (a, b) of a exp(b R).\n"
              "details: fit rms per curve and the steady-state sweep the fit used.")
    save_constants(out, table, meta, header)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
