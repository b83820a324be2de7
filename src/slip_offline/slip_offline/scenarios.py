"""Seeded random scenarios: a friction map, a closed loop inside it and a fleet to drive it.

A scenario is everything a fleet config needs beyond the defaults: the terrain (a grid of
patches or a smooth field), the loop's via points and lap time, the square the robots are told
(``estimator.map_extent``: a square from the loop's south-west corner less a margin, so the patch grid's edges fall
anywhere on the position-aware map's grid), the number of robots and the seed of their start
phases and sensor noise. ``generate(index, study_seed)`` draws scenario ``index`` from its own
generator, so a scenario does not change when more are drawn, and ``Scenario.config()`` is a
complete fleet config: the pure loop (``slip_offline.learning_loop``) and the ROS fleet
(``./scripts/fleet.py --config FILE``, the file ``Scenario.to_yaml()`` writes) run the same
scenario.

What is drawn (uniform unless said):

- terrain: two scenarios of three are patch maps: rows and columns 2-6 each, patch side
  1.5-4.5 m, friction log-uniform in 0.05-0.6 per patch, the grid's south-west corner anywhere;
  the third is a smooth field (``friction_field.GaussianBumpField``) over a square of 5-16 m,
  base friction log-uniform in 0.07-0.3 and 3-8 bumps, redrawn until the field stays in
  0.05-0.6 over the square;
- loop: 6-14 via points at jittered angles round an ellipse of random semi-axes (at most
  ``MAX_LOOP_SPAN`` across, so a lap stays short enough to run many), either direction, placed
  at random inside the map less ``MARGIN``; the lap time gives a mean speed of 0.45-0.65 m/s. A
  loop is kept only if it is drivable (``loop_problem``): inside the map, no tighter turn than
  ``MIN_TURN_RADIUS``, reference wheel speeds in ``WHEEL_SPEEDS``, not crossing itself, and
  crossing at least two frictions of a patch map;
- fleet: 3-5 robots, 6 laps, a seed in 1-9999.

The limits are those of the seed's loop (wheel speeds 1.5-10.5 rad/s, tightest turn 0.42 m,
0.34-0.89 m/s), kept inside the estimator's wheel range of 0-11 rad/s with room for the
compensation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Scenario", "generate", "generate_many", "loop_problem", "MARGIN", "MIN_TURN_RADIUS",
           "WHEEL_SPEEDS", "FRICTION_RANGE", "LAPS"]

FRICTION_RANGE = (0.05, 0.6)      # friction coefficient of a patch or anywhere on a field (-)
PATCH_GRID = (2, 6)               # rows and columns of a patch map
PATCH_SIZE = (1.5, 4.5)           # m, side of a patch
FIELD_SIDE = (5.0, 16.0)          # m, side of a smooth field's square
FIELD_BASE = (0.07, 0.3)          # friction far from the bumps (-)
ROBOTS = (3, 5)
LAPS = 6
MARGIN = 0.5                      # m between the loop and the map's edge (the footprint's half-diagonal)
TOLD_MARGIN = 1.0                 # m between the loop's bounding square and the extent the robots are told
MAX_LOOP_SPAN = 7.0               # m, the loop's widest extent (a lap of at most ~20 m)
MIN_LOOP_SPAN = 2.0               # m
MEAN_SPEED = (0.45, 0.65)         # m/s along the loop (the seed's: 0.56)
MIN_TURN_RADIUS = 0.4             # m, the reference's tightest turn
WHEEL_SPEEDS = (1.0, 10.5)        # rad/s, the reference's sprocket speeds
VIA_POINTS = (6, 14)
ATTEMPTS = 400                    # loops drawn before a map is given up and redrawn


@dataclass(frozen=True)
class Scenario:
    """One scenario (module docstring). ``terrain`` is the config's terrain block."""

    index: int
    study_seed: int
    seed: int
    robots: int
    laps: int
    terrain: dict[str, Any]
    extent: tuple[float, float, float, float]
    via_points: tuple[tuple[float, float], ...]
    lap_time: float

    @property
    def name(self) -> str:
        return f"scenario_{self.study_seed}_{self.index:03d}"

    @property
    def kind(self) -> str:
        return str(self.terrain["kind"])

    def config(self, **overrides: Any) -> dict[str, Any]:
        """The complete fleet config (every other key at its default); dotted ``overrides`` such
        as ``{"strategy": "irls_position"}`` are applied before the check."""
        from slip_bringup.config_schema import set_dotted
        from slip_bringup.fleet_config import validate_config

        data = self.config_overrides()
        for key, value in overrides.items():
            set_dotted(data, key, value)
        return validate_config(data)

    def config_overrides(self) -> dict[str, Any]:
        """The keys a scenario sets, as a nested fleet config."""
        return {"robots": self.robots, "seed": self.seed, "laps": self.laps,
                "trajectory": {"lap_time": self.lap_time,
                               "via_points": [list(p) for p in self.via_points]},
                "terrain": {k: v for k, v in self.terrain.items()},
                "estimator": {"map_extent": list(self.extent)}}

    def to_yaml(self) -> str:
        """A fleet config file of this scenario (``./scripts/fleet.py --config FILE``)."""
        import yaml

        head = (f"# {self.describe()}\n# drawn by slip_offline.scenarios.generate({self.index}, "
                f"study_seed={self.study_seed})\n")
        return head + yaml.safe_dump(self.config_overrides(), sort_keys=False, default_flow_style=None)

    def terrain_object(self) -> Any:
        from slip_domain.friction_field import terrain_from_config

        return terrain_from_config(self.terrain)

    def describe(self) -> str:
        te = self.terrain
        if te["kind"] == "patches":
            rows, cols = len(te["friction"]), len(te["friction"][0])
            flat = [f for row in te["friction"] for f in row]
            ground = (f"{rows} x {cols} patches of {te['patch_size']:g} m, friction "
                      f"{min(flat):.3g}-{max(flat):.3g}")
        else:
            side = te["extent"][2] - te["extent"][0]
            ground = f"smooth field of {side:g} m, {len(te['bumps'])} bumps, base {te['base']:.3g}"
        return (f"{self.name}: {ground}; loop of {len(self.via_points)} via points, "
                f"{self.lap_time:g} s a lap; {self.robots} robots, {self.laps} laps, seed {self.seed}")


