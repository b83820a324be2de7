"""Closed-loop reference trajectory through via points (seed Sec. IV-A, eq. 20-26).

x(t), y(t) are periodic cubic splines in spline time over one lap (seed eq. 20-21).
Heading, body-x speed, yaw rate and forward acceleration follow seed eq. 22-26.

Two additions over the seed:

* Start-up ramp. Robot time t is mapped to spline time through a time warp
  tau(t) with tau(0) = 0, tau'(0) = 0 and tau' rising to 1 over ``ramp_time``
  along the quintic smoothstep s(u) = 10u^3 - 15u^4 + 6u^5 (C2 at both ends), so
  the reference starts at rest and position, velocity, acceleration and jerk
  stay continuous. Every derivative carries the warp's chain rule:
  d/dt p(tau) = p'(tau) tau',  d2/dt2 p(tau) = p''(tau) tau'^2 + p'(tau) tau''.
* Phase. Robot i samples the spline at tau(t) + phase_i, so it starts at rest at
  its own point of the loop.

Heading is continuous (unwrapped) along time and starts in (-pi, pi] at the
robot's start point. It is computed from the spline direction p'(tau), which
is the direction of motion whenever tau' > 0 and stays defined at rest.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import CubicSpline

ArrayLike = float | np.ndarray

# docs/model.md 6 / seed Sec. IV-A: 17 via points, counter-clockwise; the first point
# is repeated at the end inside Trajectory to close the loop.
SEED_VIA_POINTS: tuple[tuple[float, float], ...] = (
    (-4.0, 1.0), (-3.5, -0.7), (-3.0, -3.0), (-1.5, -3.5), (-0.3, -4.0),
    (1.0, -3.5), (2.5, -4.0), (3.5, -2.5), (4.0, -1.0), (3.5, 0.5),
    (4.0, 2.0), (3.5, 3.5), (2.0, 4.0), (0.0, 3.0), (-1.5, 2.5),
    (-2.5, 3.0), (-3.5, 2.5),
)

DEFAULT_LAP_TIME = 50.0   # s, seed t_tot
DEFAULT_RAMP_TIME = 5.0   # s, start-up ramp (seed: "initial acceleration phase")

_ARC_TABLE_POINTS = 20001  # per lap; trapezoid error on the 27.8 m loop is far below 1 mm
_HEADING_TABLE_POINTS = 4001


@dataclass
class ReferenceSample:
    """Reference state at one time (floats) or many times (arrays of equal shape).

    x, y (m), theta (rad, continuous), v (m/s, body-x speed, seed eq. 23),
    omega (rad/s, seed eq. 24), v_dot (m/s^2, seed eq. 25), omega_dot (rad/s^2,
    0 by seed eq. 26 unless the trajectory was built with exact_omega_dot=True),
    lap (1-based traversal count since start), s (m, arc-length coordinate on the
    loop measured from the first via point, in [0, length)).
    """

    x: ArrayLike
    y: ArrayLike
    theta: ArrayLike
    v: ArrayLike
    omega: ArrayLike
    v_dot: ArrayLike
    omega_dot: ArrayLike
    lap: int | np.ndarray
    s: ArrayLike


def _smoothstep_warp(t: np.ndarray, ramp_time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """tau, tau', tau'' of the start-up warp; tau' = smoothstep(t / ramp_time)."""
    t = np.asarray(t, dtype=float)
    if ramp_time <= 0.0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    u = np.clip(t / ramp_time, 0.0, 1.0)
    # integral of s(u) = 10u^3 - 15u^4 + 6u^5 is 2.5u^4 - 3u^5 + u^6, equal to 0.5 at u = 1
    tau_ramp = ramp_time * (2.5 * u**4 - 3.0 * u**5 + u**6)
    tau = np.where(t < ramp_time, tau_ramp, 0.5 * ramp_time + (t - ramp_time))
    dtau = 10.0 * u**3 - 15.0 * u**4 + 6.0 * u**5
    ddtau = np.where(t < ramp_time, 30.0 * u**2 * (1.0 - u) ** 2 / ramp_time, 0.0)
    return tau, dtau, ddtau


class Trajectory:
    """Periodic cubic-spline loop with start-up ramp and per-robot phase (seed eq. 20-26)."""

    def __init__(self, via_points: Sequence[Sequence[float]] = SEED_VIA_POINTS,
                 lap_time: float = DEFAULT_LAP_TIME, ramp_time: float = DEFAULT_RAMP_TIME,
                 exact_omega_dot: bool = False) -> None:
        pts = np.asarray(via_points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError(f"via_points must be (n >= 3, 2), got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("via_points must be finite")
        if np.allclose(pts[0], pts[-1]):
            raise ValueError("via_points must not repeat the first point; the loop is closed here")
        if not (np.isfinite(lap_time) and lap_time > 0.0):
            raise ValueError(f"lap_time must be positive, got {lap_time}")
        if not (np.isfinite(ramp_time) and ramp_time >= 0.0):
            raise ValueError(f"ramp_time must be >= 0, got {ramp_time}")
        self.via_points = pts
        self.lap_time = float(lap_time)
        self.ramp_time = float(ramp_time)
        self.exact_omega_dot = bool(exact_omega_dot)

        closed = np.vstack([pts, pts[:1]])  # seed: first point repeated at the end
        self.knot_times = np.linspace(0.0, self.lap_time, closed.shape[0])
        # seed eq. 20: CS_x, CS_y with periodic boundary conditions
        self._cs_x = CubicSpline(self.knot_times, closed[:, 0], bc_type="periodic")
        self._cs_y = CubicSpline(self.knot_times, closed[:, 1], bc_type="periodic")

        # Arc-length table over one lap (for s and length).
        tt = np.linspace(0.0, self.lap_time, _ARC_TABLE_POINTS)
        speed = np.hypot(self._cs_x(tt, 1), self._cs_y(tt, 1))
        self._arc_t = tt
        self._arc_s = cumulative_trapezoid(speed, tt, initial=0.0)
        self.length = float(self._arc_s[-1])

        # Coarse unwrapped heading over one lap, used only to pick the 2 pi branch of
        # the exact atan2 heading; winding is the heading gained per lap (+2 pi CCW).
        th = np.linspace(0.0, self.lap_time, _HEADING_TABLE_POINTS)
        self._head_t = th
        self._head = np.unwrap(np.arctan2(self._cs_y(th, 1), self._cs_x(th, 1)))
        self.winding = float(2.0 * np.pi * np.round((self._head[-1] - self._head[0]) / (2.0 * np.pi)))

    # ------------------------------------------------------------------ time warp
    def warp(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Spline-time progress since start tau(t) and its first two derivatives."""
        return _smoothstep_warp(np.asarray(t, dtype=float), self.ramp_time)

    def time_for_laps(self, laps: float) -> float:
        """Robot time at which ``laps`` full traversals have been completed (inverse warp)."""
        if laps < 0:
            raise ValueError(f"laps must be >= 0, got {laps}")
        target = laps * self.lap_time
        half = 0.5 * self.ramp_time
        if target >= half:
            return float(self.ramp_time + (target - half))
        # inside the ramp: tau is monotone, invert by bisection
        lo, hi = 0.0, self.ramp_time
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if float(self.warp(mid)[0]) < target:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def lap_at(self, t: ArrayLike) -> int | np.ndarray:
        """Lap index (1 = first traversal since start) at robot time t."""
        tau = self.warp(t)[0]
        lap = np.floor(tau / self.lap_time).astype(int) + 1
        return int(lap) if np.ndim(lap) == 0 else lap

    # ------------------------------------------------------------------ geometry
    def _heading(self, tau_abs: np.ndarray) -> np.ndarray:
        """Continuous heading of the spline direction at absolute spline time (seed eq. 22)."""
        n_laps = np.floor(tau_abs / self.lap_time)
        tau_mod = tau_abs - n_laps * self.lap_time
        raw = np.arctan2(self._cs_y(tau_mod, 1), self._cs_x(tau_mod, 1))
        approx = np.interp(tau_mod, self._head_t, self._head)
        branch = 2.0 * np.pi * np.round((approx - raw) / (2.0 * np.pi))
        return raw + branch + n_laps * self.winding

    def arc_position(self, tau_abs: ArrayLike) -> np.ndarray:
        """Arc-length coordinate on the loop, in [0, length), at absolute spline time."""
        tau_mod = np.mod(np.asarray(tau_abs, dtype=float), self.lap_time)
        return np.interp(tau_mod, self._arc_t, self._arc_s)

    def path_points(self, n: int = 200) -> np.ndarray:
        """(n, 3) array of (x, y, theta) over one lap, uniform in spline time (for nav_msgs/Path)."""
        if n < 2:
            raise ValueError(f"n must be >= 2, got {n}")
        tt = np.linspace(0.0, self.lap_time, n, endpoint=False)
        return np.column_stack([self._cs_x(tt), self._cs_y(tt), np.mod(self._heading(tt) + np.pi, 2 * np.pi) - np.pi])

    # ------------------------------------------------------------------ sampling
    def sample(self, t: ArrayLike, phase: float = 0.0) -> ReferenceSample:
        """Reference at robot time(s) t >= 0 for a robot starting at spline time ``phase``."""
        t_arr = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t_arr)):
            raise ValueError("t must be finite")
        if np.any(t_arr < 0.0):
            raise ValueError("t must be >= 0 (time since start)")
        if not np.isfinite(phase):
            raise ValueError(f"phase must be finite, got {phase}")
        phase = float(np.mod(phase, self.lap_time))

        tau, dtau, ddtau = self.warp(t_arr)
        tau_abs = tau + phase
        # seed eq. 21 and 24 (spline derivatives w.r.t. spline time)
        x = self._cs_x(tau_abs)
        y = self._cs_y(tau_abs)
        ax, ay = self._cs_x(tau_abs, 1), self._cs_y(tau_abs, 1)
        bx, by = self._cs_x(tau_abs, 2), self._cs_y(tau_abs, 2)
        sp2 = ax * ax + ay * ay
        sp = np.sqrt(sp2)

        theta = self._heading(tau_abs)
        # start the continuous heading in (-pi, pi] at the start point
        th0 = float(self._heading(np.array(phase)))
        theta = theta - 2.0 * np.pi * np.round((th0 - np.arctan2(np.sin(th0), np.cos(th0))) / (2.0 * np.pi))

        # seed eq. 23: body-x speed; with theta along p', v = tau' |p'|
        v = dtau * sp
        # seed eq. 24 with chain rule: (xd ydd - yd xdd)/(xd^2 + yd^2) = tau' (a x b)/|a|^2
        cross = ax * by - ay * bx
        omega_spline = cross / sp2
        omega = dtau * omega_spline
        # seed eq. 25: body-x acceleration = tau'^2 (a.b)/|a| + tau'' |a|
        v_dot = dtau**2 * (ax * bx + ay * by) / sp + ddtau * sp
        if self.exact_omega_dot:
            cx, cy = self._cs_x(tau_abs, 3), self._cs_y(tau_abs, 3)
            d_omega_spline = (ax * cy - ay * cx) / sp2 - 2.0 * cross * (ax * bx + ay * by) / sp2**2
            omega_dot = ddtau * omega_spline + dtau**2 * d_omega_spline
        else:
            omega_dot = np.zeros_like(omega)  # seed eq. 26
        lap = np.floor(tau / self.lap_time).astype(int) + 1
        s = self.arc_position(tau_abs)

        if t_arr.ndim == 0:
            return ReferenceSample(float(x), float(y), float(theta), float(v), float(omega),
                                   float(v_dot), float(omega_dot), int(lap), float(s))
        return ReferenceSample(x, y, theta, v, omega, v_dot, omega_dot, lap, s)


