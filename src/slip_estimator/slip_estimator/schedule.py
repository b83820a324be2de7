"""When the estimator fits (pure Python): at the end of lap 1, then every half lap (seed Sec. I-A
and V), as sim-time instants on the lockstep grid."""
from __future__ import annotations


class UpdateSchedule:
    """Update instants first_ns, first_ns + period_ns, ... (integer ns of sim time).

    due(t) is True at the first step at or after the next instant (and moves the instant on);
    while an update is still running (busy) nothing is due, and the instant it is late for is
    taken as soon as it is not. A stamp far ahead (a clock jump) skips the instants in between
    by arithmetic, not by a loop.
    """

    def __init__(self, first_ns: int, period_ns: int) -> None:
        if first_ns < 0 or period_ns <= 0:
            raise ValueError(f"need first_ns >= 0 and period_ns > 0, got {first_ns}, {period_ns}")
        self.next_ns = int(first_ns)
        self.period_ns = int(period_ns)

    def due(self, t_ns: int, busy: bool = False) -> bool:
        if busy or t_ns < self.next_ns:
            return False
        self.next_ns += ((t_ns - self.next_ns) // self.period_ns + 1) * self.period_ns
        return True
