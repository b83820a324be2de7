"""Slip map: sample rejection, bounded buffers, per-patch fits with "no update", clipping."""
import json

import numpy as np
import pytest

from slip_domain.terrain import TerrainMap
from slip_estimator.features import FeatureMap
from slip_estimator.slip_map import DEFAULT_MAX_WHEEL_ACCEL, PatchModel, SlipMap

TERRAIN = TerrainMap.seed_default()          # 3 x 3 patches of 3 m, x, y in [-4.5, 4.5]
FM = FeatureMap.full(3)


def _centre(patch):
    """Centre of a patch of the seed map, by hand: index = row * 3 + col, 3 m patches."""
    row, col = divmod(patch, 3)
    return -4.5 + 3 * col + 1.5, -4.5 + 3 * row + 1.5


def _true_slip(wl, wr):
    zl, zr = (wl - 5.5) / 5.5, (wr - 5.5) / 5.5
    return np.column_stack([0.02 * zl - 0.05 * zl * zr, -0.03 + 0.04 * zr**2,
                            -0.1 * (zr - zl) + 0.02 * zl * zr**2])


# ------------------------------------------------------------------------------ rejection
def _rejection_sequence():
    """25 samples; the expected reason of each is in the comment (dt = 0.1 s)."""
    rows = []
    for i in range(10):                                   # t < warmup_time = 1 s: warmup
        rows.append([0.1 * i, 0, 0, 5, 6, 0, 0, 0])
    rows += [
        [1.0, 0, 0, 5, 6, 0, 0, 0],                       # 10 ok
        [1.1, 0, 0, 5, 6, np.nan, 0, 0],                  # 11 non_finite
        [1.2, 0, 0, 5, 6, 0, 0, 0],                       # 12 ok
        [1.2, 0, 0, 5, 6, 0, 0, 0],                       # 13 time (duplicate stamp)
        [1.3, 0, 0, 11.5, 6, 0, 0, 0],                    # 14 wheel_range
        [1.4, 0, 0, 5, 6, 0, 0, 0],                       # 15 transient (65 rad/s^2 from 14)
        [1.5, 0, 0, 5, 6, 0, 0, 0],                       # 16 ok
        [1.6, 0, 0, 6.5, 6, 0, 0, 0],                     # 17 ok (15 rad/s^2 < 20)
        [1.7, 0, 0, 9.0, 6, 0, 0, 0],                     # 18 transient (25 rad/s^2)
        [1.75, np.inf, 0, 9.0, 6, 0, 0, 0],               # 19 non_finite
        [2.7, 0, 0, 5.0, 6, 0, 0, 0],                     # 20 ok (1 s gap: rate not tested)
        [2.6, 0, 0, 5.0, 6, 0, 0, 0],                     # 21 time (backwards)
        [2.8, 0, 0, 5.0, -0.1, 0, 0, 0],                  # 22 wheel_range
        [2.9, 0, 0, 5.0, 6, 0, 0, 0],                     # 23 transient (61 rad/s^2 from 22)
        [3.0, 0, 0, 5.0, 6, 0, 0, 0],                     # 24 ok
    ]
    expected = {"warmup": 10, "non_finite": 2, "time": 2, "wheel_range": 2, "transient": 3}
    accepted = [10, 12, 16, 17, 20, 24]
    return np.array(rows, dtype=float), expected, accepted


def _map(**kw):
    opts = dict(warmup_time=1.0, start_time=0.0, max_wheel_accel=20.0, rate_max_dt=0.5)
    opts.update(kw)
    return SlipMap(TERRAIN, FM, **opts)


def test_rejection_counts_per_reason_vectorised():
    rows, expected, accepted = _rejection_sequence()
    sm = _map()
    mask = sm.add_samples(*rows.T)
    assert sm.rejected == expected
    assert list(np.flatnonzero(mask)) == accepted and sm.accepted == len(accepted)
    assert sm.buffer_sizes.sum() == len(accepted)


