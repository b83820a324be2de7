"""Replayed slip (the tracking floor): an earlier run's true instantaneous slip fed forward by step.

The tracking floor is measured with the simulator's true slip. Fed back at the step
it belongs to, that slip makes the loop diverge (docs/research/tracking_floor.md), so it is replayed:
the true slip of an earlier run (the steady-state oracle's, same seeds and noise) is given to the
controller by time, for the command of step k the slip that run's command of step k produced.
``slip_offline.oracles.replay_predictions`` computes the table from a run and ``save_replay``
writes it; the controller's ``replay`` strategy reads it (``controller.replay_file``).

File: an .npz with ``control_period`` (s), ``robots`` and, per robot r, ``beta_l_r``, ``beta_r_r``
(m/s), ``alpha_r`` (rad) and ``alpha_rate_r`` (rad/s), one value per control step from t = 0.
Pure numpy: no rclpy.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from slip_controller.predictors import SlipPrediction

REPLAY_ROWS = ("beta_l", "beta_r", "alpha", "alpha_rate")


def save_replay(path: str | Path, tables: Sequence[np.ndarray], control_period: float) -> None:
    """Write one (4, K) table per robot (rows REPLAY_ROWS, step k at t = k * control_period)."""
    arrays: dict[str, Any] = {"control_period": float(control_period), "robots": len(tables)}
    for r, table in enumerate(tables):
        table = np.asarray(table, dtype=float)
        if table.ndim != 2 or table.shape[0] != len(REPLAY_ROWS) or not np.all(np.isfinite(table)):
            raise ValueError(f"robot {r}: replay table must be finite ({len(REPLAY_ROWS)}, K), got {table.shape}")
        arrays.update({f"{name}_{r}": table[i] for i, name in enumerate(REPLAY_ROWS)})
    np.savez(path, **arrays)


def load_replay(path: str | Path, robot: int, control_period: float) -> np.ndarray:
    """Robot ``robot``'s (4, K) table from a replay file; ValueError with the reason when the file
    is missing, of another control period or robot count, or not finite."""
    try:
        with np.load(path, allow_pickle=False) as z:
            period, robots = float(z["control_period"]), int(z["robots"])
            table = (np.vstack([z[f"{name}_{robot}"] for name in REPLAY_ROWS]).astype(float)
                     if 0 <= robot < robots else None)
    except (OSError, KeyError, EOFError, ValueError) as exc:    # (ValueError: not an .npz, ragged rows)
        raise ValueError(f"cannot read replay file {path}: {exc}") from None
    if table is None:
        raise ValueError(f"{path} has robots 0..{robots - 1}, not robot {robot}")
    if abs(period - control_period) > 1e-12:
        raise ValueError(f"{path} was recorded at a control period of {period} s, the controller runs at "
                         f"{control_period} s")
    if table.shape[1] == 0 or not np.all(np.isfinite(table)):
        raise ValueError(f"{path}: robot {robot}'s table is empty or not finite")
    return table


class ReplayPredictor:
    """The slip of a replay table at the current step: call ``at(t_ns)`` before ``predict``
    (past the table's end its last step is held)."""

    def __init__(self, table: np.ndarray, control_period: float) -> None:
        table = np.asarray(table, dtype=float)
        self.period_ns = int(round(control_period * 1e9))
        if table.ndim != 2 or table.shape[0] != len(REPLAY_ROWS) or self.period_ns <= 0:
            raise ValueError(f"bad replay table {table.shape} or control period {control_period}")
        self._rows = table.T.tolist()       # one (beta_l, beta_r, alpha, alpha_rate) per step
        self._k = 0

    def at(self, t_ns: int) -> None:
        self._k = min(max((int(t_ns) + self.period_ns // 2) // self.period_ns, 0), len(self._rows) - 1)

    def predict(self, wheel_l_ff: float, wheel_r_ff: float, v_d: float, omega_d: float,
                x: float, y: float, **rates: float) -> SlipPrediction:
        return SlipPrediction(*self._rows[self._k])
