"""Lyapunov controller (seed eq. 3-10, 19) on a kinematic model integrated here."""
from dataclasses import astuple
from types import SimpleNamespace

import numpy as np
import pytest

from slip_controller.lyapunov import (
    ControllerGains,
    compensate,
    lyapunov_control,
    lyapunov_derivative,
    lyapunov_value,
    tracking_errors,
    wheel_speeds,
)
from slip_controller.trajectory import ReferenceSample, Trajectory


def _alpha_const(t):
    return 0.0, 0.0


def _alpha_wave(t):
    # slowly varying side slip, with its exact rate
    return 0.08 * np.sin(0.4 * t), 0.032 * np.cos(0.4 * t)


def _run(alpha_fn, gains, x0_offset, dt=0.01, t_end=30.0):
    """RK4 of the side-slip kinematic model (docs/model.md 7) with the control law at every stage."""
    tr = Trajectory(ramp_time=0.0)
    n = int(round(t_end / dt))
    half = tr.sample(np.arange(2 * n + 1) * (dt / 2))  # reference at every RK4 stage time

    def f(k2, s):  # k2 = index on the half-step grid
        ref = ReferenceSample(*(np.asarray(getattr(half, name))[k2] for name in
                                ("x", "y", "theta", "v", "omega", "v_dot", "omega_dot", "lap", "s")))
        a, a_dot = alpha_fn(k2 * dt / 2)
        v, w, _ = lyapunov_control(s, ref, a, a_dot, gains)
        th = s[2]
        return np.array([v * (np.cos(th) - np.sin(th) * np.tan(a)),
                         v * (np.sin(th) + np.cos(th) * np.tan(a)), w])

    r0 = tr.sample(0.0)
    s = np.array([r0.x, r0.y, r0.theta]) + np.asarray(x0_offset)
    ts = np.arange(n + 1) * dt
    states = [s]
    for k in range(n):
        k1 = f(2 * k, s)
        k2 = f(2 * k + 1, s + dt / 2 * k1)
        k3 = f(2 * k + 1, s + dt / 2 * k2)
        k4 = f(2 * k + 2, s + dt * k3)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(s)
    states = np.array(states)
    ref = tr.sample(ts)
    err = tracking_errors(states[:, 0], states[:, 1], states[:, 2], ref.x, ref.y, ref.theta)
    alpha = np.array([alpha_fn(t)[0] for t in ts])
    V = lyapunov_value(err.e_xy, err.e_theta, alpha)
    Vdot = lyapunov_derivative(err.e_xy, err.psi, states[:, 2], err.e_theta, alpha, gains)
    return ts, states, err, V, Vdot


@pytest.mark.parametrize("alpha_fn", [_alpha_const, _alpha_wave])
def test_converges_and_lyapunov_decreases(alpha_fn):
    gains = ControllerGains(k_p=10.0, k_theta=1.0)
    # start 0.3 m off the path, 0.4 rad off heading, with a 2 pi heading offset on top
    ts, states, err, V, Vdot = _run(alpha_fn, gains, (0.2, -0.22, 0.4 + 2 * np.pi))
    assert err.e_xy[0] > 0.29
    assert np.all(err.e_xy[ts > 25.0] < 1e-4)
    assert np.all(np.abs(err.e_theta[ts > 25.0] + alpha_fn(ts[ts > 25.0])[0]) < 2e-3)
    # V never increases and eq. 10 is non-positive along the run
    assert np.all(np.diff(V) <= 1e-10)
    assert np.all(Vdot <= 0.0)
    # eq. 10 is the actual time derivative of eq. 7 along the closed loop
    dt = ts[1] - ts[0]
    np.testing.assert_allclose(np.diff(V) / dt, 0.5 * (Vdot[1:] + Vdot[:-1]), rtol=1e-2, atol=1e-6)


def test_slip_free_control_without_alpha_fails_under_side_slip():
    # Sanity check that the test model above is sensitive to alpha: ignoring a
    # 0.08 rad side slip leaves a steady cross-track error.
    tr = Trajectory(ramp_time=0.0)
    gains = ControllerGains()
    dt, a = 0.01, 0.08
    r0 = tr.sample(0.0)
    s = np.array([r0.x, r0.y, r0.theta])
    errs = []
    for t in np.arange(0.0, 20.0, dt):
        v, w, e = lyapunov_control(s, tr.sample(t), 0.0, 0.0, gains)
        errs.append(e.e_xy)
        th = s[2]
        s = s + dt * np.array([v * (np.cos(th) - np.sin(th) * np.tan(a)),
                               v * (np.sin(th) + np.cos(th) * np.tan(a)), w])
    assert np.mean(errs[-500:]) > 3e-3


