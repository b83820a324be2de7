"""Skid-steered tracked vehicle on firm ground (Wong's general theory; docs/model.md section 2).

Each track's contact patch is split into ``n_long x n_lat`` elements at body coordinates
(x_e, y_e) (REP-103 body frame: x forward, y left; left track at y = +B/2). A track whose
sprocket turns at ``wheel`` rad/s runs at ``V = r * wheel`` relative to the body.

Per element (vectorised over elements and over a batch of vehicles, no Python loop):

- slip velocity against the ground  ``vj = (u - Omega*y_e - V,  v + Omega*x_e)``
- the element entered the contact at the leading edge ``x_in = sign(V) * l/2`` (front when
  driving forward, rear when the track runs backwards) and has been in contact for
  ``t_c = |x_in - x_e| / |V|``
- shear displacement accumulated along that path
  ``j = t_c * |(u - Omega*y_e - V,  v + Omega*(x_in + x_e)/2)|``
- Janosi-Hanamoto shear stress ``tau = sigma * mu * (1 - exp(-j/K))``
- force ``dF = -tau * dA * vj / sqrt(|vj|^2 + slip_eps^2)``

Regularisations (both documented in ``VehicleParams``):

- ``|V|`` in ``t_c`` is replaced by ``sqrt(V^2 + track_speed_eps^2)``. A sprocket at rest then
  gives a huge but finite contact time, i.e. a fully developed shear as soon as the element
  slips, yet exactly zero stress when nothing slips: a vehicle at rest with zero command has
  zero force and stays at rest exactly.
- ``vj/|vj|`` is replaced by ``vj/sqrt(|vj|^2 + slip_eps^2)`` so the direction is defined (0)
  where an element does not slip; no NaN anywhere.

Rigid-body dynamics in the body frame:
``m (du/dt - Omega v) = F_x``, ``m (dv/dt + Omega u) = F_y``, ``I_z dOmega/dt = M_z``,
``dx/dt = u cos(theta) - v sin(theta)``, ``dy/dt = u sin(theta) + v cos(theta)``, ``dtheta/dt = Omega``.

Integration (chosen by evidence, see ``bench/bench_physics.py`` and ``test/test_vehicle.py``):
the contact forces are Coulomb-like (the shear saturates after a slip displacement of K = 1 mm,
i.e. within ~1e-3 m/s of zero slip when driving straight or braking). Forward Euler at
dt = 0.01 s is fine in turns but chatters around zero slip: driving straight its slips swing
by +-0.006 m/s, and a vehicle coasting to a stop with locked tracks keeps sliding back and forth
(4 mm of drift per 5 s); at dt = 0.005 s it locks into a wrong straight-line slip of 0.002 m/s.
The default integrator is therefore backward Euler on the body velocities (u, v, Omega),
solved per step by a damped Newton iteration with the analytic force Jacobian (about 1.2
iterations per step), followed by a midpoint pose update. It does not chatter (coasting drift
3e-11 m per 5 s), and steady-state slips agree to ~1e-6 relative between dt = 0.02, 0.01,
0.005 and 0.0005 s (wheels (3, 7) and (-2, 9) rad/s on mu = 0.1), so dt = 0.01 s, one step
per 0.01 s control period, is the default. ``integrator="euler"`` keeps forward Euler for
comparison.

Array layout: element arrays have shape (N, 2, M) for N vehicles, 2 tracks (0 = left,
1 = right) and M = n_long * n_lat elements per track.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, NamedTuple

import numpy as np

from slip_domain.geometry import SPROCKET_RADIUS, TRACK_SPACING
from slip_domain.terrain import TerrainMap

__all__ = [
    "VehicleParams", "VehicleState", "TrackContact", "VehicleBatch", "TrackedVehicle",
    "DEFAULT_DT", "DEFAULT_MU", "wheel_speeds_for", "body_acceleration",
]

DEFAULT_DT = 0.01  # s; backward-Euler physics step, see module docstring
DEFAULT_MU = 0.1  # friction used when no terrain is given (docs/model.md section 1)


@dataclass(frozen=True)
class VehicleParams:
    """Robodyne MAXXII as modelled in Locosim (docs/model.md section 1). SI units."""

    mass: float = 61.05  # kg
    inertia_z: float = 4.5  # kg m^2
    track_spacing: float = TRACK_SPACING  # B, m, centre to centre
    sprocket_radius: float = SPROCKET_RADIUS  # r, m
    contact_length: float = 0.5  # l, m
    track_width: float = 0.1  # b, m
    n_long: int = 60  # elements along x per track
    n_lat: int = 6  # elements across per track
    shear_modulus: float = 0.001  # K, m
    gravity: float = 9.81  # m/s^2
    motor_time_constant: float = 0.0  # s; 0 = ideal motors, else first-order lag to command
    slip_eps: float = 1e-4  # m/s; smooths vj/|vj| to vj/sqrt(|vj|^2+eps^2)
    track_speed_eps: float = 1e-4  # m/s; |V| -> sqrt(V^2+eps^2) in the contact time

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"VehicleParams.{f.name} must be a finite number, got {val!r}")
        positive = ("mass", "inertia_z", "track_spacing", "sprocket_radius", "contact_length",
                    "track_width", "shear_modulus", "gravity", "slip_eps", "track_speed_eps")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)}")
        if self.motor_time_constant < 0:
            raise ValueError(f"motor_time_constant must be >= 0, got {self.motor_time_constant}")
        for name in ("n_long", "n_lat"):
            val = getattr(self, name)
            if int(val) != val or val < 1:
                raise ValueError(f"VehicleParams.{name} must be a positive integer, got {val}")

    @property
    def normal_stress(self) -> float:
        """Uniform normal stress sigma = m g / (2 l b) (Pa)."""
        return self.mass * self.gravity / (2.0 * self.contact_length * self.track_width)

    @property
    def num_elements(self) -> int:
        return 2 * int(self.n_long) * int(self.n_lat)


@dataclass
class VehicleState:
    """World pose (theta may be unwrapped), body-frame velocity and sprocket speeds."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    u: float = 0.0  # body x (forward) velocity, m/s
    v: float = 0.0  # body y (left) velocity, m/s
    omega: float = 0.0  # yaw rate, rad/s
    wheel_l: float = 0.0  # left sprocket speed, rad/s
    wheel_r: float = 0.0  # right sprocket speed, rad/s

    @property
    def vx(self) -> float:
        """World-frame velocity x component."""
        return self.u * math.cos(self.theta) - self.v * math.sin(self.theta)

    @property
    def vy(self) -> float:
        """World-frame velocity y component."""
        return self.u * math.sin(self.theta) + self.v * math.cos(self.theta)

    def copy(self) -> "VehicleState":
        return replace(self)