def generate(index: int, study_seed: int = 0) -> Scenario:
    """Scenario ``index`` of the study ``study_seed`` (its own generator: module docstring)."""
    if int(index) < 0 or int(study_seed) < 0:
        raise ValueError(f"index and study_seed must be >= 0, got {index}, {study_seed}")
    rng = np.random.default_rng([int(study_seed), int(index)])
    field = int(index) % 3 == 2
    for _ in range(50):
        terrain, bounds = _smooth_field(rng) if field else _patch_map(rng)
        loop = _loop(rng, bounds, terrain)
        if loop is None:
            continue
        via, lap_time, told = loop
        if field:   # a field's extent is what the robots are told
            terrain = {**terrain, "extent": list(told)}
        return Scenario(int(index), int(study_seed), int(rng.integers(1, 10000)),
                        int(rng.integers(ROBOTS[0], ROBOTS[1] + 1)), LAPS, terrain, told, via, lap_time)
    raise RuntimeError(f"no drivable loop found for scenario {index} of study {study_seed}")


def generate_many(count: int, study_seed: int = 0) -> list[Scenario]:
    return [generate(i, study_seed) for i in range(int(count))]


# ------------------------------------------------------------------------------ terrain
def _log_uniform(rng: np.random.Generator, lo: float, hi: float, size: Any = None) -> Any:
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size))