def test_heading_branch_does_not_matter():
    ref = ReferenceSample(x=1.0, y=2.0, theta=0.3 + 4 * np.pi, v=0.5, omega=0.2, v_dot=0.0,
                          omega_dot=0.0, lap=1, s=0.0)
    base = lyapunov_control((1.1, 1.95, 0.5), ref, 0.03, 0.01)
    for k in (-2, -1, 1, 3):
        out = lyapunov_control((1.1, 1.95, 0.5 + 2 * np.pi * k), ref, 0.03, 0.01)
        assert out[0] == pytest.approx(base[0], abs=1e-12)
        assert out[1] == pytest.approx(base[1], abs=1e-12)


def test_control_law_hand_computed():
    # eq. 8-9 written out for one configuration
    ref = ReferenceSample(x=0.0, y=0.0, theta=0.2, v=0.6, omega=0.1, v_dot=0.0,
                          omega_dot=0.0, lap=1, s=0.0)
    x, y, th, a, a_dot = 0.05, -0.02, 0.25, 0.04, 0.02
    g = ControllerGains(k_p=10.0, k_theta=3.0)
    v, w, e = lyapunov_control((x, y, th), ref, a, a_dot, g)
    exy, psi, eth = np.hypot(x, y), np.arctan2(y, x), th - 0.2
    delta = th + 0.2
    dv = -10.0 * exy * np.cos(psi - (th + a))
    dw = -0.6 * exy * np.sin(psi - (a + delta) / 2) / np.cos((eth + a) / 2) - 3.0 * np.sin(eth + a) - a_dot
    assert v == pytest.approx((0.6 + dv) * np.cos(a), abs=1e-14)
    assert w == pytest.approx(0.1 + dw, abs=1e-14)
    assert e.e_xy == pytest.approx(exy)


def test_singular_cosine_is_guarded():
    ref = ReferenceSample(x=0.0, y=0.0, theta=0.0, v=0.5, omega=0.0, v_dot=0.0,
                          omega_dot=0.0, lap=1, s=0.0)
    a = 0.05
    for th in (np.pi - a, -np.pi - a, np.pi - a + 1e-9):
        v, w, _ = lyapunov_control((0.1, 0.1, th), ref, a, 0.0)
        assert np.isfinite(v) and np.isfinite(w) and abs(w) < 1e3


def test_wheel_speeds_and_compensation():
    B, r = 0.606, 0.0856
    ql, qr = wheel_speeds(0.5, 0.4, B, r)
    # back to the body twist independently
    assert r * (ql + qr) / 2 == pytest.approx(0.5)
    assert r * (qr - ql) / B == pytest.approx(0.4)
    bl, br = -0.02, 0.03
    cl, cr = compensate(ql, qr, bl, br, r)
    # the track ground speed r q - beta (seed eq. 15) equals the desired r q_des
    assert r * cl - bl == pytest.approx(r * ql)
    assert r * cr - br == pytest.approx(r * qr)
    arr = wheel_speeds(np.array([0.5, 0.2]), np.array([0.4, 0.0]), B, r)
    assert arr[0].shape == (2,)


def test_bad_input_raises():
    with pytest.raises(ValueError):
        ControllerGains(k_p=-1.0)
    with pytest.raises(ValueError):
        ControllerGains(k_theta=float("nan"))
    ref = ReferenceSample(0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1, 0.0)
    with pytest.raises(ValueError):
        lyapunov_control((np.nan, 0.0, 0.0), ref, 0.0, 0.0)
    with pytest.raises(ValueError):
        wheel_speeds(0.5, 0.1, 0.0, 0.0856)


def test_one_robot_in_floats_is_the_array_path_bit_for_bit():
    """The controller node's call (Python floats) takes a scalar path; it must give exactly what
    the numpy path gives (0-d arrays), or a lockstep run's per-lap table would drift."""
    rng = np.random.default_rng(11)
    gains = ControllerGains(10.0, 3.0)
    for _ in range(2000):
        v = rng.normal(size=12).tolist()
        ref = SimpleNamespace(x=v[0], y=v[1], theta=4.0 * v[2], v=abs(v[3]), omega=v[4])
        ref_arr = SimpleNamespace(**{k: np.float64(val) for k, val in vars(ref).items()})
        state = (v[5], v[6], 5.0 * v[7])
        a = lyapunov_control(state, ref, 0.1 * v[8], 0.1 * v[9], gains)
        b = lyapunov_control(tuple(np.float64(s) for s in state), ref_arr, np.float64(0.1 * v[8]),
                             np.float64(0.1 * v[9]), gains)
        assert type(a[0]) is float and (a[0], a[1]) == (float(b[0]), float(b[1]))
        assert astuple(a[2]) == tuple(float(e) for e in astuple(b[2]))
        assert wheel_speeds(v[3], v[4], 0.5, 0.1) == wheel_speeds(np.float64(v[3]), np.float64(v[4]), 0.5, 0.1)
        assert compensate(v[3], v[4], v[10], v[11], 0.1) == compensate(*(np.float64(q) for q in v[3:5] + v[10:12]), 0.1)
