"""Oracle slip predictors for measuring the tracking floor (docs/research/tracking_floor.md), and the
steady-state baseline on terrains without patches.

Every predictor here satisfies ``predictors.SlipPredictor``. They know what a robot cannot:

- ``FieldOraclePredictor``: the simulator's *steady-state* slip (a ``slip_fn(wl, wr, mu)`` such as
  ``closed_loop.SteadyStateSlipTable`` or ``FrictionSlipTable``) at the feedforward wheel speeds,
  with mu of the terrain under the robot's measured centre (``friction_at``). On a patch map it
  is ``predictors.OraclePredictor`` exactly; it also works on a smooth friction field.
- ``FrictionSlipTable``: steady-state slip for any mu in a range, interpolated linearly in 1/mu
  between tables at fixed frictions (|alpha| grows roughly as 1/mu, docs/model.md section 8b).
- ``InstantaneousOracle``: the simulator's *instantaneous* true slip (seed eq. 14-16 on the true
  state, not a table), handed to each robot's controller through the closed loop's
  ``before_control`` hook. What "instantaneous" can mean causally, and what each does:

  ``mode="state"``: the slip of the true state at step k (body twist, sprocket speeds turning
  now, i.e. the previous command) and its true rate d(alpha)/dt from the dynamics at that state,
  used for the command of step k. It diverges, as feeding the last measured slip back does
  (docs/model.md section 8b): with it eq. 19 adds beta_k / r = w_(k-1) - v_track,k / r, an integrator of the
  track-speed error with gain 1 per step, and alpha in eq. 9 closes a positive loop through
  the turn (more yaw rate -> more side slip -> more yaw rate).
  ``mode="hybrid"``: beta replayed (below), alpha and d(alpha)/dt of the current state; also
  unstable, by the alpha loop alone.
  ``mode="replay"``: time-indexed feedforward of the true instantaneous slip of a recorded run
  with the same noise (e.g. one compensated by the steady-state oracle): for the command of
  step k the slip that command k produced there (state k + ``beta_shift``), its alpha at k and
  d(alpha)/dt (central difference). No feedback loop, so stable within the run; the run it
  replays is not the run it makes, and replaying a replay again drifts (measured in
  research/strategy_study.py), so one replay of a well-compensated run is what is reported.

  A per-step consistent slip (s such that the command built with s produces s one control period
  later) was tried and is ill-posed: over 0.02 s the track's ground speed barely responds
  (d beta_end / d beta = 0.98), so the fixed point asks for deadbeat wheel commands; Newton did
  not converge at any of 875 steps.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from slip_controller.predictors import SlipPrediction, _as_three_by_n, _check_finite, _wheel_space_prediction

__all__ = ["FieldOraclePredictor", "FrictionSlipTable", "InstantaneousOracle", "ORACLE_MODES", "true_slip"]

ORACLE_MODES = ("state", "replay", "hybrid")


MIN_ALPHA_SPEED = 0.05  # m/s; below it the side-slip angle of a state is taken as 0


def true_slip(wheel_l: np.ndarray, wheel_r: np.ndarray, u: np.ndarray, v: np.ndarray,
              omega: np.ndarray, params: Any) -> np.ndarray:
    """(3, N) slip of a true state: seed eq. 14-16 in the body frame (no sensor, no noise).

    alpha is 0 while the body moves slower than MIN_ALPHA_SPEED: at start-up the noise-driven
    commands rock the robot back and forth by millimetres, and atan2(v, u) jumps to +-pi when u
    dips below 0 (a replayed pi would turn the controller round)."""
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    half = 0.5 * params.track_spacing * np.asarray(omega)
    r = params.sprocket_radius
    alpha = np.where(np.hypot(u, v) >= MIN_ALPHA_SPEED, np.arctan2(v, u), 0.0)
    return np.vstack([r * np.asarray(wheel_l) - (u - half), r * np.asarray(wheel_r) - (u + half), alpha])


# ------------------------------------------------------------------------------ steady state
class FieldOraclePredictor:
    """Steady-state oracle, slip_fn(wl, wr, mu) -> (3, N), mu under the robot's measured centre."""

    def __init__(self, terrain: Any, slip_fn: Callable[[np.ndarray, np.ndarray, float], Any]) -> None:
        if not callable(slip_fn):
            raise ValueError("slip_fn must be callable")
        if not callable(getattr(terrain, "friction_at", None)):
            raise ValueError("terrain must have friction_at(xs, ys)")
        self.terrain = terrain
        self.slip_fn = slip_fn

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, *, wheel_l_rate: float = 0.0, wheel_r_rate: float = 0.0,
                v_dot: float = 0.0, omega_dot: float = 0.0) -> SlipPrediction:
        _check_finite(wheel_l_ff=wheel_l_ff, wheel_r_ff=wheel_r_ff, x=x, y=y,
                      wheel_l_rate=wheel_l_rate, wheel_r_rate=wheel_r_rate)
        mu = float(self.terrain.friction_at(x, y))
        return _wheel_space_prediction(
            lambda a, b: _as_three_by_n(self.slip_fn(a, b, mu), a.shape[0]),
            wheel_l_ff, wheel_r_ff, wheel_l_rate, wheel_r_rate)