_SAMPLE_FIELDS = ("x", "y", "theta", "v", "omega", "v_dot", "omega_dot", "lap", "s")


class ReferenceSampler:
    """One robot's reference on the control grid t = k * step, evaluated a block of steps at a
    time.

    Trajectory.sample of one time costs ~0.3 ms, nearly all of it the fixed per-call overhead
    of scipy's spline evaluation (12 calls); a block of 50 times costs about the same as one, so
    a controller that samples every step pays ~50x less through here. Times are integer
    nanoseconds (node stamps): a block's times are computed exactly as `t_ns * 1e-9`. A time off
    the grid (or before the block) is sampled on its own.
    """

    def __init__(self, trajectory: Trajectory, phase: float, step_ns: int, block: int = 50) -> None:
        if step_ns <= 0 or block < 1:
            raise ValueError(f"need step_ns > 0 and block >= 1, got {step_ns}, {block}")
        self.trajectory, self.phase = trajectory, float(phase)
        self.step_ns, self.block = int(step_ns), int(block)
        self._k0: int | None = None
        self._rows: list[tuple] = []

    def at_ns(self, t_ns: int) -> ReferenceSample:
        k, off = divmod(int(t_ns), self.step_ns)
        if off or t_ns < 0:
            return self.trajectory.sample(t_ns * 1e-9, self.phase)
        if self._k0 is None or not (self._k0 <= k < self._k0 + self.block):
            times = (k + np.arange(self.block, dtype=np.int64)) * self.step_ns * 1e-9
            ref = self.trajectory.sample(times, self.phase)
            cols = [getattr(ref, f).tolist() for f in _SAMPLE_FIELDS]
            self._rows = list(zip(*cols))
            self._k0 = k
        return ReferenceSample(*self._rows[k - self._k0])


def seeded_phases(n_robots: int, seed: int | np.random.Generator, min_gap: float = 5.0,
                  max_gap: float = 10.0, lap_time: float = DEFAULT_LAP_TIME) -> np.ndarray:
    """Start phases (spline time, s) for n robots; robot 0 at 0, gaps U(min_gap, max_gap).

    Seed (docs/model.md 6): robots start at seeded offsets of 5 to 10 s between robots.
    Requires (n - 1) max_gap + min_gap <= lap_time so the last robot cannot lap
    around onto the first (the closing gap is then at least min_gap too).
    """
    if n_robots < 1:
        raise ValueError(f"n_robots must be >= 1, got {n_robots}")
    if not (0.0 < min_gap <= max_gap):
        raise ValueError(f"need 0 < min_gap <= max_gap, got {min_gap}, {max_gap}")
    if (n_robots - 1) * max_gap + min_gap > lap_time:
        raise ValueError(f"{n_robots} robots with gaps up to {max_gap} s do not fit a {lap_time} s lap")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    gaps = rng.uniform(min_gap, max_gap, size=n_robots - 1)
    return np.concatenate([[0.0], np.cumsum(gaps)])
