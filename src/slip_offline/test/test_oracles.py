"""Oracles: the field oracle equal to the patch one on a patch map, interpolation by friction, the
instantaneous oracle's slip against an independent computation, and its stability."""
import math

import numpy as np
import pytest

from slip_controller.predictors import NoCompensation, OraclePredictor
from slip_controller.trajectory import Trajectory
from slip_domain.terrain import TerrainMap
from slip_offline.closed_loop import SteadyStateSlipTable, simulate_fleet, steady_state_slips
from slip_offline.oracles import FieldOraclePredictor, FrictionSlipTable, InstantaneousOracle, true_slip
from slip_sim.vehicle import VehicleBatch, VehicleParams


def _points(n=25, seed=4):
    rng = np.random.default_rng(seed)
    return rng.uniform(-5.0, 5.0, size=(n, 2)), rng.uniform(2.0, 10.0, size=(n, 2))


def test_field_oracle_is_the_patch_oracle_on_a_patch_map():
    terrain = TerrainMap.seed_default()
    table = SteadyStateSlipTable(terrain.distinct_frictions())
    a, b = FieldOraclePredictor(terrain, table), OraclePredictor(terrain, table)
    for (x, y), (wl, wr) in zip(*_points()):
        kw = dict(wheel_l_rate=0.3, wheel_r_rate=-0.2)
        assert a.predict(wl, wr, 0.5, 0.3, x, y, **kw) == b.predict(wl, wr, 0.5, 0.3, x, y, **kw)


def test_friction_table_exact_at_its_frictions_and_close_in_between():
    table = FrictionSlipTable([0.095, 0.115])
    plain = SteadyStateSlipTable([0.095, 0.115])
    ref = Trajectory(exact_omega_dot=True).sample(5.0 + np.arange(0.0, 50.0, 0.5))
    B, r = VehicleParams().track_spacing, VehicleParams().sprocket_radius
    wl, wr = (ref.v - 0.5 * B * ref.omega) / r, (ref.v + 0.5 * B * ref.omega) / r
    np.testing.assert_array_equal(table(wl, wr, 0.095), plain(wl, wr, 0.095))
    # in between, against the exact steady state (the table's own error along the loop is
    # ~1e-3 rad, model docstring of SteadyStateSlipTable); 1/mu interpolation adds little
    exact = steady_state_slips(wl, wr, 0.105)
    err = np.abs(table(wl, wr, 0.105) - exact).max(axis=1)
    assert err[0] < 5e-4 and err[1] < 5e-4 and err[2] < 2.5e-3
    # clamped outside the range
    np.testing.assert_array_equal(table(wl, wr, 0.5), plain(wl, wr, 0.115))


def test_true_slip_by_hand_and_slow_states():
    p = VehicleParams()
    s = true_slip(np.array([5.0]), np.array([7.0]), np.array([0.5]), np.array([-0.02]),
                  np.array([0.3]), p)
    assert s[0, 0] == pytest.approx(p.sprocket_radius * 5.0 - (0.5 - 0.3 * p.track_spacing / 2))
    assert s[1, 0] == pytest.approx(p.sprocket_radius * 7.0 - (0.5 + 0.3 * p.track_spacing / 2))
    assert s[2, 0] == pytest.approx(math.atan2(-0.02, 0.5))
    # a robot rocking backwards at start-up: atan2 would say pi
    assert true_slip(np.zeros(1), np.zeros(1), np.array([-1e-4]), np.array([1e-6]),
                     np.zeros(1), p)[2, 0] == 0.0


def test_state_oracle_slip_and_rate_against_the_vehicle():
    batch = VehicleBatch(2, terrain=0.1)
    batch.step([3.0, 6.0], [7.0, 4.0], 1.5)   # turning, not yet steady
    orc = InstantaneousOracle(2, "state")
    orc.before_control(0, 1.5, batch, [None, None], [None, None])
    p = batch.params
    for i in range(2):
        pred = orc.predictors()[i].predict(0, 0, 0, 0, 0, 0)
        # independent: seed eq. 14-16 by hand on the true state
        u, v, om = batch.u[i], batch.v[i], batch.omega[i]
        assert pred.beta_l == pytest.approx(p.sprocket_radius * batch.wheel_l[i] - (u - om * p.track_spacing / 2))
        assert pred.alpha == pytest.approx(math.atan2(v, u))
    # rate: finite difference of alpha over a short step with the wheels held
    a0 = np.arctan2(batch.v, batch.u)
    rates = [orc.prediction(i).alpha_dot for i in range(2)]
    batch.step([3.0, 6.0], [7.0, 4.0], 1e-4)
    fd = (np.arctan2(batch.v, batch.u) - a0) / 1e-4
    np.testing.assert_allclose(rates, fd, rtol=2e-2, atol=1e-4)


