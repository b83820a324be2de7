"""Tracked-vehicle physics (Wong firm ground, docs/model.md section 2) and its integrator."""
import math

import numpy as np
import pytest

from slip_domain.terrain import TerrainMap
from slip_sim.vehicle import (
    TrackContact,
    TrackedVehicle,
    VehicleBatch,
    VehicleParams,
    VehicleState,
    body_acceleration,
    wheel_speeds_for,
)

P = VehicleParams()
R_S, B = 0.0856, 0.606  # typed again: sprocket radius and track spacing of the MAXXII


def body_slips(s: VehicleState):
    """Slips straight from body velocities (eq. 14-16 without the world rotation)."""
    beta_l = R_S * s.wheel_l - (s.u - s.omega * B / 2)
    beta_r = R_S * s.wheel_r - (s.u + s.omega * B / 2)
    return np.array([beta_l, beta_r, math.atan2(s.v, s.u)])


def steady(wl, wr, mu=0.1, t=4.0, dt=0.01, **kw):
    veh = TrackedVehicle(terrain=mu, dt=dt, **kw)
    veh.step(wl, wr, t)
    return body_slips(veh.state), veh


def test_params_defaults_and_normal_stress():
    assert (P.mass, P.inertia_z, P.track_spacing, P.sprocket_radius) == (61.05, 4.5, 0.606, 0.0856)
    assert (P.contact_length, P.track_width, P.n_long, P.n_lat) == (0.5, 0.1, 60, 6)
    assert P.normal_stress == pytest.approx(61.05 * 9.81 / (2 * 0.5 * 0.1))
    assert P.normal_stress == pytest.approx(5989, abs=1)
    c = TrackContact(P)
    assert c.num_elements == 720
    # the elements tile both contact patches: total area 2 l b
    assert c.dA * c.num_elements == pytest.approx(2 * 0.5 * 0.1)
    # full sliding on mu: total friction force = mu m g
    Fx, Fy, Mz = c.forces(1.0, 0.0, 0.0, 0.0, 0.0, 0.1)
    assert Fx[0] == pytest.approx(-0.1 * 61.05 * 9.81, rel=1e-6)
    assert abs(Fy[0]) < 1e-9 and abs(Mz[0]) < 1e-9


def test_bad_params_raise():
    with pytest.raises(ValueError, match="mass"):
        VehicleParams(mass=-1.0)
    with pytest.raises(ValueError, match="n_long"):
        VehicleParams(n_long=0)
    with pytest.raises(ValueError, match="dt"):
        TrackedVehicle(dt=0.0)
    veh = TrackedVehicle()
    with pytest.raises(ValueError, match="finite"):
        veh.step(float("nan"), 1.0, 0.01)
    with pytest.raises(ValueError, match="duration"):
        veh.step(1.0, 1.0, -0.01)


@pytest.mark.parametrize("mu", [0.1, 0.3])
def test_straight_driving_has_no_slip(mu):
    slips, veh = steady(5.0, 5.0, mu=mu, t=3.0)
    assert np.all(np.abs(slips) < 1e-6)
    s = veh.state
    assert s.u == pytest.approx(5.0 * R_S, abs=1e-6)
    assert abs(s.y) < 1e-9 and abs(s.theta) < 1e-9


def test_turn_signs_and_prototype_numbers():
    # docs/model.md 8b (an independent prototype): wheels (3, 7) rad/s give alpha = -0.062 rad at
    # mu = 0.1 and -0.020 at mu = 0.3, beta_L = -0.021 and -0.022 m/s
    s1, veh = steady(3.0, 7.0, mu=0.1)
    s3, _ = steady(3.0, 7.0, mu=0.3)
    assert veh.state.omega > 0  # a left turn (REP-103)
    assert s1[0] < 0 < s1[1]  # inner (left) track beta < 0, outer beta > 0
    assert s1[2] < 0  # the body slides outward (to the right) in a left turn
    assert s1[2] == pytest.approx(-0.062, abs=0.002)
    assert s3[2] == pytest.approx(-0.020, abs=0.001)
    assert s1[0] == pytest.approx(-0.021, abs=0.001)
    assert s3[0] == pytest.approx(-0.022, abs=0.001)


