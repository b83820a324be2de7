"""ModelGuard: a robot keeps a new slip model only while it tracks better with it than the model
before it did on the same stretch of the loop a lap earlier."""
from __future__ import annotations

import math

import pytest

from slip_controller.model_guard import ModelGuard

LAP_NS = 1_000_000_000         # a 1 s lap
STEP_NS = 10_000_000           # 100 steps a lap


def drive(guard: ModelGuard, start_ns: int, end_ns: int, error: float) -> None:
    """Record one error at every step in (start_ns, end_ns]."""
    for t in range(start_ns + STEP_NS, end_ns + 1, STEP_NS):
        guard.record(t, error)


def test_models_that_track_no_worse_are_adopted():
    g = ModelGuard(0.03, 1.0)
    drive(g, 0, LAP_NS, 0.10)                          # lap 1: no model (the ramp)
    t, errors = LAP_NS, [0.05, 0.04, 0.0515, 0.041, 0.05, 0.04]
    assert g.offer(t, "m1") == "m1"
    for k, e in enumerate(errors, start=2):            # a model every half lap
        drive(g, t, t + LAP_NS // 2, e)
        t += LAP_NS // 2
        assert g.offer(t, f"m{k}") == f"m{k}"
    assert not g.held
    # the last judgement: m6 (0.04) against the stretch a lap earlier (m4, 0.041)
    v = g.last_verdict
    assert not v.reverted and v.error == pytest.approx(0.04) and v.earlier_error == pytest.approx(0.041)


def test_a_model_that_tracks_worse_sends_the_robot_back_for_good():
    g = ModelGuard(0.03, 1.0)
    drive(g, 0, LAP_NS, 0.10)
    t = LAP_NS
    assert g.offer(t, "m1", tag=1) == "m1"
    for k, e in ((2, 0.050), (3, 0.040)):
        drive(g, t, t + LAP_NS // 2, e)
        t += LAP_NS // 2
        assert g.offer(t, f"m{k}", tag=k) == f"m{k}"
    drive(g, t, t + LAP_NS // 2, 0.052)                # m3 over lap 2's first half: 4 % worse than m1
    t += LAP_NS // 2
    assert g.offer(t, "m4", tag=4) == "m1"
    v = g.last_verdict
    assert v.reverted and v.tag == 1 and v.error == pytest.approx(0.052) and v.earlier_error == pytest.approx(0.05)
    assert g.held
    drive(g, t, t + LAP_NS, 0.2)                       # held: nothing later is adopted or judged
    assert g.offer(t + LAP_NS, "m5") is None and g.last_verdict is v


def test_a_stretch_driven_without_a_model_is_no_reference():
    g = ModelGuard(0.0, 1.0)
    drive(g, 0, LAP_NS, 0.01)                          # lap 1, no model, very low error
    assert g.offer(LAP_NS, "m1") == "m1"
    drive(g, LAP_NS, 3 * LAP_NS // 2, 0.05)
    assert g.offer(3 * LAP_NS // 2, "m2") == "m2"      # m1 against lap 1: not judged
    assert g.last_verdict is None


def test_rounds_of_one_update_replace_each_other_unjudged():
    g = ModelGuard(0.0, 1.0)
    drive(g, 0, LAP_NS, 0.1)
    t = LAP_NS
    assert g.offer(t, "m1 round 1") == "m1 round 1"
    assert g.offer(t, "m1 round 2") == "m1 round 2"     # same instant: another round of the update
    for k, e in ((2, 0.05), (3, 0.04)):
        drive(g, t, t + LAP_NS // 2, e)
        t += LAP_NS // 2
        g.offer(t, f"m{k}")
    drive(g, t, t + LAP_NS // 2, 0.06)
    t += LAP_NS // 2
    assert g.offer(t, "m4") == "m1 round 2"            # back to the model that drove it: the last round


def test_non_finite_errors_and_repeated_steps_are_not_counted():
    g = ModelGuard(0.03, 1.0)
    g.record(10, 0.02)
    g.record(10, 5.0)              # the same step again
    g.record(5, 5.0)               # out of order
    g.record(20, math.nan)
    g.record(30, 0.04)
    assert g.mean_error(0, 30) == pytest.approx(0.03)
    assert math.isnan(g.mean_error(20, 25))


def test_a_long_run_keeps_a_bounded_history_and_still_judges():
    g = ModelGuard(0.03, 1.0)
    t = 0
    drive(g, 0, LAP_NS, 0.1)
    t = LAP_NS
    g.offer(t, "m1")
    for k in range(2, 200):        # 100 laps, a model every half lap, each as good as the one before
        drive(g, t, t + LAP_NS // 2, 0.05)
        t += LAP_NS // 2
        assert g.offer(t, f"m{k}") == f"m{k}"
    assert len(g._t) < 4096 + 4 * 100
    drive(g, t, t + LAP_NS // 2, 0.06)
    assert g.offer(t + LAP_NS // 2, "last") == "m197"


@pytest.mark.parametrize("tolerance, lap_time", [(-0.1, 1.0), (math.nan, 1.0), (True, 1.0), (0.03, 0.0),
                                                 (0.03, math.inf)])
def test_arguments_are_checked(tolerance, lap_time):
    with pytest.raises(ValueError):
        ModelGuard(tolerance, lap_time)
