"""GuardedLearner: a new model is kept only while the fleet tracks better with it than the model
before it did on the same stretch of the loop a lap earlier."""
from types import SimpleNamespace

import numpy as np
import pytest

from slip_offline.learning_loop import GuardedLearner, OnlineLearningFleet


class CountingLearner:
    """Returns model 1, 2, 3, ... at its updates."""

    def __init__(self) -> None:
        self.fits = 0

    def add_samples(self, *args):
        return np.ones(np.asarray(args[1]).shape, dtype=bool)

    def update(self):
        self.fits += 1
        return f"model {self.fits}", {"fit": self.fits}


def run_windows(guard: GuardedLearner, errors: list[float]) -> list:
    """One update after each window's errors (window 0: before the first model)."""
    out = []
    for e in errors:
        guard.track(np.array([e, e]))
        out.append(guard.update()[0])
    return out


def test_a_model_that_tracks_no_worse_replaces_the_one_before():
    guard = GuardedLearner(CountingLearner(), 0.03)
    # windows 3.. within 3 % of the window a lap (two updates) before
    got = run_windows(guard, [0.10, 0.05, 0.04, 0.0515, 0.0410, 0.05, 0.041])
    assert got == [f"model {k}" for k in range(1, 8)]
    assert guard.reverted_at is None


def test_a_model_that_tracks_worse_is_sent_back_and_the_earlier_one_kept():
    inner = CountingLearner()
    guard = GuardedLearner(inner, 0.03)
    # window 3 (model 3) at 0.052 against window 1 (model 1) at 0.050: 4 % worse
    got = run_windows(guard, [0.10, 0.050, 0.040, 0.052, 0.030, 0.030])
    assert got[:3] == ["model 1", "model 2", "model 3"]
    assert got[3] == "model 1"                 # back to the model that drove that stretch
    assert got[4:] == [None, None]             # kept: nothing fitted after
    assert inner.fits == 3 and guard.reverted_at == 3


def test_lap_one_and_two_are_never_judged():
    # window 2 (model 2) far worse than window 0 (no model, the ramp): not a reason to go back
    guard = GuardedLearner(CountingLearner(), 0.0)
    assert run_windows(guard, [0.01, 0.02, 0.05]) == ["model 1", "model 2", "model 3"]


def test_a_refused_fit_keeps_the_model_in_use_as_the_one_to_go_back_to():
    class Refusing(CountingLearner):
        def update(self):
            self.fits += 1
            return (None, {}) if self.fits == 1 else (f"model {self.fits}", {})

    guard = GuardedLearner(Refusing(), 0.0)
    # model 1 refused (nothing to go back to for window 3): keeps learning
    # window 4 (model 4) worse than window 2 (model 2): back to model 2
    assert run_windows(guard, [0.1, 0.05, 0.04, 0.06, 0.05]) == [None, "model 2", "model 3", "model 4", "model 2"]


def test_non_finite_errors_are_not_counted():
    guard = GuardedLearner(CountingLearner(), 0.03)
    guard.track(np.array([0.02, np.nan, np.inf]))
    guard.update()
    assert guard.window_errors == [pytest.approx(0.02)]


@pytest.mark.parametrize("bad", [-0.1, float("nan"), True, "0.1"])
def test_tolerance_is_checked(bad):
    with pytest.raises(ValueError):
        GuardedLearner(CountingLearner(), bad)


def test_the_fleet_hooks_give_it_the_position_errors_and_swap_back():
    guard = GuardedLearner(CountingLearner(), 0.03)
    steps = [10, 20, 30, 40]
    hooks = OnlineLearningFleet(guard, 2, steps, track_spacing=0.6, sprocket_radius=0.1)
    views = hooks.predictors()
    seen = []
    for k in range(1, 41):
        # robot 0 on its reference, robot 1 off it by d: a window's error is d / 2
        d = 0.5 if k <= 10 else (0.1 if k <= 30 else 0.2)
        refs = [SimpleNamespace(x=1.0, y=2.0), SimpleNamespace(x=1.0, y=2.0)]
        meas = [SimpleNamespace(x=1.0, y=2.0, wheel_l=1.0, wheel_r=1.0, vx=0.1, vy=0.0, yaw=0.0, yaw_rate=0.0),
                SimpleNamespace(x=1.0, y=2.0 + d, wheel_l=1.0, wheel_r=1.0, vx=0.1, vy=0.0, yaw=0.0,
                                yaw_rate=0.0)]
        hooks.before_control(k, 0.01 * k, None, meas, refs)
        hooks.after_control(k, 0.01 * k, meas, np.zeros(2), np.zeros(2))
        if k in steps:
            seen.append([v.inner for v in views])
    assert guard.window_errors == pytest.approx([0.25, 0.05, 0.05, 0.1])
    # window 3 (model 3) twice window 1's (model 1, the same stretch a lap before): back to model 1
    assert seen == [["model 1"] * 2, ["model 2"] * 2, ["model 3"] * 2, ["model 1"] * 2]
