"""Fleet configuration: start gaps that fit the lap."""
import pytest

from slip_bringup.fleet_config import load_config, make_plan, start_gaps


def test_auto_start_gaps_keep_the_seed_ones_while_they_fit_and_scale_beyond():
    assert start_gaps("auto", 5, 50.0) == (5.0, 10.0)           # the seed's experiment
    lo, hi = start_gaps("auto", 10, 50.0)
    assert (lo, hi) == (2.5, 5.0) and 9 * hi + lo <= 50.0
    for n in (2, 6, 10, 40):
        lo, hi = start_gaps("auto", n, 50.0)
        assert 0 < lo <= hi and (n - 1) * hi + lo <= 50.0


def test_explicit_gaps_that_do_not_fit_are_refused_with_what_to_set():
    assert start_gaps([3, 4], 10, 50.0) == (3.0, 4.0)
    with pytest.raises(ValueError, match=r"10 robots need .* set trajectory.start_gap=auto or at most \[2.5, 5\]"):
        start_gaps([5.0, 10.0], 10, 50.0)
    with pytest.raises(ValueError, match="auto"):
        start_gaps("five", 3, 50.0)


def test_ten_robots_plan_with_the_default_config():
    plan = make_plan(load_config(None, {"robots": 10}))
    gaps = plan.phases[1:] - plan.phases[:-1]
    assert len(plan.phases) == 10 and gaps.min() >= 2.5 and gaps.max() <= 5.0
    five = make_plan(load_config(None, {"robots": 5}))
    seed_gaps = make_plan(load_config(None, {"robots": 5, "trajectory.start_gap": [5.0, 10.0]}))
    assert list(five.phases) == list(seed_gaps.phases)


def test_strategy_replay_needs_a_replay_file_for_every_robot(tmp_path):
    import numpy as np

    from slip_controller.replay import REPLAY_ROWS, save_replay

    with pytest.raises(ValueError, match="controller.replay_file"):
        make_plan(load_config(None, {"strategy": "replay", "robots": 2}))
    path = tmp_path / "replay.npz"
    save_replay(path, [np.zeros((len(REPLAY_ROWS), 10))] * 2, 0.02)
    make_plan(load_config(None, {"strategy": "replay", "robots": 2, "controller.replay_file": str(path)}))
    with pytest.raises(ValueError, match="not robot 2"):
        make_plan(load_config(None, {"strategy": "replay", "robots": 3, "controller.replay_file": str(path)}))
