"""Pure closed-loop simulation of one robot: trajectory + Lyapunov controller + slip predictor
+ terramechanics vehicle + noisy sensors (no ROS). Used by tests, benchmarks and analysis.

Per control period (default 0.01 s), at t_k = k * control_dt:

1. the sensors measure the true state (GPS x, y, v_x, v_y; IMU yaw, gyro; encoders);
2. the predictor is asked for slip at the feedforward wheel speeds of (v_d, omega_d) and the
   *measured* position (the robot only knows where GPS puts it; docs/model.md section 8b for why feedforward);
3. seed eq. 8-9 gives (v, omega) from the measured pose (x, y from GPS, theta from IMU yaw);
4. wheel speeds and seed eq. 19 compensation give the sprocket commands, held for one period.
Steps 2-4 are control_law.compute_wheel_command, the same call the controller node makes.
simulate_fleet runs several independent robots side by side in one VehicleBatch (faster);
simulate_closed_loop is the one-robot case and gives bit-identical results.

Recorded per step: time, true pose, reference, true tracking errors (e_xy, |e_theta|), lap,
patch under the true centre, commands, predictions, and the slip measured from the noisy
sensors by seed eq. 11-16 (the estimator's training samples) plus the same from the
noise-free state (ground truth for regression scores).

Also here: the simulator's exact steady-state slip for given wheel speeds and friction, and an
interpolated table of it, which serve as the perfect-slip oracle in tests and analysis.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.interpolate import RectBivariateSpline

from slip_controller.control_law import compute_wheel_command
from slip_controller.lyapunov import ControllerGains, wheel_speeds, wrap_angle
from slip_controller.predictors import SlipPredictor
from slip_controller.trajectory import ReferenceSample, Trajectory

DEFAULT_CONTROL_DT = 0.01  # s (seed / Locosim closed loop)


@dataclass
class ClosedLoopResult:
    """Arrays of length N (one entry per control step, sampled before the command is applied)."""

    t: np.ndarray
    x: np.ndarray            # true pose
    y: np.ndarray
    theta: np.ndarray
    x_ref: np.ndarray        # reference
    y_ref: np.ndarray
    theta_ref: np.ndarray
    v_ref: np.ndarray
    omega_ref: np.ndarray
    e_xy: np.ndarray         # |true position - reference| (m)
    e_theta: np.ndarray      # |wrap(true heading - reference)| (rad)
    lap: np.ndarray          # 1-based lap of the reference
    patch: np.ndarray        # patch under the true centre
    meas_patch: np.ndarray   # patch under the measured (GPS) position, what the robot uses
    cmd_wheel_l: np.ndarray  # sprocket commands sent (rad/s)
    cmd_wheel_r: np.ndarray
    ff_wheel_l: np.ndarray   # feedforward wheel speeds of (v_d, omega_d) (rad/s)
    ff_wheel_r: np.ndarray
    pred_beta_l: np.ndarray  # predictor output
    pred_beta_r: np.ndarray
    pred_alpha: np.ndarray
    pred_alpha_dot: np.ndarray
    meas_x: np.ndarray       # measured position (GPS), where the robot believes it is
    meas_y: np.ndarray
    meas_wheel_l: np.ndarray  # encoders (rad/s)
    meas_wheel_r: np.ndarray
    beta_l: np.ndarray       # slip from the noisy sensors, seed eq. 11-16
    beta_r: np.ndarray
    alpha: np.ndarray
    true_beta_l: np.ndarray  # slip from the noise-free state, same equations
    true_beta_r: np.ndarray
    true_alpha: np.ndarray
    control_dt: float
    phase: float

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def training_samples(self) -> dict[str, np.ndarray]:
        """Measured samples as the estimator sees them: wheel_l, wheel_r, beta_l, beta_r, alpha,
        x, y (GPS), patch (from the GPS position), t."""
        return {"t": self.t, "wheel_l": self.meas_wheel_l, "wheel_r": self.meas_wheel_r,
                "beta_l": self.beta_l, "beta_r": self.beta_r, "alpha": self.alpha,
                "x": self.meas_x, "y": self.meas_y, "patch": self.meas_patch}


def simulate_closed_loop(trajectory: Trajectory, predictor: SlipPredictor, duration: float, *,
                         phase: float = 0.0, gains: ControllerGains | None = None,
                         control_dt: float = DEFAULT_CONTROL_DT, terrain: Any = None,
                         params: Any = None, noise: Any = None, seed: int = 0,
                         initial_offset: Sequence[float] = (0.0, 0.0, 0.0),
                         physics_dt: float | None = None) -> ClosedLoopResult:
    """Run one robot in closed loop for ``duration`` s (use trajectory.time_for_laps(n) for n laps).

    terrain: slip_sim TerrainMap or friction field (default: the seed's map); params: VehicleParams (default MAXXII);
    noise: slip_sim SensorNoise (default: seed Table I); seed: sensor noise seed;
    initial_offset: (dx, dy, dtheta) of the start pose from the reference start (at rest);
    physics_dt: vehicle step (default: the vehicle's default, sub-stepped within a period).
    """
    return simulate_fleet(trajectory, [predictor], duration, phases=[phase], gains=gains,
                          control_dt=control_dt, terrain=terrain, params=params, noise=noise,
                          seeds=[seed], initial_offsets=[initial_offset], physics_dt=physics_dt)[0]


def simulate_fleet(trajectory: Trajectory, predictors: Sequence[SlipPredictor], duration: float, *,
                   phases: Sequence[float] | None = None, gains: ControllerGains | None = None,
                   control_dt: float = DEFAULT_CONTROL_DT, terrain: Any = None, params: Any = None,
                   noise: Any = None, seeds: Sequence[int] | None = None,
                   initial_offsets: Sequence[Sequence[float]] | None = None,
                   physics_dt: float | None = None, hooks: Any = None) -> list[ClosedLoopResult]:
    """Independent robots (one predictor each) run side by side for speed: the vehicles share
    one slip_sim VehicleBatch, which steps them as arrays; nothing else is shared (own phase,
    own sensor seed, own controller). Robot i's result equals simulate_closed_loop with the
    same arguments. phases default 0; seeds default 0, 1, 2, ...; offsets default none.

    terrain may also be a smooth friction field (slip_domain.friction_field); the ``patch`` records
    are then -1. hooks (optional) is an object with ``before_control(k, t, batch, measurements,
    references)`` (called at step k after the sensors, before any controller: oracles read the
    true state there) and ``after_control(k, t, measurements, cmd_l, cmd_r)`` (after every
    command of step k, before the vehicles move: online learning files samples and swaps models
    there, so a new model acts from step k + 1, as in the ROS fleet). Either may be missing.
    """
    from slip_domain.slip import slip_from_measurements
    from slip_domain.terrain import TerrainMap
    from slip_sim.sensors import SensorModel, SensorNoise
    from slip_sim.vehicle import VehicleBatch, VehicleParams

    n_rob = len(predictors)
    if n_rob < 1:
        raise ValueError("need at least one predictor")
    phases = [0.0] * n_rob if phases is None else [float(p) for p in phases]
    seeds = list(range(n_rob)) if seeds is None else list(seeds)
    offsets = [(0.0, 0.0, 0.0)] * n_rob if initial_offsets is None else list(initial_offsets)
    if not (len(phases) == len(seeds) == len(offsets) == n_rob):
        raise ValueError("phases, seeds and initial_offsets need one entry per predictor")
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be positive, got {duration}")
    if not (np.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"control_dt must be positive, got {control_dt}")
    for off in offsets:
        if len(off) != 3 or not np.all(np.isfinite(off)):
            raise ValueError(f"initial offset must be 3 finite numbers, got {off}")
    gains = gains if gains is not None else ControllerGains()
    terrain = terrain if terrain is not None else TerrainMap.seed_default()
    params = params if params is not None else VehicleParams()
    noise = noise if noise is not None else SensorNoise()
    B, r = params.track_spacing, params.sprocket_radius

    n = int(round(duration / control_dt))
    t = np.arange(n) * control_dt
    refs = [trajectory.sample(t, ph) for ph in phases]  # whole references at once (vectorised)
    ffs = [wheel_speeds(ref.v, ref.omega, B, r) for ref in refs]

    batch = VehicleBatch(n_rob, params, terrain, **({} if physics_dt is None else {"dt": physics_dt}))
    batch.set_state(x=[float(ref.x[0]) + off[0] for ref, off in zip(refs, offsets)],
                    y=[float(ref.y[0]) + off[1] for ref, off in zip(refs, offsets)],
                    theta=[float(ref.theta[0]) + off[2] for ref, off in zip(refs, offsets)])
    sensors = [SensorModel(noise, sd) for sd in seeds]

    true_names = ("x", "y", "theta", "u", "v", "omega", "wheel_l", "wheel_r")
    meas_names = ("wheel_l", "wheel_r", "x", "y", "vx", "vy", "yaw", "yaw_rate")
    other_names = ("cmd_wheel_l", "cmd_wheel_r", "pred_beta_l", "pred_beta_r", "pred_alpha",
                   "pred_alpha_dot")
    true_rec = np.empty((len(true_names), n_rob, n))
    meas_rec = np.empty((len(meas_names), n_rob, n))
    other_rec = np.empty((len(other_names), n_rob, n))
    cmd_l = np.empty(n_rob)
    cmd_r = np.empty(n_rob)
    before = getattr(hooks, "before_control", None)
    after = getattr(hooks, "after_control", None)
    for k in range(n):
        for j, name in enumerate(true_names):
            true_rec[j, :, k] = getattr(batch, name)
        tk = float(t[k])
        # each robot draws from its own generator, so measuring all robots first changes nothing
        meas_k = [sensors[i].measure(batch.state(i), tk) for i in range(n_rob)]
        refs_k = [ReferenceSample(float(ref.x[k]), float(ref.y[k]), float(ref.theta[k]),
                                  float(ref.v[k]), float(ref.omega[k]), float(ref.v_dot[k]),
                                  float(ref.omega_dot[k]), int(ref.lap[k]), float(ref.s[k]))
                  for ref in refs]
        if before is not None:
            before(k, tk, batch, meas_k, refs_k)
        for i in range(n_rob):
            m, ref_k = meas_k[i], refs_k[i]
            meas_rec[:, i, k] = (m.wheel_l, m.wheel_r, m.x, m.y, m.vx, m.vy, m.yaw, m.yaw_rate)
            # same law as the controller node: predictor at the feedforward, seed eq. 8-9 on the
            # measured pose (GPS x, y; IMU yaw), wheel speeds and seed eq. 19 compensation
            cmd = compute_wheel_command(m.x, m.y, m.yaw, ref_k, predictors[i], gains, B, r)
            pred = cmd.prediction
            cmd_l[i], cmd_r[i] = cmd.wheel_l, cmd.wheel_r
            other_rec[:, i, k] = (cmd_l[i], cmd_r[i], pred.beta_l, pred.beta_r, pred.alpha, pred.alpha_dot)
        if after is not None:
            after(k, tk, meas_k, cmd_l.copy(), cmd_r.copy())
        batch.step(cmd_l, cmd_r, control_dt)

    results = []
    for i in range(n_rob):
        tr_ = dict(zip(true_names, true_rec[:, i]))
        me = dict(zip(meas_names, meas_rec[:, i]))
        ot = dict(zip(other_names, other_rec[:, i]))
        ref = refs[i]
        # seed eq. 11-16 from the noisy sensors (training samples) and from the true state
        bl, br, al = slip_from_measurements(me["wheel_l"], me["wheel_r"], me["vx"], me["vy"], me["yaw"],
                                            me["yaw_rate"], B, r)
        c, s = np.cos(tr_["theta"]), np.sin(tr_["theta"])
        vx, vy = tr_["u"] * c - tr_["v"] * s, tr_["u"] * s + tr_["v"] * c
        tbl, tbr, tal = slip_from_measurements(tr_["wheel_l"], tr_["wheel_r"], vx, vy, tr_["theta"],
                                               tr_["omega"], B, r)
        results.append(ClosedLoopResult(
            t=t.copy(), x=tr_["x"], y=tr_["y"], theta=tr_["theta"], x_ref=np.asarray(ref.x),
            y_ref=np.asarray(ref.y), theta_ref=np.asarray(ref.theta), v_ref=np.asarray(ref.v),
            omega_ref=np.asarray(ref.omega),
            e_xy=np.hypot(tr_["x"] - ref.x, tr_["y"] - ref.y),
            e_theta=np.abs(wrap_angle(tr_["theta"] - ref.theta)),
            lap=np.asarray(ref.lap), patch=_patches(terrain, tr_["x"], tr_["y"]),
            meas_patch=_patches(terrain, me["x"], me["y"]),
            ff_wheel_l=np.asarray(ffs[i][0]), ff_wheel_r=np.asarray(ffs[i][1]),
            meas_x=me["x"], meas_y=me["y"], meas_wheel_l=me["wheel_l"], meas_wheel_r=me["wheel_r"],
            beta_l=np.asarray(bl), beta_r=np.asarray(br), alpha=np.asarray(al),
            true_beta_l=np.asarray(tbl), true_beta_r=np.asarray(tbr), true_alpha=np.asarray(tal),
            control_dt=float(control_dt), phase=float(phases[i]), **ot))
    return results


def _patches(terrain: Any, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Patch index under each point; -1 on a friction field, which has no patches."""
    if not callable(getattr(terrain, "patch_index", None)):
        return np.full(np.shape(xs), -1, dtype=int)
    return np.asarray(terrain.patch_index(xs, ys), dtype=int)


def per_lap_mean_errors(result: ClosedLoopResult) -> np.ndarray:
    """(laps, 2): mean e_xy (m) and mean |e_theta| (rad) for laps 1..max(lap) of the run.

    A last lap cut short by the run's duration is included (mean over its samples);
    run for trajectory.time_for_laps(n) to get n complete laps.
    """
    if len(result) == 0:
        raise ValueError("empty result")
    laps = int(result.lap.max())
    out = np.full((laps, 2), np.nan)
    for k in range(1, laps + 1):
        sel = result.lap == k
        if np.any(sel):
            out[k - 1] = (result.e_xy[sel].mean(), result.e_theta[sel].mean())
    return out


# ---------------------------------------------------------------------- steady-state oracle
def steady_state_body_velocity(wheel_l: Any, wheel_r: Any, mu: Any, params: Any = None,
                               tol: float = 1e-10, max_iter: int = 80) -> np.ndarray:
    """Body velocities (N, 3) = (u, v, Omega) at which the contact forces balance
    (docs/model.md section 2 dynamics with zero accelerations) for constant sprocket speeds,
    vectorised over points.

    Solved by pseudo-transient continuation: damped backward-Euler steps whose step length
    grows geometrically, i.e. Newton on a(q) = 0 once close; starts from the slip-free twist.
    """
    from slip_sim.vehicle import TrackContact, VehicleParams, body_acceleration

    p = params if params is not None else VehicleParams()
    wl = np.atleast_1d(np.asarray(wheel_l, dtype=float)).ravel()
    wr = np.atleast_1d(np.asarray(wheel_r, dtype=float)).ravel()
    mu_arr = np.broadcast_to(np.asarray(mu, dtype=float), wl.shape)
    if not (np.all(np.isfinite(wl)) and np.all(np.isfinite(wr)) and np.all(mu_arr > 0)):
        raise ValueError("steady state needs finite wheel speeds and positive friction")
    contact = TrackContact(p)
    B, r = p.track_spacing, p.sprocket_radius
    sl, sr = r * wl, r * wr
    q = np.stack([0.5 * (sl + sr), np.zeros_like(sl), (sr - sl) / B], axis=1)
    scale = np.array([1.0, 1.0, 0.5 * B])
    mu3 = mu_arr.reshape(-1, 1, 1)

    def accel(qq, idx):
        return body_acceleration(p, qq, *contact.forces(qq[:, 0], qq[:, 1], qq[:, 2], sl[idx], sr[idx],
                                                        mu3[idx], jacobian=True))

    active = np.arange(wl.size)
    h = 0.1
    eye = np.eye(3)
    for _ in range(max_iter):
        a, J = accel(q[active], active)
        res = np.linalg.norm(a * scale, axis=1)
        done = res < tol
        active, a, J = active[~done], a[~done], J[~done]
        if active.size == 0:
            break
        # (I/h - J) dq = a  ->  dq = h (I - h J)^-1 a
        dq = h * np.linalg.solve(eye - h * J, a[:, :, None])[:, :, 0]
        q[active] += dq
        h = min(h * 4.0, 1e8)
    else:
        raise ValueError(f"steady state did not converge for {active.size} point(s)")
    return q


def steady_state_slips(wheel_l: Any, wheel_r: Any, mu: Any, params: Any = None) -> np.ndarray:
    """(3, N) steady-state (beta_l, beta_r, alpha) of the simulator (seed eq. 14-16 in the body frame)."""
    from slip_sim.vehicle import VehicleParams

    p = params if params is not None else VehicleParams()
    wl = np.atleast_1d(np.asarray(wheel_l, dtype=float)).ravel()
    wr = np.atleast_1d(np.asarray(wheel_r, dtype=float)).ravel()
    q = steady_state_body_velocity(wl, wr, mu, p)
    u, v, om = q[:, 0], q[:, 1], q[:, 2]
    half = 0.5 * p.track_spacing * om
    return np.vstack([p.sprocket_radius * wl - (u - half), p.sprocket_radius * wr - (u + half),
                      np.arctan2(v, u)])


class SteadyStateSlipTable:
    """Oracle slip_fn(wl, wr, mu) -> (3, N): bicubic interpolation of steady_state_slips on a
    grid of forward speed v and path curvature kappa = omega / v, one table per friction value
    (e.g. the distinct mu of a terrain map).

    (v, kappa) rather than (v, omega): as v -> 0 along a path alpha tends to a finite limit
    set by the curvature, which a (v, omega) grid sees as a discontinuity at the origin.
    The default grid covers forward driving on the seed loop (v 0..0.89 m/s, kappa -1.4..2.4
    1/m, ramp included) with margin; queries outside it are clamped to the grid (the table is
    not meant for reversing or turning on the spot). Unknown mu raises ValueError.
    Along the seed loop at mu = 0.1 it matches the exact solve to ~3e-4 m/s in beta and
    ~1.5e-3 rad in alpha (|alpha| up to 0.22 rad).
    """

    def __init__(self, mus: Sequence[float], params: Any = None,
                 v_grid: np.ndarray | None = None, kappa_grid: np.ndarray | None = None) -> None:
        from slip_sim.vehicle import VehicleParams

        self.params = params if params is not None else VehicleParams()
        self.v_grid = (np.r_[0.005, np.linspace(0.05, 1.1, 16)] if v_grid is None
                       else np.asarray(v_grid, dtype=float))
        self.kappa_grid = (np.linspace(-2.5, 3.0, 34) if kappa_grid is None
                           else np.asarray(kappa_grid, dtype=float))
        if len(mus) == 0:
            raise ValueError("need at least one friction value")
        if self.v_grid.size < 4 or self.kappa_grid.size < 4 or self.v_grid[0] <= 0:
            raise ValueError("grids need >= 4 points each and v_grid must be > 0")
        B, r = self.params.track_spacing, self.params.sprocket_radius
        V, K = np.meshgrid(self.v_grid, self.kappa_grid, indexing="ij")
        wl, wr = wheel_speeds(V.ravel(), (V * K).ravel(), B, r)
        self.mus = tuple(sorted({float(m) for m in mus}))
        slips = steady_state_slips(np.tile(wl, len(self.mus)), np.tile(wr, len(self.mus)),
                                   np.repeat(self.mus, wl.size), self.params)
        slips = slips.reshape(3, len(self.mus), *V.shape)
        self._splines = {mu: [RectBivariateSpline(self.v_grid, self.kappa_grid, slips[j, i])
                              for j in range(3)] for i, mu in enumerate(self.mus)}

    def _table(self, mu: float):
        for m, spl in self._splines.items():
            if abs(m - mu) <= 1e-9 * max(1.0, abs(m)):
                return spl
        raise ValueError(f"no steady-state table for mu = {mu}; have {self.mus}")

    def __call__(self, wheel_l: Any, wheel_r: Any, mu: float) -> np.ndarray:
        spl = self._table(float(mu))
        wl = np.atleast_1d(np.asarray(wheel_l, dtype=float))
        wr = np.atleast_1d(np.asarray(wheel_r, dtype=float))
        B, r = self.params.track_spacing, self.params.sprocket_radius
        v = np.clip(0.5 * r * (wl + wr), self.v_grid[0], self.v_grid[-1])
        kappa = np.clip(r * (wr - wl) / B / v, self.kappa_grid[0], self.kappa_grid[-1])
        return np.vstack([s.ev(v, kappa) for s in spl])
