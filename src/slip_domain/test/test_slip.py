"""Slip from sensors (seed eq. 11-16), its inverse and the corrected kinematic model."""
import math

import numpy as np
import pytest

from slip_domain.slip import body_velocity, kinematic_rates, kinematics_from_slip, slip_from_measurements
from slip_sim.vehicle import TrackedVehicle

R_S, B = 0.0856, 0.606


def synthetic(n=200, seed=0):
    """World-frame signals built by hand from known body velocities and slips."""
    rng = np.random.default_rng(seed)
    beta_l = rng.uniform(-0.1, 0.1, n)
    beta_r = rng.uniform(-0.1, 0.1, n)
    alpha = rng.uniform(-1.2, 1.2, n)
    u = rng.uniform(0.05, 1.0, n)
    omega = rng.uniform(-1.5, 1.5, n)
    yaw = rng.uniform(-10, 10, n)  # unwrapped headings too
    v = u * np.tan(alpha)
    vx = np.array([math.cos(t) * a - math.sin(t) * b for t, a, b in zip(yaw, u, v)])
    vy = np.array([math.sin(t) * a + math.cos(t) * b for t, a, b in zip(yaw, u, v)])
    wheel_l = (u - omega * B / 2 + beta_l) / R_S
    wheel_r = (u + omega * B / 2 + beta_r) / R_S
    return dict(beta_l=beta_l, beta_r=beta_r, alpha=alpha, u=u, v=v, omega=omega, yaw=yaw,
                vx=vx, vy=vy, wheel_l=wheel_l, wheel_r=wheel_r)


def test_recovers_known_slips_to_1e_12():
    d = synthetic()
    bl, br, al = slip_from_measurements(d["wheel_l"], d["wheel_r"], d["vx"], d["vy"], d["yaw"], d["omega"])
    np.testing.assert_allclose(bl, d["beta_l"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(br, d["beta_r"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(al, d["alpha"], rtol=0, atol=1e-12)


def test_inverse_round_trip():
    d = synthetic(seed=1)
    vx, vy, om = kinematics_from_slip(d["wheel_l"], d["wheel_r"], d["beta_l"], d["beta_r"], d["alpha"], d["yaw"])
    np.testing.assert_allclose(vx, d["vx"], atol=1e-12)
    np.testing.assert_allclose(vy, d["vy"], atol=1e-12)
    np.testing.assert_allclose(om, d["omega"], atol=1e-12)
    bl, br, al = slip_from_measurements(d["wheel_l"], d["wheel_r"], vx, vy, d["yaw"], om)
    np.testing.assert_allclose(np.stack([bl, br, al]), np.stack([d["beta_l"], d["beta_r"], d["alpha"]]),
                               atol=1e-12)


def test_scalar_and_broadcast_shapes():
    out = slip_from_measurements(3.0, 7.0, 0.4, 0.1, 0.2, 0.5)
    assert all(np.ndim(o) == 0 for o in out)
    out = slip_from_measurements(np.ones((4, 1)), 2.0, np.zeros(3), 0.0, 0.0, 0.0)
    assert all(o.shape == (4, 3) for o in out)
    bx, by = body_velocity(0.0, 1.0, math.pi / 2)  # heading north, moving north: forward
    assert bx == pytest.approx(1.0) and by == pytest.approx(0.0, abs=1e-15)


def test_hand_example():
    # heading 90 deg, world velocity north 0.5 and west 0.05: body u = 0.5, v = +0.05 (to the left)
    bl, br, al = slip_from_measurements(6.0, 6.5, -0.05, 0.5, math.pi / 2, 0.2)
    assert bl == pytest.approx(R_S * 6.0 - (0.5 - 0.2 * B / 2))
    assert br == pytest.approx(R_S * 6.5 - (0.5 + 0.2 * B / 2))
    assert al == pytest.approx(math.atan2(0.05, 0.5))


def test_kinematic_rates_equal_seed_eq2_cos_form():
    rng = np.random.default_rng(2)
    v, th, al, om = rng.uniform(-1, 1, (4, 50))
    xd, yd, thd = kinematic_rates(v, om, th, al)
    # eq. 2 with the typo fixed: v / cos(alpha) * (cos(theta + alpha), sin(theta + alpha))
    np.testing.assert_allclose(xd, v / np.cos(al) * np.cos(th + al), atol=1e-12)
    np.testing.assert_allclose(yd, v / np.cos(al) * np.sin(th + al), atol=1e-12)
    np.testing.assert_allclose(thd, om)


def test_matches_simulator_body_frame():
    veh = TrackedVehicle(terrain=0.1)
    s = veh.step(3.0, 7.0, 2.0)
    bl, br, al = slip_from_measurements(s.wheel_l, s.wheel_r, veh.vx, veh.vy, s.theta, s.omega)
    assert bl == pytest.approx(R_S * s.wheel_l - (s.u - s.omega * B / 2), abs=1e-12)
    assert br == pytest.approx(R_S * s.wheel_r - (s.u + s.omega * B / 2), abs=1e-12)
    assert al == pytest.approx(math.atan2(s.v, s.u), abs=1e-12)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="vx"):
        slip_from_measurements(1.0, 1.0, float("nan"), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="track_spacing"):
        slip_from_measurements(1.0, 1.0, 0.0, 0.0, 0.0, 0.0, track_spacing=0.0)
    with pytest.raises(ValueError, match="broadcast"):
        slip_from_measurements(np.ones(2), np.ones(3), 0.0, 0.0, 0.0, 0.0)


def test_one_sample_path_equals_the_array_path():
    """slip_from_measurements of Python floats (the estimator's per-step call) takes a shortcut
    past the array checks; it must give the same bits as the array path."""
    rng = np.random.default_rng(3)
    cols = rng.uniform(-3, 3, (6, 500))
    arr = slip_from_measurements(*cols)
    for i in range(500):
        one = slip_from_measurements(*(float(c[i]) for c in cols))
        assert tuple(float(v) for v in one) == tuple(float(a[i]) for a in arr)
    with pytest.raises(ValueError, match="yaw must be finite"):
        slip_from_measurements(1.0, 1.0, 1.0, 1.0, float("inf"), 1.0)
