"""Reference trajectory (seed eq. 20-26), checked against independent numerics."""
import numpy as np
import pytest

from slip_controller.trajectory import SEED_VIA_POINTS, Trajectory, seeded_phases


def _menger_curvature(x, y):
    """Signed curvature of the circle through three consecutive points (no derivatives used)."""
    ax, ay = x[:-2], y[:-2]
    bx, by = x[1:-1], y[1:-1]
    cx, cy = x[2:], y[2:]
    cross = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    a = np.hypot(bx - ax, by - ay)
    b = np.hypot(cx - bx, cy - by)
    c = np.hypot(cx - ax, cy - ay)
    return 2.0 * cross / (a * b * c)


def test_via_points_at_knots():
    tr = Trajectory(ramp_time=0.0)
    n = len(SEED_VIA_POINTS)
    assert n == 17
    t = np.arange(n) * 50.0 / n
    ref = tr.sample(t)
    pts = np.array(SEED_VIA_POINTS)
    np.testing.assert_allclose(ref.x, pts[:, 0], atol=1e-12)
    np.testing.assert_allclose(ref.y, pts[:, 1], atol=1e-12)


def test_periodic_across_wrap():
    # Just before and just after the lap wrap the value and first and second
    # derivatives must agree; a non-periodic spline jumps by O(0.1) in them.
    tr = Trajectory(ramp_time=0.0, exact_omega_dot=True)
    d = 1e-11
    before = tr.sample(50.0 - d)
    after = tr.sample(50.0 + d)
    # omega_dot involves the third derivative, which a cubic spline does not keep continuous
    for name in ("x", "y", "v", "omega", "v_dot"):
        assert abs(getattr(before, name) - getattr(after, name)) < 1e-9, name
    # heading is continuous (unwrapped) across the wrap, not just equal mod 2 pi
    assert abs(before.theta - after.theta) < 1e-9
    assert before.lap == 1 and after.lap == 2
    # a full lap later the heading has gained one counter-clockwise turn
    assert tr.sample(60.0).theta - tr.sample(10.0).theta == pytest.approx(2 * np.pi, abs=1e-9)


def _away_from_knots(tr, t, phase, h):
    """Central differences of theta, v, omega see the spline's third-derivative jump at knots."""
    tau = tr.warp(t)[0] + phase
    knot_dt = tr.lap_time / len(SEED_VIA_POINTS)
    off = np.mod(tau, knot_dt)
    return np.minimum(off, knot_dt - off) > 3 * h


def test_derivatives_match_finite_differences_including_ramp():
    tr = Trajectory(ramp_time=5.0, exact_omega_dot=True)
    h = 1e-3
    t = np.arange(0.0, 60.0, h)
    phase = 13.0
    ref = tr.sample(t, phase=phase)
    ok = _away_from_knots(tr, t, phase, h)
    ok[:2] = ok[-2:] = False
    xd = np.gradient(ref.x, h)
    yd = np.gradient(ref.y, h)
    sl = slice(2, -2)
    # position derivative is v along theta (seed eq. 22-23 with the warp's chain rule)
    np.testing.assert_allclose(xd[sl], (ref.v * np.cos(ref.theta))[sl], atol=2e-6)
    np.testing.assert_allclose(yd[sl], (ref.v * np.sin(ref.theta))[sl], atol=2e-6)
    np.testing.assert_allclose(np.gradient(ref.theta, h)[ok], ref.omega[ok], atol=2e-5)
    np.testing.assert_allclose(np.gradient(ref.v, h)[ok], ref.v_dot[ok], atol=2e-5)
    np.testing.assert_allclose(np.gradient(ref.omega, h)[ok], ref.omega_dot[ok], atol=2e-5)


def test_omega_is_curvature_times_speed():
    tr = Trajectory(ramp_time=0.0)
    h = 1e-3
    t = np.arange(0.0, 50.0, h)
    ref = tr.sample(t)
    kappa = _menger_curvature(ref.x, ref.y)
    speed = np.hypot(np.diff(ref.x), np.diff(ref.y)) / h
    speed_mid = 0.5 * (speed[:-1] + speed[1:])
    ok = _away_from_knots(tr, t, 0.0, h)[1:-1]
    np.testing.assert_allclose(ref.omega[1:-1][ok], (kappa * speed_mid)[ok], atol=2e-5)
    # seed default omega_dot = 0 (eq. 26)
    assert np.all(ref.omega_dot == 0.0)