def _patch_map(rng: np.random.Generator) -> tuple[dict[str, Any], tuple[float, float, float, float]]:
    rows, cols = (int(v) for v in rng.integers(PATCH_GRID[0], PATCH_GRID[1] + 1, 2))
    size = round(float(rng.uniform(*PATCH_SIZE)), 2)
    x0, y0 = (round(float(v), 2) for v in rng.uniform(-10.0, 10.0, 2))
    friction = np.round(_log_uniform(rng, *FRICTION_RANGE, (rows, cols)), 4)
    terrain = {"kind": "patches", "origin": [x0, y0], "patch_size": size,
               "friction": [[float(f) for f in row] for row in friction]}
    return terrain, (x0, y0, x0 + cols * size, y0 + rows * size)


def _smooth_field(rng: np.random.Generator) -> tuple[dict[str, Any], tuple[float, float, float, float]]:
    from slip_domain.friction_field import GaussianBumpField

    side = round(float(rng.uniform(*FIELD_SIDE)), 2)
    x0, y0 = (round(float(v), 2) for v in rng.uniform(-10.0, 10.0, 2))
    bounds = (x0, y0, x0 + side, y0 + side)
    gx, gy = np.meshgrid(np.linspace(x0, x0 + side, 61), np.linspace(y0, y0 + side, 61))
    while True:
        base = float(_log_uniform(rng, *FIELD_BASE))
        k = int(rng.integers(3, 9))
        bumps = np.column_stack([rng.uniform(x0, x0 + side, k), rng.uniform(y0, y0 + side, k),
                                 rng.uniform(0.1, 0.35, k) * side, rng.uniform(-0.8, 1.5, k) * base])
        bumps = np.round(bumps, 4)
        try:
            mu = GaussianBumpField(base, bumps, bounds).friction_at(gx, gy)
        except ValueError:      # negative amplitudes that could take the friction to <= 0
            continue
        if mu.min() >= FRICTION_RANGE[0] and mu.max() <= FRICTION_RANGE[1]:
            return ({"kind": "gaussian_bumps", "extent": list(bounds), "base": round(base, 4),
                     "bumps": [[float(v) for v in row] for row in bumps]}, bounds)


# ------------------------------------------------------------------------------ loop
def _loop(rng: np.random.Generator, bounds: tuple[float, float, float, float],
          terrain: dict[str, Any]) -> tuple[tuple[tuple[float, float], ...], float,
                                            tuple[float, float, float, float]] | None:
    from slip_controller.trajectory import Trajectory

    x0, y0, x1, y1 = bounds[0] + MARGIN, bounds[1] + MARGIN, bounds[2] - MARGIN, bounds[3] - MARGIN
    room_x, room_y = min(x1 - x0, MAX_LOOP_SPAN), min(y1 - y0, MAX_LOOP_SPAN)
    if min(room_x, room_y) < MIN_LOOP_SPAN:
        return None
    for _ in range(ATTEMPTS):
        # the via points lie inside an ellipse of these spans; the spline may bulge out a little
        span_x, span_y = rng.uniform(0.55, 0.9) * room_x, rng.uniform(0.55, 0.9) * room_y
        cx = rng.uniform(x0 + 0.5 * span_x, x1 - 0.5 * span_x)
        cy = rng.uniform(y0 + 0.5 * span_y, y1 - 0.5 * span_y)
        k = int(rng.integers(VIA_POINTS[0], VIA_POINTS[1] + 1))
        angles = 2.0 * math.pi * (np.arange(k) + rng.uniform(-0.25, 0.25, k)) / k + rng.uniform(0, 2 * math.pi)
        reach = rng.uniform(0.7, 1.0, k)
        pts = np.column_stack([cx + 0.5 * span_x * reach * np.cos(angles),
                               cy + 0.5 * span_y * reach * np.sin(angles)])
        if rng.random() < 0.5:
            pts = pts[::-1]
        pts = np.round(pts, 3)
        length = Trajectory([tuple(p) for p in pts], lap_time=1.0).length
        lap_time = round(length / float(rng.uniform(*MEAN_SPEED)), 1)
        if loop_problem(pts, lap_time, (x0, y0, x1, y1), terrain) is None:
            tr = Trajectory([tuple(p) for p in pts], lap_time=lap_time)
            xs, ys = _lap_points(tr)
            # a square of whole millimetres, so its sides are equal in floating point too
            x0_, y0_ = (round(float(v) - TOLD_MARGIN, 3) for v in (xs.min(), ys.min()))
            side = round(float(max(xs.max() - xs.min(), ys.max() - ys.min())) + 2.0 * TOLD_MARGIN, 3)
            told = (x0_, y0_, round(x0_ + side, 3), round(y0_ + side, 3))
            if abs((told[2] - told[0]) - (told[3] - told[1])) >= 1e-9:
                continue
            return tuple((float(x), float(y)) for x, y in pts), lap_time, told
    return None