@pytest.fixture(scope="module")
def short_runs():
    terrain = TerrainMap.seed_default()
    tr = Trajectory(exact_omega_dot=True)
    table = SteadyStateSlipTable(terrain.distinct_frictions())
    kw = dict(terrain=terrain, seeds=[5], control_dt=0.02, physics_dt=0.01)
    T = 30.0
    ss, = simulate_fleet(tr, [FieldOraclePredictor(terrain, table)], T, **kw)
    none, = simulate_fleet(tr, [NoCompensation()], T, **kw)
    return tr, kw, T, ss, none


def test_replay_feeds_the_recorded_slip_forward(short_runs):
    tr, kw, T, ss, none = short_runs
    orc = InstantaneousOracle(1, "replay", recorded=[ss], beta_shift=1)
    rep, = simulate_fleet(tr, orc.predictors(), T, hooks=orc, **kw)
    np.testing.assert_array_equal(rep.pred_beta_l[:-1], ss.true_beta_l[1:])
    np.testing.assert_array_equal(rep.pred_beta_r[-1], ss.true_beta_r[-1])
    moving = np.hypot(np.gradient(ss.x, 0.02), np.gradient(ss.y, 0.02)) >= 0.05
    np.testing.assert_array_equal(rep.pred_alpha[moving], ss.true_alpha[moving])
    # stable and better than no compensation after the ramp
    late = rep.t > 10.0
    assert rep.e_xy[late].mean() < 0.5 * none.e_xy[late].mean()
    with pytest.raises(ValueError, match="recorded run"):
        InstantaneousOracle(2, "replay", recorded=[ss])


def test_state_feedback_of_the_true_slip_diverges(short_runs):
    # docs/model.md section 8b: the compensation chases its own effect; here without any sensor noise
    tr, kw, T, ss, none = short_runs
    orc = InstantaneousOracle(1, "state")
    res, = simulate_fleet(tr, orc.predictors(), 15.0, hooks=orc, **kw)
    assert np.max(np.abs(res.pred_beta_l)) > 1.0          # m/s: runaway compensation
    assert res.e_xy[-100:].mean() > 10 * none.e_xy[res.t.size - 100:res.t.size].mean()


def test_a_replay_file_feeds_the_controller_what_the_replay_oracle_feeds_the_loop(short_runs, tmp_path):
    """The tracking floor in the ROS fleet: oracles.replay_predictions -> save_replay -> the
    controller's ReplayPredictor (looked up by the step's stamp) drives the same run as the
    pure loop's InstantaneousOracle."""
    from slip_controller.replay import ReplayPredictor, load_replay, save_replay
    from slip_offline.oracles import replay_predictions

    tr, kw, T, ss, none = short_runs
    orc = InstantaneousOracle(1, "replay", recorded=[ss], beta_shift=1)
    rep, = simulate_fleet(tr, orc.predictors(), T, hooks=orc, **kw)
    path = tmp_path / "replay.npz"
    save_replay(path, replay_predictions([ss]), 0.02)
    pred = ReplayPredictor(load_replay(path, 0, 0.02), 0.02)

    class StampHook:      # what the controller node does before each command: at(stamp)
        def before_control(self, k, t, batch, measurements, references):
            pred.at(k * 20_000_000)

    again, = simulate_fleet(tr, [pred], T, hooks=StampHook(), **kw)
    for name in ("pred_beta_l", "pred_beta_r", "pred_alpha", "e_xy", "e_theta"):
        np.testing.assert_array_equal(getattr(again, name), getattr(rep, name), err_msg=name)