def test_lower_friction_larger_side_slip_about_inverse():
    a = {mu: steady(3.0, 7.0, mu=mu)[0][2] for mu in (0.1, 0.2)}
    ratio = a[0.1] / a[0.2]
    assert 1.6 < ratio < 2.5  # roughly 1/mu
    b = {mu: steady(3.0, 7.0, mu=mu)[0][0] for mu in (0.1, 0.2)}
    assert b[0.1] == pytest.approx(b[0.2], rel=0.15)  # |beta| barely depends on mu


def test_mirrored_turns_mirror_slips():
    left, vl = steady(3.0, 7.0)
    right, vr = steady(7.0, 3.0)
    assert right[0] == pytest.approx(left[1], abs=1e-9)  # outer left = outer right of the mirror
    assert right[1] == pytest.approx(left[0], abs=1e-9)
    assert right[2] == pytest.approx(-left[2], abs=1e-9)
    assert vr.state.y == pytest.approx(-vl.state.y, abs=1e-9)
    assert vr.state.x == pytest.approx(vl.state.x, abs=1e-9)


def test_reversing_is_the_fore_aft_mirror():
    # reflecting body x maps (wl, wr) -> (-wl, -wr), u -> -u, omega -> -omega, v -> v;
    # this only holds if reversing tracks take their entry edge at the rear
    fwd, vf = steady(3.0, 7.0)
    rev, vb = steady(-3.0, -7.0)
    sf, sb = vf.state, vb.state
    assert sb.u == pytest.approx(-sf.u, abs=1e-9)
    assert sb.v == pytest.approx(sf.v, abs=1e-9)
    assert sb.omega == pytest.approx(-sf.omega, abs=1e-9)
    assert rev[0] == pytest.approx(-fwd[0], abs=1e-9)
    assert rev[1] == pytest.approx(-fwd[1], abs=1e-9)


def test_at_rest_with_zero_command_stays_at_rest():
    veh = TrackedVehicle(terrain=TerrainMap.seed_default(),
                         state=VehicleState(x=1.0, y=-2.0, theta=0.3))
    for _ in range(1000):
        s = veh.step(0.0, 0.0, 0.01)
    assert (abs(s.x - 1.0), abs(s.y + 2.0), abs(s.theta - 0.3)) < (1e-9, 1e-9, 1e-9)
    assert max(abs(s.u), abs(s.v), abs(s.omega)) < 1e-12
    assert veh.forces() == (0.0, 0.0, 0.0)


def test_coasting_stops_without_creep_and_euler_would_chatter():
    start = VehicleState(u=0.3, v=0.05, omega=0.2)
    veh = TrackedVehicle(terrain=0.1, state=start)
    veh.step(0.0, 0.0, 5.0)  # decelerates at about mu g: stopped after ~0.35 s
    s5 = veh.state
    s10 = veh.step(0.0, 0.0, 5.0)
    assert max(abs(s10.x - s5.x), abs(s10.y - s5.y), abs(s10.theta - s5.theta)) < 1e-9
    # evidence for the integrator choice: forward Euler at the same dt keeps sliding back and forth
    eul = TrackedVehicle(terrain=0.1, state=start, integrator="euler")
    eul.step(0.0, 0.0, 5.0)
    e5 = eul.state
    e10 = eul.step(0.0, 0.0, 5.0)
    assert max(abs(e10.x - e5.x), abs(e10.y - e5.y)) > 1e-4


