"""A robot's rule for a new slip model: keep it only while this robot tracks better with it.

A learned model is fitted to the slip, and a model closer to the true slip is not always the one
that brings the robot closest to its path (docs/research/random_scenarios.md): on some terrains the
tracking gets worse update after update. The controller can see that, on its own: the loop repeats
every ``lap_time`` s (the reference is periodic after the start-up ramp), so the stretch of path a
model has just driven was driven a lap earlier by the model in use then. When a new model arrives,
the one in use is judged: its mean position error since it was adopted against the mean error over
the same stretch a lap earlier. If it tracked worse by more than ``tolerance`` (a fraction), the
robot goes back to the earlier model and keeps it: later models are not adopted.

Only learned models are judged against learned models: a stretch driven with no model (the first
lap, which also holds the start-up ramp) is no reference. Models adopted at the same instant (the
rounds of one update, while the clock waits) replace each other without a judgement. The position
error is the one a robot knows, the measured position against the reference (seed eq. 6). Times
are integer nanoseconds of robot time, so the fleet node and the pure closed loop, fed the same
steps, decide the same.
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any, Optional

__all__ = ["ModelGuard", "Verdict"]


@dataclass(frozen=True)
class Verdict:
    """What became of the model in use when a new one was offered."""

    reverted: bool            # True: it tracked worse, the robot went back to ``model``
    error: float              # its mean position error over the stretch it drove (m)
    earlier_error: float      # the same stretch a lap earlier (m)
    model: Any                # the model to use from now on
    tag: Any                  # the tag the model to use was offered with (e.g. its round)


class ModelGuard:
    """Keeps a new slip model only while the robot tracks better with it (module docstring)."""

    def __init__(self, tolerance: float, lap_time: float) -> None:
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not tolerance >= 0.0 \
                or not math.isfinite(tolerance):
            raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
        if not (isinstance(lap_time, (int, float)) and math.isfinite(lap_time) and lap_time > 0.0):
            raise ValueError(f"lap_time must be a positive number of seconds, got {lap_time!r}")
        self.tolerance = float(tolerance)
        self.lap_ns = int(round(float(lap_time) * 1e9))
        self.held = False
        self.last_verdict: Optional[Verdict] = None
        # the recorded steps: times and running sums of the finite errors (index 0: before any)
        self._t: list[int] = []
        self._sum: list[float] = [0.0]
        self._count: list[int] = [0]
        # adoptions: (time, model, tag), the learned models in the order they were taken
        self._adopted: list[tuple[int, Any, Any]] = []

    def record(self, t_ns: int, error_xy: float) -> None:
        """One control step's position error (m); a non-finite one counts as no step."""
        t_ns = int(t_ns)
        if self._t and t_ns <= self._t[-1]:
            return                                  # a step already recorded (or out of order)
        ok = math.isfinite(error_xy)
        self._t.append(t_ns)
        self._sum.append(self._sum[-1] + (float(error_xy) if ok else 0.0))
        self._count.append(self._count[-1] + (1 if ok else 0))
        self._trim()

    def offer(self, t_ns: int, model: Any, tag: Any = None) -> Optional[Any]:
        """A new model at robot time ``t_ns`` (the last control step's): returns the model to use
        from now on (``model``, or the earlier one the robot goes back to) or None (keep the one in
        use: the guard holds an earlier model)."""
        t_ns = int(t_ns)
        if self.held:
            return None
        if self._adopted:
            t_a, _, _ = self._adopted[-1]
            verdict = self._judge(t_a, t_ns)
            if verdict is not None:
                self.last_verdict = verdict
                if verdict.reverted:
                    self.held = True
                    self._adopted.append((t_ns, verdict.model, verdict.tag))
                    return verdict.model
        self._adopted.append((t_ns, model, tag))
        return model

    def mean_error(self, start_ns: int, end_ns: int) -> float:
        """Mean recorded position error over the steps in (start_ns, end_ns] (m; NaN: none)."""
        i, j = bisect_right(self._t, start_ns), bisect_right(self._t, end_ns)
        n = self._count[j] - self._count[i]
        return (self._sum[j] - self._sum[i]) / n if n > 0 else math.nan

    def _judge(self, t_a: int, t_b: int) -> Optional[Verdict]:
        if t_b <= t_a:
            return None                              # adopted at this instant: another round of it
        # the model that drove the same stretch a lap earlier (at its middle)
        mid = (t_a + t_b) // 2 - self.lap_ns
        earlier = [a for a in self._adopted if a[0] <= mid]
        if not earlier:
            return None                              # then no learned model drove it
        _, model, tag = earlier[-1]
        now = self.mean_error(t_a, t_b)
        before = self.mean_error(t_a - self.lap_ns, t_b - self.lap_ns)
        if not (math.isfinite(now) and math.isfinite(before)):
            return None
        worse = now > (1.0 + self.tolerance) * before
        return Verdict(worse, now, before, model, tag)

    def _trim(self) -> None:
        # keep a little more than two laps of steps: a judgement looks one lap and one model back
        if len(self._t) < 4096:
            return
        horizon = self._t[-1] - 3 * self.lap_ns
        cut = bisect_right(self._t, horizon)
        if cut > len(self._t) // 2:
            del self._t[:cut]
            del self._sum[:cut]
            del self._count[:cut]