_STATE_FIELDS = ("x", "y", "theta", "u", "v", "omega", "wheel_l", "wheel_r")


def wheel_speeds_for(v: Any, omega: Any, params: VehicleParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle wheel commands qdot_L = (v - omega B/2)/r, qdot_R = (v + omega B/2)/r (seed eq. 19 input)."""
    p = params or VehicleParams()
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    half = 0.5 * p.track_spacing
    return (v - omega * half) / p.sprocket_radius, (v + omega * half) / p.sprocket_radius


class TrackContact:
    """Contact-element geometry and the vectorised force model of both tracks."""

    def __init__(self, params: VehicleParams | None = None) -> None:
        p = params or VehicleParams()
        self.params = p
        nl, nw = int(p.n_long), int(p.n_lat)
        half_l = 0.5 * p.contact_length
        xs = -half_l + (np.arange(nl) + 0.5) * p.contact_length / nl
        offs = -0.5 * p.track_width + (np.arange(nw) + 0.5) * p.track_width / nw
        xe = np.repeat(xs, nw)  # (M,), long-major
        off = np.tile(offs, nl)
        half_b = 0.5 * p.track_spacing
        # shape (2, M): side 0 = left track (y = +B/2), side 1 = right track (y = -B/2)
        self.x_e = np.stack([xe, xe])
        self.y_e = np.stack([half_b + off, -half_b + off])
        self.dA = (p.contact_length / nl) * (p.track_width / nw)
        self.sigma = p.normal_stress
        # entry-edge geometry: d = distance from the entry edge, xm = mean x along the path;
        # forward running (V >= 0) enters at the front x = l/2, reverse at the rear x = -l/2
        self._d_fwd = half_l - self.x_e
        self._d_rev = half_l + self.x_e
        self._xm_fwd = 0.5 * (half_l + self.x_e)
        self._xm_rev = 0.5 * (self.x_e - half_l)
        self._quarter_l = 0.25 * p.contact_length  # xm = x_e/2 +- l/4
        # per-track moment weights [1, x, y, x^2, y^2, x*y], shape (2, M, 6)
        X, Y = self.x_e, self.y_e
        self.footprint_radius = float(np.max(np.hypot(X, Y)))  # farthest element centre
        self._W = np.stack([np.ones_like(X), X, Y, X * X, Y * Y, X * Y], axis=-1)
        self._W_track = [np.ascontiguousarray(self._W[t]) for t in range(2)]

    def _moments(self, arrays: np.ndarray, w: int) -> np.ndarray:
        """Per-track sums of each of arrays (K, N, 2, M) times the first w moment weights:
        (K, N, 2, w). One matrix product per vehicle and track: a batched matmul over (K, N, 2)
        cost several times more for the single vehicle of a simulator node."""
        k, n, _, m = arrays.shape
        out = np.empty((k, n, 2, w))
        for i in range(n):       # per vehicle, so a vehicle's result does not depend on the batch
            for t in (0, 1):
                out[:, i, t, :] = arrays[:, i, t, :] @ self._W_track[t][:, :w]
        return out

    @property
    def num_elements(self) -> int:
        return int(self.x_e.size)

    def element_world_positions(self, x: Any, y: Any, theta: Any) -> tuple[np.ndarray, np.ndarray]:
        """World (X, Y) of every element, shape (N, 2, M) for poses of shape (N,)."""
        x = np.asarray(x, dtype=float).reshape(-1, 1, 1)
        y = np.asarray(y, dtype=float).reshape(-1, 1, 1)
        th = np.asarray(theta, dtype=float).reshape(-1, 1, 1)
        c, s = np.cos(th), np.sin(th)
        return x + c * self.x_e - s * self.y_e, y + s * self.x_e + c * self.y_e

    def track_inputs(self, speed_l: Any, speed_r: Any, mu: Any, n: int | None = None) -> "TrackInputs":
        """What the forces need from the track speeds (N,) and the friction alone: fixed while a
        backward-Euler step iterates on the body velocities, so computed once per step."""
        p = self.params
        if n is None:
            n = max(np.size(speed_l), np.size(speed_r))
        V = np.empty((n, 2, 1))
        V[:, 0, 0] = speed_l
        V[:, 1, 0] = speed_r
        fwd = V >= 0.0
        # t_c / K with |V| regularised: finite (huge) when a sprocket is at rest
        tcK = np.where(fwd, self._d_fwd, self._d_rev) / (np.sqrt(V * V + p.track_speed_eps ** 2)
                                                         * p.shear_modulus)
        c_t = np.where(fwd, self._quarter_l, -self._quarter_l)  # (N, 2, 1): xm = xe/2 + c_t
        tmax = (self.sigma * self.dA) * np.asarray(mu, dtype=float)
        return TrackInputs(V, tcK, -tcK, c_t, tmax)

    def forces(self, u: Any, v: Any, omega: Any, speed_l: Any, speed_r: Any, mu: Any,
               jacobian: bool = False):
        """Total contact force and moment on the body (docs/model.md section 2).

        Args:
            u, v, omega: body velocities, shape (N,) (scalars give N = 1).
            speed_l, speed_r: track speeds V = r * wheel (m/s), shape (N,).
            mu: friction, scalar or broadcastable to (N, 2, M) (per element).
            jacobian: also return d(Fx, Fy, Mz)/d(u, v, omega), shape (N, 3, 3).

        Returns:
            (Fx, Fy, Mz), each shape (N,), and the Jacobian if requested.
        """
        n = np.size(u)
        return self.forces_at(self.track_inputs(speed_l, speed_r, mu, n), u, v, omega, jacobian)

    def forces_at(self, ti: "TrackInputs", u: Any, v: Any, omega: Any, jacobian: bool = False):
        """``forces`` for track inputs computed beforehand (``track_inputs``)."""
        p = self.params
        u = np.asarray(u, dtype=float).reshape(-1, 1, 1)
        n = u.shape[0]
        v = np.asarray(v, dtype=float).reshape(-1, 1, 1)
        om = np.asarray(omega, dtype=float).reshape(-1, 1, 1)
        xe, ye = self.x_e, self.y_e
        vjx = (u - ti.V) - om * ye  # slip velocity x; also the shear-path velocity x
        vjy = v + om * xe  # slip velocity y
        wy = (v + om * ti.c_t) + (0.5 * om) * xe  # shear-path mean velocity y
        vjx2 = vjx * vjx
        wn = np.sqrt(vjx2 + wy * wy)
        ex = np.exp(ti.neg_tcK * wn)
        tmax = ti.tmax
        tau = tmax * (1.0 - ex)  # element shear force (N), Janosi-Hanamoto
        s = np.sqrt(vjx2 + vjy * vjy + p.slip_eps ** 2)
        ts = tau / s
        neg_ts = -ts
        # the element forces go straight into the block the moments are taken of (no stack copy)
        k = 8 if jacobian else 2
        arrays = np.empty((k,) + vjx.shape)
        fx, fy = arrays[0], arrays[1]
        np.multiply(neg_ts, vjx, out=fx)
        np.multiply(neg_ts, vjy, out=fy)
        if not jacobian:
            S = self._moments(arrays, 3)  # (2, N, 2, 3)
            S = S.sum(axis=2)
            return S[0, :, 0], S[1, :, 0], S[1, :, 1] - S[0, :, 2]

        nx = vjx / s
        ny = vjy / s
        g = (tmax * ex) * ti.tcK / np.maximum(wn, 1e-30)  # d tau / d|w| / |w|
        gx = g * vjx
        gy = g * wy
        P = ts - ts * nx * nx  # tau * dnx/du
        Q = np.multiply(neg_ts * nx, ny, out=arrays[5])  # tau * dnx/dv = tau * dny/du
        np.subtract(ts, ts * ny * ny, out=arrays[7])  # R = tau * dny/dv
        np.negative(gx * nx + P, out=arrays[2])   # dfx/du
        np.negative(gx * ny + Q, out=arrays[3])   # dfy/du
        np.multiply(gy, nx, out=arrays[4])        # A
        np.multiply(gy, ny, out=arrays[6])        # B
        # the forces as the branch above takes them (the same products, so the same rounding):
        # _solve_implicit takes a trial's residual from either branch and must get the same one
        F = self._moments(arrays[:2], 3).sum(axis=2)
        S = self._moments(arrays[2:], 6)
        # S: per-track moments (6, N, 2, 6) of dfx/du, dfy/du, A, Q, B, R
        # whole-vehicle moments T = sum over the tracks; sum(f*xm) = sum(f*xe)/2 + sum_t c_t *
        # sum_t(f), the same with extra weights xe, ye
        if n == 1:   # a simulator node's vehicle: the same sums in plain floats (same rounding)
            per_track = S[:, 0].tolist()
            c0, c1 = ti.c_t[0, :, 0].tolist()
            T = [[a + b for a, b in zip(*tracks)] for tracks in per_track]
            cm = [[a * c0 + b * c1 for a, b in zip(*tracks)] for tracks in per_track]
            J = np.array(_contact_jacobian(lambda i, w: T[i][w],
                                           lambda i, w: 0.5 * T[i][_TIMES_X[w]] + cm[i][w])).reshape(1, 3, 3)
        else:
            ct = ti.c_t[:, :, 0]  # (N, 2)
            T = S.sum(axis=2)  # (6, N, 6)
            cm = (S * ct[None, :, :, None]).sum(axis=2)  # (6, N, 6)
            rows = _contact_jacobian(lambda i, w: T[i, :, w],
                                     lambda i, w: 0.5 * T[i, :, _TIMES_X[w]] + cm[i, :, w])
            J = np.empty((n, 3, 3))
            for r, row in enumerate(rows):
                for k, entry in enumerate(row):
                    J[:, r, k] = entry
        return F[0, :, 0], F[1, :, 0], F[1, :, 1] - F[0, :, 2], J


# moment weight index of x * weight w, for w in (1, x, y): x, x^2, x*y (TrackContact._W)
_TIMES_X = (1, 3, 5)


def _contact_jacobian(t: Callable[[int, int], Any], xm: Callable[[int, int], Any]) -> tuple:
    """d(Fx, Fy, Mz)/d(u, v, omega) as three rows, from the whole-vehicle moments: t(i, w) is the
    sum over the elements of array i (TrackContact.forces_at: dfx/du, dfy/du, A, Q, B, R) times
    weight w (1, x, y, x^2, y^2, xy), xm(i, w) the same times the shear path's mean x.
    One formula for the batch's arrays and a single vehicle's floats."""
    XU, YU, A, Q, B, R = range(6)
    ONE, X, Y, XX, YY, XY = range(6)
    return ((t(XU, ONE), -(t(A, ONE) + t(Q, ONE)), -t(XU, Y) - xm(A, ONE) - t(Q, X)),
            (t(YU, ONE), -(t(B, ONE) + t(R, ONE)), -t(YU, Y) - xm(B, ONE) - t(R, X)),
            (t(YU, X) - t(XU, Y), -(t(B, X) + t(R, X)) + (t(A, Y) + t(Q, Y)),
             (-t(YU, XY) - xm(B, X) - t(R, XX) + t(XU, YY) + xm(A, Y) + t(Q, XY))))


def _scaled_norm(g: list[float], omega_scale: float) -> float:
    """_row_norms of one residual times (1, 1, omega_scale), in floats with the same rounding."""
    g2 = g[2] * omega_scale
    return math.sqrt(g[0] * g[0] + g[1] * g[1] + g2 * g2)


def _row_norms(x: np.ndarray) -> np.ndarray:
    """np.linalg.norm(x, axis=1) for real x, without its generic-input overhead (same arithmetic)."""
    return np.sqrt(np.add.reduce(x * x, axis=1))


class TrackInputs(NamedTuple):
    """TrackContact.track_inputs: the per-step part of the force model (N vehicles)."""

    V: np.ndarray          # track speeds (N, 2, 1)
    tcK: np.ndarray        # contact time over K per element (N, 2, M)
    neg_tcK: np.ndarray    # -tcK
    c_t: np.ndarray        # mean-x offset of the shear path, +-l/4 (N, 2, 1)
    tmax: np.ndarray       # sigma dA mu: scalar or per vehicle / element

    def subset(self, sel: Any) -> "TrackInputs":
        """The inputs of some of the vehicles (an index array or a slice)."""
        tmax = self.tmax if np.ndim(self.tmax) == 0 else self.tmax[sel]
        return TrackInputs(self.V[sel], self.tcK[sel], self.neg_tcK[sel], self.c_t[sel], tmax)


def body_acceleration(params: VehicleParams, q: np.ndarray, Fx: np.ndarray, Fy: np.ndarray,
                      Mz: np.ndarray, J: np.ndarray | None = None, overwrite_jacobian: bool = False):
    """Rigid-body accelerations (du, dv, dOmega)/dt (N, 3) of q = (u, v, Omega) under the contact
    forces (docs/model.md 2: m (du/dt - Omega v) = F_x, m (dv/dt + Omega u) = F_y, I_z dOmega/dt = M_z);
    with the force Jacobian J (N, 3, 3) w.r.t. q, also the Jacobian of the accelerations (computed
    in J itself when overwrite_jacobian, e.g. for a J just returned by TrackContact.forces)."""
    if q.shape[0] == 1:   # one vehicle (a simulator node): the same arithmetic in plain floats
        return _body_acceleration_of_one(params, q, Fx, Fy, Mz, J, overwrite_jacobian)
    u, v, om = q[:, 0], q[:, 1], q[:, 2]
    a = np.empty((q.shape[0], 3))
    a[:, 0] = Fx / params.mass + om * v
    a[:, 1] = Fy / params.mass - om * u
    a[:, 2] = Mz / params.inertia_z
    if J is None:
        return a
    if not overwrite_jacobian:
        J = J.copy()
    J[:, 0:2, :] /= params.mass
    J[:, 2, :] /= params.inertia_z
    J[:, 0, 1] += om
    J[:, 0, 2] += v
    J[:, 1, 0] -= om
    J[:, 1, 2] -= u
    return a, J


def _body_acceleration_of_one(params: VehicleParams, q: np.ndarray, Fx: np.ndarray, Fy: np.ndarray,
                              Mz: np.ndarray, J: np.ndarray | None, overwrite_jacobian: bool):
    """body_acceleration for N = 1, operation for operation (so bit for bit the same)."""
    (u, v, om), = q.tolist()
    m, iz = params.mass, params.inertia_z
    a = np.array([[float(Fx[0]) / m + om * v, float(Fy[0]) / m - om * u, float(Mz[0]) / iz]])
    if J is None:
        return a
    (dx, dy, dm), = J.tolist()
    dx = [e / m for e in dx]
    dy = [e / m for e in dy]
    dm = [e / iz for e in dm]
    dx[1] += om
    dx[2] += v
    dy[0] -= om
    dy[2] -= u
    out = J if overwrite_jacobian else np.empty_like(J)
    out[0] = (dx, dy, dm)
    return a, out


class VehicleBatch:
    """N independent vehicles integrated together as arrays (same params, same terrain).

    State arrays (shape (N,)): x, y, theta, u, v, omega, wheel_l, wheel_r.
    """

    NEWTON_TOL = 1e-10  # m/s (omega scaled by B/2): residual of the backward-Euler equations
    NEWTON_MAX_ITER = 60
    # residual (m/s) above which a Newton trial point is evaluated with its Jacobian: from this
    # close the next iterate has nearly always converged (quadratic convergence; _solve_implicit)
    JACOBIAN_TRIAL_ABOVE = 1e-5
    LINE_SEARCH_MAX = 30

    def __init__(self, n: int, params: VehicleParams | None = None,
                 terrain: TerrainMap | float | None = None, dt: float = DEFAULT_DT,
                 integrator: str = "implicit") -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"batch size must be a positive integer, got {n}")
        self.params = params or VehicleParams()
        self.contact = TrackContact(self.params)
        self.dt = float(dt)
        if not math.isfinite(self.dt) or self.dt <= 0.0:
            raise ValueError(f"dt must be a positive finite number, got {dt}")
        if integrator not in ("implicit", "euler"):
            raise ValueError(f"integrator must be 'implicit' or 'euler', got {integrator!r}")
        self.integrator = integrator
        self.set_terrain(terrain)
        self.n = int(n)
        for name in _STATE_FIELDS:
            setattr(self, name, np.zeros(self.n))
        self.time = 0.0
        self.newton_iterations = 0  # total Newton iterations taken (diagnostics / benchmark)
        self.physics_steps = 0

    # ------------------------------------------------------------------ setup
    def set_terrain(self, terrain: TerrainMap | Any | float | None) -> None:
        """Terrain map, a smooth friction field (slip_domain.friction_field: anything with
        ``friction_at(xs, ys)`` and ``is_uniform``), a uniform friction value, or None (mu = 0.1)."""
        if terrain is None:
            terrain = DEFAULT_MU
        if isinstance(terrain, TerrainMap):
            self.terrain = terrain
            self._uniform_mu = float(terrain.friction.flat[0]) if terrain.is_uniform else None
        elif callable(getattr(terrain, "friction_at", None)):
            # a field: every element takes mu at its own position (no patch fast path)
            self.terrain = terrain
            self._uniform_mu = float(terrain.friction_at(0.0, 0.0)) if terrain.is_uniform else None
        else:
            mu = float(terrain)
            if not math.isfinite(mu) or mu <= 0.0:
                raise ValueError(f"friction must be a positive finite number, got {terrain!r}")
            self.terrain = None
            self._uniform_mu = mu

    def set_state(self, **arrays: Any) -> None:
        """Set any of the state arrays (broadcast to (N,))."""
        for name, val in arrays.items():
            if name not in _STATE_FIELDS:
                raise ValueError(f"unknown state field {name!r}")
            arr = np.broadcast_to(np.asarray(val, dtype=float), (self.n,)).copy()
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"state field {name} must be finite")
            setattr(self, name, arr)

    def element_friction(self, x: Any = None, y: Any = None, theta: Any = None) -> np.ndarray | float:
        """Friction under every element: scalar (uniform ground) or (N, 2, M).

        Each element takes the friction of the patch it stands on, so a vehicle straddling a
        patch boundary feels both. Poses default to the current state.
        """
        if self._uniform_mu is not None:
            return self._uniform_mu
        if x is None:
            x, y, theta = self.x, self.y, self.theta
        x = np.asarray(x, dtype=float).reshape(-1)
        y = np.asarray(y, dtype=float).reshape(-1)
        if not isinstance(self.terrain, TerrainMap):  # smooth field: per element, no fast path
            X, Y = self.contact.element_world_positions(x, y, theta)
            return self.terrain.friction_at(X, Y)
        # fast path: every element lies within footprint_radius of the centre, so when the
        # square around that circle is inside one patch the whole vehicle is on that patch
        rad = self.contact.footprint_radius
        if x.size == 1:     # one vehicle (a simulator node): the same test in plain floats
            xf, yf = float(x[0]), float(y[0])
            i0 = self.terrain.patch_at(xf - rad, yf - rad)
            if i0 == self.terrain.patch_at(xf + rad, yf + rad):
                return float(self.terrain.friction.flat[i0])
        r0, c0 = self.terrain._row_col(x - rad, y - rad)
        r1, c1 = self.terrain._row_col(x + rad, y + rad)
        if np.all(r0 == r1) and np.all(c0 == c1):
            mu = self.terrain.friction[r0, c0]
            return float(mu[0]) if mu.size == 1 else mu[:, None, None]
        X, Y = self.contact.element_world_positions(x, y, theta)
        return self.terrain.friction_at(X, Y)

    # ------------------------------------------------------------------ dynamics
    def _accel(self, q: np.ndarray, ti: TrackInputs, jacobian: bool):
        """Body accelerations (du, dv, dOmega)/dt for q = (u, v, omega) of shape (N, 3)."""
        out = self.contact.forces_at(ti, q[:, 0], q[:, 1], q[:, 2], jacobian)
        return body_acceleration(self.params, q, *out, overwrite_jacobian=True)

    def _solve_implicit(self, q0: np.ndarray, speed_l, speed_r, mu, h: float) -> np.ndarray:
        """Backward Euler ``q = q0 + h a(q)`` by damped Newton (backtracking on the residual).

        A trial point's forces are evaluated with their Jacobian when the iterate it starts from
        is still far from converging (residual above JACOBIAN_TRIAL_ABOVE): an accepted trial
        then carries the Jacobian of the next iteration, instead of the forces being evaluated
        again at the same point. Near convergence, where the trial usually ends the solve, only
        the forces are evaluated, and the Jacobian follows if another iteration is needed after
        all. Both branches of TrackContact.forces_at give the same forces, so the iterates do not
        depend on which one ran. A typical step costs one force+Jacobian evaluation per
        iteration and one force evaluation (about three iterations per step in the closed loop).
        What depends on the track speeds and the friction alone is computed once per step
        (TrackContact.track_inputs). Vehicles that have converged drop out (index arrays); while
        all are active, slices avoid copies.
        """
        inputs = self.contact.track_inputs(speed_l, speed_r, mu, q0.shape[0])
        if q0.shape[0] == 1:
            return self._solve_implicit_one(q0, inputs, h)
        scale = np.array([1.0, 1.0, 0.5 * self.params.track_spacing])  # omega -> m/s
        eye = np.eye(3)
        everyone = slice(None)

        def compose(outer, inner):
            if isinstance(outer, slice):
                return inner
            return outer[inner]

        q = q0.copy()
        a, J = self._accel(q, inputs, True)
        G = -h * a
        gn = _row_norms(G * scale)
        has_jacobian = np.ones(q.shape[0], dtype=bool)  # J[i] is the Jacobian at q[i]
        for it in range(self.NEWTON_MAX_ITER):
            # the first step is always taken: a state marginally off rest decays to exact rest
            if it == 0:
                idx = everyone
            else:
                active = gn > self.NEWTON_TOL
                if not active.any():
                    break
                idx = everyone if active.all() else np.nonzero(active)[0]
            ti = inputs if idx is everyone else inputs.subset(idx)
            stale = ~has_jacobian[idx]
            if stale.all():   # accepted on a trial without its Jacobian: evaluate it there
                J[idx] = self._accel(q[idx], ti, True)[1]
            elif stale.any():
                sub = compose(idx, np.nonzero(stale)[0])
                J[sub] = self._accel(q[sub], inputs.subset(sub), True)[1]
            self.newton_iterations += 1
            # copies: the accepted trials are written back into q, G, gn below
            q_i, G_i, gn_i, q0_i = q[idx].copy(), G[idx].copy(), gn[idx].copy(), q0[idx]
            delta = -np.linalg.solve(eye - h * J[idx], G_i[:, :, None])[:, :, 0]
            with_jacobian = bool((gn_i > self.JACOBIAN_TRIAL_ABOVE).any())
            m = q_i.shape[0]
            lam = np.ones(m)
            t = everyone  # trial subset (relative to idx)
            for ls in range(self.LINE_SEARCH_MAX):
                abs_t = compose(idx, t)
                if t is everyone:
                    qt = q_i + lam[:, None] * delta
                    out = self._accel(qt, ti, with_jacobian)
                    q0_t = q0_i
                else:
                    qt = q_i[t] + lam[t, None] * delta[t]
                    out = self._accel(qt, inputs.subset(abs_t), with_jacobian)
                    q0_t = q0_i[t]
                at, Jt = out if with_jacobian else (out, None)
                Gt = qt - q0_t - h * at
                gt = _row_norms(Gt * scale)
                ok = (gt <= (1.0 - 1e-4 * lam[t]) * gn_i[t]) | (gt <= self.NEWTON_TOL)
                if ls == self.LINE_SEARCH_MAX - 1:
                    ok[:] = True  # after the last halving take the step anyway
                if ok.all():
                    q[abs_t], G[abs_t], gn[abs_t] = qt, Gt, gt
                    has_jacobian[abs_t] = with_jacobian
                    if with_jacobian:
                        J[abs_t] = Jt
                    break
                okx = np.nonzero(ok)[0]
                t_arr = np.arange(m)[t]
                acc = compose(idx, t_arr[okx])
                q[acc], G[acc], gn[acc] = qt[okx], Gt[okx], gt[okx]
                has_jacobian[acc] = with_jacobian
                if with_jacobian:
                    J[acc] = Jt[okx]
                t = t_arr[~ok]
                lam[t] *= 0.5
        return q

    def _solve_implicit_one(self, q0: np.ndarray, inputs: TrackInputs, h: float) -> np.ndarray:
        """_solve_implicit for a single vehicle (a simulator node): the same operations in the same
        order, the bookkeeping in plain floats, so the same iterates bit for bit (tested against
        the batch); the forces and the linear solve are numpy's as in the batch."""
        scale = 0.5 * self.params.track_spacing  # omega -> m/s
        tol, eye = self.NEWTON_TOL, np.eye(3)
        (u0, v0, w0), = q0.tolist()
        a, J = self._accel(q0, inputs, True)
        (a0, a1, a2), = a.tolist()
        neg_h = -h
        g = [neg_h * a0, neg_h * a1, neg_h * a2]
        gn = _scaled_norm(g, scale)
        q = [u0, v0, w0]
        has_jacobian = True
        for it in range(self.NEWTON_MAX_ITER):
            if it > 0 and not gn > tol:   # the first step is always taken, as in the batch
                break
            if not has_jacobian:
                J = self._accel(np.array([q]), inputs, True)[1]
            self.newton_iterations += 1
            (d0, d1, d2), = (-np.linalg.solve(eye - h * J, np.array(g)[None, :, None])[:, :, 0]).tolist()
            with_jacobian = gn > self.JACOBIAN_TRIAL_ABOVE
            lam = 1.0
            for ls in range(self.LINE_SEARCH_MAX):
                qt = [q[0] + lam * d0, q[1] + lam * d1, q[2] + lam * d2]
                out = self._accel(np.array([qt]), inputs, with_jacobian)
                at, Jt = out if with_jacobian else (out, None)
                (b0, b1, b2), = at.tolist()
                gt = [qt[0] - u0 - h * b0, qt[1] - v0 - h * b1, qt[2] - w0 - h * b2]
                gtn = _scaled_norm(gt, scale)
                if gtn <= (1.0 - 1e-4 * lam) * gn or gtn <= tol or ls == self.LINE_SEARCH_MAX - 1:
                    q, g, gn, has_jacobian = qt, gt, gtn, with_jacobian
                    if with_jacobian:
                        J = Jt
                    break
                lam *= 0.5
        return np.array([q])

    def _substep(self, cmd_l: np.ndarray, cmd_r: np.ndarray, h: float) -> None:
        p = self.params
        # sprockets: exact first-order lag (or ideal) over the sub-step
        if p.motor_time_constant > 0.0:
            k = 1.0 - math.exp(-h / p.motor_time_constant)
            wl_new = self.wheel_l + k * (cmd_l - self.wheel_l)
            wr_new = self.wheel_r + k * (cmd_r - self.wheel_r)
        else:
            wl_new, wr_new = cmd_l, cmd_r
        mu = self.element_friction()
        q0 = np.stack([self.u, self.v, self.omega], axis=1)
        if self.integrator == "euler":
            a = self._accel(q0, self.contact.track_inputs(p.sprocket_radius * self.wheel_l,
                                                          p.sprocket_radius * self.wheel_r, mu, self.n), False)
            q = q0 + h * a
            u_p, v_p, om_p, th_p = self.u, self.v, self.omega, self.theta
        else:
            q = self._solve_implicit(q0, p.sprocket_radius * wl_new, p.sprocket_radius * wr_new, mu, h)
            u_p, v_p, om_p = q[:, 0], q[:, 1], q[:, 2]
            th_p = self.theta + 0.5 * h * om_p  # midpoint heading for the pose update
        c, s = np.cos(th_p), np.sin(th_p)
        self.x = self.x + h * (u_p * c - v_p * s)
        self.y = self.y + h * (u_p * s + v_p * c)
        self.theta = self.theta + h * om_p
        self.u, self.v, self.omega = q[:, 0].copy(), q[:, 1].copy(), q[:, 2].copy()
        self.wheel_l = np.array(wl_new, dtype=float, copy=True)
        self.wheel_r = np.array(wr_new, dtype=float, copy=True)
        self.physics_steps += 1

    def step(self, cmd_wheel_l: Any, cmd_wheel_r: Any, duration: float) -> None:
        """Hold the sprocket commands (rad/s) for ``duration`` s, sub-stepping at <= dt.

        The number of sub-steps is ceil(duration/dt); they are equal, so the control period is
        hit exactly.
        """
        duration = float(duration)
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"duration must be a finite number >= 0, got {duration}")
        if isinstance(cmd_wheel_l, float) and isinstance(cmd_wheel_r, float):    # a simulator node's step
            if not (math.isfinite(cmd_wheel_l) and math.isfinite(cmd_wheel_r)):
                raise ValueError("wheel commands must be finite")
            cl, cr = np.full(self.n, cmd_wheel_l), np.full(self.n, cmd_wheel_r)
        else:
            cl = np.broadcast_to(np.asarray(cmd_wheel_l, dtype=float), (self.n,)).copy()
            cr = np.broadcast_to(np.asarray(cmd_wheel_r, dtype=float), (self.n,)).copy()
            if not (np.all(np.isfinite(cl)) and np.all(np.isfinite(cr))):
                raise ValueError("wheel commands must be finite")
        if duration == 0.0:
            return
        n_sub = max(1, int(math.ceil(duration / self.dt - 1e-9)))
        h = duration / n_sub
        for _ in range(n_sub):
            self._substep(cl, cr, h)
        self.time += duration

    def forces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Fx, Fy, Mz) at the current states, each shape (N,)."""
        p = self.params
        return self.contact.forces(self.u, self.v, self.omega, p.sprocket_radius * self.wheel_l,
                                   p.sprocket_radius * self.wheel_r, self.element_friction())

    @property
    def vx(self) -> np.ndarray:
        return self.u * np.cos(self.theta) - self.v * np.sin(self.theta)

    @property
    def vy(self) -> np.ndarray:
        return self.u * np.sin(self.theta) + self.v * np.cos(self.theta)

    def state(self, i: int = 0) -> VehicleState:
        return VehicleState(**{name: float(getattr(self, name)[i]) for name in _STATE_FIELDS})


class TrackedVehicle:
    """One tracked vehicle on a terrain map.

    Args:
        params: vehicle parameters (MAXXII defaults).
        terrain: TerrainMap (each contact element takes the friction of the patch it stands
            on), a friction field (each element takes mu at its position), a uniform friction
            value, or None for mu = 0.1.
        dt: physics step (s); the default 0.01 s is justified in the module docstring.
        state: initial state (default: at rest at the origin facing +x).
        integrator: "implicit" (default, backward Euler on velocities) or "euler".
    """

    def __init__(self, params: VehicleParams | None = None, terrain: TerrainMap | float | None = None,
                 dt: float = DEFAULT_DT, state: VehicleState | None = None,
                 integrator: str = "implicit") -> None:
        self._batch = VehicleBatch(1, params, terrain, dt, integrator)
        if state is not None:
            self.state = state

    @property
    def params(self) -> VehicleParams:
        return self._batch.params

    @property
    def dt(self) -> float:
        return self._batch.dt

    @property
    def terrain(self) -> TerrainMap | None:
        return self._batch.terrain

    @property
    def time(self) -> float:
        return self._batch.time

    @property
    def state(self) -> VehicleState:
        return self._batch.state(0)

    @state.setter
    def state(self, st: VehicleState) -> None:
        self._batch.set_state(**{name: getattr(st, name) for name in _STATE_FIELDS})

    def forces(self, state: VehicleState | None = None) -> tuple[float, float, float]:
        """Contact (Fx, Fy, Mz) in the body frame at ``state`` (default: the current state)."""
        st = self.state if state is None else state
        b = self._batch
        mu = b.element_friction(st.x, st.y, st.theta)
        r = self.params.sprocket_radius
        Fx, Fy, Mz = b.contact.forces(st.u, st.v, st.omega, r * st.wheel_l, r * st.wheel_r, mu)
        return float(Fx[0]), float(Fy[0]), float(Mz[0])

    def step(self, cmd_wheel_l: float, cmd_wheel_r: float, duration: float) -> VehicleState:
        """Hold the commands for ``duration`` s and return the new state."""
        self._batch.step(cmd_wheel_l, cmd_wheel_r, duration)
        return self.state

    @property
    def vx(self) -> float:
        return float(self._batch.vx[0])

    @property
    def vy(self) -> float:
        return float(self._batch.vy[0])

    @property
    def newton_iterations(self) -> int:
        return self._batch.newton_iterations

    @property
    def physics_steps(self) -> int:
        return self._batch.physics_steps
