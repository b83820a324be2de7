"""Sensor noise model (seed eq. 1, Table I)."""
import numpy as np
import pytest

from slip_sim.sensors import Measurement, SensorModel, SensorNoise
from slip_sim.vehicle import VehicleState

STATE = VehicleState(x=1.5, y=-2.0, theta=0.7, u=0.45, v=-0.03, omega=0.4, wheel_l=3.5, wheel_r=7.0)
FIELDS = ("wheel_l", "wheel_r", "x", "y", "vx", "vy", "yaw", "yaw_rate")


def truth():
    c, s = np.cos(STATE.theta), np.sin(STATE.theta)
    return np.array([3.5, 7.0, 1.5, -2.0, c * 0.45 + s * 0.03, s * 0.45 - c * 0.03, 0.7, 0.4])


def as_array(m: Measurement):
    return np.array([getattr(m, f) for f in FIELDS])


def test_table_i_defaults():
    n = SensorNoise()
    assert (n.encoder_sigma, n.gps_velocity_sigma, n.gyro_sigma) == (0.01, 0.02, 0.01)
    assert (n.gps_position_sigma, n.yaw_sigma, n.enabled) == (0.002, 0.001, True)


def test_noise_off_is_ground_truth_exactly():
    model = SensorModel(SensorNoise(enabled=False), seed=1)
    m = model.measure(STATE, stamp=12.5)
    np.testing.assert_array_equal(as_array(m), truth())
    assert m.vx == STATE.vx and m.vy == STATE.vy
    assert m.stamp == 12.5
    assert all(v == 0.0 for v in model.covariances().values())


def test_noise_statistics_match_sigma():
    noise = SensorNoise()
    model = SensorModel(noise, seed=123)
    n = 20000
    samples = np.array([as_array(model.measure(STATE, 0.0)) for _ in range(n)]) - truth()
    sig = np.array([0.01, 0.01, 0.002, 0.002, 0.02, 0.02, 0.001, 0.01])
    mean, std = samples.mean(axis=0), samples.std(axis=0)
    assert np.all(np.abs(mean) < 4 * sig / np.sqrt(n))
    assert np.all(np.abs(std / sig - 1) < 0.03)
    # channels are independent
    corr = np.corrcoef(samples.T)
    assert np.all(np.abs(corr[~np.eye(8, dtype=bool)]) < 0.05)


def test_same_seed_same_draws():
    a = SensorModel(SensorNoise(), seed=7)
    b = SensorModel(SensorNoise(), seed=7)
    c = SensorModel(SensorNoise(), seed=8)
    ma = [as_array(a.measure(STATE, t)) for t in range(5)]
    mb = [as_array(b.measure(STATE, t)) for t in range(5)]
    mc = [as_array(c.measure(STATE, t)) for t in range(5)]
    np.testing.assert_array_equal(ma, mb)
    assert not np.allclose(ma, mc)
    g = np.random.default_rng(7)
    assert np.array_equal(as_array(SensorModel(SensorNoise(), seed=g).measure(STATE, 0)), ma[0])


def test_covariances_and_validation():
    cov = SensorModel(SensorNoise(), seed=0).covariances()
    assert cov["wheel"] == pytest.approx(1e-4) and cov["velocity"] == pytest.approx(4e-4)
    assert cov["yaw_rate"] == pytest.approx(1e-4) and cov["position"] == pytest.approx(4e-6)
    assert cov["yaw"] == pytest.approx(1e-6)
    with pytest.raises(ValueError, match="encoder_sigma"):
        SensorNoise(encoder_sigma=-0.1)
    with pytest.raises(ValueError, match="unknown"):
        SensorModel.from_config({"gps_sigma": 0.1}, seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        SensorModel(SensorNoise(), seed=0).measure(VehicleState(x=float("nan")), 0.0)
