"""Per-lap mean tracking error (the seed's Fig. 5) from true poses against the reference.

Pure Python: the orchestrator feeds it ground-truth poses live, the analysis feeds it poses read
from a bag; both get the same table. Lap k holds the times whose reference is in its k-th
traversal of the loop (trajectory.sample(t).lap), so lap 1 includes the start-up ramp.

Three errors per lap: |e_xy| (m) and |e_theta| (rad), the seed's Fig. 5, and the course error
|e_theta + alpha| (rad) when the true side-slip angle alpha = atan2(v, u) of the body twist is
given: the direction the robot moves in against the path's, the heading term of the seed's
Lyapunov function (eq. 7) with the true slip. A controller that compensates side slip steers the
course to the path and lets the body turn by -alpha against it, so a better slip estimate can
raise |e_theta| towards |alpha| while it lowers the course error (docs/research/heading_or_course.md).
"""
from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import numpy as np

from slip_controller.lyapunov import wrap_angle
from slip_controller.trajectory import Trajectory

MIN_COURSE_SPEED = 1e-3   # m/s: slower than this the robot has no direction of motion to compare


def side_slip_angle(u, v) -> np.ndarray:
    """True side-slip angle alpha = atan2(v, u) (rad, seed eq. 16) of a body twist (m/s); NaN
    where the robot is (nearly) at rest."""
    u, v = np.atleast_1d(np.asarray(u, dtype=float)), np.atleast_1d(np.asarray(v, dtype=float))
    return np.where(np.hypot(u, v) >= MIN_COURSE_SPEED, np.arctan2(v, u), np.nan)


class LapErrors:
    def __init__(self, trajectory: Trajectory, phases: np.ndarray | list[float], laps: int) -> None:
        self.trajectory = trajectory
        self.phases = np.asarray(phases, dtype=float)
        self.laps = int(laps)
        n = self.phases.size
        self._sum_xy = np.zeros((n, self.laps))
        self._sum_th = np.zeros((n, self.laps))
        self._count = np.zeros((n, self.laps), dtype=np.int64)
        self._sum_course = np.zeros((n, self.laps))
        self._count_course = np.zeros((n, self.laps), dtype=np.int64)

    def add(self, robot: int, t, x, y, theta, side_slip=None) -> None:
        """Add true poses of one robot at sim times t (scalars or arrays); ``side_slip``, the true
        alpha (rad) at the same times, adds the course error. A non-finite alpha (the robot at
        rest: no direction of motion) counts for xy and theta only."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        ref = self.trajectory.sample(t, float(self.phases[robot]))
        e_xy = np.hypot(np.atleast_1d(x) - ref.x, np.atleast_1d(y) - ref.y)
        e_signed = wrap_angle(np.atleast_1d(theta) - ref.theta)
        e_th = np.abs(e_signed)
        lap = np.atleast_1d(ref.lap) - 1
        keep = (lap >= 0) & (lap < self.laps) & np.isfinite(e_xy) & np.isfinite(e_th)
        np.add.at(self._sum_xy[robot], lap[keep], e_xy[keep])
        np.add.at(self._sum_th[robot], lap[keep], e_th[keep])
        np.add.at(self._count[robot], lap[keep], 1)
        if side_slip is not None:
            e_course = np.abs(wrap_angle(e_signed + np.atleast_1d(np.asarray(side_slip, dtype=float))))
            ok = keep & np.isfinite(e_course)
            np.add.at(self._sum_course[robot], lap[ok], e_course[ok])
            np.add.at(self._count_course[robot], lap[ok], 1)

    @property
    def counts(self) -> np.ndarray:
        return self._count.copy()

    def per_robot(self) -> tuple[np.ndarray, np.ndarray]:
        """(robots, laps) mean |e_xy| (m) and |e_theta| (rad); NaN where a lap has no sample."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self._sum_xy / self._count, self._sum_th / self._count

    def per_robot_course(self) -> np.ndarray:
        """(robots, laps) mean course error |e_theta + alpha| (rad); NaN where none was added."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self._sum_course / self._count_course

    @staticmethod
    def _fleet_mean(per_robot: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():   # a lap nobody has reached yet is NaN, not a warning
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(per_robot, axis=0)

    def fleet(self) -> tuple[np.ndarray, np.ndarray]:
        """(laps,) mean over robots of the per-robot lap means, as the seed's Fig. 5."""
        xy, th = self.per_robot()
        return self._fleet_mean(xy), self._fleet_mean(th)

    def fleet_course(self) -> np.ndarray:
        """(laps,) mean over robots of the per-robot lap means of the course error."""
        return self._fleet_mean(self.per_robot_course())

    def rows(self) -> list[dict]:
        xy, th = self.fleet()
        rxy, rth = self.per_robot()
        course, rcourse = self.fleet_course(), self.per_robot_course()
        return [{"lap": k + 1, "xy_error_m": float(xy[k]), "theta_error_rad": float(th[k]),
                 "course_error_rad": float(course[k]),
                 "samples": int(self._count[:, k].sum()),
                 "per_robot_xy_m": [float(v) for v in rxy[:, k]],
                 "per_robot_theta_rad": [float(v) for v in rth[:, k]],
                 "per_robot_course_rad": [float(v) for v in rcourse[:, k]]} for k in range(self.laps)]

    def write(self, out_dir: str | Path, strategy: str) -> None:
        out = Path(out_dir)
        rows = self.rows()
        (out / "tracking_errors.json").write_text(json.dumps({"strategy": strategy, "laps": rows}, indent=2))
        with open(out / "tracking_errors.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["strategy", "lap", "xy_error_m", "theta_error_rad", "course_error_rad", "samples"])
            for r in rows:
                w.writerow([strategy, r["lap"], f"{r['xy_error_m']:.6f}", f"{r['theta_error_rad']:.6f}",
                            f"{r['course_error_rad']:.6f}", r["samples"]])


def format_table(results: dict[str, list[dict]]) -> str:
    """Markdown-ish table, one column pair per strategy: lap | xy (m) | theta (rad)
    (format_course_table gives the course error)."""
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


def format_course_table(results: dict[str, list[dict]]) -> str:
    """lap | one course-error column (rad) per strategy; "" if no row has a course error (tables
    written before it existed, or poses added without the side slip)."""
    names = list(results)
    value = lambda r: r.get("course_error_rad", float("nan")) if r else float("nan")  # noqa: E731
    if not any(np.isfinite(value(r)) for n in names for r in results[n]):
        return ""
    laps = max(len(r) for r in results.values())
    lines = ["| lap | " + " | ".join(f"{n} course (rad)" for n in names) + " |", "|---|" + "---|" * len(names)]
    for k in range(laps):
        cells = [value(results[n][k] if k < len(results[n]) else None) for n in names]
        lines.append(f"| {k + 1} | " + " | ".join(f"{v:.4f}" if np.isfinite(v) else "" for v in cells) + " |")
    return "\n".join(lines)
