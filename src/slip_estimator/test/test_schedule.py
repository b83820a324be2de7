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


def test_updates_are_numbered_by_their_instant():
    sch = UpdateSchedule(50 * S, 25 * S)
    assert sch.due(50 * S) and sch.index == 1
    assert sch.due(75 * S + DT) and sch.index == 2
    assert sch.due(150 * S) and sch.index == 5          # a jump over instants 3 and 4


def test_a_clock_jump_past_an_instant_skips_it_when_asked():
    """A robot the world went on without (clock jump from 40 s to 60 s) does not take the update
    of 50 s late: the fleet ran it without it. The next one it takes with everybody, under the
    same number."""
    sch = UpdateSchedule(50 * S, 25 * S, skip_after_ns=S)
    assert not sch.due(40 * S)
    assert not sch.due(60 * S) and sch.skipped == 1 and sch.next_ns == 75 * S
    assert sch.due(75 * S) and sch.index == 2
    # late because busy is not a jump: taken late, whatever the lateness
    assert not sch.due(100 * S, busy=True)
    assert sch.due(103 * S) and sch.index == 3 and sch.skipped == 1
    # a stamp within skip_after of the instant is on time (the first step at or after it)
    sch = UpdateSchedule(50 * S, 25 * S, skip_after_ns=S)
    assert sch.due(50 * S + DT) and sch.index == 1
    with pytest.raises(ValueError):
        UpdateSchedule(0, S, skip_after_ns=-1)


def test_no_instant_after_the_last_one_is_due():
    """estimator.max_updates: updates 1 and 2 are taken, none after (counted as held), on every
    robot alike since the count is the instant's number, also across a clock jump."""
    sch = UpdateSchedule(50 * S, 25 * S, last_index=2)
    due = [k * DT for k in range(0, 200 * S // DT) if sch.due(k * DT)]
    assert due == [50 * S, 75 * S] and sch.index == 2 and sch.held == 4      # 100 .. 175 s held
    sch = UpdateSchedule(50 * S, 25 * S, last_index=2)
    assert sch.due(50 * S) and not sch.due(110 * S) and sch.index == 1 and sch.held == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            UpdateSchedule(50 * S, 25 * S, last_index=bad)