class FrictionSlipTable:
    """Steady-state slip_fn(wl, wr, mu) for mu anywhere in [min(mus), max(mus)] (clamped outside):
    ``closed_loop.SteadyStateSlipTable`` at each of ``mus``, linear in 1/mu in between. At a
    friction of ``mus`` it is that table exactly."""

    def __init__(self, mus: Sequence[float], params: Any = None) -> None:
        from slip_offline.closed_loop import SteadyStateSlipTable

        mus = sorted({float(m) for m in mus})
        if not mus or any(not (math.isfinite(m) and m > 0) for m in mus):
            raise ValueError("FrictionSlipTable needs positive finite frictions")
        self.mus = np.array(mus)
        self.table = SteadyStateSlipTable(mus, params)

    def evaluate(self, wheel_l: Any, wheel_r: Any, mu: Any) -> np.ndarray:
        """(3, N) at N points each with its own friction (the same interpolation, vectorised)."""
        wl = np.atleast_1d(np.asarray(wheel_l, dtype=float))
        wr = np.atleast_1d(np.asarray(wheel_r, dtype=float))
        mu = np.clip(np.broadcast_to(np.asarray(mu, dtype=float), wl.shape), self.mus[0], self.mus[-1])
        vals = np.stack([self.table(wl, wr, float(m)) for m in self.mus])      # (G, 3, N)
        if self.mus.size == 1:
            return vals[0]
        j = np.clip(np.searchsorted(self.mus, mu), 1, self.mus.size - 1)
        lo, hi = self.mus[j - 1], self.mus[j]
        w = (1.0 / lo - 1.0 / mu) / (1.0 / lo - 1.0 / hi)
        idx = np.arange(wl.size)
        return (1.0 - w) * vals[j - 1, :, idx].T + w * vals[j, :, idx].T

    def __call__(self, wheel_l: Any, wheel_r: Any, mu: float) -> np.ndarray:
        mu = float(np.clip(float(mu), self.mus[0], self.mus[-1]))
        j = int(np.searchsorted(self.mus, mu))
        if j < self.mus.size and abs(self.mus[j] - mu) <= 1e-12 * mu:
            return self.table(wheel_l, wheel_r, float(self.mus[j]))
        lo, hi = float(self.mus[j - 1]), float(self.mus[j])
        w = (1.0 / lo - 1.0 / mu) / (1.0 / lo - 1.0 / hi)   # weight of hi, linear in 1/mu
        return (1.0 - w) * self.table(wheel_l, wheel_r, lo) + w * self.table(wheel_l, wheel_r, hi)


# ------------------------------------------------------------------------------ instantaneous
def _recorded_slip(run: Any) -> np.ndarray:
    """(4, K) true beta_l, beta_r, alpha and d(alpha)/dt of a recorded run, step by step (alpha 0
    below MIN_ALPHA_SPEED, where atan2 of the body velocity is noise)."""
    dt = float(run.control_dt)
    vx, vy = np.gradient(run.x, dt), np.gradient(run.y, dt)
    slow = np.hypot(vx, vy) < MIN_ALPHA_SPEED
    alpha = np.where(slow, 0.0, np.asarray(run.true_alpha, dtype=float))
    rate = np.gradient(alpha, dt) if alpha.size > 1 else np.zeros_like(alpha)
    return np.vstack([run.true_beta_l, run.true_beta_r, alpha, rate])


def replay_predictions(recorded: Sequence[Any], beta_shift: int = 1) -> list[np.ndarray]:
    """Per robot, the (4, K) slip the ``replay`` oracle gives at each step k (rows
    slip_controller.replay.REPLAY_ROWS): for slip_controller.replay.save_replay, so the ROS
    fleet's ``replay`` strategy feeds the controller what InstantaneousOracle feeds the pure loop."""
    out = []
    for run in recorded:
        rec = _recorded_slip(run)
        last = rec.shape[1] - 1
        kb = np.minimum(np.arange(rec.shape[1]) + int(beta_shift), last)
        out.append(np.vstack([rec[0, kb], rec[1, kb], rec[2], rec[3]]))
    return out


