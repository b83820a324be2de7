"""LapErrors: the per-lap table of the orchestrator (seed Fig. 5)."""
import warnings

import numpy as np
import pytest

from slip_bringup.tracking_table import LapErrors, format_course_table, format_table, side_slip_angle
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


def test_course_error_is_the_direction_of_motion_against_the_path():
    """A robot on the path that crabs by alpha with its body turned by -alpha (what eq. 8-9 steer
    to) has |e_theta| = |alpha| and no course error; one pointing along the path while it slips
    sideways has the course error |alpha|."""
    tr = Trajectory()
    t = np.linspace(1.0, tr.time_for_laps(1.0) - 0.01, 300)
    ref = tr.sample(t, 0.0)
    alpha = 0.03 * np.sin(t)                                          # rad, both signs
    speed = 0.4
    u, v = speed * np.cos(alpha), speed * np.sin(alpha)              # body twist with that side slip
    table = LapErrors(tr, [0.0, 0.0], laps=1)
    table.add(0, t, ref.x, ref.y, ref.theta - alpha, side_slip_angle(u, v))
    table.add(1, t, ref.x, ref.y, ref.theta, side_slip_angle(u, v))
    course, (_, th) = table.per_robot_course(), table.per_robot()
    np.testing.assert_allclose(course[:, 0], [0.0, np.abs(alpha).mean()], atol=1e-12)
    np.testing.assert_allclose(th[:, 0], [np.abs(alpha).mean(), 0.0], atol=1e-12)
    row = table.rows()[0]
    assert row["course_error_rad"] == pytest.approx(np.abs(alpha).mean() / 2, abs=1e-12)
    assert "| 1 | 0.0000 |" in format_course_table({"a": [{"course_error_rad": 0.0}]})


def test_course_error_skips_a_robot_at_rest_and_poses_without_a_twist():
    tr = Trajectory()
    t = np.linspace(1.0, 20.0, 50)
    ref = tr.sample(t, 0.0)
    u = np.full(t.size, 0.3)
    u[:10] = 0.0                                                        # at rest: no direction of motion
    alpha = side_slip_angle(u, np.zeros(t.size))
    assert np.isnan(alpha[:10]).all() and (alpha[10:] == 0.0).all()
    table = LapErrors(tr, [0.0, 0.0], laps=1)
    table.add(0, t, ref.x, ref.y, ref.theta + 0.02, alpha)
    table.add(1, t, ref.x, ref.y, ref.theta + 0.02)                      # no twist: xy and theta only
    course = table.per_robot_course()
    assert course[0, 0] == pytest.approx(0.02, abs=1e-12) and np.isnan(course[1, 0])
    assert table.rows()[0]["course_error_rad"] == pytest.approx(0.02, abs=1e-12)   # over robot 0 only
    assert [r["samples"] for r in table.rows()] == [100]
    assert format_course_table({"old": [{"lap": 1, "xy_error_m": 0.1, "theta_error_rad": 0.1}]}) == ""
