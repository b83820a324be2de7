"""The world's lockstep barrier as a state machine: READY, steps, dead nodes and rejoining."""

from slip_sim.lockstep import LockstepBarrier

SIM0, EST0, SIM1, EST1, REC = (0, "simulator"), (0, "estimator"), (1, "simulator"), (1, "estimator"), (-1, "recorder")


def barrier(timeout=3.0):
    return LockstepBarrier([SIM0, EST0, SIM1, EST1], {SIM0, EST0, SIM1, EST1, REC}, timeout)


def test_starts_only_when_every_expected_node_is_ready():
    b = barrier()
    for who in (SIM0, EST0, SIM1, EST1):
        assert not b.report_ready(who)
    assert b.missing_ready() == [REC]
    assert b.report_ready(REC) and not b.started
    b.start(wall=100.0)
    assert b.started and b.step_ns == 0 and b.waiting_for() == [SIM0, EST0, SIM1, EST1]
    assert not b.report_ready(SIM0)          # READY after the start changes nothing


def test_a_step_completes_when_every_node_has_finished_that_step():
    b = barrier()
    b.start(0.0)
    assert not b.finished_step(SIM0, 0) and not b.finished_step(EST0, 0)
    assert not b.finished_step(SIM1, 20)     # another step's signal does not count
    assert not b.finished_step(SIM1, 0)
    assert b.finished_step(EST1, 0) and b.complete()
    b.begin_step(20, 1.0)
    assert not b.complete() and b.waiting_for() == [SIM0, EST0, SIM1, EST1]
    assert not b.finished_step(SIM0, 0)      # a late duplicate of the previous step


def test_a_silent_node_is_declared_dead_after_the_timeout_and_rejoins():
    b = barrier(timeout=3.0)
    b.start(10.0)
    for who in (SIM0, EST0, SIM1):
        b.finished_step(who, 0)
    assert b.expire(12.9) == [] and not b.complete()
    assert b.expire(13.1) == [EST1] and b.dead == {EST1} and b.timeouts == 1
    assert b.complete()                       # the step goes on without it
    b.begin_step(20, 13.2)
    assert b.waiting_for() == [SIM0, EST0, SIM1]
    assert b.heard(EST1) and not b.dead      # it speaks again: waited for again
    assert not b.heard(EST1)
    assert b.waiting_for() == [SIM0, EST0, SIM1, EST1]


def test_nothing_expires_before_the_start_or_when_nobody_is_waited_for():
    b = barrier(timeout=1.0)
    assert b.expire(1e9) == []
    b.start(0.0)
    for who in (SIM0, EST0, SIM1, EST1):
        b.finished_step(who, 0)
    assert b.expire(1e9) == [] and b.timeouts == 0


def test_the_late_steps_line_a_simulator_logs_is_read_back():
    from slip_sim.lockstep import LATE_STEPS_LOG, parse_late_steps
    log = ("[INFO] [1.0] [robot_0.simulator]: READY\n"
           f"[INFO] [2.0] [robot_0.simulator]: {LATE_STEPS_LOG.format(late=754, steps=13125)}\n")
    assert parse_late_steps(log) == (754, 13125)
    assert parse_late_steps("[INFO] nothing here\n") is None