class _RobotView:
    """Robot i's predictor: the prediction the oracle computed for it at this step."""

    def __init__(self, oracle: "InstantaneousOracle", robot: int) -> None:
        self.oracle, self.robot = oracle, robot

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, **kwargs: Any) -> SlipPrediction:
        return self.oracle.prediction(self.robot)


class InstantaneousOracle:
    """The simulator's instantaneous true slip for every robot of a fleet (module docstring).

    Use: ``oracle = InstantaneousOracle(n, mode, ...)``; pass ``oracle.predictors()`` as the
    predictors and ``oracle`` as ``hooks`` of ``closed_loop.simulate_fleet`` (same terrain and
    params as the run). Modes (what each slip component is taken from):

    - ``"state"``: beta, alpha and alpha_dot of the true state at step k;
    - ``"replay"``: beta of the recorded run's state at step k + ``beta_shift`` (the slip its
      command of step k produced), its alpha at k and d(alpha)/dt (central difference);
    - ``"hybrid"``: beta replayed, alpha and alpha_dot of the current true state.

    ``recorded``: one ClosedLoopResult per robot (same control_dt), needed by the replay modes.
    """

    def __init__(self, n_robots: int, mode: str = "replay", *, recorded: Sequence[Any] | None = None,
                 params: Any = None, beta_shift: int = 1) -> None:
        from slip_sim.vehicle import VehicleParams

        if mode not in ORACLE_MODES:
            raise ValueError(f"mode must be one of {ORACLE_MODES}, got {mode!r}")
        if int(n_robots) < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots}")
        self.n, self.mode = int(n_robots), mode
        self.params = params if params is not None else VehicleParams()
        self.beta_shift = int(beta_shift)
        self._pred = [SlipPrediction() for _ in range(self.n)]
        self._replay: list[np.ndarray] = []
        if mode != "state":
            if recorded is None or len(recorded) != self.n:
                raise ValueError(f"mode {mode!r} needs one recorded run per robot ({self.n})")
            self._replay = replay_predictions(recorded, self.beta_shift)

    def predictors(self) -> list[_RobotView]:
        return [_RobotView(self, i) for i in range(self.n)]

    def prediction(self, robot: int) -> SlipPrediction:
        return self._pred[robot]

    # -- hook -----------------------------------------------------------------------------------
    def before_control(self, k: int, t: float, batch: Any, measurements: Sequence[Any],
                       references: Sequence[Any]) -> None:
        if batch.n != self.n:
            raise ValueError(f"oracle built for {self.n} robots, the fleet has {batch.n}")
        state = self._state(batch) if self.mode != "replay" else None
        out = []
        for i in range(self.n):
            if self.mode == "state":
                assert state is not None          # computed for every mode but "replay"
                bl, br, al, ad = state[:, i]
            else:
                rec = self._replay[i]             # (beta already shifted: replay_predictions)
                ka = min(k, rec.shape[1] - 1)
                bl, br = rec[0, ka], rec[1, ka]
                if self.mode == "replay":
                    al, ad = rec[2, ka], rec[3, ka]
                else:
                    assert state is not None
                    al, ad = state[2:, i]
            out.append(SlipPrediction(float(bl), float(br), float(al), float(ad)))
        self._pred = out

    def _state(self, batch: Any) -> np.ndarray:
        """(4, n): beta_l, beta_r, alpha of the true states and d(alpha)/dt from the dynamics."""
        from slip_sim.vehicle import body_acceleration

        p = self.params
        s = true_slip(batch.wheel_l, batch.wheel_r, batch.u, batch.v, batch.omega, p)
        q = np.stack([batch.u, batch.v, batch.omega], axis=1)
        forces = batch.contact.forces(batch.u, batch.v, batch.omega, p.sprocket_radius * batch.wheel_l,
                                      p.sprocket_radius * batch.wheel_r, batch.element_friction())
        acc = body_acceleration(p, q, *forces)
        speed2 = batch.u ** 2 + batch.v ** 2
        alpha_dot = np.where(speed2 >= MIN_ALPHA_SPEED ** 2,            # d atan2(v, u) / dt
                             (batch.u * acc[:, 1] - batch.v * acc[:, 0]) / np.maximum(speed2, 1e-12), 0.0)
        return np.vstack([s, alpha_dot])
