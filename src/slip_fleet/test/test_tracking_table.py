"""LapErrors: the per-lap table of the orchestrator (seed Fig. 5)."""
import warnings

import numpy as np

from slip_fleet.tracking_table import LapErrors, format_table
from slip_controller.trajectory import Trajectory


def test_lap_means_and_laps_not_reached_yet_are_nan_without_a_warning():
    tr = Trajectory()
    table = LapErrors(tr, [0.0, 0.0], laps=3)
    t = np.linspace(0.0, tr.time_for_laps(1.0) - 0.01, 200)          # lap 1 only
    ref = tr.sample(t, 0.0)
    table.add(0, t, ref.x + 0.03, ref.y, ref.theta + 0.01)        # robot 0: 3 cm, 0.01 rad off
    table.add(1, t, ref.x, ref.y - 0.01, ref.theta)               # robot 1: 1 cm
    with warnings.catch_warnings():
        warnings.simplefilter("error")                             # the fleet printed RuntimeWarnings
        xy, th = table.fleet()
        rows = table.rows()
    np.testing.assert_allclose([xy[0], th[0]], [0.02, 0.005], atol=1e-9)
    assert np.isnan(xy[1:]).all() and np.isnan(th[1:]).all()
    assert [r["samples"] for r in rows] == [400, 0, 0]
    assert "| 1 | 0.0200 | 0.0050 |" in format_table({"irls": rows})