def test_default_transient_rule_keeps_the_feedback_jitter_and_drops_a_kick():
    """The default threshold (DEFAULT_MAX_WHEEL_ACCEL) sits above the closed loop's own wheel
    jitter at 50 Hz (one-step changes up to about 1.2 rad/s on the seed's loop: 60 rad/s^2) and
    below a kick; the former 20 rad/s^2 rejected most of such a stream."""
    assert SlipMap(TERRAIN, FM).max_wheel_accel == DEFAULT_MAX_WHEEL_ACCEL
    t = 1.0 + 0.02 * np.arange(200)
    wl = 5.0 + np.where(np.arange(200) % 2, 0.6, -0.6)      # 1.2 rad/s per step: 60 rad/s^2
    wr = np.full(200, 6.0)
    wl[150:] += 4.0                                          # a kick: 2.8 rad/s in one step
    zeros = np.zeros(200)
    sm = SlipMap(TERRAIN, FM, warmup_time=0.0, start_time=0.0)
    mask = sm.add_samples(t, zeros, zeros, wl, wr, zeros, zeros, zeros)
    assert list(np.flatnonzero(~mask)) == [150] and sm.rejected["transient"] == 1 and sm.accepted == 199
    old = SlipMap(TERRAIN, FM, warmup_time=0.0, start_time=0.0, max_wheel_accel=20.0)
    assert np.count_nonzero(old.add_samples(t, zeros, zeros, wl, wr, zeros, zeros, zeros)) == 1


@pytest.mark.parametrize("split", [1, 11, 15, 19, 23])
def test_sequential_and_split_batches_agree_with_one_batch(split):
    rows, expected, accepted = _rejection_sequence()
    seq = _map()
    got = [seq.add_sample(*r) for r in rows]
    assert [i for i, g in enumerate(got) if g] == accepted and seq.rejected == expected
    two = _map()
    mask = np.concatenate([two.add_samples(*rows[:split].T), two.add_samples(*rows[split:].T)])
    assert list(np.flatnonzero(mask)) == accepted and two.rejected == expected


@pytest.mark.parametrize("policy", ["recent", "reservoir"])
def test_one_sample_path_keeps_exactly_what_the_batch_path_keeps(policy):
    """add_sample (plain floats, the node's per-step call) and add_samples (arrays) are two
    implementations of the same rules: same accepted mask, counts, buffers and RNG use."""
    rng = np.random.default_rng(4)
    n = 3000
    t = np.cumsum(rng.choice([0.02, 0.02, 0.02, 0.0, -0.01, 0.7], n))
    x, y = rng.uniform(-6, 6, n), rng.uniform(-6, 6, n)
    wl, wr = rng.uniform(-1, 12, n), rng.uniform(-1, 12, n)
    wl[rng.random(n) < 0.5] = 5.0 + 0.01 * rng.standard_normal()     # smooth stretches too
    Y = rng.normal(0, 0.05, (3, n))
    Y[0, rng.random(n) < 0.02] = np.nan
    x[rng.random(n) < 0.01] = np.inf
    cols = (t, x, y, wl, wr, *Y)
    E = rng.normal(size=(n, 2))                 # extra columns (the wheel-history terms), some NaN
    E[rng.random(n) < 0.01, 1] = np.nan
    one = _map(max_samples_per_patch=40, buffer_policy=policy, rng=np.random.default_rng(9), start_time=None,
               extra_columns=2)
    batch = _map(max_samples_per_patch=40, buffer_policy=policy, rng=np.random.default_rng(9), start_time=None,
                 extra_columns=2)
    got = [one.add_sample(*(float(c[i]) for c in cols), extra=E[i]) for i in range(n)]
    if policy == "recent":
        want = list(batch.add_samples(*cols, extra=E))
    else:   # a batch draws the reservoir's random slots patch by patch: compare sample by sample
        want = [bool(batch.add_samples(*(c[i:i + 1] for c in cols), extra=E[i:i + 1])[0]) for i in range(n)]
    assert got == want
    assert one.rejected == batch.rejected and one.accepted == batch.accepted and sum(got) > 200
    # (_xy too: the position-aware model's features; the one-sample path once left it at zero)
    for name in ("_t", "_w", "_y", "_xy", "_extra", "_seen", "_size"):
        np.testing.assert_array_equal(getattr(one, name), getattr(batch, name), err_msg=name)