def _lap_points(trajectory: Any, step: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    t = trajectory.ramp_time + np.arange(0.0, trajectory.lap_time, step)
    ref = trajectory.sample(t)
    return np.asarray(ref.x), np.asarray(ref.y)


def loop_problem(via_points: Any, lap_time: float, region: tuple[float, float, float, float],
                 terrain: dict[str, Any] | None = None) -> str | None:
    """Why the loop through ``via_points`` driven in ``lap_time`` is not drivable in ``region``
    (x_min, y_min, x_max, y_max), or None: it leaves the region, turns tighter than
    MIN_TURN_RADIUS, asks for sprocket speeds outside WHEEL_SPEEDS, crosses itself, or (on a
    patch map ``terrain`` block) stays on one friction."""
    from slip_controller.lyapunov import wheel_speeds
    from slip_controller.trajectory import Trajectory
    from slip_sim.vehicle import VehicleParams

    tr = Trajectory([tuple(p) for p in np.asarray(via_points, dtype=float)], lap_time=float(lap_time),
                    exact_omega_dot=True)
    t = tr.ramp_time + np.arange(0.0, tr.lap_time, 0.01)
    ref = tr.sample(t)
    x, y, v, w = (np.asarray(a, dtype=float) for a in (ref.x, ref.y, ref.v, ref.omega))
    if x.min() < region[0] or y.min() < region[1] or x.max() > region[2] or y.max() > region[3]:
        return "leaves the map"
    turning = np.abs(w) > 1e-9
    if turning.any() and np.min(np.abs(v[turning] / w[turning])) < MIN_TURN_RADIUS:
        return f"turns tighter than {MIN_TURN_RADIUS} m"
    p = VehicleParams()
    wl, wr = wheel_speeds(v, w, p.track_spacing, p.sprocket_radius)
    lo, hi = min(np.min(wl), np.min(wr)), max(np.max(wl), np.max(wr))
    if lo < WHEEL_SPEEDS[0] or hi > WHEEL_SPEEDS[1]:
        return f"sprocket speeds {lo:.2f}-{hi:.2f} rad/s outside {WHEEL_SPEEDS[0]}-{WHEEL_SPEEDS[1]}"
    if _crosses_itself(x[::10], y[::10]):
        return "crosses itself"
    if terrain is not None and terrain.get("kind") == "patches":
        from slip_domain.friction_field import terrain_from_config

        if np.unique(terrain_from_config(terrain).friction_at(x, y)).size < 2:
            return "stays on one friction"
    return None


def _crosses_itself(x: np.ndarray, y: np.ndarray) -> bool:
    """Whether the closed polyline through (x, y) has two non-adjacent segments that intersect."""
    a = np.column_stack([x, y])
    b = np.roll(a, -1, axis=0)
    n = a.shape[0]

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    A, B = a[:, None, :], b[:, None, :]
    C, D = a[None, :, :], b[None, :, :]
    hit = (orient(A, B, C) * orient(A, B, D) < 0) & (orient(C, D, A) * orient(C, D, B) < 0)
    i, j = np.triu_indices(n, 2)
    keep = ~((i == 0) & (j == n - 1))        # the closing segment touches the first
    return bool(hit[i[keep], j[keep]].any())
