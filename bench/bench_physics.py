#!/usr/bin/env python3
"""Physics benchmark and step-size evidence for slip_sim.vehicle (prints, never asserts).

Run from the repository root:
    PYTHONPATH=src/slip_sim /tmp/probe/bin/python bench/bench_physics.py [--quick]
"""
from __future__ import annotations

import argparse
import math
import time

from project_env import enter_environment  # bench/project_env.py: a link to scripts/project_env.py

if __name__ == "__main__":
    enter_environment(__file__)     # a fresh clone: ./scripts/setup.sh, then into scripts/env.sh

import numpy as np

from slip_domain.terrain import TerrainMap
from slip_sim.vehicle import TrackContact, TrackedVehicle, VehicleBatch, VehicleParams, VehicleState

CONTROL_PERIOD = 0.01  # s, the recommended control period (= the physics step)


def per_call_us(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def slips(s: VehicleState, p: VehicleParams) -> np.ndarray:
    r, B = p.sprocket_radius, p.track_spacing
    return np.array([r * s.wheel_l - (s.u - s.omega * B / 2), r * s.wheel_r - (s.u + s.omega * B / 2),
                     math.atan2(s.v, s.u)])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    reps = 200 if args.quick else 1000
    p = VehicleParams()
    c = TrackContact(p)
    print(f"contact elements: {c.num_elements} ({p.n_long} x {p.n_lat} per track)")
    forces = per_call_us(lambda: c.forces(0.4, -0.02, 0.6, 0.25, 0.6, 0.1), reps)
    with_jacobian = per_call_us(lambda: c.forces(0.4, -0.02, 0.6, 0.25, 0.6, 0.1, jacobian=True), reps)
    print(f"force evaluation:            {forces:8.1f} us")
    print(f"force + Jacobian evaluation: {with_jacobian:8.1f} us")

    seed_map = TerrainMap.seed_default()
    for integ in ("implicit", "euler"):
        veh = TrackedVehicle(terrain=seed_map, integrator=integ, state=VehicleState(x=-1.0, y=-1.0))
        veh.step(3.0, 7.0, 1.0)
        it0, st0 = veh.newton_iterations, veh.physics_steps
        us = per_call_us(lambda: veh.step(3.0, 7.0, CONTROL_PERIOD), reps)
        its = (veh.newton_iterations - it0) / max(1, veh.physics_steps - st0)
        print(f"{integ:8s} dt=0.01 s, seed map: {us:8.1f} us per physics step = per {CONTROL_PERIOD} s control "
              f"period (Newton iterations/step {its:.2f})")

    # one robot driving a circle on the seed map: simulated seconds per wall second
    veh = TrackedVehicle(terrain=seed_map, state=VehicleState(x=0.0, y=-1.0))
    sim_t = 10.0 if args.quick else 30.0
    t0 = time.perf_counter()
    for _ in range(int(sim_t / CONTROL_PERIOD)):
        veh.step(3.0, 7.0, CONTROL_PERIOD)
    wall = time.perf_counter() - t0
    print(f"circle (wheels 3, 7 rad/s) on the seed map: {sim_t / wall:6.1f} simulated s per wall s "
          f"({wall / (sim_t / CONTROL_PERIOD) * 1e6:.0f} us per control period)")
    batch = VehicleBatch(5, terrain=seed_map)
    batch.set_state(x=np.linspace(-3, 3, 5), y=-1.0)
    wl, wr = np.array([3.0, 4.0, 5.0, 6.0, 7.0]), np.array([7.0, 6.5, 6.0, 5.5, 5.0])
    us = per_call_us(lambda: batch.step(wl, wr, CONTROL_PERIOD), reps // 2)
    print(f"5 robots as one VehicleBatch: {us:8.1f} us per control period "
          f"({CONTROL_PERIOD * 1e6 / us:.1f}x real time)")

    print("\nstep-size evidence, steady state after 5 s on mu = 0.1 (beta_l, beta_r m/s; alpha rad):")
    for wl_, wr_ in ((3.0, 7.0), (-2.0, 9.0), (5.0, 5.0)):
        ref = None
        for integ, dt in (("implicit", 0.0005), ("implicit", 0.02), ("implicit", 0.01), ("implicit", 0.005),
                          ("euler", 0.01), ("euler", 0.005), ("euler", 0.001)):
            if args.quick and dt < 0.001:
                continue
            veh = TrackedVehicle(terrain=0.1, dt=dt, integrator=integ)
            veh.step(wl_, wr_, 4.0)
            tail = []
            for _ in range(100):
                tail.append(slips(veh.step(wl_, wr_, CONTROL_PERIOD), p))
            tail = np.array(tail)
            mean, spread = tail.mean(axis=0), tail.max(axis=0) - tail.min(axis=0)
            if ref is None:
                ref = mean
            rel = np.max(np.abs(mean - ref) / np.maximum(np.abs(ref), 1e-3))
            print(f"  wheels ({wl_:5.1f}, {wr_:4.1f}) {integ:8s} dt={dt:<7g} slips {np.array2string(mean, precision=6)}"
                  f"  last-1 s spread {spread.max():.1e}  max rel. diff to first row {rel:.1e}")

    print("\ncoasting from u = 0.3 m/s with tracks stopped, position drift between t = 5 s and 10 s:")
    for integ in ("implicit", "euler"):
        veh = TrackedVehicle(terrain=0.1, integrator=integ, state=VehicleState(u=0.3, v=0.05, omega=0.2))
        s5 = veh.step(0.0, 0.0, 5.0)
        s10 = veh.step(0.0, 0.0, 5.0)
        print(f"  {integ:8s} dt=0.01: {math.hypot(s10.x - s5.x, s10.y - s5.y):.2e} m")


if __name__ == "__main__":
    main()