def test_warmup_starts_at_first_sample_when_no_start_time():
    sm = _map(start_time=None, warmup_time=2.0, max_wheel_accel=None)
    t = 100.0 + 0.1 * np.arange(40)
    z = np.zeros(40)
    mask = sm.add_samples(t, z, z, z + 4, z + 5, z, z, z)
    assert sm.rejected["warmup"] == 20 and mask.sum() == 20


def test_bad_shapes_raise():
    sm = _map()
    with pytest.raises(ValueError):
        sm.add_samples([0, 1], [0], [0], [1], [1], [0], [0], [0])


# ------------------------------------------------------------------------------ buffers
def _feed(sm, n, patch=4, t0=10.0, seed=0, wl=None, wr=None):
    rng = np.random.default_rng(seed)
    x, y = _centre(patch)
    t = t0 + 0.01 * np.arange(n)
    wl = rng.uniform(2.0, 9.0, n) if wl is None else np.broadcast_to(wl, (n,)).astype(float)
    wr = rng.uniform(2.0, 9.0, n) if wr is None else np.broadcast_to(wr, (n,)).astype(float)
    Y = _true_slip(wl, wr) + rng.normal(0, 0.002, (n, 3))
    return sm.add_samples(t, np.full(n, x), np.full(n, y), wl, wr, *Y.T), t


def test_patch_assignment_uses_terrain_geometry():
    sm = _map(max_wheel_accel=None)
    pts = [(-4.0, -4.0, 0), (0.0, -4.0, 1), (4.0, 0.2, 5), (-2.0, 4.0, 6), (20.0, 20.0, 8),
           (-1.5, -1.5, 4)]                              # last: interior edge -> east/north patch
    for k, (x, y, _) in enumerate(pts):
        assert sm.add_sample(10.0 + k, x, y, 5, 5, 0, 0, 0)
    sizes = sm.buffer_sizes
    for _, _, patch in pts:
        assert sizes[patch] >= 1
    assert sizes.sum() == len(pts) and sizes[4] == 1


def test_recent_buffer_never_exceeds_cap_and_keeps_latest():
    cap = 50
    sm = _map(max_samples_per_patch=cap, max_wheel_accel=None)
    nbytes = (sm._t.nbytes, sm._w.nbytes, sm._y.nbytes)
    t_all = []
    rng = np.random.default_rng(1)
    t0 = 10.0
    for size in list(rng.integers(1, 40, 12)) + [120, 3]:
        _, t = _feed(sm, int(size), t0=t0, seed=int(size))
        t0 = t[-1] + 0.01
        t_all.append(t)
        assert sm.buffer_sizes.max() <= cap
        assert (sm._t.nbytes, sm._w.nbytes, sm._y.nbytes) == nbytes
    t_all = np.concatenate(t_all)
    held_t, _, _, _ = sm.patch_data(4)
    np.testing.assert_array_equal(held_t, t_all[-cap:])    # most recent, oldest first
    assert sm.samples_seen[4] == t_all.size and sm.buffer_sizes[4] == cap


