"""The estimator's update schedule: end of lap 1, then every half lap (seed), on the step grid."""
import pytest

from slip_estimator.schedule import UpdateSchedule

S = 1_000_000_000
DT = 20_000_000


def test_instants_on_the_grid_and_busy_updates_taken_late():
    sch = UpdateSchedule(50 * S, 25 * S)
    due = [k * DT for k in range(0, 80 * S // DT) if sch.due(k * DT)]
    assert due == [50 * S, 75 * S]
    sch = UpdateSchedule(50 * S, 25 * S)
    assert not sch.due(50 * S, busy=True)      # still busy with the previous update: later
    assert sch.due(50 * S + DT) and sch.next_ns == 75 * S


def test_a_far_future_stamp_skips_instants_by_arithmetic():
    sch = UpdateSchedule(50 * S, 25 * S)
    assert sch.due(10**9 * S)                  # one update, not millions of iterations
    assert sch.next_ns > 10**9 * S and (sch.next_ns - 50 * S) % (25 * S) == 0
    assert not sch.due(10**9 * S + DT)


def test_bad_schedule_raises():
    with pytest.raises(ValueError):
        UpdateSchedule(0, 0)
