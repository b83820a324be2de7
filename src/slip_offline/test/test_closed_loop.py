"""Closed loop on the terramechanics model: oracle compensation beats none; recorded data is sane;
the steady-state oracle agrees with an independent time simulation."""
import numpy as np
import pytest

from slip_controller.predictors import NoCompensation, OraclePredictor
from slip_controller.trajectory import Trajectory
from slip_domain.terrain import TerrainMap
from slip_offline.closed_loop import (
    SteadyStateSlipTable,
    per_lap_mean_errors,
    simulate_closed_loop,
    simulate_fleet,
    steady_state_slips,
)


@pytest.fixture(scope="module")
def seed_map():
    return TerrainMap.seed_default()


@pytest.fixture(scope="module")
def table(seed_map):
    return SteadyStateSlipTable(seed_map.distinct_frictions())


@pytest.fixture(scope="module")
def runs(seed_map, table):
    """Two laps, no compensation and perfect steady-state oracle, same sensor noise seed."""
    tr = Trajectory()
    none, oracle = simulate_fleet(tr, [NoCompensation(), OraclePredictor(seed_map, table)],
                                  tr.time_for_laps(2), terrain=seed_map, seeds=[7, 7])
    return tr, none, oracle


def test_steady_state_matches_time_simulation():
    from slip_sim import ground_truth
    wl_vals, wr_vals = np.array([2.0, 4.5]), np.array([3.0, 7.0, 9.0])
    surf = ground_truth.slip_surface(0.1, wl_vals, wr_vals, settle_time=4.0)
    WL, WR = np.meshgrid(wl_vals, wr_vals, indexing="ij")
    ss = steady_state_slips(WL.ravel(), WR.ravel(), 0.1)
    for j, name in enumerate(("beta_l", "beta_r", "alpha")):
        np.testing.assert_allclose(ss[j], surf[name].ravel(), atol=2e-4, err_msg=name)
    # docs/model.md section 8b anchors at wheel speeds (3, 7): alpha -0.062 (mu 0.1), -0.020 (mu 0.3)
    a = steady_state_slips([3.0, 3.0], [7.0, 7.0], [0.1, 0.3])
    assert a[2] == pytest.approx([-0.062, -0.020], abs=1.5e-3)
    assert a[0] == pytest.approx([-0.021, -0.022], abs=1.5e-3)
    # straight driving: no slip (no rolling resistance in the model)
    np.testing.assert_allclose(steady_state_slips([5.0], [5.0], 0.1).ravel(), 0.0, atol=1e-9)


def test_table_matches_exact_solve(table):
    tr = Trajectory(ramp_time=0.0)
    ref = tr.sample(np.linspace(0.3, 49.7, 40))
    B, r = 0.606, 0.0856
    wl, wr = (ref.v - ref.omega * B / 2) / r, (ref.v + ref.omega * B / 2) / r
    for mu in (0.09041, 0.1568):
        exact = steady_state_slips(wl, wr, mu)
        approx = table(wl, wr, mu)
        np.testing.assert_allclose(approx[:2], exact[:2], atol=5e-4)
        np.testing.assert_allclose(approx[2], exact[2], atol=3e-3)
    with pytest.raises(ValueError):
        table(wl, wr, 0.5)


def test_oracle_tracks_better_than_no_compensation(runs):
    _, none, oracle = runs
    e_none, e_orc = per_lap_mean_errors(none), per_lap_mean_errors(oracle)
    assert e_none.shape == (2, 2) and e_orc.shape == (2, 2)
    # lap 2 (after the start-up ramp): position error clearly lower with perfect slip knowledge
    assert e_orc[1, 0] < 0.6 * e_none[1, 0]
    assert e_orc[1, 1] < e_none[1, 1]
    # uncompensated error in the range reported for this model (docs/model.md section 8b: ~0.068 m)
    assert 0.04 < e_none[1, 0] < 0.12
    assert np.all(np.isfinite(none.e_xy)) and none.e_xy.max() < 0.3


def test_per_lap_means_and_laps(runs):
    tr, none, _ = runs
    assert len(none) == int(round(tr.time_for_laps(2) / 0.01))
    assert none.lap[0] == 1 and none.lap[-1] == 2
    assert np.all(np.diff(none.lap) >= 0)
    # independent per-lap means
    sums = np.bincount(none.lap, weights=none.e_xy)[1:]
    counts = np.bincount(none.lap)[1:]
    np.testing.assert_allclose(per_lap_mean_errors(none)[:, 0], sums / counts, rtol=1e-12)
    # lap boundary where the reference passes its start point again
    k = np.argmax(none.lap == 2)
    assert (none.x_ref[k], none.y_ref[k]) == pytest.approx((none.x_ref[0], none.y_ref[0]), abs=0.01)


def test_measured_slip_is_truth_plus_sensor_noise(runs):
    _, none, _ = runs
    d = none.beta_l - none.true_beta_l
    # beta noise from Table I: encoder r*0.01, GPS velocity 0.02 along the body x, gyro B/2*0.01
    sigma = np.sqrt((0.0856 * 0.01) ** 2 + 0.02 ** 2 + (0.303 * 0.01) ** 2)
    assert abs(d.mean()) < 3 * sigma / np.sqrt(d.size) + 1e-4
    assert np.std(d) == pytest.approx(sigma, rel=0.05)
    # true slip in turns: inner track negative, outer positive (docs/model.md section 8b)
    left_turn = none.omega_ref > 0.5
    assert np.median(none.true_beta_l[left_turn]) < 0 < np.median(none.true_beta_r[left_turn])
    samples = none.training_samples()
    assert set(samples) >= {"wheel_l", "wheel_r", "beta_l", "beta_r", "alpha", "patch"}
    # the robot's patch comes from its GPS fix; it differs from the true one only at boundaries
    assert 0.99 < np.mean(samples["patch"] == none.patch) < 1.0 or np.all(samples["patch"] == none.patch)
    assert len(np.unique(none.patch)) >= 5  # the loop crosses most of the 3 x 3 map