def test_positions_are_kept_with_their_samples_in_both_policies():
    for policy in ("recent", "reservoir"):
        sm = _map(max_samples_per_patch=30, buffer_policy=policy, rng=np.random.default_rng(3),
                  max_wheel_accel=None, extra_columns=1)
        n = 200
        t = 10.0 + 0.01 * np.arange(n)
        xs = -2.9 + 0.001 * np.arange(n)            # all inside patch 4 (centre cell)
        ys = 0.5 - 0.002 * np.arange(n)
        wl = 2.0 + 0.01 * np.arange(n)
        extra = 7.0 + np.arange(n)[:, None]
        sm.add_samples(t, xs, ys, wl, np.full(n, 5.0), np.zeros(n), np.zeros(n), np.zeros(n), extra)
        patch = int(sm.terrain.patch_at(xs[0], ys[0]))
        held_t, held_wl, _, _ = sm.patch_data(patch)
        px, py = sm.patch_positions(patch)
        k = np.rint((held_t - 10.0) / 0.01).astype(int)   # which sample each held row is
        np.testing.assert_allclose(px, xs[k])
        np.testing.assert_allclose(py, ys[k])
        np.testing.assert_allclose(held_wl, wl[k])
        np.testing.assert_array_equal(sm.patch_extra(patch), extra[k])
    with pytest.raises(ValueError, match="out of range"):
        sm.patch_positions(99)
    with pytest.raises(ValueError, match="extra has 2"):
        sm.add_sample(20.0, 0.0, 0.0, 5.0, 5.0, 0.0, 0.0, 0.0, extra=(1.0, 2.0))
    with pytest.raises(ValueError, match="extra_columns"):
        _map(extra_columns=-1)