def test_ramp_starts_at_rest_and_is_continuous():
    tr = Trajectory(ramp_time=5.0)
    phase = 27.0
    r0 = tr.sample(0.0, phase=phase)
    start = Trajectory(ramp_time=0.0).sample(phase)
    assert (r0.x, r0.y) == pytest.approx((start.x, start.y), abs=1e-12)
    assert r0.v == 0.0 and r0.omega == 0.0 and r0.v_dot == 0.0
    assert r0.theta == pytest.approx(np.arctan2(np.sin(start.theta), np.cos(start.theta)), abs=1e-12)
    assert -np.pi <= r0.theta <= np.pi
    # continuity at the end of the ramp (position, v, v_dot) and no jump anywhere
    e = 1e-9
    a, b = tr.sample(5.0 - e, phase), tr.sample(5.0 + e, phase)
    for name in ("x", "y", "theta", "v", "omega", "v_dot"):
        assert abs(getattr(a, name) - getattr(b, name)) < 1e-7, name
    t = np.arange(0.0, 10.0, 1e-3)
    ref = tr.sample(t, phase)
    assert np.max(np.abs(np.diff(ref.v))) < 1e-3
    assert np.max(np.abs(np.diff(ref.v_dot))) < 1e-3
    # after the ramp the robot runs at the un-ramped speed, half a ramp behind
    late = tr.sample(20.0, phase)
    plain = Trajectory(ramp_time=0.0).sample(20.0 - 2.5, phase)
    assert (late.x, late.y, late.v) == pytest.approx((plain.x, plain.y, plain.v), abs=1e-12)


def test_length_and_speed_ranges_match_reference():
    tr = Trajectory()
    # independent polyline length on a fine grid
    t = np.linspace(0.0, 50.0, 200001)
    ref = Trajectory(ramp_time=0.0).sample(t)
    poly = np.sum(np.hypot(np.diff(ref.x), np.diff(ref.y)))
    assert tr.length == pytest.approx(poly, abs=1e-5)
    assert tr.length == pytest.approx(27.8, abs=0.1)
    assert ref.v.mean() == pytest.approx(0.56, abs=0.01)
    assert ref.v.min() == pytest.approx(0.34, abs=0.01)
    assert ref.v.max() == pytest.approx(0.89, abs=0.01)
    assert ref.omega.min() == pytest.approx(-0.71, abs=0.01)
    assert ref.omega.max() == pytest.approx(1.06, abs=0.01)
    assert np.min(np.abs(ref.v / ref.omega)) == pytest.approx(0.42, abs=0.01)
    # arc position runs 0 -> length over the lap
    assert ref.s[0] == 0.0 and ref.s[-2] == pytest.approx(tr.length, abs=1e-3)


def test_lap_counting():
    tr = Trajectory(ramp_time=5.0)
    t1 = tr.time_for_laps(1)
    assert t1 == pytest.approx(52.5)
    assert tr.lap_at(0.0) == 1
    assert tr.lap_at(t1 - 1e-6) == 1
    assert tr.lap_at(t1 + 1e-6) == 2
    assert tr.lap_at(tr.time_for_laps(3) + 1e-6) == 4
    # inside the ramp the inverse warp is consistent with the warp
    tq = tr.time_for_laps(0.01)
    assert float(tr.warp(tq)[0]) == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_array_equal(tr.lap_at(np.array([0.0, 60.0, 110.0])), [1, 2, 3])


def test_path_points():
    tr = Trajectory()
    p = tr.path_points(100)
    assert p.shape == (100, 3)
    assert (p[0, 0], p[0, 1]) == SEED_VIA_POINTS[0]
    assert np.all(np.abs(p[:, 2]) <= np.pi)


def test_seeded_phases():
    a = seeded_phases(5, 42)
    b = seeded_phases(5, 42)
    np.testing.assert_array_equal(a, b)
    gaps = np.diff(a)
    assert a[0] == 0.0 and np.all((gaps >= 5.0) & (gaps <= 10.0))
    assert 50.0 - a[-1] >= 5.0
    assert not np.array_equal(a, seeded_phases(5, 43))
    with pytest.raises(ValueError):
        seeded_phases(7, 0)


def test_bad_input_raises():
    with pytest.raises(ValueError):
        Trajectory(lap_time=0.0)
    with pytest.raises(ValueError):
        Trajectory(via_points=[(0, 0), (1, 1)])
    with pytest.raises(ValueError):
        Trajectory().sample(-1.0)
    with pytest.raises(ValueError):
        Trajectory().sample(np.nan)


def test_reference_sampler_equals_the_block_it_evaluates_and_falls_back_off_grid():
    from slip_controller.trajectory import ReferenceSampler
    tr = Trajectory(SEED_VIA_POINTS)
    step = 20_000_000
    sampler = ReferenceSampler(tr, 7.5, step, block=16)
    ks = [0, 1, 15, 16, 17, 40, 39, 3000]          # within, across and back before a block
    for k in ks:
        got = sampler.at_ns(k * step)
        want = tr.sample(np.array([k * step * 1e-9]), 7.5)   # the same vectorised evaluation
        for f in ("x", "y", "theta", "v", "omega", "v_dot", "omega_dot", "s"):
            assert getattr(got, f) == float(getattr(want, f)[0]), (k, f)
        assert got.lap == int(want.lap[0]) and isinstance(got.lap, int) and isinstance(got.x, float)
    off = sampler.at_ns(5 * step + 1)                # off the grid: sampled on its own
    assert off == tr.sample((5 * step + 1) * 1e-9, 7.5)
    with pytest.raises(ValueError):
        ReferenceSampler(tr, 0.0, 0)