def test_oracle_predicts_exact_steady_state_at_feedforward(runs, seed_map):
    _, _, oracle = runs
    idx = np.array([1500, 4000, 7000, 9500])
    mus = seed_map.friction_at(oracle.meas_x[idx], oracle.meas_y[idx])
    for k, mu in zip(idx, mus):
        exact = steady_state_slips([oracle.ff_wheel_l[k]], [oracle.ff_wheel_r[k]], mu).ravel()
        got = (oracle.pred_beta_l[k], oracle.pred_beta_r[k], oracle.pred_alpha[k])
        assert got == pytest.approx(tuple(exact), abs=3e-3)


def test_single_robot_equals_fleet_member_and_is_deterministic(runs, seed_map):
    tr, none, _ = runs
    one = simulate_closed_loop(tr, NoCompensation(), 2.0, terrain=seed_map, seed=7)
    np.testing.assert_array_equal(one.x, none.x[:200])
    np.testing.assert_array_equal(one.beta_r, none.beta_r[:200])
    other = simulate_closed_loop(tr, NoCompensation(), 2.0, terrain=seed_map, seed=8)
    assert not np.array_equal(other.beta_r, one.beta_r)
    with pytest.raises(ValueError):
        simulate_closed_loop(tr, NoCompensation(), -1.0)


def test_exponential_tables_loop_identification_beats_the_seed_protocol(runs, seed_map):
    """The exponential model (docs/model.md section 8) with the shipped tables, one lap: the table
    identified at the loop's operating point compensates most of the slip; the seed protocol's
    (0.2 m/s, R <= 0.6 m) extrapolates to the loop's speeds and radii and compensates little
    (docs/results.md)."""
    from slip_controller.exponential import load_constants
    from slip_controller.predictors import ExponentialPredictor

    tr, none, _ = runs
    seed_tab, loop_tab = simulate_fleet(
        tr, [ExponentialPredictor(seed_map, load_constants(name)) for name in ("seed", "loop")],
        tr.time_for_laps(1), terrain=seed_map, seeds=[7, 7])
    e_none = per_lap_mean_errors(none)[0]
    e_seed, e_loop = per_lap_mean_errors(seed_tab)[0], per_lap_mean_errors(loop_tab)[0]
    print(f"lap 1 xy/theta: none {e_none}, seed table {e_seed}, loop table {e_loop}")
    assert e_loop[0] < 0.5 * e_none[0] and e_loop[1] < e_none[1]
    assert e_loop[0] < 0.5 * e_seed[0]
    assert e_seed[0] < e_none[0]          # the seed protocol's table still helps a little


class _Recorder:
    """Hooks that log the calls and swap robot 0's predictor at step 50."""

    def __init__(self, holder):
        self.calls, self.holder = [], holder

    def before_control(self, k, t, batch, meas, refs):
        self.calls.append(("before", k))
        assert len(meas) == len(refs) == batch.n
        assert meas[0].stamp == t and batch.x.shape == (batch.n,)

    def after_control(self, k, t, meas, cmd_l, cmd_r):
        self.calls.append(("after", k))
        if k == 50:
            self.holder.inner = self.holder.replacement


class _Swappable:
    def __init__(self, inner, replacement):
        self.inner, self.replacement = inner, replacement

    def predict(self, *args, **kwargs):
        return self.inner.predict(*args, **kwargs)


def test_hooks_order_and_a_swap_acts_from_the_next_step(seed_map, table):
    tr = Trajectory()
    oracle = OraclePredictor(seed_map, table)
    holder = _Swappable(NoCompensation(), oracle)
    hooks = _Recorder(holder)
    swapped, = simulate_fleet(tr, [holder], 1.2, terrain=seed_map, seeds=[3], hooks=hooks)
    assert hooks.calls[:4] == [("before", 0), ("after", 0), ("before", 1), ("after", 1)]
    assert len(hooks.calls) == 2 * len(swapped)
    plain_none, = simulate_fleet(tr, [NoCompensation()], 1.2, terrain=seed_map, seeds=[3])
    plain_oracle, = simulate_fleet(tr, [oracle], 1.2, terrain=seed_map, seeds=[3])
    # steps 0..50 were commanded without compensation, from 51 on with the oracle
    np.testing.assert_array_equal(swapped.cmd_wheel_l[:51], plain_none.cmd_wheel_l[:51])
    assert np.all(swapped.pred_beta_l[:51] == 0.0) and np.all(swapped.pred_beta_l[51:] != 0.0)
    # an object without hook methods changes nothing
    again, = simulate_fleet(tr, [NoCompensation()], 1.2, terrain=seed_map, seeds=[3], hooks=object())
    np.testing.assert_array_equal(again.x, plain_none.x)
    assert not np.array_equal(plain_oracle.x, plain_none.x)


def test_closed_loop_on_a_friction_field_has_no_patches():
    from slip_domain.friction_field import GaussianBumpField
    tr = Trajectory()
    field = GaussianBumpField(0.1, [[-3.5, -0.7, 1.0, 0.05]])
    res, = simulate_fleet(tr, [NoCompensation()], 2.0, terrain=field, seeds=[1])
    assert np.all(res.patch == -1) and np.all(res.meas_patch == -1)
    flat, = simulate_fleet(tr, [NoCompensation()], 2.0, terrain=TerrainMap.uniform(0.1), seeds=[1])
    # robot 0 starts at (-4, 1), 1.8 m from the bump: its friction differs from 0.1 there
    assert not np.array_equal(res.x, flat.x)