def test_halving_dt_changes_steady_slip_by_less_than_two_percent():
    for wl, wr in ((3.0, 7.0), (-2.0, 9.0)):  # an easy turn and one with the inner track reversing
        a, _ = steady(wl, wr, t=5.0, dt=0.01)
        b, _ = steady(wl, wr, t=5.0, dt=0.005)
        assert np.all(np.abs(a - b) <= 0.02 * np.abs(b)), (wl, wr, a, b)


def test_no_nan_over_command_sweep_including_zero_and_reversing():
    vals = np.array([-10.0, -3.0, 0.0, 0.5, 3.0, 10.0])
    wl, wr = (g.ravel() for g in np.meshgrid(vals, vals, indexing="ij"))
    batch = VehicleBatch(wl.size, terrain=TerrainMap.seed_default())
    batch.step(wl, wr, 0.5)
    batch.step(-wl, wr, 0.5)  # tracks reversing mid-run, passing through zero speed
    batch.step(0.0, 0.0, 0.3)
    for name in ("x", "y", "theta", "u", "v", "omega"):
        assert np.all(np.isfinite(getattr(batch, name))), name
    assert np.all(np.isfinite(np.stack(batch.forces())))
    # single-vehicle path with a sprocket exactly at rest and the other one turning
    veh = TrackedVehicle()
    s = veh.step(0.0, 6.0, 1.0)
    assert np.all(np.isfinite(body_slips(s))) and s.omega > 0


def test_batch_matches_single_vehicles():
    wl, wr = np.array([3.0, 7.0, -2.0]), np.array([7.0, 3.0, 9.0])
    batch = VehicleBatch(3, terrain=0.13)
    batch.step(wl, wr, 2.0)
    for i in range(3):
        veh = TrackedVehicle(terrain=0.13)
        s = veh.step(wl[i], wr[i], 2.0)
        b = batch.state(i)
        for name in ("x", "y", "theta", "u", "v", "omega"):
            assert getattr(b, name) == pytest.approx(getattr(s, name), abs=1e-9)


def _slide_force(terrain, theta, x=0.0, y=0.0):
    veh = TrackedVehicle(terrain=terrain)
    # tracks locked, body sliding diagonally: every element slides the same way at full shear
    return np.array(veh.forces(VehicleState(x=x, y=y, theta=theta, u=0.2, v=0.1)))


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, 0.7])
def test_straddling_two_patches_feels_both(theta):
    split = TerrainMap(-3.0, -3.0, 3.0, [[0.1, 0.2], [0.1, 0.2]])  # boundary along x = 0
    f_lo = _slide_force(0.1, theta)
    f_hi = _slide_force(0.2, theta)
    f_mid = _slide_force(split, theta)
    for k in (0, 1):  # Fx, Fy strictly between the two uniform cases
        lo, hi = sorted((f_lo[k], f_hi[k]))
        assert lo < f_mid[k] < hi
    if theta in (0.0, math.pi / 2):  # boundary through the centre, half the elements each side
        assert f_mid[:2] == pytest.approx(0.5 * (f_lo[:2] + f_hi[:2]), rel=1e-9)
    # fully inside one patch: exactly that patch's force
    assert _slide_force(split, theta, x=1.5) == pytest.approx(f_hi, rel=1e-12)
    if theta == 0.0:
        # front half on the higher friction: the sideways force acts ahead of the centre
        assert f_mid[2] < -1.0 and abs(f_lo[2]) < 1e-9


def test_force_jacobian_matches_finite_differences():
    c = TrackContact(P)
    rng = np.random.default_rng(5)
    for _ in range(4):
        q = rng.normal(0.0, 0.3, 3)
        vl, vr = rng.normal(0.0, 0.5, 2)
        *_, J = c.forces(*q, vl, vr, 0.12, jacobian=True)
        h = 1e-7
        Jn = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            fp = np.array([f[0] for f in c.forces(*(q + e), vl, vr, 0.12)])
            fm = np.array([f[0] for f in c.forces(*(q - e), vl, vr, 0.12)])
            Jn[:, k] = (fp - fm) / (2 * h)
        np.testing.assert_allclose(J[0], Jn, rtol=1e-5, atol=1e-6 * np.abs(Jn).max())


