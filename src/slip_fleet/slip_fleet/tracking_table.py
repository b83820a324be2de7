"""Per-lap mean tracking error (the seed's Fig. 5) from true poses against the reference.

Pure Python: the orchestrator feeds it ground-truth poses live, the analysis feeds it poses read
from a bag; both get the same table. Lap k holds the times whose reference is in its k-th
traversal of the loop (trajectory.sample(t).lap), so lap 1 includes the start-up ramp.
"""
from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import numpy as np

from slip_controller.lyapunov import wrap_angle
from slip_controller.trajectory import Trajectory


class LapErrors:
    def __init__(self, trajectory: Trajectory, phases: np.ndarray | list[float], laps: int) -> None:
        self.trajectory = trajectory
        self.phases = np.asarray(phases, dtype=float)
        self.laps = int(laps)
        n = self.phases.size
        self._sum_xy = np.zeros((n, self.laps))
        self._sum_th = np.zeros((n, self.laps))
        self._count = np.zeros((n, self.laps), dtype=np.int64)

    def add(self, robot: int, t, x, y, theta) -> None:
        """Add true poses of one robot at sim times t (scalars or arrays)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        ref = self.trajectory.sample(t, float(self.phases[robot]))
        e_xy = np.hypot(np.atleast_1d(x) - ref.x, np.atleast_1d(y) - ref.y)
        e_th = np.abs(wrap_angle(np.atleast_1d(theta) - ref.theta))
        lap = np.atleast_1d(ref.lap) - 1
        keep = (lap >= 0) & (lap < self.laps) & np.isfinite(e_xy) & np.isfinite(e_th)
        np.add.at(self._sum_xy[robot], lap[keep], e_xy[keep])
        np.add.at(self._sum_th[robot], lap[keep], e_th[keep])
        np.add.at(self._count[robot], lap[keep], 1)

    @property
    def counts(self) -> np.ndarray:
        return self._count.copy()

    def per_robot(self) -> tuple[np.ndarray, np.ndarray]:
        """(robots, laps) mean |e_xy| (m) and |e_theta| (rad); NaN where a lap has no sample."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self._sum_xy / self._count, self._sum_th / self._count

    def fleet(self) -> tuple[np.ndarray, np.ndarray]:
        """(laps,) mean over robots of the per-robot lap means, as the seed's Fig. 5."""
        xy, th = self.per_robot()
        with warnings.catch_warnings():   # a lap nobody has reached yet is NaN, not a warning
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(xy, axis=0), np.nanmean(th, axis=0)

    def rows(self) -> list[dict]:
        xy, th = self.fleet()
        rxy, rth = self.per_robot()
        return [{"lap": k + 1, "xy_error_m": float(xy[k]), "theta_error_rad": float(th[k]),
                 "samples": int(self._count[:, k].sum()),
                 "per_robot_xy_m": [float(v) for v in rxy[:, k]],
                 "per_robot_theta_rad": [float(v) for v in rth[:, k]]} for k in range(self.laps)]

    def write(self, out_dir: str | Path, strategy: str) -> None:
        out = Path(out_dir)
        rows = self.rows()
        (out / "tracking_errors.json").write_text(json.dumps({"strategy": strategy, "laps": rows}, indent=2))
        with open(out / "tracking_errors.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["strategy", "lap", "xy_error_m", "theta_error_rad", "samples"])
            for r in rows:
                w.writerow([strategy, r["lap"], f"{r['xy_error_m']:.6f}", f"{r['theta_error_rad']:.6f}", r["samples"]])


def format_table(results: dict[str, list[dict]]) -> str:
    """Markdown-ish table, one column pair per strategy: lap | xy (m) | theta (rad)."""
    names = list(results)
    laps = max(len(r) for r in results.values())
    head = "| lap | " + " | ".join(f"{n} xy (m) | {n} theta (rad)" for n in names) + " |"
    sep = "|---|" + "---|---|" * len(names)
    lines = [head, sep]
    for k in range(laps):
        cells = []
        for n in names:
            r = results[n][k] if k < len(results[n]) else None
            cells += ([f"{r['xy_error_m']:.4f}", f"{r['theta_error_rad']:.4f}"] if r else ["", ""])
        lines.append(f"| {k + 1} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
