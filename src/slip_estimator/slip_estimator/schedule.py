"""When the estimator fits (pure Python): at the end of lap 1, then every half lap (seed Sec. I-A
and V), as sim-time instants on the lockstep grid."""
from __future__ import annotations


class UpdateSchedule:
    """Update instants first_ns, first_ns + period_ns, ... (integer ns of sim time).

    due(t) is True at the first step at or after the next instant (and moves the instant on);
    while an update is still running (busy) nothing is due, and the instant it is late for is
    taken as soon as it is not. A stamp far ahead (a clock jump) skips the instants in between
    by arithmetic, not by a loop.

    `index` numbers an update by its instant (1 for first_ns, 2 for the next, ...), not by how
    many this robot took, so every robot of the fleet gives one instant the same number (the ring
    combines only estimates of one update). With `skip_after_ns`, an instant passed by more than
    that while not busy is skipped instead of taken late: in lockstep that is a clock jump, a
    robot the world declared dead and went on without (a host cut off and back). The
    rest of the fleet ran that update without it, and a late update of its own would only wait
    for estimates nobody sends.

    With `last_index`, no instant after that one is due (counted in `held`): the model of that
    update is held for the rest of the run. The number is the instant's, so every robot stops
    after the same update.
    """

    def __init__(self, first_ns: int, period_ns: int, skip_after_ns: int | None = None,
                 last_index: int | None = None) -> None:
        if first_ns < 0 or period_ns <= 0:
            raise ValueError(f"need first_ns >= 0 and period_ns > 0, got {first_ns}, {period_ns}")
        if skip_after_ns is not None and skip_after_ns < 0:
            raise ValueError(f"need skip_after_ns >= 0, got {skip_after_ns}")
        if last_index is not None and (isinstance(last_index, bool) or int(last_index) != last_index
                                       or last_index < 1):
            raise ValueError(f"need an integer last_index >= 1, got {last_index!r}")
        self.last_index = None if last_index is None else int(last_index)
        self.held = 0             # instants not taken because they come after last_index
        self.first_ns = int(first_ns)
        self.next_ns = int(first_ns)
        self.period_ns = int(period_ns)
        self.skip_after_ns = skip_after_ns
        self.index = 0            # instant number of the last update taken (0: none yet)
        self.skipped = 0          # instants skipped after a clock jump
        self._late_busy = False   # the next instant passed while an update was running

    def due(self, t_ns: int, busy: bool = False) -> bool:
        if t_ns < self.next_ns:
            return False
        if busy:
            self._late_busy = True
            return False
        k = (t_ns - self.first_ns) // self.period_ns          # the latest instant at or before t
        instant = self.first_ns + k * self.period_ns
        self.next_ns = instant + self.period_ns
        late_busy, self._late_busy = self._late_busy, False
        if self.last_index is not None and k + 1 > self.last_index:
            self.held += 1
            return False
        if self.skip_after_ns is not None and not late_busy and t_ns - instant > self.skip_after_ns:
            self.skipped += 1
            return False
        self.index = k + 1
        return True