def test_forces_are_the_same_with_and_without_the_jacobian():
    """_solve_implicit takes a trial's residual from either branch of forces_at: bit for bit."""
    c = TrackContact(P)
    rng = np.random.default_rng(11)
    for n in (1, 4):
        for _ in range(50):
            u, v, om = rng.normal(0.4, 0.3, n), rng.normal(0.0, 0.05, n), rng.normal(0.0, 0.5, n)
            vl, vr = rng.normal(0.3, 0.5, n), rng.normal(0.3, 0.5, n)
            mu = rng.uniform(0.05, 0.9, (n, 2, c.num_elements // 2))
            ti = c.track_inputs(vl, vr, mu, n)
            plain = c.forces_at(ti, u, v, om)
            with_jacobian = c.forces_at(ti, u, v, om, jacobian=True)[:3]
            for a, b in zip(plain, with_jacobian):
                np.testing.assert_array_equal(a, b)


def test_one_vehicle_takes_the_batch_arithmetic_bit_for_bit():
    """A simulator node's vehicle (N = 1) assembles its Jacobian and accelerations in plain
    floats: the same operations as the batch's arrays, so the same numbers."""
    c = TrackContact(P)
    rng = np.random.default_rng(4)
    n = 5
    u, v, om = rng.normal(0.4, 0.3, n), rng.normal(0.0, 0.05, n), rng.normal(0.0, 0.5, n)
    vl, vr = rng.normal(0.3, 0.5, n), rng.normal(-0.1, 0.5, n)
    mu = rng.uniform(0.05, 0.9, (n, 2, c.num_elements // 2))
    *forces, J = c.forces_at(c.track_inputs(vl, vr, mu, n), u, v, om, jacobian=True)
    q = np.stack([u, v, om], axis=1)
    a, dadq = body_acceleration(P, q, *forces, J)
    for i in range(n):
        *forces_i, J_i = c.forces_at(c.track_inputs(vl[i:i + 1], vr[i:i + 1], mu[i:i + 1], 1),
                                     u[i], v[i], om[i], jacobian=True)
        np.testing.assert_array_equal(J_i[0], J[i])
        a_i, dadq_i = body_acceleration(P, q[i:i + 1], *forces_i, J_i)
        np.testing.assert_array_equal(a_i[0], a[i])
        np.testing.assert_array_equal(dadq_i[0], dadq[i])
        np.testing.assert_array_equal(body_acceleration(P, q[i:i + 1], *forces_i)[0], a[i])


def test_a_single_vehicle_steps_exactly_as_in_a_batch():
    """A simulator node's vehicle takes _solve_implicit_one (float bookkeeping); the pure closed
    loop's batch the array path. Over patches and reversing commands: the same states, bit for bit."""
    rng = np.random.default_rng(8)
    n = 3
    commands = [(rng.uniform(-3.0, 9.0, n), rng.uniform(-3.0, 9.0, n)) for _ in range(60)]
    x0, y0 = np.linspace(-4.0, 2.0, n), np.linspace(-1.4, 3.0, n)
    batch = VehicleBatch(n, terrain=TerrainMap.seed_default())
    batch.set_state(x=x0, y=y0, theta=0.3)
    singles = [VehicleBatch(1, terrain=TerrainMap.seed_default()) for _ in range(n)]
    for i, one in enumerate(singles):
        one.set_state(x=x0[i], y=y0[i], theta=0.3)
    for wl, wr in commands:
        batch.step(wl, wr, 0.02)
        for i, one in enumerate(singles):
            one.step(float(wl[i]), float(wr[i]), 0.02)
    for i, one in enumerate(singles):
        for name in ("x", "y", "theta", "u", "v", "omega"):
            assert getattr(one, name)[0] == getattr(batch, name)[i], name
    assert sum(one.newton_iterations for one in singles) >= batch.newton_iterations


@pytest.mark.parametrize("n", [1, 3])
def test_newton_iterates_do_not_depend_on_where_the_jacobian_is_taken(monkeypatch, n):
    """Trials evaluated with their Jacobian (far from convergence) or without (near it) give the
    same states bit for bit: the threshold only moves work between force evaluations."""
    rng = np.random.default_rng(2)
    commands = [(rng.uniform(-2.0, 9.0, n), rng.uniform(-2.0, 9.0, n)) for _ in range(40)]

    def run(threshold):
        monkeypatch.setattr(VehicleBatch, "JACOBIAN_TRIAL_ABOVE", threshold)
        batch = VehicleBatch(n, terrain=TerrainMap.seed_default())
        batch.set_state(x=np.linspace(-4.0, 2.0, n), y=np.linspace(-1.0, 3.5, n), theta=0.4)
        for wl, wr in commands:
            batch.step(wl, wr, 0.02)
        return np.stack([batch.x, batch.y, batch.theta, batch.u, batch.v, batch.omega]), batch.newton_iterations

    always, iterations = run(0.0)
    for threshold in (VehicleBatch.JACOBIAN_TRIAL_ABOVE, math.inf):
        states, its = run(threshold)
        np.testing.assert_array_equal(states, always)
        assert its == iterations


def test_motor_lag_and_world_velocity():
    veh = TrackedVehicle(params=VehicleParams(motor_time_constant=0.1), terrain=0.1)
    s = veh.step(5.0, 5.0, 0.1)
    assert s.wheel_l == pytest.approx(5.0 * (1 - math.exp(-1.0)), rel=1e-9)
    veh2 = TrackedVehicle(state=VehicleState(theta=0.5, u=0.3, v=-0.05))
    assert veh2.vx == pytest.approx(0.3 * math.cos(0.5) + 0.05 * math.sin(0.5))
    assert veh2.vy == pytest.approx(0.3 * math.sin(0.5) - 0.05 * math.cos(0.5))
    assert veh2.state.vx == pytest.approx(veh2.vx)


def test_step_hits_the_control_period_exactly_and_unicycle_helper():
    veh = TrackedVehicle(dt=0.01)
    veh.step(2.0, 3.0, 0.025)  # 3 equal sub-steps
    assert veh.time == pytest.approx(0.025) and veh.physics_steps == 3
    wl, wr = wheel_speeds_for(0.2, 1.0)
    assert float(wl) == pytest.approx((0.2 - 0.303) / 0.0856)
    assert float(wr) == pytest.approx((0.2 + 0.303) / 0.0856)


def test_element_friction_per_element_matches_direct_lookup():
    terrain = TerrainMap.seed_default()
    rng = np.random.default_rng(11)
    n = 200
    batch = VehicleBatch(n, terrain=terrain)
    batch.set_state(x=rng.uniform(-5, 5, n), y=rng.uniform(-5, 5, n), theta=rng.uniform(-4, 4, n))
    mu = np.broadcast_to(batch.element_friction(), (n, 2, 360))
    c = batch.contact
    # element world positions by hand from the body coordinates
    for i in range(0, n, 7):
        th = batch.theta[i]
        X = batch.x[i] + math.cos(th) * c.x_e - math.sin(th) * c.y_e
        Y = batch.y[i] + math.sin(th) * c.x_e + math.cos(th) * c.y_e
        np.testing.assert_array_equal(mu[i], terrain.friction_at(X, Y))
    # the left track sits at y = +B/2 (REP-103: y left)
    assert np.all(c.y_e[0] > 0) and np.all(c.y_e[1] < 0)
    assert c.y_e[0].mean() == pytest.approx(B / 2) and c.x_e.mean() == pytest.approx(0.0, abs=1e-12)