def test_reservoir_buffer_is_bounded_and_spans_history():
    cap = 50
    sm = _map(max_samples_per_patch=cap, buffer_policy="reservoir",
              rng=np.random.default_rng(7), max_wheel_accel=None)
    t_all = []
    t0 = 10.0
    for _ in range(20):
        _, t = _feed(sm, 100, t0=t0)
        t0 = t[-1] + 0.01
        t_all.append(t)
        assert sm.buffer_sizes.max() <= cap
    t_all = np.concatenate(t_all)
    held_t, _, _, _ = sm.patch_data(4)
    assert held_t.size == cap and np.unique(held_t).size == cap
    assert np.all(np.isin(held_t, t_all))
    # uniform over 2000 samples: about half of them from the first half of the history
    first_half = np.mean(held_t < t_all[t_all.size // 2])
    assert 0.25 < first_half < 0.75


# ------------------------------------------------------------------------------ fitting
def _model(patch, c=0.0):
    theta = np.zeros((3, FM.num_features))
    theta[:, 0] = c
    return PatchModel(patch, theta, FM, np.array([[0.0, 11.0], [0.0, 11.0]]), 100)


def test_fit_updates_good_patch_and_keeps_previous_model_elsewhere():
    sm = _map(max_wheel_accel=None)
    _feed(sm, 800, patch=4)
    _feed(sm, 5, patch=0, t0=30.0)                          # 5 < p = 10: under-determined
    _feed(sm, 300, patch=8, t0=40.0, wl=4.0, wr=6.0)        # one wheel-speed point: rank one
    prev = {0: _model(0, 0.1), 8: _model(8, 0.2), 1: _model(1, 0.3)}
    fits = sm.fit(previous=prev)
    assert set(fits) == set(range(9))
    assert fits[4].updated and fits[4].reason == "ok"
    assert fits[0].reason == "under_determined" and fits[0].model is prev[0]
    assert fits[8].reason == "ill_conditioned" and fits[8].model is prev[8]
    assert fits[1].reason == "empty" and fits[1].model is prev[1]
    assert fits[2].reason == "empty" and fits[2].model is None
    assert not any(fits[p].updated for p in (0, 1, 2, 8))
    assert sm.models[0] is prev[0] and sm.models[8] is prev[8] and 2 not in sm.models
    # the good patch recovers the slip surface inside its data range
    g = np.linspace(2.5, 8.5, 7)
    wl, wr = np.meshgrid(g, g)
    pred = np.stack(sm.models[4].predict(wl.ravel(), wr.ravel()), axis=1)
    np.testing.assert_allclose(pred, _true_slip(wl.ravel(), wr.ravel()), atol=2e-3)
    # a second fit without `previous` keeps this map's own models
    again = sm.fit()
    assert again[8].model is prev[8] and again[4].updated


def test_local_information_covers_patches_with_data():
    sm = _map(max_wheel_accel=None)
    _feed(sm, 200, patch=4)
    _feed(sm, 5, patch=0, t0=30.0)
    sm.fit()
    li = sm.local_information()
    assert set(li.patches) == {0, 4} and li.fit_index == 1 and li.robot == 0
    assert li.patches[4].num_samples == 200 and li.patches[0].num_samples == 5
    _, wl, wr, Y = sm.patch_data(4)
    X = FM.transform(wl, wr)
    w = sm.fits[4].weights
    np.testing.assert_allclose(li.patches[4].F[2], X.T @ np.diag(w[2]) @ X, rtol=1e-10)


def test_information_against_uses_given_theta_and_scale():
    sm = _map(max_wheel_accel=None)
    _feed(sm, 300, patch=4)
    _, wl, wr, Y = sm.patch_data(4)
    X = FM.transform(wl, wr)
    theta = np.linalg.lstsq(X, Y, rcond=None)[0].T
    scale = np.array([0.001, 0.002, 0.003])
    li = sm.information_against({4: theta}, {4: scale})
    u = np.abs(Y - X @ theta.T) / scale
    w = np.where(u <= 1.345, 1.0, 1.345 / u)                # Huber by hand
    for k in range(3):
        np.testing.assert_allclose(li.patches[4].F[k], X.T @ np.diag(w[:, k]) @ X, rtol=1e-10)
        np.testing.assert_allclose(li.patches[4].a[k], X.T @ (w[:, k] * Y[:, k]), rtol=1e-10)


def test_seed_mode_slip_map():
    sm = SlipMap(TERRAIN, FeatureMap.seed(), mode="seed", seed_iterations=3,
                 warmup_time=0.0, max_wheel_accel=None)
    _feed(sm, 400, patch=2)
    fits = sm.fit()
    assert fits[2].updated and fits[2].result.iterations == 3


# ------------------------------------------------------------------------------ prediction
def test_prediction_inputs_clipped_to_data_range():
    sm = _map(max_wheel_accel=None)
    rng = np.random.default_rng(2)
    n = 500
    _feed(sm, n, patch=4, wl=rng.uniform(3.0, 6.0, n), wr=rng.uniform(4.0, 7.0, n))
    m = sm.fit()[4].model
    lo, hi = m.input_range[:, 0], m.input_range[:, 1]
    assert 3.0 <= lo[0] < 3.05 and 5.95 < hi[0] <= 6.0 and 4.0 <= lo[1] and hi[1] <= 7.0
    assert m.predict(10.0, 10.5) == m.predict(hi[0], hi[1])
    assert m.predict(0.0, 1.0) == m.predict(lo[0], lo[1])
    assert m.predict(1.0, 5.0) == m.predict(lo[0], 5.0)
    assert m.predict(4.0, 5.0) != m.predict(lo[0], 5.0)
    assert m.predict_alpha_rate(1.0, 5.0, 3.0, 0.0) == 0.0      # clipped input: no rate
    assert sm.model_at(*_centre(4)) is m and sm.model_at(*_centre(0)) is None


def test_prediction_by_hand_and_output_clipping():
    theta = np.zeros((3, FM.num_features))
    theta[0, :3] = [0.1, 0.2, 0.0]           # beta_l = 0.1 + 0.2 zl
    theta[1, 0] = 5.0                        # beta_r saturates at +1
    theta[2, 2] = -3.0                       # alpha = -3 zr, saturates for |zr| > 1/3
    m = PatchModel(0, theta, FM, np.array([[0.0, 11.0], [0.0, 11.0]]), 10)
    bl, br, al = m.predict(8.25, 5.5)        # zl = 0.5, zr = 0
    assert bl == pytest.approx(0.2) and br == 1.0 and al == pytest.approx(0.0)
    assert m.predict(5.5, 11.0)[2] == -1.0
    out = m.predict(np.array([[1.0, 2.0], [3.0, 4.0]]), 5.5)
    assert out[0].shape == (2, 2)
    np.testing.assert_allclose(out[0], 0.1 + 0.2 * (np.array([[1.0, 2.0], [3.0, 4.0]]) - 5.5) / 5.5)
    # alpha rate: d(-3 zr)/dt = -3 / 5.5 * dwr/dt while not saturated, 0 when saturated
    assert m.predict_alpha_rate(5.5, 5.5, 1.0, 2.0) == pytest.approx(-3.0 / 5.5 * 2.0)
    assert m.predict_alpha_rate(5.5, 10.0, 1.0, 2.0) == 0.0


def test_alpha_rate_matches_finite_difference_along_a_path():
    sm = _map(max_wheel_accel=None)
    _feed(sm, 800, patch=4)
    m = sm.fit()[4].model
    t = np.linspace(0, 1, 11)
    wl_f = lambda s: 4.0 + 2.0 * s + 0.5 * np.sin(3 * s)  # noqa: E731
    wr_f = lambda s: 7.0 - 1.5 * s**2                     # noqa: E731
    h = 1e-6
    fd = (m.predict(wl_f(t + h), wr_f(t + h))[2] - m.predict(wl_f(t - h), wr_f(t - h))[2]) / (2 * h)
    rate = m.predict_alpha_rate(wl_f(t), wr_f(t), 2.0 + 1.5 * np.cos(3 * t), -3.0 * t)
    np.testing.assert_allclose(rate, fd, rtol=1e-5, atol=1e-8)


def test_model_dict_round_trip_through_json():
    sm = _map(max_wheel_accel=None)
    _feed(sm, 300, patch=4)
    m = sm.fit()[4].model
    back = PatchModel.from_dict(json.loads(json.dumps(m.to_dict())))
    wl, wr = np.linspace(1, 10, 9), np.linspace(10, 1, 9)
    for a, b in zip(m.predict(wl, wr), back.predict(wl, wr)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        PatchModel.from_dict({"patch": 0})
    bad = m.to_dict()
    bad["theta"] = [[0.0] * 3] * 3
    with pytest.raises(ValueError):
        PatchModel.from_dict(bad)


def test_default_terrain():
    sm = SlipMap()
    assert sm.num_patches == 9 and sm.feature_map == FeatureMap.full(3)


@pytest.mark.parametrize("feature_map", [FeatureMap.full(3), FeatureMap.seed(3), FeatureMap.full(2)],
                         ids=lambda f: f.name)
def test_predict_point_is_predict_at_one_point(feature_map):
    """The controller's plain-float evaluation agrees with the array path to rounding: clipped
    inputs, saturated outputs, and the feature row itself."""
    rng = np.random.default_rng(2)
    model = PatchModel(0, rng.normal(size=(3, feature_map.num_features)) * 0.3, feature_map,
                       [[1.0, 9.0], [2.0, 10.0]], 100)
    for wl, wr in rng.uniform(-2.0, 13.0, size=(500, 2)):
        np.testing.assert_allclose(model.predict_point(float(wl), float(wr)), model.predict(wl, wr),
                                   rtol=1e-12, atol=1e-14)
        assert feature_map.row(float(wl), float(wr)) == feature_map.transform(wl, wr)[0].tolist()
    assert max(abs(v) for v in model.predict_point(1e3, -1e3)) <= model.output_limit
    with pytest.raises(ValueError):
        model.predict_point(1.0, float("inf"))
